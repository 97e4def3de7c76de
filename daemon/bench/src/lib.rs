//! # ati-bench — `atid bench …`: the paper's experiments, reproducible with one command
//!
//! Every bench runs ATI through the runtime's `EpisodeLoop` (the loop `atid serve` runs) and
//! writes through `ati-store`'s API; plotting and progress bars live here, not in the daemon.
//!
//! - [`laps`]: the camera lap benchmark (§5: the 4 sensing × 3 inference matrix, the τ ablation,
//!   alternating light).
//! - [`device`]: the lap protocol on a real camera (a phone over adb): the sensor's own AE, L1
//!   and L1/L2 in rotated blocks, scored by the lap reward and, given labels, by L3's accuracy.
//! - [`cochlea`]: keyword spotting through passive AGC, L1 and L1/L2 in noise (§6.1).
//! - [`imu`]: IMU filters vs reference orientation on real recordings, fixed gains vs L2.
//! - [`paired`]: paired differences with their 95 % interval (one strategy against another on
//!   the same episodes).
//! - [`regret`]: L2's cumulative pseudo-regret over training, the same for every bench.
//! - [`sweep`]: L3 accuracy over exposure × ISO on the track, with L1's setting and its arms.
//! - [`report`]: tables (Markdown, CSV, JSON) and charts (PNG).
//! - [`chart`]: the embedded font every chart draws with.
//! - [`provenance`]: the command, commit, date and machine that head every Markdown report.

pub mod chart;
pub mod cochlea;
pub mod device;
pub mod imu;
pub mod laps;
pub mod paired;
pub mod peers;
pub mod provenance;
pub mod regret;
pub mod report;
pub mod sweep;
