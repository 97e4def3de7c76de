//! Bearer-token auth for the control plane. Mutations always need the token; reads need it too
//! unless every listener is on loopback. A daemon with no configured token makes a random one
//! per start (printed in the log), so a default run is never open to writes.

use std::net::SocketAddr;

use crate::control::ApiError;

#[derive(Debug, Clone)]
pub struct Auth {
    token: String,
    pub reads_open: bool,
    /// True when the token was generated at start rather than configured.
    pub generated: bool,
}

/// Why the daemon refuses to start.
#[derive(Debug, thiserror::Error)]
#[error("refusing to listen on non-loopback address {0} without a token: set [server] token or ATI_TOKEN (or bind 127.0.0.1)")]
pub struct OpenBind(pub SocketAddr);

impl Auth {
    /// `configured`: the token from the config or ATI_TOKEN ("" for none).
    pub fn new(configured: &str, addrs: &[SocketAddr]) -> Result<Self, OpenBind> {
        let loopback = addrs.iter().all(|a| a.ip().is_loopback());
        if configured.is_empty() {
            if let Some(a) = addrs.iter().find(|a| !a.ip().is_loopback()) {
                return Err(OpenBind(*a));
            }
            return Ok(Self { token: random_token(), reads_open: true, generated: true });
        }
        Ok(Self { token: configured.to_string(), reads_open: loopback, generated: false })
    }

    pub fn token(&self) -> &str {
        &self.token
    }

    /// Checks an `authorization` header value for a mutating call.
    pub fn mutation(&self, header: Option<&str>) -> Result<(), ApiError> {
        self.check(header)
    }

    /// Checks a read: open on loopback, else like a mutation.
    pub fn read(&self, header: Option<&str>) -> Result<(), ApiError> {
        if self.reads_open { Ok(()) } else { self.check(header) }
    }

    fn check(&self, header: Option<&str>) -> Result<(), ApiError> {
        let Some(h) = header else {
            return Err(ApiError::Unauthenticated("missing `authorization: Bearer <token>`".into()));
        };
        let Some(t) = h.strip_prefix("Bearer ").or_else(|| h.strip_prefix("bearer ")) else {
            return Err(ApiError::Unauthenticated("`authorization` must be `Bearer <token>`".into()));
        };
        if constant_time_eq(t.trim().as_bytes(), self.token.as_bytes()) { Ok(()) } else { Err(ApiError::PermissionDenied("wrong token".into())) }
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// 128 random bits from the OS, hex-encoded; falls back to a time/pid hash if /dev/urandom is
/// unreadable (never on Linux in practice).
fn random_token() -> String {
    use std::io::Read;
    let mut b = [0u8; 16];
    let ok = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b)).is_ok();
    if !ok {
        use std::hash::{BuildHasher, Hasher};
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u128(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0));
        h.write_u32(std::process::id());
        b[..8].copy_from_slice(&h.finish().to_le_bytes());
    }
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(s: &str) -> SocketAddr {
        s.parse().unwrap()
    }

    #[test]
    fn non_loopback_without_token_is_refused() {
        let e = Auth::new("", &[addr("127.0.0.1:1"), addr("0.0.0.0:2")]).unwrap_err();
        assert!(e.to_string().contains("0.0.0.0:2"), "{e}");
        assert!(Auth::new("s3cret", &[addr("0.0.0.0:2")]).is_ok());
    }

    #[test]
    fn mutations_need_the_token_reads_are_open_only_on_loopback() {
        let a = Auth::new("s3cret", &[addr("127.0.0.1:1")]).unwrap();
        assert!(matches!(a.mutation(None), Err(ApiError::Unauthenticated(_))));
        assert!(matches!(a.mutation(Some("Bearer nope")), Err(ApiError::PermissionDenied(_))));
        assert!(matches!(a.mutation(Some("Basic s3cret")), Err(ApiError::Unauthenticated(_))));
        a.mutation(Some("Bearer s3cret")).unwrap();
        a.read(None).unwrap();
        let open = Auth::new("s3cret", &[addr("0.0.0.0:1")]).unwrap();
        assert!(open.read(None).is_err());
        let gen_ = Auth::new("", &[addr("127.0.0.1:1")]).unwrap();
        assert!(gen_.generated && gen_.token().len() == 32);
        assert_ne!(gen_.token(), Auth::new("", &[]).unwrap().token());
    }
}
