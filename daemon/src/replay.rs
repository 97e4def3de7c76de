//! `atid replay DIR`: a recording ([`crate::record`]) played through the same loop on the
//! simulated clock, with the recorded configuration or another one, and compared with what the
//! recorded run decided.
//!
//! Every recording is checked whole before anything runs, so a truncated or corrupt file is an
//! error naming the file and the byte offset — and nothing is written to any store. Each recorded
//! modality's source becomes its replay kind (`camera_replay`, `cochlea_replay`, `imu_replay`)
//! over its `.atirec` file; modalities that were not recorded run as configured. L4 is off: its
//! answers arrive on the wall clock and never change a decision. By default the replay's store is
//! a fresh copy of the store as the recording began (`DIR/start.db` → `OUT/replay.db`), so a
//! replay in learn mode never changes a live store's tables; `--db` names another (its tables are
//! the ones replayed against).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Serialize;
use serde_json::Value;

use crate::config::Config;
use crate::record::{MANIFEST, Manifest};
use crate::serve::{ServeError, ServeOptions};
use crate::store::{Store, StoreError};

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{file}: {reason}")]
    Manifest { file: String, reason: String },
    #[error(transparent)]
    Record(#[from] ati_record::RecordError),
    #[error(transparent)]
    Spec(#[from] ati_core::SpecError),
    #[error(transparent)]
    Serve(#[from] ServeError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ReplayError + '_ {
    move |source| ReplayError::Io { path: path.display().to_string(), source }
}

/// A replay, checked and ready to run: nothing has been written yet.
pub struct Prepared {
    pub dir: PathBuf,
    pub out: PathBuf,
    pub manifest: Manifest,
    pub config: Config,
    /// Loop time covering every recorded tick.
    pub duration: Duration,
}

/// Reads the manifest, checks every recording record by record, and makes the replay's config.
pub fn prepare(dir: &Path, config: Option<&Path>, out: &Path) -> Result<Prepared, ReplayError> {
    let mpath = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&mpath).map_err(|e| ReplayError::Manifest {
        file: mpath.display().to_string(),
        reason: format!("cannot read: {e} (is {} a recording?)", dir.display()),
    })?;
    let manifest: Manifest = serde_json::from_str(&text)
        .map_err(|e| ReplayError::Manifest { file: mpath.display().to_string(), reason: e.to_string() })?;
    if manifest.format != crate::record::FORMAT {
        return Err(ReplayError::Manifest {
            file: mpath.display().to_string(),
            reason: format!("format {} (this atid reads {})", manifest.format, crate::record::FORMAT),
        });
    }
    let mut cfg = match config {
        Some(p) => Config::load(p)?,
        None => Config::load(&dir.join("config.toml"))?,
    };
    let mut end = Duration::ZERO;
    let mut replayed = Vec::new();
    for r in &manifest.modalities {
        let Some(inputs) = &r.inputs else {
            return Err(ReplayError::Manifest {
                file: mpath.display().to_string(),
                reason: format!(
                    "modality `{}` has no recorded inputs (a replay's output holds decisions only)",
                    r.name
                ),
            });
        };
        let path = std::path::absolute(dir.join(inputs)).map_err(io_err(dir))?;
        let checked = ati_record::check(&path)?;
        if let Some(last) = checked.last_tick {
            end = end.max(checked.header.period.saturating_mul(u32::try_from(last + 1).unwrap_or(u32::MAX)));
        }
        let Some(m) = cfg.modalities.iter_mut().find(|m| m.name == r.name) else {
            tracing::warn!(modality = %r.name, "recorded but not in the replay's configuration: not replayed");
            continue;
        };
        let mut t = toml::Table::new();
        t.insert("kind".into(), r.replay_kind.clone().into());
        t.insert("path".into(), path.display().to_string().into());
        for k in &r.keep {
            if let Some(v) = m.source.get(k) {
                t.insert(k.clone(), v.clone());
            }
        }
        crate::backends::registry().check(&t).map_err(|e| ReplayError::Manifest {
            file: mpath.display().to_string(),
            reason: format!("modality `{}`: {e}", r.name),
        })?;
        m.source = t;
        replayed.push(r.name.clone());
    }
    if replayed.is_empty() {
        return Err(ReplayError::Manifest {
            file: mpath.display().to_string(),
            reason: "no recorded modality is in the configuration".into(),
        });
    }
    // L4 never changes a decision, and its answers come on the wall clock.
    cfg.escalation.l4 = String::new();
    Ok(Prepared { dir: dir.to_path_buf(), out: out.to_path_buf(), manifest, config: cfg, duration: end })
}

/// The store a replay uses by default: a fresh copy of the recording's `start.db` in `out`.
pub fn fresh_store(p: &Prepared) -> Result<PathBuf, ReplayError> {
    std::fs::create_dir_all(&p.out).map_err(io_err(&p.out))?;
    let db = p.out.join("replay.db");
    for suffix in ["", "-wal", "-shm"] {
        let f = PathBuf::from(format!("{}{suffix}", db.display()));
        if f.exists() {
            std::fs::remove_file(&f).map_err(io_err(&f))?;
        }
    }
    let start = p.dir.join("start.db");
    if start.exists() {
        std::fs::copy(&start, &db).map_err(io_err(&start))?;
    }
    Ok(db)
}

/// What a replay did.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub run: i64,
    pub modalities: Vec<Comparison>,
}

/// One modality's replay against its recording.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Comparison {
    pub modality: String,
    /// Ticks decided in the recording and in the replay.
    pub ticks_recorded: u64,
    pub ticks_replayed: u64,
    /// Of the ticks decided in both: the enforced setting differs, L2's arm differs, L3's label
    /// differs (where both have one).
    pub setting_differs: u64,
    pub arm_differs: u64,
    pub l3_compared: u64,
    pub l3_label_differs: u64,
    pub episodes_recorded: u64,
    pub episodes_replayed: u64,
    pub episode_arm_differs: u64,
    /// Mean episode reward over the episodes both rewarded.
    pub rewarded_in_both: u64,
    pub mean_reward_recorded: Option<f64>,
    pub mean_reward_replayed: Option<f64>,
    /// The first ticks whose decision differs: (tick, recorded setting, replayed setting).
    pub first_differences: Vec<(u64, Vec<f64>, Vec<f64>)>,
    /// Every decision and episode of the two traces is the same (their clock stamps aside: a
    /// run on the wall clock is replayed on the simulated one).
    pub identical: bool,
}

/// Runs a prepared replay on `store` and compares it with the recording.
pub async fn run(p: &Prepared, store: &Store, rerun: Option<crate::config::RerunSink>) -> Result<Report, ReplayError> {
    let opts = ServeOptions {
        duration: Some(p.duration),
        sim_time: true,
        grpc: Some(String::new()),
        http: Some(String::new()),
        rerun,
        token: None,
        record: Some(p.out.clone()),
        trace_only: true,
        run_kind: Some("replay"),
    };
    let summary = crate::serve::serve(&p.config, store, &opts).await?;
    let mut modalities = Vec::new();
    for r in &p.manifest.modalities {
        let replayed = p.out.join(&r.trace);
        if !replayed.exists() {
            continue;
        }
        modalities.push(compare(&r.name, &p.dir.join(&r.trace), &replayed)?);
    }
    Ok(Report { run: summary.run, modalities })
}

/// A trace's lines, its decided ticks and its episode ends (by tick, clock stamps removed).
struct Trace {
    lines: usize,
    ticks: BTreeMap<u64, Value>,
    episodes: BTreeMap<u64, Value>,
}

fn read_trace(path: &Path) -> Result<Trace, ReplayError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let (mut ticks, mut episodes) = (BTreeMap::new(), BTreeMap::new());
    let mut lines = 0;
    for (i, line) in text.lines().enumerate() {
        lines += 1;
        let v: Value = serde_json::from_str(line).map_err(|e| ReplayError::Manifest {
            file: path.display().to_string(),
            reason: format!("line {}: {e}", i + 1),
        })?;
        let mut v = v;
        if let Some(o) = v.as_object_mut() {
            o.remove("at_ns");
        }
        if let Some(t) = v.get("episode_end").and_then(Value::as_u64) {
            episodes.insert(t, v);
        } else if let Some(t) = v.get("tick").and_then(Value::as_u64) {
            ticks.insert(t, v);
        }
    }
    Ok(Trace { lines, ticks, episodes })
}

fn floats(v: &Value, key: &str) -> Vec<f64> {
    v.get(key).and_then(Value::as_array).map(|a| a.iter().filter_map(Value::as_f64).collect()).unwrap_or_default()
}

/// Compares two traces of one modality, tick by tick and episode by episode.
pub fn compare(modality: &str, recorded: &Path, replayed: &Path) -> Result<Comparison, ReplayError> {
    let Trace { lines: la, ticks: ta, episodes: ea } = read_trace(recorded)?;
    let Trace { lines: lb, ticks: tb, episodes: eb } = read_trace(replayed)?;
    let mut c = Comparison {
        modality: modality.into(),
        ticks_recorded: ta.len() as u64,
        ticks_replayed: tb.len() as u64,
        episodes_recorded: ea.len() as u64,
        episodes_replayed: eb.len() as u64,
        identical: la == lb && ta == tb && ea == eb,
        ..Comparison::default()
    };
    for (tick, a) in &ta {
        let Some(b) = tb.get(tick) else { continue };
        let (sa, sb) = (floats(a, "setting"), floats(b, "setting"));
        if sa != sb {
            c.setting_differs += 1;
            if c.first_differences.len() < 5 {
                c.first_differences.push((*tick, sa, sb));
            }
        }
        if a.get("arm") != b.get("arm") {
            c.arm_differs += 1;
        }
        let label = |v: &Value| v.get("l3").and_then(|l| l.get("label")).and_then(Value::as_str).map(str::to_string);
        if let (Some(x), Some(y)) = (label(a), label(b)) {
            c.l3_compared += 1;
            c.l3_label_differs += u64::from(x != y);
        }
    }
    let (mut ra, mut rb) = (0.0, 0.0);
    for (tick, a) in &ea {
        let Some(b) = eb.get(tick) else { continue };
        if a.get("arm") != b.get("arm") {
            c.episode_arm_differs += 1;
        }
        if let (Some(x), Some(y)) = (a.get("reward").and_then(Value::as_f64), b.get("reward").and_then(Value::as_f64)) {
            c.rewarded_in_both += 1;
            ra += x;
            rb += y;
        }
    }
    if c.rewarded_in_both > 0 {
        let n = c.rewarded_in_both as f64;
        c.mean_reward_recorded = Some(ra / n);
        c.mean_reward_replayed = Some(rb / n);
    }
    Ok(c)
}

impl Report {
    /// The comparison as Markdown (what `atid replay` prints and writes to OUT/comparison.md).
    pub fn markdown(&self, dir: &Path) -> String {
        let mut s = format!("# Replay of {} (run {})\n\n", dir.display(), self.run);
        s.push_str(
            "| modality | ticks decided (recorded / replayed) | setting differs | arm differs | L3 label \
            differs | episodes | episode arm differs | mean reward (recorded → replayed) | identical |\n",
        );
        s.push_str("|---|---|---|---|---|---|---|---|---|\n");
        let f = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.4}"));
        for c in &self.modalities {
            s.push_str(&format!(
                "| {} | {} / {} | {} | {} | {} of {} | {} / {} | {} | {} → {} | {} |\n",
                c.modality,
                c.ticks_recorded,
                c.ticks_replayed,
                c.setting_differs,
                c.arm_differs,
                c.l3_label_differs,
                c.l3_compared,
                c.episodes_recorded,
                c.episodes_replayed,
                c.episode_arm_differs,
                f(c.mean_reward_recorded),
                f(c.mean_reward_replayed),
                if c.identical { "yes" } else { "no" }
            ));
        }
        for c in self.modalities.iter().filter(|c| !c.first_differences.is_empty()) {
            s.push_str(&format!("\nFirst differing ticks of `{}` (recorded → replayed setting):\n", c.modality));
            for (t, a, b) in &c.first_differences {
                s.push_str(&format!("- tick {t}: {a:?} → {b:?}\n"));
            }
        }
        s
    }
}
