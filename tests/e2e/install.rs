//! `atid` as a user installs it: the binary alone in a folder outside the source tree, run from an
//! empty directory, with ONNX Runtime beside it; and the Python client installed from
//! `clients/python` driving a live daemon.

use std::path::Path;
use std::process::Command;

use ati_e2e::{Daemon, atid_bin, http_get, metric, python, repo, text};

/// The first `libonnxruntime.so*` in the project's `.venv` (what `./dev setup` installs).
fn venv_onnxruntime() -> std::path::PathBuf {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return p.into();
    }
    let lib = repo().join(".venv/lib");
    for py in std::fs::read_dir(&lib).expect("the .venv (./dev setup)").flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        if let Ok(files) = std::fs::read_dir(&capi) {
            for f in files.flatten() {
                if f.file_name().to_string_lossy().starts_with("libonnxruntime.so") {
                    return f.path();
                }
            }
        }
    }
    panic!("no libonnxruntime.so under {}", lib.display());
}

/// A command for the copied binary with nothing of the checkout in reach: an empty working
/// directory, a fresh HOME, no ORT_DYLIB_PATH, no data directory but the ones searched by default.
fn installed(bin: &Path, cwd: &Path, home: &Path) -> Command {
    let mut c = Command::new(bin);
    // ATI_CONFIG=embedded: a config file of this machine (the package installed) must not stand in for the default.
    c.current_dir(cwd)
        .env_clear()
        .env("PATH", "/usr/bin:/bin")
        .env("HOME", home)
        .env("ATI_CONFIG", "embedded")
        .env("RUST_LOG", "info")
        .stderr(std::process::Stdio::piped());
    c
}

#[test]
fn the_binary_alone_serves_from_an_empty_directory() {
    let root = tempfile::tempdir().unwrap();
    let (bin_dir, home, cwd) = (root.path().join("bin"), root.path().join("home"), root.path().join("empty"));
    for d in [&bin_dir, &home, &cwd] {
        std::fs::create_dir_all(d).unwrap();
    }
    let bin = bin_dir.join("atid");
    std::fs::copy(atid_bin(), &bin).unwrap();
    let ort = venv_onnxruntime();
    std::fs::copy(&ort, bin_dir.join(ort.file_name().unwrap())).unwrap();

    // `doctor` finds the runtime beside the binary and every asset among the embedded data.
    let o = installed(&bin, &cwd, &home).arg("doctor").output().unwrap();
    let (out, err) = text(&o);
    let line = |name: &str| {
        out.lines().find(|l| l.contains(name)).unwrap_or_else(|| panic!("no `{name}` line:\n{out}\n{err}")).to_string()
    };
    let ort_line = line("onnx runtime");
    assert!(
        ort_line.starts_with("ok")
            && ort_line.contains("beside the executable")
            && ort_line.contains(&bin_dir.display().to_string()),
        "{ort_line}"
    );
    assert!(line("models and data").starts_with("ok"), "{out}");
    for name in ["config", "audio input", "adb", "store", "grpc port", "http port"] {
        line(name);
    }

    let mut c = installed(&bin, &cwd, &home);
    c.args(["serve", "--duration", "10", "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"]);
    let mut d = Daemon::spawn(c);
    let stderr = d.child.stderr.take().unwrap();
    let log = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());

    // A stock gRPC health check, the modalities over REST.
    let health = r#"
import sys, grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
ch = grpc.insecure_channel(sys.argv[1])
grpc.channel_ready_future(ch).result(timeout=30)
r = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service=""), timeout=5)
print(health_pb2.HealthCheckResponse.ServingStatus.Name(r.status))
"#;
    let o = Command::new(python()).args(["-c", health, &d.grpc]).output().unwrap();
    assert_eq!(text(&o).0.trim(), "SERVING", "{:?}", text(&o));
    let mods = http_get(&d.http, "/api/v1/modalities", "");
    for m in ["\"camera\"", "\"imu\"", "\"cochlea\""] {
        assert!(mods.contains(m), "{m} not in {mods}");
    }
    // L3 runs on the camera: wait for its first inference (the loop starts with the server).
    let mut l3 = 0.0;
    for _ in 0..80 {
        l3 = metric(&http_get(&d.http, "/metrics", ""), "atid_l3_inferences_total{modality=\"camera\"}").unwrap_or(0.0);
        if l3 > 0.0 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert!(l3 > 0.0, "no camera L3 inference within 8 s");
    let ok = d.child.wait().unwrap().success();
    let log = log.join().unwrap();
    assert!(ok, "serve --duration 10 exits 0:\n{log}");
    // The embedded models were unpacked under the fresh HOME's cache, and nothing points into the checkout.
    let cache = home.join(".cache/atid");
    assert!(log.contains(&cache.display().to_string()), "models from {}:\n{log}", cache.display());
    let checkout = std::fs::canonicalize(repo()).unwrap().display().to_string();
    assert!(!log.contains(&checkout), "the log names the checkout {checkout}:\n{log}");
    assert!(log.contains("found=\"beside the executable\""), "{log}");
    assert!(cwd.join("atid.db").is_file(), "the store is in the working directory");
}

#[test]
fn a_missing_model_says_where_it_looked() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("atid.toml");
    let default = text(&ati_e2e::atid(dir.path()).arg("config").output().unwrap()).0;
    std::fs::write(&cfg, default.replace("model = \"models/efficientnet-lite0\"", "model = \"models/no-such-model\""))
        .unwrap();
    let o = ati_e2e::atid(dir.path())
        .args(["--config", "atid.toml", "serve", "--duration", "1", "--grpc", "", "--http", ""])
        .output()
        .unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("models/no-such-model")
            && err.contains("looked in")
            && err.contains("/usr/share/atid")
            && err.contains("source.model"),
        "{err}"
    );
}

#[test]
fn the_python_client_installs_from_its_folder_and_drives_the_daemon() {
    let client = repo().join("clients/python");
    // The committed stubs are what proto/ generates.
    let o = Command::new(python()).arg(client.join("generate.py")).arg("--check").output().unwrap();
    assert!(o.status.success(), "{:?}", text(&o));
    // pip builds and installs the package (its dependencies are the .venv's own grpcio and protobuf).
    let site = tempfile::tempdir().unwrap();
    let o = Command::new(python())
        .args([
            "-m",
            "pip",
            "install",
            "-q",
            "--disable-pip-version-check",
            "--no-deps",
            "--no-build-isolation",
            "--target",
        ])
        .arg(site.path())
        .arg(&client)
        .output()
        .unwrap();
    assert!(o.status.success(), "pip install ./clients/python: {:?}", text(&o));
    assert!(
        site.path().join("ati_client/py.typed").is_file() && site.path().join("ati_client/_proto/ati_pb2.py").is_file()
    );

    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), "client-token", &[]);
    let o = Command::new(python())
        .arg(repo().join("tests/python/client_test.py"))
        .args(["--grpc", &d.grpc, "--token", "client-token"])
        .env("PYTHONPATH", site.path())
        .current_dir(dir.path())
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "client_test.py:\n{out}\n{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(v["modalities"], serde_json::json!(["camera", "imu", "cochlea"]));
    assert!(v["nan_error"].as_str().unwrap().contains("readings.lux"));
    assert_eq!(v["unavailable"], "UNAVAILABLE");
}
