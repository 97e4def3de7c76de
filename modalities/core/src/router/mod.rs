//! The router (FPN): when local inference is enough and when to escalate to L4. Plain functions
//! over plain data: [`frame`] is §3.4's per-frame rule, [`lap`] is the prototype's lap rule (§4.4).

pub mod frame;
pub mod lap;
