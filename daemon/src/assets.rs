//! Where models and data come from, so that `atid` runs from any directory with its source tree gone.
//!
//! A relative asset path in a config (`models/efficientnet-lite0`, `data/scenes`) is looked up, in
//! order, against the config's folder, the working directory, then each data directory —
//! `[paths] data`, `ATI_DATA_DIR`, `$XDG_DATA_HOME/atid` (`~/.local/share/atid`), `/usr/share/atid`
//! — and last among the files built into the binary (the `embedded-data` feature: the shipped
//! `models/` and `data/`), which are unpacked once into a cache folder keyed by their content.
//! `atid data install` writes the embedded files into a data directory.

use std::path::{Component, Path, PathBuf};

#[cfg(feature = "embedded-data")]
mod embedded {
    include!(concat!(env!("OUT_DIR"), "/embedded_assets.rs"));
}
#[cfg(not(feature = "embedded-data"))]
mod embedded {
    pub static FILES: &[(&str, &[u8])] = &[];
    pub const FINGERPRINT: &str = "none";
}

#[derive(Debug, thiserror::Error)]
pub enum AssetError {
    #[error("`{asset}` not found; looked in {}{}", .looked.join(", "), if *.embedded { "" } else { " (this build \
        embeds no data)" })]
    NotFound { asset: String, looked: Vec<String>, embedded: bool },
    #[error("unpacking the embedded `{asset}` into {dir}: {reason}")]
    Unpack { asset: String, dir: String, reason: String },
}

/// One place assets are searched, and why it is on the list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Place {
    pub path: PathBuf,
    pub origin: &'static str,
}

/// The search path for one configuration.
#[derive(Debug, Clone)]
pub struct Assets {
    places: Vec<Place>,
}

impl Assets {
    /// `base`: the config's folder; `data`: `[paths] data`, already resolved against it.
    pub fn new(base: &Path, data: Option<&Path>) -> Self {
        let mut places = vec![Place { path: base.to_path_buf(), origin: "the config's folder" }];
        if let Ok(cwd) = std::env::current_dir() {
            places.push(Place { path: cwd, origin: "the working directory" });
        }
        places.extend(data_dirs(data));
        // The same folder under two names is searched once.
        let mut seen: Vec<PathBuf> = Vec::new();
        places.retain(|p| {
            let key = std::path::absolute(&p.path).unwrap_or_else(|_| p.path.clone());
            let fresh = !seen.contains(&key);
            seen.push(key);
            fresh
        });
        Self { places }
    }

    /// The folders searched, in order (the embedded files come after them).
    pub fn places(&self) -> &[Place] {
        &self.places
    }

    /// An absolute path as it is; a relative one through the search path, then the embedded files.
    pub fn resolve(&self, p: &Path) -> Result<PathBuf, AssetError> {
        self.locate(p).map(|(at, _)| at)
    }

    /// As [`Self::resolve`], with where it was found: the place on the search path, or None for
    /// an absolute path or the embedded data.
    pub fn locate(&self, p: &Path) -> Result<(PathBuf, Option<&Place>), AssetError> {
        if p.is_absolute() {
            return if p.exists() {
                Ok((p.to_path_buf(), None))
            } else {
                Err(not_found(p, vec![p.display().to_string()]))
            };
        }
        for place in &self.places {
            let c = place.path.join(p);
            if c.exists() {
                return Ok((c, Some(place)));
            }
        }
        let mut looked: Vec<String> = self.places.iter().map(|pl| pl.path.display().to_string()).collect();
        match unpack(p)? {
            Some(dir) => Ok((dir, None)),
            None => {
                if !embedded::FILES.is_empty() {
                    looked.push("the embedded data".into());
                }
                Err(not_found(p, looked))
            }
        }
    }
}

fn not_found(p: &Path, looked: Vec<String>) -> AssetError {
    AssetError::NotFound { asset: p.display().to_string(), looked, embedded: !embedded::FILES.is_empty() }
}

/// `[paths] data`, `ATI_DATA_DIR`, `$XDG_DATA_HOME/atid` (or `~/.local/share/atid`), `/usr/share/atid`.
pub fn data_dirs(configured: Option<&Path>) -> Vec<Place> {
    let mut out = Vec::new();
    if let Some(d) = configured {
        out.push(Place { path: d.to_path_buf(), origin: "[paths] data" });
    }
    if let Some(d) = std::env::var_os("ATI_DATA_DIR").filter(|d| !d.is_empty()) {
        out.push(Place { path: PathBuf::from(d), origin: "ATI_DATA_DIR" });
    }
    if let Some(d) = user_data_dir() {
        out.push(Place { path: d, origin: "XDG_DATA_HOME" });
    }
    out.push(Place { path: PathBuf::from("/usr/share/atid"), origin: "the system data directory" });
    out
}

/// `$XDG_DATA_HOME/atid`, else `~/.local/share/atid`: where `atid data install` writes by default.
pub fn user_data_dir() -> Option<PathBuf> {
    xdg("XDG_DATA_HOME", ".local/share").map(|d| d.join("atid"))
}

fn xdg(var: &str, under_home: &str) -> Option<PathBuf> {
    let from =
        |v: Option<std::ffi::OsString>| v.filter(|d| !d.is_empty()).map(PathBuf::from).filter(|p| p.is_absolute());
    from(std::env::var_os(var)).or_else(|| from(std::env::var_os("HOME")).map(|h| h.join(under_home)))
}

/// Where the embedded files unpack: systemd's `CACHE_DIRECTORY`, `$XDG_CACHE_HOME/atid`
/// (`~/.cache/atid`), else `atid-UID` in the temporary directory; one folder per content fingerprint.
fn cache_dir() -> PathBuf {
    let root = std::env::var_os("CACHE_DIRECTORY")
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .or_else(|| xdg("XDG_CACHE_HOME", ".cache").map(|d| d.join("atid")))
        // SAFETY: getuid has no preconditions and cannot fail.
        .unwrap_or_else(|| std::env::temp_dir().join(format!("atid-{}", unsafe { libc::getuid() })));
    root.join(format!("data-{}", embedded::FINGERPRINT))
}

/// `models/kws` → "models/kws"; None for a path that leaves its root (`..`).
fn key(p: &Path) -> Option<String> {
    let mut parts = Vec::new();
    for c in p.components() {
        match c {
            Component::Normal(s) => parts.push(s.to_str()?.to_string()),
            Component::CurDir => {}
            _ => return None,
        }
    }
    (!parts.is_empty()).then(|| parts.join("/"))
}

/// The embedded files at or under `rel`.
fn embedded_under(rel: &str) -> impl Iterator<Item = &'static (&'static str, &'static [u8])> + '_ {
    embedded::FILES
        .iter()
        .filter(move |(name, _)| *name == rel || name.strip_prefix(rel).is_some_and(|rest| rest.starts_with('/')))
}

/// Unpacks the embedded file or folder `p` into the cache, once; None when nothing is embedded there.
fn unpack(p: &Path) -> Result<Option<PathBuf>, AssetError> {
    let Some(rel) = key(p) else { return Ok(None) };
    if embedded_under(&rel).next().is_none() {
        return Ok(None);
    }
    let dir = cache_dir();
    write_files(&dir, embedded_under(&rel)).map_err(|e| AssetError::Unpack {
        asset: rel.clone(),
        dir: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    Ok(Some(dir.join(rel)))
}

/// Writes each file under `dir` unless it is there with the same size; through a temporary name
/// and a rename, so that a reader never sees half a file.
fn write_files<'a>(dir: &Path, files: impl Iterator<Item = &'a (&'a str, &'a [u8])>) -> std::io::Result<usize> {
    let mut n = 0;
    for (name, bytes) in files {
        let dest = dir.join(name);
        if std::fs::metadata(&dest).is_ok_and(|m| m.len() == bytes.len() as u64) {
            continue;
        }
        if let Some(parent) = dest.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let tmp = dest.with_extension(format!("partial-{}", std::process::id()));
        std::fs::write(&tmp, bytes)?;
        std::fs::rename(&tmp, &dest)?;
        n += 1;
    }
    Ok(n)
}

/// Every embedded file's name and size.
pub fn embedded_files() -> impl Iterator<Item = (&'static str, usize)> {
    embedded::FILES.iter().map(|(n, b)| (*n, b.len()))
}

/// `atid data install DIR`: writes every embedded file under `dir` (`models/…`, `data/…`);
/// returns how many were written (files already there with the same size are kept).
pub fn install(dir: &Path) -> std::io::Result<usize> {
    if embedded::FILES.is_empty() {
        return Err(std::io::Error::other("this build embeds no data (built without the `embedded-data` feature)"));
    }
    write_files(dir, embedded::FILES.iter())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_stay_inside_the_tree() {
        assert_eq!(key(Path::new("./models/kws")).as_deref(), Some("models/kws"));
        assert_eq!(key(Path::new("models/../../etc")), None);
        assert_eq!(key(Path::new("")), None);
    }

    #[test]
    fn a_missing_asset_names_every_place_searched() {
        let base = tempfile::tempdir().unwrap();
        let a = Assets::new(base.path(), Some(Path::new("/nonexistent/configured")));
        let e = a.resolve(Path::new("models/nope")).unwrap_err().to_string();
        assert!(
            e.contains("models/nope") && e.contains("/nonexistent/configured") && e.contains("/usr/share/atid"),
            "{e}"
        );
        assert!(e.contains(&base.path().display().to_string()), "{e}");
    }

    #[test]
    fn the_first_place_that_has_it_wins() {
        let (base, data) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        std::fs::create_dir_all(data.path().join("models/x")).unwrap();
        let a = Assets::new(base.path(), Some(data.path()));
        assert_eq!(a.resolve(Path::new("models/x")).unwrap(), data.path().join("models/x"));
        std::fs::create_dir_all(base.path().join("models/x")).unwrap();
        assert_eq!(a.resolve(Path::new("models/x")).unwrap(), base.path().join("models/x"));
    }

    #[cfg(feature = "embedded-data")]
    #[test]
    fn embedded_files_unpack_and_install_whole() {
        let names: Vec<&str> = embedded_files().map(|(n, _)| n).collect();
        for want in [
            "models/efficientnet-lite0/efficientnet_lite0.onnx",
            "models/kws/tflite_micro_speech.onnx",
            "data/scenes/scenes.toml",
        ] {
            assert!(names.contains(&want), "{want} is not embedded");
        }
        let dir = tempfile::tempdir().unwrap();
        let n = install(dir.path()).unwrap();
        assert_eq!(n, names.len());
        let labels = std::fs::read(dir.path().join("models/efficientnet-lite0/imagenet_labels.txt")).unwrap();
        let shipped =
            std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../models/efficientnet-lite0/imagenet_labels.txt"))
                .unwrap();
        assert_eq!(labels, shipped);
        assert_eq!(install(dir.path()).unwrap(), 0, "a second install rewrites nothing");
    }
}
