//! # ati-runtime — one closed loop for every modality
//!
//! A modality is a device spec (its L1 envelope, reflex rule and L2 contexts/arms) plus a
//! [`Backend`]: the thing that reads the sensor and takes settings. The runtime owns everything
//! in between, once, for every backend:
//!
//! ```text
//!  tick n ─► Backend::sample ─► readings ─► (signals_from: readings published by another modality)
//!                                   │
//!            EpisodeLoop::tick: validate (hold the last good readings) → L1 baseline + L2's
//!            offsets → L1 enforce → Enforced ─► Backend::actuate ─► Observation (QV, L3, payload)
//!                                   │                                         │
//!            every `ticks_per_episode`: Backend::end_episode → reward →       ▼
//!            L2 update credited to the realised arm, consolidation, a DecisionRow     router (§3.4)
//! ```
//!
//! - [`backend`]: the [`Backend`] trait, its [`Capabilities`] and [`Observation`];
//! - [`episode`]: [`EpisodeLoop`], L1 every tick and L2 once per episode on the previous
//!   episode's mean readings (§4.3), with realised-arm crediting;
//! - [`modality`]: [`Modality`], a backend and its loop behind two locks, and [`Modality::tick`],
//!   the step every caller (the daemon, the benches, tests) runs;
//! - [`bus`]: named values one modality publishes and another reads (the IMU's motion readings
//!   for the camera's L1; the camera track's raw IMU samples for a simulated IMU);
//! - [`registry`]: backends by `kind`, each a type implementing [`BackendKind`]: adding one is
//!   one file and one registration line;
//! - [`schedule`]: every modality at its own rate on the injected clock (simulated time replays
//!   deterministically);
//! - [`raw`]: a tick's raw input, for recording and replay;
//! - [`scripted`]: the scripted backend (readings only, for devices without a simulator);
//! - [`waits`]: the loop's waits on locks it shares, counted and timed where they happen.
//!
//! No async runtime, inference engine or database here.

pub mod backend;
pub mod bus;
pub mod episode;
pub mod histogram;
pub mod modality;
pub mod raw;
pub mod registry;
pub mod schedule;
pub mod scripted;
pub mod waits;

pub use backend::{
    Analyse, Backend, BackendError, Capabilities, Gauge, Gauges, L3Answer, NamedHistogram, Observation, PayloadKind,
    Trace, TraceKind, gauge,
};
pub use bus::Bus;
pub use episode::{DecisionRow, EpisodeLoop, LoopConfig, Step};
pub use histogram::Histogram;
pub use modality::{Modality, ModalitySpec, RouterConfig, Tick, TickWaits};
pub use raw::{AudioTruth, RawInput, RawStatus, RawTick, Replayable};
pub use registry::{BackendKind, BuildContext, Registry, StandIn};
pub use waits::{WaitCounter, Waits};
