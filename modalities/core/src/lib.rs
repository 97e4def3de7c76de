//! # ati-core — the ATI contract
//!
//! Every modality (camera, microphone, IMU) runs the same closed loop, built from the pieces here:
//!
//! ```text
//!  readings ──► L1 reflex ─baseline─► L2 calibration ─offsets─► L1 envelope ─Enforced─► sensor
//!  (lux, motion, (rule.rs)           (bandit, table)            (enforce)              (SensorControl)
//!   level…)                                                                              │ frame
//!                         ┌──────────── reward ◄──── L3 inference ◄──── QV ◄────────────┘
//!                         ▼                              │ uncertainty
//!                    lookup table                    router (FPN) ──escalate(payload, budget)──► L4
//!                                                        ▲                                        │
//!                                                        └──── advice (origin timestamp, TTL) ◄───┘
//! ```
//!
//! - [`knob`]: discrete grids and settings (one index per knob).
//! - [`envelope`]: L1's declarative safety envelope per device; [`Envelope::enforce`] is the only
//!   constructor of [`Enforced`], the only type a [`SensorControl`] accepts.
//! - [`reflex`]: L1's configured rules (the camera rule of §4.2).
//! - [`qv`]: the quality vector.
//! - [`calibration`]: L2's contextual bandit, lookup table, rewards and off-policy evaluation.
//! - [`router`]: the FPN's per-frame rule (§3.4) and lap rule (§4.4).
//! - [`escalation`]: `escalate(payload, budget)`, advice with origin timestamps, stale answers dropped.
//! - [`clock`]: the injected clock every loop reads, so runs replay deterministically.
//! - [`network`]: network conditions (RTT distribution, loss, bandwidth) for escalation experiments.
//!
//! No async runtime, inference engine or database here: every layer is testable alone.

pub mod calibration;
pub mod clock;
pub mod devices;
pub mod envelope;
pub mod error;
pub mod escalation;
pub mod knob;
pub mod network;
pub mod qv;
pub mod reflex;
pub mod rng;
pub mod router;
pub mod sensor;
pub mod units;

pub use clock::{Clock, SimClock, SystemClock, Timestamp};
pub use envelope::{Enforced, Enforcement, Envelope, Proposal, Readings};
pub use error::{ReadingError, SpecError};
pub use knob::{Grid, GridSpec, Knob, Setting};
pub use qv::{Metric, QualityVector};
pub use reflex::Reflex;
pub use sensor::SensorControl;
