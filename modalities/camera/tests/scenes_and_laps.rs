//! Scene sets are validated with the entry named; short lap runs integrate L1, L1/L2 and the lap
//! rule correctly.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

mod common;

use ati_camera::experiment::{Inference, LapOptions, Rig, RigConfig, Scratch, Sensing, SensingState};
use ati_camera::lap::{LapRoute, LapRule};
use ati_camera::scene::{load_scenes, short_labels};
use ati_camera::track::Light;
use ati_core::Setting;
use ati_core::calibration::{Mode, Strategy};
use ati_core::devices::SIM_CAMERA;
use ati_runtime::LoopConfig;

fn scenes_dir(toml: &str) -> tempfile_dir::Dir {
    let d = tempfile_dir::Dir::new();
    std::fs::copy(common::root().join("data/scenes/orange.jpg"), d.path().join("orange.jpg")).unwrap();
    std::fs::write(d.path().join("scenes.toml"), toml).unwrap();
    d
}

/// A tiny temp-dir helper (no extra dependency).
mod tempfile_dir {
    pub struct Dir(std::path::PathBuf);
    impl Dir {
        pub fn new() -> Self {
            use std::sync::atomic::{AtomicU32, Ordering};
            static N: AtomicU32 = AtomicU32::new(0);
            let p = std::env::temp_dir().join(format!(
                "ati-scenes-{}-{}",
                std::process::id(),
                N.fetch_add(1, Ordering::Relaxed)
            ));
            std::fs::create_dir_all(&p).unwrap();
            Dir(p)
        }
        pub fn path(&self) -> &std::path::Path {
            &self.0
        }
    }
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

#[test]
fn bad_scene_files_name_the_entry() {
    let labels: Vec<String> =
        std::fs::read_to_string(common::root().join("models/efficientnet-lite0/imagenet_labels.txt"))
            .unwrap()
            .lines()
            .map(str::to_string)
            .collect();
    let names = short_labels(&labels);
    let cases = [
        (
            "[[scene]]\nname = \"o\"\nimage = \"orange.jpg\"\nlabels = [\"oranj\"]\n",
            "scene[0] `o`",
            "not an ImageNet class",
        ),
        (
            "[[scene]]\nname = \"o\"\nimage = \"orange.jpg\"\nlabels = [\"orange\"]\n[[scene]]\nname = \
                \"gone\"\nimage = \"missing.jpg\"\nlabels = [\"orange\"]\n",
            "scene[1] `gone`",
            "missing.jpg",
        ),
        ("[[scene]]\nname = \"o\"\nimage = \"orange.jpg\"\nlabels = []\n", "scene[0] `o`", "labels is empty"),
        ("[[scene]]\nname = \"o\"\nimage = \"orange.jpg\"\nlabel = [\"orange\"]\n", "line", "unknown field"),
        (
            "[[scene]]\nname = \"o\"\nimage = \"orange.jpg\"\nlabels = [\"orange\"]\n[[scene]]\nname = \"o\"\nimage = \
                \"orange.jpg\"\nlabels = [\"orange\"]\n",
            "scene[1] `o`",
            "used twice",
        ),
    ];
    for (toml, entry, reason) in cases {
        let d = scenes_dir(toml);
        let e = load_scenes(d.path(), &names, 240).unwrap_err();
        assert!(e.entry.starts_with(entry) && e.reason.contains(reason), "{e}");
        assert!(e.file.ends_with("scenes.toml"));
    }
    // A well-formed folder in the same format loads.
    let d = scenes_dir("[[scene]]\nname = \"o\"\nimage = \"orange.jpg\"\nlabels = [\"orange\", \"lemon\"]\n");
    let s = load_scenes(d.path(), &names, 240).unwrap();
    assert_eq!(s[0].classes.len(), 2);
    assert!(s[0].photo.height <= 240);
}

#[test]
fn l1_keeps_every_frame_in_s_safe_and_l2_learns_once_per_lap() {
    let mut clf = common::classifier();
    let scenes = common::scenes(&clf);
    let reflex = ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA).unwrap();
    let rig = Rig::new(RigConfig::default(), reflex.clone());
    let env = reflex.envelope();
    let mut scratch = Scratch::default();
    let opts = LapOptions { l4_if_conf_at_most: 0.5, tau_valid: 20.0, l4_only: true, infer: true };
    // L1 only, in the dark.
    let mut st = SensingState::new(Sensing::L1, &rig).unwrap();
    let rec = rig.run_lap(&scenes, 0, 0, Light::Dark, Sensing::L1, &mut st, &mut clf, &mut scratch, opts).unwrap();
    assert_eq!(rec.frames.len(), 90);
    assert_eq!(rec.frames.iter().filter(|f| f.l3.is_some()).count(), 30);
    for f in &rec.frames {
        let r = env.readings_named(&[("lux", f.lux_reading), ("acc", f.acc), ("gyro", f.gyro)]).unwrap();
        let ek = env.knobs()[0].grid.ceil_index(f.exposure_s.min(0.25) - 1e-12);
        let ik = env.knobs()[1].grid.ceil_index(f.iso - 1e-9);
        let s = Setting::from_indices(&[ek, ik]).unwrap();
        assert!(env.is_safe(&s, &r), "frame {} exp {} iso {} not in S_safe", f.index, f.exposure_s, f.iso);
    }
    assert!(rec.l4_sharpest.is_some(), "the L4-only path got a frame");
    // L1/L2 for a few laps: one arm per lap, one update per lap.
    let lc =
        LoopConfig { strategy: Strategy::default(), seed: 3, mode: Mode::Learn, consolidation: Default::default() };
    let mut st = SensingState::with_loop(rig.episode_loop(&lc).unwrap());
    for lap in 0..3 {
        let rec =
            rig.run_lap(&scenes, 0, lap, Light::Dark, Sensing::L1L2, &mut st, &mut clf, &mut scratch, opts).unwrap();
        let l2rec = rec.l2.expect("L1/L2 laps carry L2's choice");
        assert!(l2rec.reward.is_some_and(|r| (0.0..=1.0).contains(&r)));
        assert!(l2rec.propensity > 0.0 && l2rec.propensity <= 1.0);
    }
    let l2 = &st.control.as_ref().unwrap().l2;
    let pulls: u32 = (0..25).map(|c| l2.bandit.stats(c).iter().map(|s| s.pulls).sum::<u32>()).sum();
    assert_eq!(pulls, 3);
    // The lap rule, applied to a real lap, agrees with the rule as plain data.
    let rule = LapRule::default();
    let o = rig.outcome(&scenes[0], &rec, Inference::L3L4, &rule);
    let (_, p, var) = rec.best.unwrap();
    let route = rule.route(f64::from(p.confidence), var);
    assert_eq!(o.l4_called, route == LapRoute::Escalate);
    let l3 = rig.outcome(&scenes[0], &rec, Inference::L3, &rule);
    assert!(!l3.l4_called && l3.decision_s <= 3.0 + 0.032 + 1e-9);
    // Same seed, same lap: the run replays exactly.
    let mut st2 = SensingState::new(Sensing::L1, &rig).unwrap();
    let again = rig.run_lap(&scenes, 0, 0, Light::Dark, Sensing::L1, &mut st2, &mut clf, &mut scratch, opts).unwrap();
    assert_eq!(again.frames, rec.frames);
}
