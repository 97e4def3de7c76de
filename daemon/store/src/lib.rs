//! # ati-store — the SQLite store (sqlx, WAL)
//!
//! Runs, lookup tables, bandit statistics, the decision log and the lap benchmark's laps. The
//! schema is in the workspace's `migrations/`, embedded at build time and applied on open. The
//! daemon and the benches both write through this API; neither writes SQL of its own.

use std::path::Path;
use std::time::Duration;

use ati_core::Timestamp;
use ati_core::calibration::table::{LookupTable, TableEntry, TableError};
use ati_core::calibration::{ArmStats, Bandit, Mode, ope::DecisionRecord};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Row, SqlitePool};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("cannot open store {path}")]
    Open { path: String, source: sqlx::Error },
    #[error(
        "store {path} cannot be written: its folder {folder} is read-only ({reason}); SQLite writes the file and its \
            -wal and -shm files beside it"
    )]
    ReadOnly { path: String, folder: String, reason: String },
    #[error("cannot create the store's folder {path}")]
    Folder { path: String, source: std::io::Error },
    #[error(
        "store {path} is locked by another connection (still busy after the 5 s busy timeout): is another atid using \
            this --db?"
    )]
    Locked { path: String },
    #[error(
        "store {path} has schema version {found}, written by a newer atid (this one knows up to {known}): use that \
            atid, or another --db"
    )]
    Newer { path: String, found: i64, known: i64 },
    #[error("cannot migrate store: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("store query failed: {0}")]
    Query(#[from] sqlx::Error),
    #[error("stored table for `{modality}` does not fit: {source}")]
    Shape { modality: String, source: TableError },
    #[error("stored policy for `{modality}` is {stored}, but the device now has {now}")]
    PolicyChanged { modality: String, stored: String, now: String },
    #[error("corrupt row in {table}: {reason}")]
    Corrupt { table: &'static str, reason: String },
}

pub type RunId = i64;

/// One decision row (the runtime's episode record, or an API decision).
pub use ati_runtime::DecisionRow as LoggedDecision;

/// One row of `atid runs`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunSummary {
    pub id: i64,
    pub kind: String,
    pub started_at: String,
    pub finished_at: Option<String>,
    pub status: String,
    pub seed: Option<i64>,
    pub laps: i64,
    pub decisions: i64,
}

#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
    path: String,
}

/// SQLite's SQLITE_BUSY or SQLITE_LOCKED: another connection holds the lock past the busy timeout.
fn is_busy(e: &sqlx::Error) -> bool {
    matches!(e, sqlx::Error::Database(d) if matches!(d.code().as_deref(), Some("5" | "6")))
}

/// SQLite's SQLITE_CANTOPEN or SQLITE_READONLY on a store whose folder cannot be written to (a
/// read-only filesystem, or a folder this user may not write): that, by name.
fn read_only(path: &Path, e: &sqlx::Error) -> Option<StoreError> {
    let sqlx::Error::Database(d) = e else { return None };
    if !matches!(d.code().as_deref(), Some("14" | "8")) {
        return None;
    }
    let folder = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let probe = folder.join(format!(".atid-write-probe-{}", std::process::id()));
    match std::fs::OpenOptions::new().write(true).create_new(true).open(&probe) {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            None
        }
        Err(io)
            if matches!(io.kind(), std::io::ErrorKind::ReadOnlyFilesystem | std::io::ErrorKind::PermissionDenied) =>
        {
            let shown = std::path::absolute(folder).unwrap_or_else(|_| folder.to_path_buf());
            Some(StoreError::ReadOnly {
                path: path.display().to_string(),
                folder: shown.display().to_string(),
                reason: io.to_string(),
            })
        }
        Err(_) => None,
    }
}

/// Rows per multi-row INSERT (SQLite allows 32766 bound parameters; 8 per row).
const ROWS_PER_INSERT: usize = 500;

impl Store {
    /// Opens (creating if needed) the store at `path` and applies migrations.
    pub async fn open(path: &Path) -> Result<Self, StoreError> {
        // A new store may live in a folder that does not exist yet (`--db out/run.db`).
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty() && !d.is_dir()) {
            std::fs::create_dir_all(dir)
                .map_err(|source| StoreError::Folder { path: dir.display().to_string(), source })?;
        }
        // The file name as given (a URL would misread `?` or `#` in it).
        let opts = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            // 32 MiB page cache per connection: the decision log's index stays in memory.
            .pragma("cache_size", "-32768")
            .busy_timeout(Duration::from_secs(5));
        let pool = SqlitePoolOptions::new().max_connections(4).connect_with(opts).await.map_err(|source| {
            read_only(path, &source).unwrap_or_else(|| StoreError::Open { path: path.display().to_string(), source })
        })?;
        let migrator = sqlx::migrate!("../../migrations");
        let known = migrator.iter().map(|m| m.version).max().unwrap_or(0);
        // A store a newer atid migrated: refuse it by name rather than as a "missing migration"
        // (and never downgrade it). No table yet: a new store.
        let applied: Option<i64> = sqlx::query_scalar("SELECT MAX(version) FROM _sqlx_migrations WHERE success")
            .fetch_one(&pool)
            .await
            .unwrap_or(None);
        if let Some(found) = applied.filter(|v| *v > known) {
            return Err(StoreError::Newer { path: path.display().to_string(), found, known });
        }
        let path = path.display().to_string();
        match migrator.run(&pool).await {
            Err(sqlx::migrate::MigrateError::Execute(e)) if is_busy(&e) => return Err(StoreError::Locked { path }),
            r => r?,
        }
        Ok(Self { pool, path })
    }

    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    /// Flushes the WAL into the main file (on shutdown).
    pub async fn checkpoint(&self) -> Result<(), StoreError> {
        sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)").execute(&self.pool).await?;
        Ok(())
    }

    /// A consistent copy of the whole store in a new file `to` (SQLite's `VACUUM INTO`): what a
    /// recording keeps of the tables and statistics in force when it began.
    pub async fn snapshot(&self, to: &Path) -> Result<(), StoreError> {
        sqlx::query("VACUUM INTO ?").bind(to.display().to_string()).execute(&self.pool).await?;
        Ok(())
    }

    pub async fn journal_mode(&self) -> Result<String, StoreError> {
        Ok(sqlx::query_scalar::<_, String>("PRAGMA journal_mode").fetch_one(&self.pool).await?)
    }

    /// Records the start of a run: the first write of every command, so a store another
    /// connection keeps locked is reported here by name ([`StoreError::Locked`]).
    pub async fn begin_run(&self, kind: &str, seed: Option<u64>, config_json: &str) -> Result<RunId, StoreError> {
        let id = sqlx::query("INSERT INTO runs (kind, seed, config) VALUES (?, ?, ?)")
            .bind(kind)
            .bind(seed.map(|s| s as i64))
            .bind(config_json)
            .execute(&self.pool)
            .await
            .map_err(
                |e| if is_busy(&e) { StoreError::Locked { path: self.path.clone() } } else { StoreError::Query(e) },
            )?
            .last_insert_rowid();
        Ok(id)
    }

    pub async fn finish_run(&self, run: RunId, status: &str) -> Result<(), StoreError> {
        sqlx::query("UPDATE runs SET finished_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now'), status = ? WHERE id = ?")
            .bind(status)
            .bind(run)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Records (or checks) a modality's table shape. A device whose contexts or arms changed since
    /// the table was stored is refused rather than silently mis-read.
    pub async fn register_policy(
        &self,
        modality: &str,
        device: &str,
        contexts: u16,
        arms: u16,
    ) -> Result<(), StoreError> {
        let row = sqlx::query("SELECT device, contexts, arms FROM policies WHERE modality = ?")
            .bind(modality)
            .fetch_optional(&self.pool)
            .await?;
        if let Some(r) = row {
            let (d, c, a): (String, i64, i64) = (r.get(0), r.get(1), r.get(2));
            if c != i64::from(contexts) || a != i64::from(arms) {
                return Err(StoreError::PolicyChanged {
                    modality: modality.into(),
                    stored: format!("{d}: {c} contexts × {a} arms"),
                    now: format!("{device}: {contexts} contexts × {arms} arms"),
                });
            }
            return Ok(());
        }
        sqlx::query("INSERT INTO policies (modality, device, contexts, arms) VALUES (?, ?, ?, ?)")
            .bind(modality)
            .bind(device)
            .bind(i64::from(contexts))
            .bind(i64::from(arms))
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    pub async fn set_mode(&self, modality: &str, mode: Mode) -> Result<(), StoreError> {
        let m = match mode {
            Mode::Learn => "learn",
            Mode::Infer => "infer",
        };
        sqlx::query("UPDATE policies SET mode = ? WHERE modality = ?")
            .bind(m)
            .bind(modality)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Replaces a modality's lookup table. `offsets(arm)` gives each arm's offsets for the record.
    pub async fn save_table(
        &self,
        modality: &str,
        table: &LookupTable,
        offsets: &(dyn Fn(u16) -> Vec<i8> + Sync),
    ) -> Result<(), StoreError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query("DELETE FROM lookup_tables WHERE modality = ?").bind(modality).execute(&mut *tx).await?;
        for (c, e) in table.entries.iter().enumerate() {
            let Some(e) = e else { continue };
            let off = serde_json::to_string(&offsets(e.arm)).unwrap_or_else(|_| "[]".into());
            sqlx::query(
                "INSERT INTO lookup_tables (modality, context, arm, offsets, value, visits, consolidated_at) \
                VALUES (?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(modality)
            .bind(c as i64)
            .bind(i64::from(e.arm))
            .bind(off)
            .bind(e.value)
            .bind(i64::from(e.visits))
            .bind(e.consolidated_at.0 as i64)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// Reads a modality's table, checking it against the bandit's shape.
    pub async fn load_table(&self, modality: &str, contexts: u16, arms: u16) -> Result<LookupTable, StoreError> {
        let rows =
            sqlx::query("SELECT context, arm, value, visits, consolidated_at FROM lookup_tables WHERE modality = ?")
                .bind(modality)
                .fetch_all(&self.pool)
                .await?;
        let mut t = LookupTable::empty(contexts, arms);
        for r in rows {
            let c: i64 = r.get(0);
            let arm: i64 = r.get(1);
            let idx =
                usize::try_from(c).ok().filter(|c| *c < usize::from(contexts)).ok_or_else(|| StoreError::Shape {
                    modality: modality.into(),
                    source: TableError::Contexts { expected: contexts, got: c.max(0) as usize + 1 },
                })?;
            let arm = u16::try_from(arm)
                .map_err(|_| StoreError::Corrupt { table: "lookup_tables", reason: format!("arm {arm}") })?;
            t.entries[idx] = Some(TableEntry {
                arm,
                value: r.get(2),
                visits: u32::try_from(r.get::<i64, _>(3)).unwrap_or(0),
                consolidated_at: Timestamp(r.get::<i64, _>(4).max(0) as u64),
            });
        }
        t.validate(contexts, arms).map_err(|source| StoreError::Shape { modality: modality.into(), source })?;
        Ok(t)
    }

    /// Saves every arm's statistics of a bandit.
    pub async fn save_stats(&self, modality: &str, b: &Bandit) -> Result<(), StoreError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query("DELETE FROM bandit_stats WHERE modality = ?").bind(modality).execute(&mut *tx).await?;
        for c in 0..b.contexts() {
            for (a, s) in b.stats(c).iter().enumerate() {
                if s.pulls == 0 {
                    continue;
                }
                sqlx::query(
                    "INSERT INTO bandit_stats (modality, context, arm, pulls, reward_sum, reward_sq_sum) \
                    VALUES (?, ?, ?, ?, ?, ?)",
                )
                .bind(modality)
                .bind(i64::from(c))
                .bind(a as i64)
                .bind(i64::from(s.pulls))
                .bind(s.sum)
                .bind(s.sum_sq)
                .execute(&mut *tx)
                .await?;
            }
        }
        tx.commit().await?;
        Ok(())
    }

    /// Restores statistics into `b`; rows outside its shape are an error.
    pub async fn load_stats(&self, modality: &str, b: &mut Bandit) -> Result<(), StoreError> {
        let rows =
            sqlx::query("SELECT context, arm, pulls, reward_sum, reward_sq_sum FROM bandit_stats WHERE modality = ?")
                .bind(modality)
                .fetch_all(&self.pool)
                .await?;
        for r in rows {
            let (c, a, n): (i64, i64, i64) = (r.get(0), r.get(1), r.get(2));
            let corrupt =
                || StoreError::Corrupt { table: "bandit_stats", reason: format!("context {c}, arm {a}, pulls {n}") };
            let s = ArmStats { pulls: u32::try_from(n).map_err(|_| corrupt())?, sum: r.get(3), sum_sq: r.get(4) };
            let c = u16::try_from(c).map_err(|_| corrupt())?;
            let a = u16::try_from(a).map_err(|_| corrupt())?;
            b.set_stats(c, a, s).map_err(|_| corrupt())?;
        }
        Ok(())
    }

    /// Appends decisions in one transaction; returns the id of the first.
    pub async fn log_decisions(
        &self,
        run: RunId,
        modality: &str,
        ds: &[LoggedDecision],
    ) -> Result<Option<i64>, StoreError> {
        if ds.is_empty() {
            return Ok(None);
        }
        let mut tx = self.pool.begin().await?;
        let mut first = None;
        for chunk in ds.chunks(ROWS_PER_INSERT) {
            let mut qb = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
                "INSERT INTO decisions (run_id, t_ns, modality, context, arm, propensity, reward, setting, clamped) ",
            );
            qb.push_values(chunk, |mut row, d| {
                row.push_bind(run)
                    .push_bind(d.at.0 as i64)
                    .push_bind(modality)
                    .push_bind(i64::from(d.context))
                    .push_bind(i64::from(d.arm))
                    .push_bind(d.propensity)
                    .push_bind(d.reward)
                    .push_bind(setting_json(&d.setting))
                    .push_bind(d.clamped);
            });
            let last = qb.build().execute(&mut *tx).await?.last_insert_rowid();
            first.get_or_insert(last - chunk.len() as i64 + 1);
        }
        tx.commit().await?;
        Ok(first)
    }

    /// Every run, newest first, with how many laps and decisions it recorded.
    pub async fn runs(&self) -> Result<Vec<RunSummary>, StoreError> {
        let rows = sqlx::query(
            "SELECT r.id, r.kind, r.started_at, r.finished_at, r.status, r.seed,              (SELECT COUNT(*) FROM \
                laps l WHERE l.run_id = r.id), (SELECT COUNT(*) FROM decisions d WHERE d.run_id = r.id)              \
                FROM runs r ORDER BY r.id DESC",
        )
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .into_iter()
            .map(|r| RunSummary {
                id: r.get(0),
                kind: r.get(1),
                started_at: r.get(2),
                finished_at: r.get(3),
                status: r.get(4),
                seed: r.get(5),
                laps: r.get(6),
                decisions: r.get(7),
            })
            .collect())
    }

    /// Sets the reward of a logged decision (rewards arrive after the decision, e.g. at lap end).
    pub async fn set_reward(&self, decision: i64, reward: f64) -> Result<(), StoreError> {
        sqlx::query("UPDATE decisions SET reward = ? WHERE id = ?")
            .bind(reward)
            .bind(decision)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// The logged decisions of a modality (of one run, or all), oldest first, for off-policy scoring.
    pub async fn decisions(&self, modality: &str, run: Option<RunId>) -> Result<Vec<DecisionRecord>, StoreError> {
        let rows = sqlx::query(
            "SELECT t_ns, context, arm, propensity, reward FROM decisions WHERE modality = ? AND \
            (? IS NULL OR run_id = ?) ORDER BY id",
        )
        .bind(modality)
        .bind(run)
        .bind(run)
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter()
            .map(|r| {
                let (t, c, a): (i64, i64, i64) = (r.get(0), r.get(1), r.get(2));
                Ok(DecisionRecord {
                    at: Timestamp(t.max(0) as u64),
                    context: u16::try_from(c)
                        .map_err(|_| StoreError::Corrupt { table: "decisions", reason: format!("context {c}") })?,
                    arm: u16::try_from(a)
                        .map_err(|_| StoreError::Corrupt { table: "decisions", reason: format!("arm {a}") })?,
                    propensity: r.get(3),
                    reward: r.get(4),
                })
            })
            .collect()
    }
}

fn setting_json(s: &[u16]) -> String {
    let mut out = String::with_capacity(2 + s.len() * 4);
    out.push('[');
    for (i, v) in s.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push_str(&v.to_string());
    }
    out.push(']');
    out
}

/// One benchmark lap as the `laps` table keeps it (the lap bench fills it from its records).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LapRow {
    pub phase: String,
    pub sensing: String,
    pub scene: String,
    pub lap: i64,
    /// `"bright"` or `"dark"`.
    pub light: String,
    pub best_frame: Option<i64>,
    pub l3_label: Option<String>,
    pub l3_conf: Option<f64>,
    pub best_laplacian_var: Option<f64>,
    pub l4_best_label: Option<String>,
    pub l4_best_conf: Option<f64>,
    pub l4_sharpest_label: Option<String>,
    pub l4_sharpest_conf: Option<f64>,
    pub l2_context: Option<i64>,
    pub l2_arm: Option<i64>,
    pub l2_propensity: Option<f64>,
    pub l2_reward: Option<f64>,
    pub mean_exposure_s: f64,
    pub mean_iso: f64,
    /// Per inference path, how the lap ended (JSON object).
    pub outcomes: String,
    pub frames: Vec<LapFrameRow>,
}

/// One frame of a [`LapRow`] (`lap_frames`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LapFrameRow {
    pub frame: i64,
    pub t_s: f64,
    pub lux: f64,
    pub acc: f64,
    pub gyro: f64,
    pub exposure_s: f64,
    pub iso: f64,
    pub clamped: bool,
    pub visible: f64,
    /// The frame's QV as JSON, when L3 saw it.
    pub qv: Option<String>,
    pub l3_label: Option<String>,
    pub l3_conf: Option<f64>,
}

/// Laps per transaction when recording a bench run.
const LAPS_PER_TX: usize = 200;

impl Store {
    /// Records a bench run's laps and their frames, a few hundred laps per transaction.
    pub async fn record_laps(&self, run: RunId, laps: &[LapRow]) -> Result<(), StoreError> {
        for chunk in laps.chunks(LAPS_PER_TX) {
            let mut tx = self.pool.begin().await?;
            for lap in chunk {
                let id: i64 = sqlx::query(
                    "INSERT INTO laps (run_id, phase, sensing, scene, lap, light, best_frame, l3_label, l3_conf, \
                        best_laplacian_var, \
                     l4_best_label, l4_best_conf, l4_sharpest_label, l4_sharpest_conf, l2_context, l2_arm, \
                         l2_propensity, l2_reward, \
                     mean_exposure_s, mean_iso, outcomes) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?) \
                         RETURNING id",
                )
                .bind(run)
                .bind(&lap.phase)
                .bind(&lap.sensing)
                .bind(&lap.scene)
                .bind(lap.lap)
                .bind(&lap.light)
                .bind(lap.best_frame)
                .bind(&lap.l3_label)
                .bind(lap.l3_conf)
                .bind(lap.best_laplacian_var)
                .bind(&lap.l4_best_label)
                .bind(lap.l4_best_conf)
                .bind(&lap.l4_sharpest_label)
                .bind(lap.l4_sharpest_conf)
                .bind(lap.l2_context)
                .bind(lap.l2_arm)
                .bind(lap.l2_propensity)
                .bind(lap.l2_reward)
                .bind(lap.mean_exposure_s)
                .bind(lap.mean_iso)
                .bind(&lap.outcomes)
                .fetch_one(&mut *tx)
                .await?
                .get(0);
                if lap.frames.is_empty() {
                    continue;
                }
                let mut qb = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
                    "INSERT INTO lap_frames (lap_id, frame, t_s, lux, acc, gyro, exposure_s, iso, clamped, visible, \
                        qv, l3_label, l3_conf) ",
                );
                qb.push_values(&lap.frames, |mut b, f| {
                    b.push_bind(id)
                        .push_bind(f.frame)
                        .push_bind(f.t_s)
                        .push_bind(f.lux)
                        .push_bind(f.acc)
                        .push_bind(f.gyro)
                        .push_bind(f.exposure_s)
                        .push_bind(f.iso)
                        .push_bind(f.clamped)
                        .push_bind(f.visible)
                        .push_bind(&f.qv)
                        .push_bind(&f.l3_label)
                        .push_bind(f.l3_conf);
                });
                qb.build().execute(&mut *tx).await?;
            }
            tx.commit().await?;
        }
        Ok(())
    }
}
