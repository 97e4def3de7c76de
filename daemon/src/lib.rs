//! # atid — the ATI daemon
//!
//! For each configured modality the daemon runs the one closed loop of `ati-runtime` over the
//! modality's backend: readings go to the L1 reflex, L2 picks an offset arm per episode, L1
//! enforces the result, and only that enforced setting can reach the sensor. Lookup tables,
//! bandit statistics and every decision (with its propensity) go to a SQLite store.
//!
//! - [`config`]: TOML configuration with an embedded default.
//! - [`assets`]: where models and data are found (data directories, the embedded copy).
//! - [`backends`]: the backend registry (`source.kind` → a modality crate's backend).
//! - [`store`]: the SQLite store (`ati-store`: sqlx, WAL, `migrations/`).
//! - [`event`]: one tick as the loop saw it, for its watchers.
//! - [`hub`]: the state the loop threads and the control plane share.
//! - [`control`]: the control plane's operations (tables, modes, decisions), shared by
//!   [`api::grpc`] and [`api::rest`].
//! - [`decisions`]: the decision log (a queue no sender waits on, one batching writer).
//! - [`escalation`]: the loop's hand-off to L4, which never makes the loop wait.
//! - [`load`]: `atid load`, a bounded load generator against a running daemon (loopback only).
//! - [`rerun_sink`]: the live trace for the Rerun viewer.
//! - [`health`]: health per modality (gRPC health's `ati.{modality}`, `/readyz`).
//! - [`admission`]: gRPC connections admitted once they send HTTP/2's preface in time.
//! - [`serve`]: the main job (`atid serve`): the loop thread, the servers, shutdown.
//! - [`timing`]: each RPC's latency per method (a middleware around the gRPC routes).
//! - [`token`]: control-plane tokens as the configuration holds them (scope, SHA-256).
//! - [`launch`]: what every command line does first (global options, configuration, log).

pub mod admission;
pub mod api;
pub mod assets;
pub mod backends;
pub mod config;
pub mod control;
pub mod decisions;
pub mod doctor;
pub mod escalation;
pub mod event;
pub mod health;
pub mod hub;
pub mod launch;
pub mod load;
pub mod record;
pub mod replay;
pub mod rerun_sink;
pub mod serve;
pub mod timing;
pub mod tls;
pub mod token;

pub use ati_store as store;
