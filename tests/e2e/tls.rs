//! TLS on both listeners, with stock clients: grpcio with the test's CA (and a client
//! certificate under mutual TLS), `curl --cacert` over HTTPS; certificates made here with
//! Debian's `openssl`; SIGHUP swaps them without a restart.
// Helpers that panic are test code here.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use ati_e2e::{Daemon, atid, python, text};

const TOKEN: &str = "tls-test-token";

/// `openssl` with `args`, in `dir`; panics with its output on failure.
fn openssl(dir: &Path, args: &[&str]) {
    let o = Command::new("openssl").current_dir(dir).args(args).output().expect("openssl (./dev setup installs it)");
    assert!(o.status.success(), "openssl {args:?}: {:?}", text(&o));
}

/// A new P-256 key into `key`, and a certificate request (`req` args before) for `subject`.
fn key_args<'a>(key: &'a str, subject: &'a str) -> Vec<&'a str> {
    vec!["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-keyout", key, "-subj", subject]
}

/// A CA (`{name}-ca.pem`), a server certificate for 127.0.0.1 / localhost (`{name}-server.pem`,
/// `.key`) and a client certificate (`{name}-client.pem`, `.key`), all signed by the CA.
fn pki(dir: &Path, name: &str) {
    let ca = format!("{name}-ca");
    let (ca_key, ca_pem, ca_subject) = (format!("{ca}.key"), format!("{ca}.pem"), format!("/CN={ca}"));
    let mut args = vec!["req", "-x509", "-days", "2", "-out", &ca_pem];
    args.extend(key_args(&ca_key, &ca_subject));
    openssl(dir, &args);
    std::fs::write(dir.join("server.ext"), "subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth\n")
        .unwrap();
    std::fs::write(dir.join("client.ext"), "extendedKeyUsage=clientAuth\n").unwrap();
    for (who, ext) in [("server", "server.ext"), ("client", "client.ext")] {
        let base = format!("{name}-{who}");
        let (key, csr, pem, subject) =
            (format!("{base}.key"), format!("{base}.csr"), format!("{base}.pem"), format!("/CN={base}"));
        let mut args = vec!["req", "-out", &csr];
        args.extend(key_args(&key, &subject));
        openssl(dir, &args);
        openssl(
            dir,
            &[
                "x509",
                "-req",
                "-in",
                &csr,
                "-CA",
                &ca_pem,
                "-CAkey",
                &ca_key,
                "-CAcreateserial",
                "-out",
                &pem,
                "-days",
                "2",
                "-extfile",
                ext,
            ],
        );
    }
}

/// The embedded default with `[server.tls]` (the `a` certificates, in the files `server.pem` and
/// `server.key` so that SIGHUP can swap them) and, with `mutual`, the `a` CA for clients.
fn tls_config(dir: &Path, mutual: bool) -> PathBuf {
    std::fs::copy(dir.join("a-server.pem"), dir.join("server.pem")).unwrap();
    std::fs::copy(dir.join("a-server.key"), dir.join("server.key")).unwrap();
    let cfg = text(&atid(dir).arg("config").output().unwrap()).0;
    let ca = if mutual { format!("client_ca = \"{}\"\n", dir.join("a-ca.pem").display()) } else { String::new() };
    let cfg = format!(
        "{cfg}\n[server.tls]\ncert = \"{}\"\nkey = \"{}\"\n{ca}",
        dir.join("server.pem").display(),
        dir.join("server.key").display()
    );
    let p = dir.join("tls.toml");
    std::fs::write(&p, cfg).unwrap();
    p
}

/// gRPC health over TLS from a stock grpcio client: `Ok(status)` or `Err(the error)`.
fn grpc_health(addr: &str, ca: &Path, client: Option<(&Path, &Path)>) -> Result<String, String> {
    let script = r#"
import grpc, sys
from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g
root = open(sys.argv[2], "rb").read() if sys.argv[2] else None
key, chain = (open(sys.argv[3], "rb").read(), open(sys.argv[4], "rb").read()) if len(sys.argv) > 4 else (None, None)
creds = grpc.ssl_channel_credentials(root_certificates=root, private_key=key, certificate_chain=chain)
ch = grpc.secure_channel(sys.argv[1], creds)
try:
    print(h.HealthCheckResponse.ServingStatus.Name(g.HealthStub(ch).Check(h.HealthCheckRequest(), timeout=10).status))
except grpc.RpcError as e:
    print(e.code().name, e.details())
    sys.exit(1)
"#;
    let mut c = Command::new(python());
    c.args(["-c", script, addr]).arg(ca);
    if let Some((key, cert)) = client {
        c.arg(key).arg(cert);
    }
    let o = c.output().unwrap();
    let (out, err) = text(&o);
    if o.status.success() { Ok(out.trim().to_string()) } else { Err(format!("{out}{err}")) }
}

/// Two PKIs (`a`, `b`) in `dir` and a daemon serving `a`'s server certificate.
fn tls_daemon(dir: &Path, mutual: bool) -> Daemon {
    pki(dir, "a");
    pki(dir, "b");
    let cfg = tls_config(dir, mutual);
    Daemon::start(dir, TOKEN, &["--config", cfg.to_str().unwrap()])
}

fn curl(url: &str, ca: &Path) -> Result<String, String> {
    let o = Command::new("curl")
        .args(["-sS", "--fail", "--cacert"])
        .arg(ca)
        .arg(url)
        .output()
        .expect("curl (./dev setup installs it)");
    let (out, err) = text(&o);
    if o.status.success() { Ok(out) } else { Err(err) }
}

#[test]
fn both_listeners_speak_tls_to_stock_clients_and_sighup_swaps_the_certificates() {
    let dir = tempfile::tempdir().unwrap();
    let d0 = dir.path();
    let d = tls_daemon(d0, false);
    let (ca_a, ca_b) = (d0.join("a-ca.pem"), d0.join("b-ca.pem"));
    assert_eq!(grpc_health(&d.grpc, &ca_a, None).as_deref(), Ok("SERVING"));
    // Without the CA (the system's roots), the handshake fails.
    let e = grpc_health(&d.grpc, Path::new(""), None).unwrap_err();
    assert!(e.contains("UNAVAILABLE"), "{e}");
    let body =
        curl(&format!("https://localhost:{}/api/v1/modalities", d.http.rsplit(':').next().unwrap()), &ca_a).unwrap();
    assert!(body.contains("\"camera\""), "{body}");
    assert!(
        curl(&format!("https://{}/api/v1/modalities", d.http), &ca_b).is_err(),
        "another CA's client trusts nothing here"
    );
    // Plain HTTP to the TLS port is not answered.
    assert!(
        Command::new("curl")
            .args(["-sS", "--fail", "--max-time", "5"])
            .arg(format!("http://{}/livez", d.http))
            .output()
            .unwrap()
            .status
            .code()
            != Some(0)
    );
    // New certificates, then SIGHUP: new connections get them, and the daemon serves on.
    std::fs::copy(d0.join("b-server.pem"), d0.join("server.pem")).unwrap();
    std::fs::copy(d0.join("b-server.key"), d0.join("server.key")).unwrap();
    let pid = d.child.id().to_string();
    assert!(Command::new("kill").args(["-HUP", &pid]).status().unwrap().success());
    let t = std::time::Instant::now();
    while curl(&format!("https://{}/livez", d.http), &ca_b).is_err() {
        assert!(
            t.elapsed() < std::time::Duration::from_secs(10),
            "the new certificate was not served 10 s after SIGHUP"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert_eq!(grpc_health(&d.grpc, &ca_b, None).as_deref(), Ok("SERVING"));
    assert!(grpc_health(&d.grpc, &ca_a, None).is_err(), "the old certificate is gone");
}

#[test]
fn mutual_tls_refuses_a_client_without_a_certificate() {
    let dir = tempfile::tempdir().unwrap();
    let d0 = dir.path();
    let d = tls_daemon(d0, true);
    let ca = d0.join("a-ca.pem");
    let e = grpc_health(&d.grpc, &ca, None).unwrap_err();
    assert!(e.contains("UNAVAILABLE"), "no client certificate: {e}");
    let (b_key, b_cert) = (d0.join("b-client.key"), d0.join("b-client.pem"));
    assert!(grpc_health(&d.grpc, &ca, Some((&b_key, &b_cert))).is_err(), "a certificate another CA signed");
    let (key, cert) = (d0.join("a-client.key"), d0.join("a-client.pem"));
    assert_eq!(grpc_health(&d.grpc, &ca, Some((&key, &cert))).as_deref(), Ok("SERVING"));
    let o = Command::new("curl")
        .args(["-sS", "--fail", "--cacert"])
        .arg(&ca)
        .arg("--cert")
        .arg(&cert)
        .arg("--key")
        .arg(&key)
        .arg(format!("https://{}/api/v1/modalities", d.http))
        .output()
        .unwrap();
    assert!(o.status.success(), "{:?}", text(&o));
    // Without a client certificate, HTTPS is refused too.
    assert!(curl(&format!("https://{}/livez", d.http), &ca).is_err());
}

#[test]
fn off_loopback_without_tls_is_refused_unless_the_config_says_insecure() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path())
        .args(["serve", "--grpc", "0.0.0.0:0", "--http", "", "--duration", "1"])
        .env("ATI_TOKEN", TOKEN)
        .output()
        .unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("refusing to listen on non-loopback address 0.0.0.0:0 without TLS"), "{err}");
    let cfg =
        text(&atid(dir.path()).arg("config").output().unwrap()).0.replacen("insecure = false", "insecure = true", 1);
    let p = dir.path().join("insecure.toml");
    std::fs::write(&p, cfg).unwrap();
    let o = atid(dir.path())
        .arg("--config")
        .arg(&p)
        .args(["serve", "--sim-time", "--grpc", "0.0.0.0:0", "--http", "", "--duration", "1"])
        .env("ATI_TOKEN", TOKEN)
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    assert!(err.contains("listening off loopback without TLS ([server] insecure = true)"), "warned: {err}");
}

/// The base64 SHA-256 of a certificate's public key (what Chromium's SPKI allow-list takes).
fn spki(cert: &Path) -> String {
    let cmd = format!(
        "openssl x509 -in '{}' -pubkey -noout | openssl pkey -pubin -outform der | openssl dgst -sha256 -binary | \
            base64",
        cert.display()
    );
    let o = Command::new("sh").args(["-c", &cmd]).output().unwrap();
    assert!(o.status.success(), "{:?}", text(&o));
    text(&o).0.trim().to_string()
}

#[test]
fn the_dashboard_loads_over_https_in_headless_chromium() {
    let dir = tempfile::tempdir().unwrap();
    let d0 = dir.path();
    let d = tls_daemon(d0, false);
    let port = d.http.rsplit(':').next().unwrap();
    let out = ati_e2e::run_python(
        "dashboard_https.py",
        &[
            "--url",
            &format!("https://localhost:{port}/#token={TOKEN}"),
            "--spki",
            &spki(&d0.join("a-server.pem")),
            "--other-spki",
            &spki(&d0.join("b-server.pem")),
        ],
    );
    assert!(out.contains("https dashboard: 25 cells, 3 cards") && out.contains("another key: refused"), "{out}");
}

/// A hang-up (a closed terminal, `systemctl reload`) never ends the daemon, TLS or not.
#[test]
fn sighup_without_tls_leaves_the_daemon_serving() {
    let dir = tempfile::tempdir().unwrap();
    let mut d = Daemon::start(dir.path(), TOKEN, &[]);
    let pid = d.child.id().to_string();
    for _ in 0..3 {
        assert!(Command::new("kill").args(["-HUP", &pid]).status().unwrap().success());
        std::thread::sleep(std::time::Duration::from_millis(200));
        assert_eq!(ati_e2e::http_get(&d.http, "/livez", ""), "alive\n");
    }
    assert!(d.stop(), "SIGTERM still exits 0");
}
