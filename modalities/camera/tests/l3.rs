//! L3 through ONNX Runtime on the real photos; model-file errors.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

mod common;

use ati_camera::classifier::{self, Classifier, INPUT, ModelError, View};
use ati_camera::photo::Frame;
use ati_camera::scene::short_labels;

fn photo_frame(path: &std::path::Path) -> Frame {
    let img = image::open(path).unwrap().to_rgb8();
    Frame { width: img.width() as usize, height: img.height() as usize, rgb: img.into_raw() }
}

#[test]
fn clean_photos_get_their_labels() {
    let mut c = common::classifier();
    let names = short_labels(c.labels());
    let scenes = common::scenes(&c);
    let one = 3 * INPUT * INPUT;
    let mut batch = vec![0.0; scenes.len() * one];
    for (i, s) in scenes.iter().enumerate() {
        let f = photo_frame(&s.image_path);
        classifier::preprocess(&f, View::centre(f.width, f.height), &mut batch[i * one..(i + 1) * one]);
    }
    let preds = c.classify(&batch, scenes.len()).unwrap();
    for (s, p) in scenes.iter().zip(&preds) {
        eprintln!("{:<11} → {} ({:.2})", s.name, names[p.class], p.confidence);
        assert!(
            s.accepts(p.class),
            "{}: got `{}` ({:.2}), accepted {:?}",
            s.name,
            names[p.class],
            p.confidence,
            s.labels
        );
    }
    // The provenance check in shared/README: orange 0.71, espresso 0.96, fox squirrel 0.92.
    let conf = |name: &str| preds[scenes.iter().position(|s| s.name == name).unwrap()].confidence;
    assert!((conf("orange") - 0.71).abs() < 0.03, "orange {}", conf("orange"));
    assert!((conf("coffee") - 0.96).abs() < 0.03);
    assert!((conf("squirrel") - 0.92).abs() < 0.03);
    // Batching does not change results.
    let single = c.classify(&batch[..one], 1).unwrap();
    assert_eq!(single[0].class, preds[0].class);
    assert!((single[0].confidence - preds[0].confidence).abs() < 1e-4);
}

#[test]
fn missing_or_wrong_model_files_are_clear_errors() {
    let m = common::root().join("models/efficientnet-lite0");
    let labels = m.join("imagenet_labels.txt");
    let e = Classifier::load(&m.join("nope.onnx"), &labels, 1).err().unwrap();
    assert!(matches!(e, ModelError::ModelMissing { .. }), "{e}");
    assert!(e.to_string().contains("nope.onnx"));
    // A file that is not a model.
    let dir = std::env::temp_dir().join(format!("ati-l3-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let junk = dir.join("junk.onnx");
    std::fs::write(&junk, b"not an onnx model").unwrap();
    let e = Classifier::load(&junk, &labels, 1).err().unwrap();
    assert!(matches!(e, ModelError::Model { .. }), "{e}");
    // The right model with the wrong label list.
    let few = dir.join("labels.txt");
    std::fs::write(&few, "a\nb\n").unwrap();
    let e = Classifier::load(&m.join("efficientnet_lite0.onnx"), &few, 1).err().unwrap();
    assert!(e.to_string().contains("expected [N, 2]"), "{e}");
    let mut c = common::classifier();
    assert!(c.classify(&[0.0; 10], 1).is_err(), "a batch of the wrong size is refused");
}
