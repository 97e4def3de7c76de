//! # ati-phone — the camera of a phone over adb
//!
//! Layers, bottom up:
//! - [`bridge`] (the `ati-bridge` crate): the bridge protocol's framing
//!   (`proto/ati/bridge/v1/bridge.proto`), bounded and incremental, and [`yuv`] for its frame formats.
//! - [`adb`]: a small async client of the adb server: device discovery, `host:connect`,
//!   `host:transport`, sync push and STAT, shell v2, and `localabstract:` streams (the agent's socket).
//! - [`link`]: the thread that keeps a bridge session to the agent alive (push and start it, hello,
//!   stream, reconnect with backoff), and [`backend`]: the `adb` camera backend on top of it.

pub mod adb;
pub mod backend;
pub use ati_bridge as bridge;
pub mod link;
pub mod probe;
pub use ati_bridge::yuv;
