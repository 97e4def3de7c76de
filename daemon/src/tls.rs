//! TLS for both listeners (rustls, the aws-lc-rs provider): `[server.tls] cert` and `key` (PEM), and
//! `client_ca` for mutual TLS (a client must present a certificate that CA signed). The files
//! are read at start and again on SIGHUP; a reload that fails keeps the previous certificates
//! and says why, and connections already open are not touched.

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

use rustls::ServerConfig;
use rustls::server::WebPkiClientVerifier;
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use serde::{Deserialize, Serialize};
use tokio_rustls::TlsAcceptor;

/// `[server.tls]`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// The server's certificate chain, PEM (leaf first).
    pub cert: PathBuf,
    /// Its private key, PEM (PKCS#8, PKCS#1 or SEC1).
    pub key: PathBuf,
    /// Mutual TLS: clients must present a certificate signed by one of these CAs (PEM).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub client_ca: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("[server.tls] {key} = {path}: {reason}")]
    File { key: &'static str, path: String, reason: String },
    #[error("[server.tls]: {0}")]
    Config(String),
}

fn file_err<'a>(key: &'static str, path: &'a Path) -> impl Fn(String) -> TlsError + 'a {
    move |reason| TlsError::File { key, path: path.display().to_string(), reason }
}

/// Which protocols a listener speaks inside TLS (ALPN).
#[derive(Debug, Clone, Copy)]
pub enum Alpn {
    /// gRPC: HTTP/2 only.
    H2,
    /// The dashboard and REST: HTTP/2 or HTTP/1.1.
    Http,
}

fn server_config(c: &TlsConfig, alpn: Alpn) -> Result<ServerConfig, TlsError> {
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&c.cert)
        .map_err(|e| file_err("cert", &c.cert)(e.to_string()))?
        .collect::<Result<_, _>>()
        .map_err(|e| file_err("cert", &c.cert)(e.to_string()))?;
    if certs.is_empty() {
        return Err(file_err("cert", &c.cert)("no certificate in the file".into()));
    }
    let key = PrivateKeyDer::from_pem_file(&c.key).map_err(|e| file_err("key", &c.key)(e.to_string()))?;
    let provider = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    let builder = ServerConfig::builder_with_provider(provider.clone())
        .with_safe_default_protocol_versions()
        .map_err(|e| TlsError::Config(e.to_string()))?;
    let builder = match &c.client_ca {
        None => builder.with_no_client_auth(),
        Some(ca) => {
            let mut roots = rustls::RootCertStore::empty();
            for cert in CertificateDer::pem_file_iter(ca).map_err(|e| file_err("client_ca", ca)(e.to_string()))? {
                roots
                    .add(cert.map_err(|e| file_err("client_ca", ca)(e.to_string()))?)
                    .map_err(|e| file_err("client_ca", ca)(e.to_string()))?;
            }
            if roots.is_empty() {
                return Err(file_err("client_ca", ca)("no certificate in the file".into()));
            }
            let verifier = WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider)
                .build()
                .map_err(|e| file_err("client_ca", ca)(e.to_string()))?;
            builder.with_client_cert_verifier(verifier)
        }
    };
    let mut cfg = builder
        .with_single_cert(certs, key)
        .map_err(|e| TlsError::Config(format!("the certificate and the key: {e}")))?;
    cfg.alpn_protocols = match alpn {
        Alpn::H2 => vec![b"h2".to_vec()],
        Alpn::Http => vec![b"h2".to_vec(), b"http/1.1".to_vec()],
    };
    Ok(cfg)
}

/// One listener's TLS: the acceptor in use, swapped whole on reload.
pub struct Tls {
    config: TlsConfig,
    alpn: Alpn,
    acceptor: RwLock<TlsAcceptor>,
}

impl Tls {
    pub fn load(config: &TlsConfig, alpn: Alpn) -> Result<Self, TlsError> {
        let acceptor = TlsAcceptor::from(Arc::new(server_config(config, alpn)?));
        Ok(Self { config: config.clone(), alpn, acceptor: RwLock::new(acceptor) })
    }

    /// Reads the files again; on error the previous certificates stay.
    pub fn reload(&self) -> Result<(), TlsError> {
        let a = TlsAcceptor::from(Arc::new(server_config(&self.config, self.alpn)?));
        *self.acceptor.write().unwrap_or_else(|p| p.into_inner()) = a;
        Ok(())
    }

    /// The acceptor for the next connection.
    pub fn acceptor(&self) -> TlsAcceptor {
        self.acceptor.read().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_is_named_with_its_key() {
        let c = TlsConfig { cert: "/nonexistent/cert.pem".into(), key: "/nonexistent/key.pem".into(), client_ca: None };
        let e = Tls::load(&c, Alpn::H2).err().expect("refused").to_string();
        assert!(e.starts_with("[server.tls] cert = /nonexistent/cert.pem: "), "{e}");
    }

    #[test]
    fn a_file_without_a_certificate_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("empty.pem");
        std::fs::write(&p, "not a certificate\n").expect("write");
        let c = TlsConfig { cert: p.clone(), key: p, client_ca: None };
        let e = Tls::load(&c, Alpn::Http).err().expect("refused").to_string();
        assert!(e.contains("no certificate in the file"), "{e}");
    }
}
