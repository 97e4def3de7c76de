//! The shipped recordings: each loader's conventions checked against the data, and malformed rows
//! rejected with the file and line.

use std::path::PathBuf;

use ati_imu::error::{stats, tilt};
use ati_imu::recording::{self, Recording, RecordingError};
use ati_imu::{Filter, FilterKind};

fn data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/imu")
}

/// RMS tilt error (deg) of Madgwick β = 0.1 against the reference after 2 s, optionally with the
/// reference conjugated.
fn rms_tilt(r: &Recording, conjugate: bool) -> f64 {
    let mut f = Filter::new(FilterKind::Madgwick, 0.1);
    let mut last: Option<f64> = None;
    let mut errs = Vec::new();
    for s in &r.samples {
        match last {
            Some(t) => {
                f.update(s, s.t_s - t);
            }
            None => f.initialise(&s.acc, s.mag.as_ref()),
        }
        last = Some(s.t_s);
        if let (true, Some(q)) = (s.t_s > 2.0, r.reference_at(s.t_s, 0.05)) {
            errs.push(tilt(&f.quaternion(), &if conjugate { q.inverse() } else { *q }));
        }
    }
    assert!(errs.len() > 300, "{}: {} reference points", r.name, errs.len());
    stats(&errs).rmse_deg
}

#[test]
fn the_loaders_conventions_fit_the_data_and_the_opposite_ones_do_not() {
    let xio = recording::xio(&data().join("xio"), "00033", 256.0).unwrap();
    let ng = recording::ngimu(&data().join("ngimu"), false).unwrap();
    for r in [&xio, &ng] {
        let (right, wrong) = (rms_tilt(r, false), rms_tilt(r, true));
        assert!(
            right < 10.0 && wrong > 3.0 * right,
            "{}: {right:.1}° with the loader's convention, {wrong:.1}° conjugated",
            r.name
        );
    }
    // The x-IMU's files carry no time: 256 Hz fits; half or double the rate does not.
    let at = |hz| rms_tilt(&recording::xio(&data().join("xio"), "00033", hz).unwrap(), false);
    let (r256, r128, r512) = (at(256.0), at(128.0), at(512.0));
    assert!(r256 < r128 / 2.0 && r256 < r512 / 2.0, "256 Hz {r256:.1}°, 128 Hz {r128:.1}°, 512 Hz {r512:.1}°");
    let eu = recording::euroc(&data().join("euroc_v1_01_easy_30s.csv")).unwrap();
    assert_eq!(eu.samples.len(), 6001);
    assert!((eu.duration_s() - 30.0).abs() < 0.01 && eu.reference.is_empty() && !eu.has_mag);
    // EuRoC's accelerometer reads ≈ 1 g at the start, in m/s².
    assert!((eu.samples[0].acc.norm() - 9.8).abs() < 0.5);
}

fn row_error(e: RecordingError) -> (usize, String) {
    match e {
        RecordingError::Row { line, reason, .. } => (line, reason),
        other => panic!("expected a row error, got {other}"),
    }
}

#[test]
fn malformed_rows_are_rejected_with_the_line_number() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(data().join("ngimu/sensors.csv")).unwrap();
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    let cases: [(usize, &str, &str); 4] = [
        (7, "0.12,1,2", "fields"),
        (9, "0.2,abc,0,0,0,0,1,0,0,0,0", "column 2: `abc` is not a number"),
        (11, "0.3,0,0,0,0,0,NaN,0,0,0,0", "column 7: NaN is not finite"),
        (13, "0.4,0,0,0,0,0,inf,0,0,0,0", "not finite"),
    ];
    for (line, bad, want) in cases {
        let saved = lines[line - 1].clone();
        lines[line - 1] = bad.to_string();
        std::fs::write(dir.path().join("sensors.csv"), lines.join("\n")).unwrap();
        std::fs::copy(data().join("ngimu/quaternion.csv"), dir.path().join("quaternion.csv")).unwrap();
        let e = recording::ngimu(dir.path(), false).unwrap_err();
        let msg = e.to_string();
        let (l, reason) = row_error(e);
        assert_eq!(l, line, "{msg}");
        assert!(reason.contains(want) && msg.contains("sensors.csv:"), "{msg}");
        lines[line - 1] = saved;
    }
    // A wrong header, and a EuRoC imu row with an empty gyro field.
    std::fs::write(dir.path().join("sensors.csv"), "time,a,b\n0,1,2\n").unwrap();
    assert_eq!(row_error(recording::ngimu(dir.path(), false).unwrap_err()).0, 1);
    let eu = std::fs::read_to_string(data().join("euroc_v1_01_easy_30s.csv")).unwrap();
    let mut el: Vec<String> = eu.lines().map(String::from).collect();
    let k = el.iter().position(|l| l.starts_with("imu,")).unwrap() + 3;
    let mut f: Vec<String> = el[k].split(',').map(String::from).collect();
    f[7] = String::new();
    el[k] = f.join(",");
    std::fs::write(dir.path().join("e.csv"), el.join("\n")).unwrap();
    let (l, reason) = row_error(recording::euroc(&dir.path().join("e.csv")).unwrap_err());
    assert_eq!((l, reason.contains("column 8")), (k + 1, true), "{reason}");
}

#[test]
fn recordings_are_recognised_by_their_headers_whatever_the_folder_layout() {
    let found = recording::discover(&data()).unwrap();
    let names: Vec<&str> = found.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["euroc_v1_01_easy", "ngimu", "xio/00033"], "in path order");
    // A user's own layout: the x-IMU pair under another stem and folder, the EuRoC rows renamed.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("a/b")).unwrap();
    std::fs::copy(data().join("xio/00033_CalInertialAndMag.csv"), dir.path().join("a/b/run7_CalInertialAndMag.csv"))
        .unwrap();
    std::fs::copy(data().join("xio/00033_Quaternion.csv"), dir.path().join("a/b/run7_Quaternion.csv")).unwrap();
    std::fs::copy(data().join("euroc_v1_01_easy_30s.csv"), dir.path().join("flight.csv")).unwrap();
    let found = recording::discover(dir.path()).unwrap();
    let names: Vec<&str> = found.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["xio/run7", "euroc_v1_01_easy"]);
    assert_eq!(found[0].samples.len(), recording::xio(&data().join("xio"), "00033", 256.0).unwrap().samples.len());
    // A CSV no format matches names the file and the supported formats.
    std::fs::write(dir.path().join("notes.csv"), "a,b,c\n1,2,3\n").unwrap();
    let e = recording::discover(dir.path()).unwrap_err().to_string();
    assert!(e.contains("notes.csv") && e.contains("not a supported IMU recording") && e.contains("NGIMU"), "{e}");
    let empty = tempfile::tempdir().unwrap();
    let e = recording::discover(empty.path()).unwrap_err().to_string();
    assert!(e.contains("no IMU recording found; supported: x-IMU"), "{e}");
}

#[test]
fn a_recording_plays_through_the_runtime_loop_at_its_own_rate() {
    use ati_runtime::{BackendKind, BuildContext, Bus, EpisodeLoop, LoopConfig, Modality, ModalitySpec, RouterConfig};
    let reflex = ati_core::Reflex::from_toml_str("imu.toml", ati_core::devices::IMU).unwrap();
    let bus = std::sync::Arc::new(Bus::default());
    let resolve = |p: &std::path::Path| Ok(p.to_path_buf());
    let ctx =
        BuildContext { name: "imu", reflex: &reflex, seed: 1, reward_alpha: 0.9, bus: bus.clone(), resolve: &resolve };
    let cfg = |path: PathBuf| ati_imu::backend::RecordingConfig { path, episode_s: 1.0, filter: "madgwick".into() };
    // A folder of several recordings is refused, naming them.
    let e = ati_imu::backend::RecordedImuBackend::build(cfg(data()), &ctx).err().unwrap().to_string();
    assert!(e.contains("holds 3 recordings") && e.contains("ngimu"), "{e}");
    let backend = ati_imu::backend::RecordedImuBackend::build(cfg(data().join("ngimu")), &ctx).unwrap();
    let caps = backend.capabilities();
    assert!(
        (caps.period.as_secs_f64() - 0.02).abs() < 1e-3,
        "NGIMU's sensors.csv is at about 50 Hz: {:?}",
        caps.period
    );
    let lc = LoopConfig {
        strategy: Default::default(),
        seed: 1,
        mode: ati_core::calibration::Mode::Learn,
        consolidation: Default::default(),
    };
    let control = EpisodeLoop::new("imu.toml".into(), reflex.clone(), &lc).unwrap();
    let m = Modality::new(&ModalitySpec { name: "imu".into(), ..ModalitySpec::default() }, control, backend);
    let router = RouterConfig {
        tau_conf: 0.5,
        gate: Default::default(),
        rtt_ms: 0.0,
        l4_inference_ms: 0.0,
        deadline_ms: 0.0,
        cost: 0.0,
    };
    let mut rewarded = 0;
    for k in 0..1500u64 {
        let t = m.tick(k, ati_core::Timestamp(k * 20_000_000), &bus, &router);
        assert!(t.error.is_none(), "{:?}", t.error);
        rewarded += usize::from(t.ended.is_some_and(|r| r.reward.is_some_and(|x| (0.0..=1.0).contains(&x))));
    }
    assert!(rewarded >= 25, "30 one-second episodes, most rewarded: {rewarded}");
}
