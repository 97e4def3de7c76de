//! Shared paths for the camera tests.

use std::path::PathBuf;

use ati_camera::classifier::Classifier;
use ati_camera::scene::{Scene, load_scenes, short_labels};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

pub fn classifier() -> Classifier {
    let m = root().join("models/efficientnet-lite0");
    Classifier::load(&m.join("efficientnet_lite0.onnx"), &m.join("imagenet_labels.txt"), 1).expect("L3 model loads")
}

pub fn scenes(c: &Classifier) -> Vec<Scene> {
    load_scenes(&root().join("data/scenes"), &short_labels(c.labels()), 480).expect("default scenes load")
}
