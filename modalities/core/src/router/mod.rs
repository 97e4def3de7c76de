//! The router (FPN): when local inference is enough and when to escalate to L4. Plain functions
//! over plain data: [`frame`] is §3.4's per-frame rule (the camera's lap rule, §4.4, is
//! `ati_camera::lap`).

pub mod frame;
