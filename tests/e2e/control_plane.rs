//! The control plane from outside, through stock tools: every gRPC call from a Python client
//! generated from `proto/` by grpcio-tools, the dashboard in headless Chromium, and a Rerun
//! recording checked by the Rerun CLI.

use ati_e2e::{Daemon, atid, python, repo, run_python, text};

const TOKEN: &str = "e2e-token";

#[test]
fn every_rpc_from_a_generated_python_client() {
    let dir = tempfile::tempdir().unwrap();
    let mut d = Daemon::start(dir.path(), TOKEN, &[]);
    let out = run_python("grpc_client.py", &["--grpc", &d.grpc, "--token", TOKEN]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(v["health"], "SERVING");
    assert!(v["telemetry_events"].as_u64().unwrap() >= 3);
    // Each call was timed, by method.
    let m = ati_e2e::http_get(&d.http, "/metrics", TOKEN);
    assert!(m.contains("atid_rpc_seconds_bucket{method=\"/ati.v1.Decision/Decide\",le=\"0.001\"}"), "{m}");
    assert!(d.stop(), "SIGTERM exits 0");
    // The edits made over gRPC were persisted: the imported table (cell 7 → arm 5) is in the store.
    let o = atid(dir.path()).args(["table", "show"]).output().unwrap();
    let (shown, _) = text(&o);
    assert!(shown.contains("context   7 [1, 2]: arm 5"), "{shown}");
}

#[test]
fn dashboard_in_headless_chromium_edits_a_cell_seen_over_grpc() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), TOKEN, &[]);
    let shot = repo().join("target/test-artifacts/dashboard.png");
    let _ = std::fs::remove_file(&shot);
    let out = run_python(
        "dashboard.py",
        &["--http", &d.http, "--grpc", &d.grpc, "--token", TOKEN, "--screenshot", &shot.display().to_string()],
    );
    assert!(out.contains("cell 12: arm"), "{out}");
    let png = std::fs::read(&shot).unwrap();
    assert!(png.len() > 10_000 && png.starts_with(b"\x89PNG"), "screenshot saved");
}

#[test]
fn rest_errors_name_the_field_and_mutations_need_the_token() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), TOKEN, &[]);
    // Alive at once; ready once every modality has enforced a frame (the cochlea loads its model).
    assert_eq!(ati_e2e::http_get(&d.http, "/livez", ""), "alive\n");
    let t = std::time::Instant::now();
    while ati_e2e::http_get(&d.http, "/readyz", "") != "ready\n" {
        assert!(
            t.elapsed() < std::time::Duration::from_secs(20),
            "not ready in 20 s: {}",
            ati_e2e::http_get(&d.http, "/readyz", "")
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let script = r#"
import json, sys, urllib.request, urllib.error
base, token = sys.argv[1], sys.argv[2]
def call(method, path, body=None, auth=True, headers=()):
    req = urllib.request.Request(base + path, method=method, data=None if body is None else body.encode())
    req.add_header("content-type", "application/json")
    if auth: req.add_header("authorization", "Bearer " + token)
    for k, v in headers: req.add_header(k, v)
    try:
        with urllib.request.urlopen(req, timeout=10) as r: return r.status, r.read().decode(), dict(r.headers)
    except urllib.error.HTTPError as e: return e.code, e.read().decode(), dict(e.headers)
out = {}
out["unauth"] = call("PUT", "/api/v1/modalities/camera/table/cells/3", '{"arm": 1}', auth=False)
out["bad_ctx"] = call("PUT", "/api/v1/modalities/camera/table/cells/77", '{"arm": 1}')
out["bad_json"] = call("PUT", "/api/v1/modalities/camera/table/cells/3", '{"arm": ')
out["bad_mod"] = call("GET", "/api/v1/modalities/sonar/table")
out["bad_mode"] = call("PUT", "/api/v1/modalities/camera/mode", '{"mode": "dream"}')
out["deep"] = call("PUT", "/api/v1/modalities/camera/table/cells/3",
                   '{"x": ' + "[" * 100000 + "]" * 100000 + ', "arm": 1}')
out["long_name"] = call("GET", "/api/v1/modalities/" + "x" * 100000 + "/table")
out["bad_utf8_name"] = call("GET", "/api/v1/modalities/%FF%FE/table")
# A browser page on another site, even one that holds the token, cannot mutate.
out["cross_site"] = call("PUT", "/api/v1/modalities/camera/table/cells/3", '{"arm": 2}',
                         headers=[("origin", "http://evil.example")])
out["cross_fetch"] = call("PUT", "/api/v1/modalities/camera/table/cells/3", '{"arm": 2}',
                          headers=[("sec-fetch-site", "cross-site")])
out["ok"] = call("PUT", "/api/v1/modalities/camera/table/cells/3", '{"arm": 1, "value": 0.5}',
                 headers=[("origin", base)])
out["metrics"] = call("GET", "/metrics")
out["openapi"] = call("GET", "/openapi.json")
print(json.dumps(out))
"#;
    let o = std::process::Command::new(python())
        .args(["-c", script, &format!("http://{}", d.http), TOKEN])
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let status = |k: &str| v[k][0].as_u64().unwrap();
    let body = |k: &str| v[k][1].as_str().unwrap().to_string();
    assert_eq!(status("unauth"), 401);
    assert_eq!(status("bad_ctx"), 400);
    assert!(body("bad_ctx").contains(r#""field":"context""#), "{}", body("bad_ctx"));
    assert_eq!(status("bad_json"), 400);
    assert_eq!(status("bad_mod"), 400);
    assert!(body("bad_mod").contains(r#""field":"modality""#));
    assert_eq!(status("bad_mode"), 400);
    // Hostile input: nesting past serde_json's limit, a 100 kB name, a name that is not UTF-8.
    assert_eq!(status("deep"), 400);
    assert!(body("deep").contains(r#""field":"body""#), "{}", body("deep"));
    // hyper refuses a request line this long before routing (414 URI Too Long).
    assert!([400, 414, 431].contains(&status("long_name")), "{:?}", v["long_name"]);
    assert_eq!(status("bad_utf8_name"), 400, "{:?}", v["bad_utf8_name"]);
    assert_eq!(status("cross_site"), 403);
    assert!(
        body("cross_site").contains("cross-origin request refused: Origin http://evil.example"),
        "{}",
        body("cross_site")
    );
    assert_eq!(status("cross_fetch"), 403);
    assert_eq!(status("ok"), 200);
    // No page address leaves the browser in a Referer; no type sniffing; no framing.
    let headers = &v["ok"][2];
    assert_eq!(
        headers["referrer-policy"].as_str().or(headers["Referrer-Policy"].as_str()),
        Some("no-referrer"),
        "{headers}"
    );
    assert_eq!(headers["x-frame-options"].as_str().or(headers["X-Frame-Options"].as_str()), Some("DENY"), "{headers}");
    let t: serde_json::Value = serde_json::from_str(&body("ok")).unwrap();
    assert_eq!(t["cells"][3]["arm"], 1);
    let metrics = body("metrics");
    assert!(metrics.contains("atid_frames_total{modality=\"camera\"}"));
    // By Prometheus' own rules: promtool (Debian's prometheus, `./dev setup`) finds nothing.
    let mut lint = std::process::Command::new(python().with_file_name("promtool"))
        .args(["check", "metrics"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("promtool (./dev setup puts it in .venv/bin)");
    std::io::Write::write_all(&mut lint.stdin.take().unwrap(), metrics.as_bytes()).unwrap();
    let o = lint.wait_with_output().unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success() && out.is_empty() && err.is_empty(), "promtool check metrics: {out}{err}");
    for family in [
        "# TYPE atid_frame_step_seconds histogram",
        "# TYPE atid_frame_step_cpu_seconds histogram",
        "# TYPE atid_l3_inference_seconds histogram",
        "# TYPE process_resident_memory_bytes gauge",
        "# TYPE process_open_fds gauge",
        "# TYPE process_start_time_seconds gauge",
    ] {
        assert!(metrics.contains(family), "{family} missing:\n{metrics}");
    }
    // The camera's frame period is a bound of the step histogram.
    assert!(metrics.contains("atid_frame_step_seconds_bucket{modality=\"camera\",le=\"0.0334\"}"), "{metrics}");
    let version = format!("atid_build_info{{version=\"{}\",commit=\"", env!("CARGO_PKG_VERSION"));
    assert!(metrics.contains(&version), "{metrics}");
    // OpenMetrics when asked for, as Python's prometheus_client (a strict OpenMetrics parser) reads it.
    let om = r#"
import sys, urllib.request
from prometheus_client.openmetrics.parser import text_string_to_metric_families
req = urllib.request.Request(sys.argv[1] + "/metrics",
                             headers={"Accept": "application/openmetrics-text; version=1.0.0"})
with urllib.request.urlopen(req) as r:
    ctype, body = r.headers["Content-Type"], r.read().decode()
fams = {f.name: f.type for f in text_string_to_metric_families(body)}
print(ctype)
print(fams["atid_frames"], fams["atid_frame_step_seconds"], fams["process_cpu_seconds"], len(fams))
"#;
    let o = std::process::Command::new(python()).args(["-c", om, &format!("http://{}", d.http)]).output().unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "OpenMetrics: {out}{err}");
    assert!(
        out.starts_with("application/openmetrics-text; version=1.0.0") && out.contains("counter histogram counter"),
        "{out}"
    );
    // A scenario source drops nothing, and says so; the local L4's client counts its calls.
    assert!(metrics.contains("atid_input_dropped_total{modality=\"cochlea\"} 0"), "{metrics}");
    assert!(metrics.contains("atid_l4_calls_total{outcome=\"short_circuited\"} 0"), "{metrics}");
    let api: serde_json::Value = serde_json::from_str(&body("openapi")).unwrap();
    assert!(api["paths"]["/api/v1/modalities/{m}/table/cells/{context}"]["put"].is_object());
}

#[test]
fn non_loopback_without_a_token_is_refused_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let o =
        atid(dir.path()).args(["serve", "--grpc", "0.0.0.0:0", "--http", ""]).env_remove("ATI_TOKEN").output().unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("refusing to listen on non-loopback address 0.0.0.0:0 without a token"), "{err}");
}

#[test]
fn a_rerun_recording_passes_the_rerun_cli_and_holds_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("ati.rrd");
    let o = atid(dir.path())
        .args(["serve", "--sim-time", "--duration", "10", "--grpc", "", "--http", ""])
        .arg("--save")
        .arg(&rrd)
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert!(out.contains("camera 300/100, imu 300/0, cochlea 1000/"), "{out}");
    let rerun = python().with_file_name("rerun");
    let run = |args: &[&str]| {
        let o = std::process::Command::new(&rerun)
            .args(args)
            .env("RERUN_ANALYTICS", "0")
            .output()
            .expect("rerun CLI (./dev setup installs rerun-sdk)");
        let (out, err) = text(&o);
        assert!(o.status.success(), "rerun {args:?}: {out}\n{err}");
        out + &err
    };
    run(&["rrd", "verify", &rrd.display().to_string()]);
    let printed = run(&["rrd", "print", &rrd.display().to_string()]);
    // Rows per entity, summed over its chunks: every frame's decision, every third frame's QV.
    let rows = |entity: &str| -> u64 {
        printed
            .lines()
            .filter(|l| l.contains(&format!(" - {entity} - ")))
            .filter_map(|l| l.split(" with ").nth(1)?.split(' ').next()?.parse::<u64>().ok())
            .sum()
    };
    for m in ["sharpness", "laplacian_var", "saturation_ratio", "mean_luminance", "estimated_lux"] {
        assert_eq!(rows(&format!("/camera/qv/{m}")), 100, "/camera/qv/{m} in:\n{printed}");
    }
    assert_eq!(rows("/camera/l2/arm"), 300);
    // The enforced setting beside L1's own proposal, on one plot per knob.
    assert_eq!(rows("/camera/setting/exposure/enforced"), 300);
    assert_eq!(rows("/camera/setting/exposure/l1"), 300);
    assert_eq!(rows("/camera/l3/confidence"), 100);
    // The frame L3 saw, two a second of the loop's clock (the default): ticks 0, 15, …, 285.
    assert_eq!(rows("/camera/frame"), 20);
    assert!(rows("/camera/l3/label") >= 1, "L3's label: {printed}");
    // The IMU riding the camera: its filter gain, its L2 context and its orientation, every frame.
    assert_eq!(rows("/imu/setting/gain/enforced"), 300);
    assert_eq!(rows("/imu/l2/context"), 300);
    assert_eq!(rows("/imu/pose"), 300);
    // The cochlea at 100 Hz: its gain, suppression and QV every 10 ms frame; the spotter's
    // features at most twice a second, on frames where it ran.
    assert_eq!(rows("/cochlea/setting/gain/enforced"), 1000);
    assert_eq!(rows("/cochlea/setting/ns/l1"), 1000);
    assert_eq!(rows("/cochlea/qv/rms"), 1000);
    assert_eq!(rows("/cochlea/qv/snr"), 1000);
    let spectrograms = rows("/cochlea/spectrogram");
    assert!((15..=20).contains(&spectrograms), "{spectrograms} spectrograms");
    let stats = run(&["rrd", "stats", &rrd.display().to_string()]);
    for c in [
        "EncodedImage:blob",
        "Transform3D:quaternion",
        "Image:buffer",
        "TextLog:text",
        "Scalars:scalars",
        "ViewportBlueprint:root_container",
    ] {
        assert!(stats.contains(c), "{c} missing from rrd stats:\n{stats}");
    }
}

/// A slow-loris client (headers trickled, never finished; on gRPC, an HTTP/2 preface never
/// finished) is cut off after `header_timeout_ms`, while a well-behaved request on the side is
/// answered.
#[test]
fn clients_that_never_finish_their_headers_are_cut_off() {
    use std::io::{Read, Write};
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    let cfg = ati_e2e::text(&atid(dir.path()).arg("config").output().unwrap())
        .0
        .replace("header_timeout_ms = 10000", "header_timeout_ms = 500");
    assert!(cfg.contains("header_timeout_ms = 500"));
    let path = dir.path().join("atid.toml");
    std::fs::write(&path, cfg).unwrap();
    let d = Daemon::start(dir.path(), TOKEN, &["--config", path.to_str().unwrap()]);
    let mut slow: Vec<std::net::TcpStream> = (0..64)
        .map(|_| {
            let mut s = std::net::TcpStream::connect(&d.http).unwrap();
            s.write_all(b"GET /healthz HTTP/1.1\r\nHost: loris\r\nX-Slow: ").unwrap();
            s
        })
        .collect();
    let slow_grpc: Vec<std::net::TcpStream> = (0..64)
        .map(|_| {
            let mut s = std::net::TcpStream::connect(&d.grpc).unwrap();
            s.write_all(b"PRI * HTTP/2.0\r\n").unwrap();
            s
        })
        .collect();
    let health = "import grpc,sys; from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g; \
        print(g.HealthStub(grpc.insecure_channel(sys.argv[1])).Check(h.HealthCheckRequest(), timeout=10).status)";
    let o = std::process::Command::new(python()).args(["-c", health, &d.grpc]).output().unwrap();
    assert_eq!(text(&o).0.trim(), "1", "a gRPC health check beside 64 stalled connections: {}", text(&o).1);
    let mut ok = std::net::TcpStream::connect(&d.http).unwrap();
    ok.write_all(b"GET /healthz HTTP/1.1\r\nHost: ok\r\nConnection: close\r\n\r\n").unwrap();
    let mut answer = String::new();
    ok.read_to_string(&mut answer).unwrap();
    assert!(answer.starts_with("HTTP/1.1 200") && answer.ends_with("ok\n"), "{answer}");
    let t = Instant::now();
    for s in &mut slow {
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        let mut rest = Vec::new();
        // The server closes the connection (after a 408, or at once): the read ends, not times out.
        let r = s.read_to_end(&mut rest);
        assert!(r.is_ok() || r.as_ref().is_err_and(|e| e.kind() == std::io::ErrorKind::ConnectionReset), "{r:?}");
        let text = String::from_utf8_lossy(&rest);
        assert!(rest.is_empty() || text.starts_with("HTTP/1.1 408"), "{text}");
    }
    for mut s in slow_grpc {
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        let mut rest = Vec::new();
        let r = s.read_to_end(&mut rest);
        assert!(r.is_ok() || r.as_ref().is_err_and(|e| e.kind() == std::io::ErrorKind::ConnectionReset), "gRPC: {r:?}");
        assert!(rest.is_empty(), "a stalled gRPC client gets nothing before it is closed: {rest:?}");
    }
    assert!(t.elapsed() < Duration::from_secs(20), "every slow client was cut off");
    let m = ati_e2e::http_get(&d.http, "/metrics", TOKEN);
    assert_eq!(
        ati_e2e::metric(&m, "atid_connections_refused_total{listener=\"grpc\",reason=\"stalled\"}"),
        Some(64.0),
        "{m}"
    );
}

/// `atid load` against a running daemon: every call answered, the loop still running under the
/// load, subscribers fed, and no descriptor left open once the clients are gone. The figures
/// (latency, deadline misses idle vs loaded, RSS slope) are printed; the soak runs longer by hand
/// (`atid load --seconds 600`, README).
#[test]
fn a_bounded_load_is_served_and_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), TOKEN, &[]);
    let pid = d.child.id().to_string();
    // Descriptors other than the store's files: its pool opens up to `max_connections` as the load
    // needs them and keeps them, which is bounded and not a leak; the clients' sockets are not.
    let store = dir.path().join("atid.db").display().to_string();
    let open = || -> Vec<String> {
        std::fs::read_dir(format!("/proc/{pid}/fd"))
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| {
                format!(
                    "{} → {}",
                    e.file_name().to_string_lossy(),
                    std::fs::read_link(e.path()).map(|t| t.display().to_string()).unwrap_or_default()
                )
            })
            .collect()
    };
    let others = || open().iter().filter(|l| !l.contains(&store)).count();
    let before = others();
    let o = atid(dir.path())
        .args([
            "load",
            "--grpc",
            &d.grpc,
            "--http",
            &d.http,
            "--token",
            TOKEN,
            "--pid",
            &pid,
            "--seconds",
            "6",
            "--baseline-seconds",
            "3",
        ])
        .args(["--callers", "16", "--streams", "8", "--subscribers", "4", "--pollers", "2", "--json"])
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let r: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    println!("{}", serde_json::to_string_pretty(&r).unwrap());
    let n = |p: &str| r.pointer(p).and_then(|v| v.as_f64()).unwrap_or_else(|| panic!("no {p} in {r}"));
    assert!(n("/decide/count") > 0.0 && n("/decide/errors") == 0.0, "{r}");
    assert!(n("/stream_replies") > 0.0 && n("/stream_errors") == 0.0, "{r}");
    assert!(n("/telemetry_events") > 0.0 && n("/telemetry_errors") == 0.0, "{r}");
    assert!(n("/polls/count") > 0.0 && n("/polls/errors") == 0.0, "{r}");
    assert!(n("/loaded/frames") > 0.0, "the camera loop ran under the load: {r}");
    // The clients' connections are closed on both sides once they are gone.
    let until = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while others() > before && std::time::Instant::now() < until {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    // What each descriptor is, so that a leak says what leaked.
    assert!(
        others() <= before,
        "descriptors besides the store's: {before} before the load, {} after ({:?}): {r}",
        others(),
        open()
    );
    let health = ati_e2e::http_get(&d.http, "/healthz", TOKEN);
    assert_eq!(health, "ok\n");
}

/// `PUT path` with a JSON body and a bearer token; the status code.
fn put(addr: &str, path: &str, token: &str, body: &str) -> u16 {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).expect("connect to atid's HTTP port");
    write!(
        s,
        "PUT {path} HTTP/1.1\r\nHost: e2e\r\nAuthorization: Bearer {token}\r\nContent-Type: \
        application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .expect("send the request");
    let mut out = String::new();
    s.read_to_string(&mut out).expect("read the response");
    out.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0)
}

/// Scoped tokens, held in the config as their SHA-256 (computed here by Python's hashlib): a read
/// token reads and cannot edit (403), a write token edits; the dashboard's `/api/v1/auth` says which.
#[test]
fn a_read_token_cannot_edit_a_table_and_a_write_token_can() {
    let dir = tempfile::tempdir().unwrap();
    let sha = |t: &str| {
        let o = std::process::Command::new(python())
            .args(["-c", "import hashlib,sys; print(hashlib.sha256(sys.argv[1].encode()).hexdigest())", t])
            .output()
            .unwrap();
        text(&o).0.trim().to_string()
    };
    let (read, write) = ("viewer-7f3a", "operator-91c2");
    let cfg = text(&atid(dir.path()).arg("config").output().unwrap()).0;
    let cfg = format!(
        "{cfg}\n[[server.tokens]]\nscope = \"read\"\nsha256 = \"{}\"\n\n[[server.tokens]]\nscope = \"write\"\nsha256 \
            = \"{}\"\n",
        sha(read),
        sha(write)
    );
    let path = dir.path().join("atid.toml");
    std::fs::write(&path, &cfg).unwrap();
    assert!(!cfg.contains(read) && !cfg.contains(write), "the config holds no token");
    let d = Daemon::start(dir.path(), "", &["--config", path.to_str().unwrap()]);
    let cell = "/api/v1/modalities/camera/table/cells/3";
    assert_eq!(put(&d.http, cell, read, r#"{"arm": 2}"#), 403);
    assert_eq!(put(&d.http, cell, "nobody", r#"{"arm": 2}"#), 403);
    assert_eq!(put(&d.http, cell, write, r#"{"arm": 2}"#), 200);
    assert!(ati_e2e::http_get(&d.http, "/api/v1/auth", read).contains(r#""scope":"read""#));
    assert!(ati_e2e::http_get(&d.http, "/api/v1/auth", write).contains(r#""scope":"write""#));
    let t: serde_json::Value =
        serde_json::from_str(&ati_e2e::http_get(&d.http, "/api/v1/modalities/camera/table", read)).unwrap();
    assert_eq!(t["cells"][3]["arm"], 2, "the write token's edit, read back with the read token");
}
