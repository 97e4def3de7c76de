//! Bearer-token auth for the control plane, with two scopes: `read` (tables, QV, metrics,
//! telemetry) and `write` (edits, mode, reset, feedback; reads too). `[server] token` (or
//! `ATI_TOKEN`) is a write token in the clear; `[server] tokens` lists more of either scope as the
//! SHA-256 of the token (`atid token` makes one), so the config file holds no secret. Every
//! comparison is constant-time. Reads need no token while every listener is on loopback. A daemon
//! with no token at all makes a random write token per start (printed in the log), so a default
//! run is never open to writes.

use std::net::SocketAddr;

use sha2::{Digest, Sha256};

use crate::control::ApiError;
use crate::token::{HashedToken, Scope, parse_hash, random_token};

#[derive(Debug, Clone)]
pub struct Auth {
    token: String,
    hashed: Vec<(Scope, [u8; 32])>,
    pub reads_open: bool,
    /// True when the token was generated at start rather than configured.
    pub generated: bool,
}

/// Why the daemon refuses to start.
#[derive(Debug, thiserror::Error)]
#[error(
    "refusing to listen on non-loopback address {0} without a token: set [server] token, [[server.tokens]] or \
        ATI_TOKEN (or bind 127.0.0.1)"
)]
pub struct OpenBind(pub SocketAddr);

impl Auth {
    /// `configured`: the write token from the config or ATI_TOKEN ("" for none); `hashed`: the
    /// config's `[[server.tokens]]` (already checked by the config's loader).
    pub fn new(configured: &str, hashed: &[HashedToken], addrs: &[SocketAddr]) -> Result<Self, OpenBind> {
        let loopback = addrs.iter().all(|a| a.ip().is_loopback());
        let hashed: Vec<(Scope, [u8; 32])> =
            hashed.iter().filter_map(|h| parse_hash(&h.sha256).ok().map(|b| (h.scope, b))).collect();
        if configured.is_empty() && hashed.is_empty() {
            if let Some(a) = addrs.iter().find(|a| !a.ip().is_loopback()) {
                return Err(OpenBind(*a));
            }
            return Ok(Self { token: random_token(), hashed, reads_open: true, generated: true });
        }
        // With only hashed tokens configured, no clear-text token exists: an empty one matches nothing.
        Ok(Self { token: configured.to_string(), hashed, reads_open: loopback, generated: false })
    }

    pub fn token(&self) -> &str {
        &self.token
    }

    /// Checks an `authorization` header value for a mutating call: a write token.
    pub fn mutation(&self, header: Option<&str>) -> Result<(), ApiError> {
        match self.scope(header)? {
            Scope::Write => Ok(()),
            Scope::Read => Err(ApiError::PermissionDenied("this token may only read".into())),
        }
    }

    /// Checks a read: open on loopback, else any token.
    pub fn read(&self, header: Option<&str>) -> Result<(), ApiError> {
        if self.reads_open { Ok(()) } else { self.scope(header).map(|_| ()) }
    }

    /// What the header's token may do (`None`: no header, and reads are open).
    pub fn allows(&self, header: Option<&str>) -> Result<Option<Scope>, ApiError> {
        match header {
            None if self.reads_open => Ok(None),
            _ => self.scope(header).map(Some),
        }
    }

    fn scope(&self, header: Option<&str>) -> Result<Scope, ApiError> {
        let Some(h) = header else {
            return Err(ApiError::Unauthenticated("missing `authorization: Bearer <token>`".into()));
        };
        let Some(t) = h.strip_prefix("Bearer ").or_else(|| h.strip_prefix("bearer ")) else {
            return Err(ApiError::Unauthenticated("`authorization` must be `Bearer <token>`".into()));
        };
        let t = t.trim();
        // Every candidate is compared, whichever matches, so the time says nothing about which.
        let mut best: Option<Scope> = None;
        if !self.token.is_empty() && constant_time_eq(t.as_bytes(), self.token.as_bytes()) {
            best = Some(Scope::Write);
        }
        let digest: [u8; 32] = Sha256::digest(t.as_bytes()).into();
        for (scope, h) in &self.hashed {
            if constant_time_eq(&digest, h) {
                best = best.max(Some(*scope));
            }
        }
        best.ok_or_else(|| ApiError::PermissionDenied("wrong token".into()))
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::token::hash;

    fn addr(s: &str) -> SocketAddr {
        s.parse().unwrap()
    }

    #[test]
    fn non_loopback_without_token_is_refused() {
        let e = Auth::new("", &[], &[addr("127.0.0.1:1"), addr("0.0.0.0:2")]).unwrap_err();
        assert!(e.to_string().contains("0.0.0.0:2"), "{e}");
        assert!(Auth::new("s3cret", &[], &[addr("0.0.0.0:2")]).is_ok());
        let read_only = [HashedToken { scope: Scope::Read, sha256: hash("viewer") }];
        assert!(Auth::new("", &read_only, &[addr("0.0.0.0:2")]).is_ok(), "a hashed token is a token");
    }

    #[test]
    fn mutations_need_the_token_reads_are_open_only_on_loopback() {
        let a = Auth::new("s3cret", &[], &[addr("127.0.0.1:1")]).unwrap();
        assert!(matches!(a.mutation(None), Err(ApiError::Unauthenticated(_))));
        assert!(matches!(a.mutation(Some("Bearer nope")), Err(ApiError::PermissionDenied(_))));
        assert!(matches!(a.mutation(Some("Basic s3cret")), Err(ApiError::Unauthenticated(_))));
        a.mutation(Some("Bearer s3cret")).unwrap();
        a.read(None).unwrap();
        let open = Auth::new("s3cret", &[], &[addr("0.0.0.0:1")]).unwrap();
        assert!(open.read(None).is_err());
        let gen_ = Auth::new("", &[], &[addr("127.0.0.1:1")]).unwrap();
        assert!(gen_.generated && gen_.token().len() == 32);
        assert_ne!(gen_.token(), Auth::new("", &[], &[]).unwrap().token());
    }

    #[test]
    fn a_read_token_reads_and_a_write_token_writes() {
        let tokens = [
            HashedToken { scope: Scope::Read, sha256: hash("viewer") },
            HashedToken { scope: Scope::Write, sha256: hash("operator") },
        ];
        let a = Auth::new("", &tokens, &[addr("0.0.0.0:1")]).unwrap();
        assert!(!a.generated && !a.reads_open);
        a.read(Some("Bearer viewer")).unwrap();
        let e = a.mutation(Some("Bearer viewer")).unwrap_err();
        assert!(matches!(&e, ApiError::PermissionDenied(m) if m == "this token may only read"), "{e:?}");
        a.mutation(Some("Bearer operator")).unwrap();
        a.read(Some("Bearer operator")).unwrap();
        assert!(matches!(a.read(Some("Bearer nobody")), Err(ApiError::PermissionDenied(_))));
        // No clear-text token is configured: an empty bearer matches nothing.
        assert!(a.mutation(Some("Bearer ")).is_err());
        assert_eq!(a.allows(Some("Bearer viewer")).unwrap(), Some(Scope::Read));
        assert_eq!(a.allows(Some("Bearer operator")).unwrap(), Some(Scope::Write));
    }
}
