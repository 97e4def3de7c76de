//! The Debian package: `cargo deb` packs the built binary with the data, the config and the
//! service; Debian's own tools check it (`lintian`, `systemd-analyze verify`), and the packaged
//! binary runs from the extracted tree on the packaged config and data.

use std::path::{Path, PathBuf};
use std::process::Command;

use ati_e2e::{atid_bin, repo, text};

fn have(tool: &str, arg: &str) -> bool {
    Command::new(tool).arg(arg).output().is_ok_and(|o| o.status.success())
}

/// Packs the binary the e2e tier built (`target/debug/atid`) into `out`; the release build a user
/// runs `cargo deb` with differs only in its optimisation and its features.
fn pack(out: &Path) -> Option<PathBuf> {
    if !Command::new("cargo").args(["deb", "--version"]).output().is_ok_and(|o| o.status.success()) {
        eprintln!("SKIPPED: cargo-deb is not installed (`./dev setup` installs it)");
        return None;
    }
    let target = atid_bin().parent().and_then(Path::parent).expect("target dir").to_path_buf();
    let o = Command::new("cargo")
        .args(["deb", "-p", "atid", "--no-build", "--profile", "dev", "--fast", "-o"])
        .arg(out)
        .env("CARGO_TARGET_DIR", &target)
        .current_dir(repo())
        .output()
        .expect("run cargo deb");
    assert!(o.status.success(), "cargo deb: {:?}", text(&o));
    let deb = std::fs::read_dir(out)
        .expect("the output folder")
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "deb"));
    Some(deb.expect("a .deb"))
}

#[test]
fn the_package_passes_lintian_and_its_service_verifies_and_its_binary_runs() {
    let dir = tempfile::tempdir().unwrap();
    let Some(deb) = pack(dir.path()) else { return };

    let o = Command::new("dpkg-deb").arg("--field").arg(&deb).args(["Package", "Depends"]).output().unwrap();
    let (fields, _) = text(&o);
    assert!(fields.contains("Package: atid") && fields.contains("libasound2"), "{fields}");

    if have("lintian", "--version") {
        let o = Command::new("lintian").args(["--tag-display-limit", "0"]).arg(&deb).output().unwrap();
        let (out, err) = text(&o);
        let tags: Vec<&str> = out.lines().filter(|l| l.starts_with("E:") || l.starts_with("W:")).collect();
        assert!(tags.is_empty(), "lintian:\n{out}\n{err}");
    } else {
        eprintln!("SKIPPED lintian: not installed (`./dev setup` installs Debian's lintian)");
    }

    let tree = dir.path().join("tree");
    let o = Command::new("dpkg-deb").arg("-x").arg(&deb).arg(&tree).output().unwrap();
    assert!(o.status.success(), "{:?}", text(&o));
    for f in [
        "usr/bin/atid",
        "etc/atid/atid.toml",
        "usr/lib/systemd/system/atid.service",
        "usr/share/atid/models/efficientnet-lite0/efficientnet_lite0.onnx",
        "usr/share/atid/models/kws/tflite_micro_speech.onnx",
        "usr/share/atid/data/scenes/scenes.toml",
        "usr/share/doc/atid/copyright",
    ] {
        assert!(tree.join(f).is_file(), "{f} is not in the package");
    }
    let unit = std::fs::read_to_string(tree.join("usr/lib/systemd/system/atid.service")).unwrap();
    for hardening in [
        "DynamicUser=yes",
        "StateDirectory=atid",
        "ProtectSystem=strict",
        "NoNewPrivileges=yes",
        "CapabilityBoundingSet=",
    ] {
        assert!(unit.contains(hardening), "{hardening} is not in the unit");
    }

    if have("systemd-analyze", "--version") {
        // The unit as packaged, with its ExecStart pointed at the extracted binary (verify checks it exists).
        let units = dir.path().join("units");
        std::fs::create_dir_all(&units).unwrap();
        std::fs::write(
            units.join("atid.service"),
            unit.replace("/usr/bin/atid", &tree.join("usr/bin/atid").display().to_string()),
        )
        .unwrap();
        let o = Command::new("systemd-analyze").arg("verify").arg(units.join("atid.service")).output().unwrap();
        assert!(o.status.success() && text(&o).1.trim().is_empty(), "systemd-analyze verify: {:?}", text(&o));
    } else {
        eprintln!("SKIPPED systemd-analyze verify: not installed (Debian's systemd package)");
    }

    // The packaged binary on the packaged config, its data directory taken from the tree.
    let bin = tree.join("usr/bin/atid");
    let cfg = tree.join("etc/atid/atid.toml");
    let data = tree.join("usr/share/atid");
    let home = dir.path().join("home");
    std::fs::create_dir_all(&home).unwrap();
    let run = |args: &[&str]| {
        Command::new(&bin)
            .arg("--config")
            .arg(&cfg)
            .arg("--db")
            .arg(dir.path().join("atid.db"))
            .args(args)
            .current_dir(dir.path())
            .env("ATI_DATA_DIR", &data)
            .env("HOME", &home)
            .env("RUST_LOG", "info")
            .output()
            .unwrap()
    };
    let o = run(&["doctor"]);
    let (out, err) = text(&o);
    let line = out.lines().find(|l| l.contains("models and data")).unwrap_or_else(|| panic!("{out}\n{err}"));
    assert!(
        line.starts_with("ok") && line.contains(&data.display().to_string()) && !line.contains("embedded"),
        "{line}"
    );
    let o = run(&["serve", "--duration", "3", "--grpc", "", "--http", ""]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert!(
        err.contains(&data.join("models/efficientnet-lite0").display().to_string()),
        "L4's model from the package's data:\n{err}"
    );
    assert!(out.contains("camera") && !out.contains("camera 0/0"), "{out}");
}
