//! Control-plane tokens as the configuration holds them: a scope and the token's SHA-256, so the
//! config file holds no secret (`atid token` makes one). [`crate::api::auth`] checks them.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    Read,
    Write,
}

/// `[[server.tokens]]`: one hashed token.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HashedToken {
    pub scope: Scope,
    /// Hex SHA-256 of the token (64 characters).
    pub sha256: String,
}

/// The hex SHA-256 of a token, as `[[server.tokens]]` holds it.
pub fn hash(token: &str) -> String {
    Sha256::digest(token.as_bytes()).iter().map(|b| format!("{b:02x}")).collect()
}

/// A new random token of `scope` and the `[[server.tokens]]` lines that admit it.
pub fn new_token(scope: Scope) -> (String, String) {
    let token = random_token();
    let name = match scope {
        Scope::Read => "read",
        Scope::Write => "write",
    };
    let lines = format!("[[server.tokens]]\nscope = \"{name}\"\nsha256 = \"{}\"\n", hash(&token));
    (token, lines)
}

/// A `sha256` value as bytes, or why not.
pub fn parse_hash(hex: &str) -> Result<[u8; 32], String> {
    let hex = hex.trim();
    if hex.len() != 64 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!("`{hex}`: expected 64 hex digits (the SHA-256 of the token; `atid token` prints one)"));
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
    }
    Ok(out)
}

/// 128 random bits from the OS, hex-encoded; falls back to a time/pid hash if /dev/urandom is
/// unreadable (never on Linux in practice).
pub fn random_token() -> String {
    use std::io::Read;
    let mut b = [0u8; 16];
    let ok = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b)).is_ok();
    if !ok {
        use std::hash::{BuildHasher, Hasher};
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u128(
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0),
        );
        h.write_u32(std::process::id());
        b[..8].copy_from_slice(&h.finish().to_le_bytes());
    }
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashes_are_sha256_and_a_bad_one_is_named() {
        // SHA-256("abc"), FIPS 180-2's example.
        assert_eq!(hash("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
        assert_eq!(parse_hash(&hash("abc")).unwrap()[0], 0xba);
        assert!(parse_hash("abc").unwrap_err().contains("expected 64 hex digits"));
        assert!(parse_hash(&"g".repeat(64)).is_err());
    }
}
