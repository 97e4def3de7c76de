//! Renders one lap of a scene under each sensing strategy and writes the L3 frames as PNGs.
//! `cargo run --release -p ati-camera --example lap_frames -- SCENE dark|bright OUT_DIR`

use std::path::PathBuf;

use ati_camera::classifier::Classifier;
use ati_camera::experiment::{LapOptions, Rig, RigConfig, Scratch, Sensing, SensingState};
use ati_camera::scene::{load_scenes, short_labels};
use ati_camera::track::Light;
use ati_core::Metric;
use ati_core::devices::SIM_CAMERA;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let scene_name = args.get(1).map_or("orange", String::as_str);
    let light = if args.get(2).map(String::as_str) == Some("bright") { Light::Bright } else { Light::Dark };
    let out = PathBuf::from(args.get(3).map_or("out/frames", String::as_str));
    std::fs::create_dir_all(&out)?;
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let m = root.join("models/efficientnet-lite0");
    let mut clf = Classifier::load(&m.join("efficientnet_lite0.onnx"), &m.join("imagenet_labels.txt"), 2)?;
    let names = short_labels(clf.labels());
    let scenes = load_scenes(&root.join("data/scenes"), &names, 480)?;
    let idx = scenes.iter().position(|s| s.name == scene_name).ok_or("no such scene")?;
    let rig = Rig::new(RigConfig::default(), ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA)?);
    let mut scratch = Scratch::default();
    for sensing in [Sensing::Ae, Sensing::Eis, Sensing::L1] {
        let mut st = SensingState::new(sensing, &rig)?;
        let opts = LapOptions { l4_if_conf_at_most: 0.0, tau_valid: 20.0, l4_only: false, infer: true };
        // Two warm-up laps so AE has converged.
        for lap in 0..3 {
            let rec = rig.run_lap(&scenes, idx, lap, light, sensing, &mut st, &mut clf, &mut scratch, opts)?;
            if lap < 2 {
                continue;
            }
            for f in rec.frames.iter().filter(|f| f.l3.is_some()) {
                if f.visible > 0.9 {
                    let cap = ati_camera::sensor::Capture { exposure_s: f.exposure_s, iso: f.iso };
                    let img = rig.render_frame(&scenes, idx, lap, light, f.index, sensing, cap, 1);
                    img.save_png(&out.join(format!(
                        "{}_{}_f{:02}.png",
                        scene_name,
                        sensing.name().replace('/', ""),
                        f.index
                    )))?;
                }
                let (c, p) = f.l3.unwrap_or_default();
                let q = f.qv.unwrap_or_default();
                println!(
                    "{:<5} f{:02} exp 1/{:<5.0} iso {:<5.0} vis {:.2} lapvar {:>7.1} mean {:.3} → {} {:.2}",
                    sensing.name(),
                    f.index,
                    1.0 / f.exposure_s,
                    f.iso,
                    f.visible,
                    q.get(Metric::LaplacianVar).unwrap_or(0.0),
                    q.get(Metric::MeanLuminance).unwrap_or(0.0),
                    names[c],
                    p
                );
            }
        }
    }
    Ok(())
}
