//! Backends by `kind`. A modality crate exports each backend as a type implementing
//! [`BackendKind`] (its serde config and how to build it); the daemon registers it with one line,
//! and `source = { kind = "…", … }` in a config resolves through the registry.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use ati_core::Reflex;
use serde::de::DeserializeOwned;

use crate::backend::{Backend, BackendError};
use crate::bus::Bus;

/// Everything a backend may use to build itself.
pub struct BuildContext<'a> {
    /// The modality's name (the prefix of the bus topics it publishes).
    pub name: &'a str,
    pub reflex: &'a Reflex,
    pub seed: u64,
    /// The lap reward's α (§4.3), for backends whose reward mixes confidence and sharpness.
    pub reward_alpha: f64,
    pub bus: Arc<Bus>,
    /// Resolves a relative asset path (a model folder, a scene folder); Err says where it looked.
    pub resolve: &'a dyn Fn(&Path) -> Result<PathBuf, String>,
}

impl BuildContext<'_> {
    /// The asset a config key names, through [`Self::resolve`]; a missing one is that key's error.
    pub fn asset(&self, key: &str, p: &Path) -> Result<PathBuf, BackendError> {
        (self.resolve)(p).map_err(|reason| BackendError::config(key, reason))
    }
}

/// A live source that stands in for other kinds when the command line asks for it (`serve
/// --camera adb`, `serve --mic`), declared by the live kind, as a recorded kind declares its replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StandIn {
    /// The command-line option that asks for it (`camera`, `mic`).
    pub option: &'static str,
    /// The kinds it replaces.
    pub replaces: &'static [&'static str],
    /// Keys of the replaced source table it keeps (its L3 model).
    pub keep: &'static [&'static str],
    /// The device spec it runs on instead of the modality's (a phone's own envelope).
    pub device: Option<&'static str>,
    /// It reads its own sensors: the modality's `signals_from` is dropped.
    pub own_signals: bool,
}

impl StandIn {
    /// The source table of live kind `kind` standing in for `replaced`: the kept keys, then `params`.
    pub fn source(&self, kind: &str, replaced: &toml::Table, params: &[(&str, toml::Value)]) -> toml::Table {
        let mut t = toml::Table::new();
        t.insert("kind".into(), kind.into());
        for k in self.keep {
            if let Some(v) = replaced.get(*k) {
                t.insert((*k).into(), v.clone());
            }
        }
        for (k, v) in params {
            t.insert((*k).into(), v.clone());
        }
        t
    }
}

/// One kind of backend.
pub trait BackendKind {
    /// Its `source.kind`.
    const KIND: &'static str;
    /// One line for `atid check` and the error that lists the kinds.
    const ABOUT: &'static str;
    /// Its `source = { … }` table, without `kind` (deny unknown fields).
    type Config: DeserializeOwned;
    /// Bus topics it publishes (relative to its modality), for checking links before a build.
    const PUBLISHES: &'static [&'static str] = &[];
    /// The kinds it can stand in for from the command line, if it is a live source.
    const STANDS_IN: Option<StandIn> = None;

    /// Checks the config beyond its types (no files opened); `Err((key, reason))`.
    fn check(_cfg: &Self::Config) -> Result<(), (String, String)> {
        Ok(())
    }
    /// Other modalities it reads from, with the bus topic it needs each to publish.
    fn links(_cfg: &Self::Config) -> Vec<(String, &'static str)> {
        Vec::new()
    }
    fn build(cfg: Self::Config, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError>;
}

/// A source table checked against its kind.
#[derive(Debug, Clone)]
pub struct Checked {
    pub kind: &'static str,
    pub links: Vec<(String, &'static str)>,
    pub publishes: &'static [&'static str],
}

type CheckFn = fn(&toml::Table) -> Result<Checked, BackendError>;
type BuildFn = fn(&toml::Table, &BuildContext) -> Result<Box<dyn Backend>, BackendError>;

struct Entry {
    kind: &'static str,
    about: &'static str,
    stands_in: Option<StandIn>,
    check: CheckFn,
    build: BuildFn,
}

#[derive(Default)]
pub struct Registry {
    entries: Vec<Entry>,
}

fn parse<K: BackendKind>(t: &toml::Table) -> Result<K::Config, BackendError> {
    let mut t = t.clone();
    t.remove("kind");
    toml::Value::Table(t).try_into::<K::Config>().map_err(|e| BackendError::config(K::KIND, e.message().to_string()))
}

fn check<K: BackendKind>(t: &toml::Table) -> Result<Checked, BackendError> {
    let cfg = parse::<K>(t)?;
    K::check(&cfg).map_err(|(k, r)| BackendError::config(k, r))?;
    Ok(Checked { kind: K::KIND, links: K::links(&cfg), publishes: K::PUBLISHES })
}

fn build<K: BackendKind>(t: &toml::Table, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
    K::build(parse::<K>(t)?, ctx)
}

impl Registry {
    pub fn new() -> Self {
        Self::default()
    }

    /// Registers `K` (a later registration of the same kind replaces it).
    pub fn add<K: BackendKind>(&mut self) -> &mut Self {
        self.entries.retain(|e| e.kind != K::KIND);
        self.entries.push(Entry {
            kind: K::KIND,
            about: K::ABOUT,
            stands_in: K::STANDS_IN,
            check: check::<K>,
            build: build::<K>,
        });
        self
    }

    /// (kind, description) of every registered backend.
    pub fn kinds(&self) -> impl Iterator<Item = (&'static str, &'static str)> + '_ {
        self.entries.iter().map(|e| (e.kind, e.about))
    }

    /// The live kinds the command-line option `option` can switch to, with what each replaces.
    pub fn stand_ins(&self, option: &str) -> impl Iterator<Item = (&'static str, StandIn)> + '_ {
        let option = option.to_string();
        self.entries.iter().filter_map(move |e| e.stands_in.filter(|s| s.option == option).map(|s| (e.kind, s)))
    }

    fn entry(&self, t: &toml::Table) -> Result<&Entry, BackendError> {
        let names = || self.entries.iter().map(|e| e.kind).collect::<Vec<_>>().join(", ");
        let kind = t
            .get("kind")
            .and_then(|k| k.as_str())
            .ok_or_else(|| BackendError::config("kind", format!("missing (one of: {})", names())))?;
        self.entries
            .iter()
            .find(|e| e.kind == kind)
            .ok_or_else(|| BackendError::config("kind", format!("`{kind}` is not a backend (have: {})", names())))
    }

    /// Parses and checks a source table without building it.
    pub fn check(&self, t: &toml::Table) -> Result<Checked, BackendError> {
        (self.entry(t)?.check)(t)
    }

    pub fn build(&self, t: &toml::Table, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        (self.entry(t)?.build)(t, ctx)
    }
}
