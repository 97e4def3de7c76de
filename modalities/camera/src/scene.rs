//! Scene sets: a folder with a `scenes.toml` of `[[scene]]` entries (`name`, `image` relative to the
//! file, `labels` = accepted ImageNet classes, each the first name on its line of the label list).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::photo::LinearImage;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    scene: Vec<SceneEntry>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneEntry {
    name: String,
    image: PathBuf,
    labels: Vec<String>,
}

/// One object to recognise.
#[derive(Debug, Clone)]
pub struct Scene {
    pub name: String,
    pub image_path: PathBuf,
    /// Accepted class indices (into the label list).
    pub classes: Vec<usize>,
    pub labels: Vec<String>,
    pub photo: LinearImage,
}

impl Scene {
    pub fn accepts(&self, class: usize) -> bool {
        self.classes.contains(&class)
    }
}

/// A rejected scene set: the file, the entry and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {entry}: {reason}")]
pub struct SceneError {
    pub file: String,
    pub entry: String,
    pub reason: String,
}

/// The short name of each class: the first comma-separated name on its line.
pub fn short_labels(labels: &[String]) -> Vec<String> {
    labels.iter().map(|l| l.split(',').next().unwrap_or("").trim().to_string()).collect()
}

/// Loads `dir/scenes.toml`; `class_names` are the classifier's short labels.
pub fn load_scenes(dir: &Path, class_names: &[String], max_height: usize) -> Result<Vec<Scene>, SceneError> {
    let file = dir.join("scenes.toml");
    let f = file.display().to_string();
    let err = |entry: String, reason: String| SceneError { file: f.clone(), entry, reason };
    let src = std::fs::read_to_string(&file).map_err(|e| err("scenes.toml".into(), format!("cannot read: {e}")))?;
    let parsed: SceneFile = toml::from_str(&src).map_err(|e| {
        let line = e.span().map(|s| src[..s.start.min(src.len())].matches('\n').count() + 1);
        let entry = line.map_or_else(|| "scenes.toml".to_string(), |l| format!("line {l}"));
        err(entry, e.message().to_string())
    })?;
    if parsed.scene.is_empty() {
        return Err(err("scene".into(), "no [[scene]] entries".into()));
    }
    let mut out = Vec::new();
    for (i, s) in parsed.scene.iter().enumerate() {
        let entry = format!("scene[{i}] `{}`", s.name);
        if s.name.trim().is_empty() {
            return Err(err(format!("scene[{i}]"), "name is empty".into()));
        }
        if parsed.scene[..i].iter().any(|o| o.name == s.name) {
            return Err(err(entry, "name used twice".into()));
        }
        if s.labels.is_empty() {
            return Err(err(entry, "labels is empty".into()));
        }
        let mut classes = Vec::new();
        // Without a classifier (no class names) the labels cannot be checked and mean nothing.
        for l in s.labels.iter().filter(|_| !class_names.is_empty()) {
            match class_names.iter().position(|c| c == l) {
                Some(c) => classes.push(c),
                None => {
                    let near: Vec<&String> =
                        class_names.iter().filter(|c| c.to_lowercase().contains(&l.to_lowercase())).take(5).collect();
                    return Err(err(entry, format!("label `{l}` is not an ImageNet class (similar: {near:?})")));
                }
            }
        }
        let image_path = dir.join(&s.image);
        let photo =
            LinearImage::load(&image_path).map_err(|e| err(entry.clone(), e.to_string()))?.downscaled(max_height);
        out.push(Scene { name: s.name.clone(), image_path, classes, labels: s.labels.clone(), photo });
    }
    Ok(out)
}
