//! # ati-phone-sim — a phone that is not here, speaking the real protocols
//!
//! Two parts, usable together or apart:
//! - [`device`]: an adb *device*. The real adb server reaches it with `adb connect HOST:PORT`; it
//!   answers CNXN (no AUTH) and serves `shell`/`shell,v2` (a few commands, among them an
//!   `app_process` that starts the simulated agent from a pushed jar), `sync:` (STAT, SEND, DATA,
//!   DONE) into a sandbox folder that stands for `/data/local/tmp`, and `localabstract:NAME`,
//!   relayed to the abstract unix socket NAME on this machine.
//! - [`phone`]: the emulated phone (identity, sandbox, the agent's world); [`wire`]: adb's packets
//!   and streams.
//! - [`agent`]: the camera agent's half of the bridge, on the camera simulator: frames rendered with
//!   the commanded exposure and ISO, applied a pipeline depth later, with the phone's sensor
//!   samples from the simulator's track. It listens on an abstract unix socket (as the real agent
//!   does on the phone) or on TCP.
//! - [`faults`]: what a phone's agent does wrong in the field (stalls, cut-off and oversized
//!   frames, death), injected on command while a host is attached.

pub mod agent;
pub mod device;
pub mod faults;
pub mod phone;
mod shell;
pub mod wire;
