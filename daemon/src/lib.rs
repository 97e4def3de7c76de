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
//! - [`source`]: where readings and frames come from (the camera simulator, scripted readings).
//! - [`hub`]: the state the loop thread and the control plane share.
//! - [`control`]: the control plane's operations (tables, modes, decisions), shared by
//!   [`api::grpc`] and [`api::rest`].
//! - [`rerun_sink`]: telemetry to Rerun in batched columns.
//! - [`serve`]: the main job (`atid serve`): the loop thread, the servers, shutdown.
//! - [`bench`]: the paper's experiments (`atid bench laps`).

pub mod api;
pub mod bench;
pub mod config;
pub mod control;
pub mod hub;
pub mod rerun_sink;
pub mod runtime;
pub mod serve;
pub mod source;
pub mod store;
pub mod track;
