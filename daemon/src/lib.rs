//! # atid — the ATI daemon
//!
//! For each configured modality the daemon runs a closed loop built from `ati-core`: readings go to
//! the L1 reflex, L2 picks an offset arm, L1 enforces the result, and only that enforced setting can
//! reach the sensor. Lookup tables, bandit statistics and every decision (with its propensity) go to
//! a SQLite store.
//!
//! - [`config`]: TOML configuration with an embedded default.
//! - [`runtime`]: one modality's loop state.
//! - [`store`]: the SQLite store (sqlx, WAL, `migrations/`).
//! - [`track`]: the scripted reading source used until a modality backend supplies readings.
//! - [`serve`]: the main job (`atid serve`).
//! - [`bench`]: the paper's experiments (`atid bench laps`).

pub mod bench;
pub mod config;
pub mod runtime;
pub mod serve;
pub mod store;
pub mod track;
