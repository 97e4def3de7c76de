//! What an L4 says, and why it said nothing: the answer, the error, and the counters every
//! [`Escalator`](crate::Escalator) keeps.

use std::time::Duration;

use crate::tensor::TensorError;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum L4Error {
    #[error("L4 endpoint `{0}`: {1}")]
    Endpoint(String, String),
    #[error("L4 is backing off after {failures} failures ({remaining_ms} ms left)")]
    CircuitOpen { failures: u32, remaining_ms: u64 },
    #[error("L4 deadline of {0} ms exceeded")]
    Deadline(u64),
    #[error("L4 unreachable: {0}")]
    Unavailable(String),
    #[error("L4 refused: {0}")]
    Refused(String),
    #[error("L4 answer malformed")]
    Malformed(#[from] TensorError),
}

/// One classification answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    pub label: String,
    pub class_id: Option<i64>,
    pub confidence: f32,
    /// Round trip as measured by the caller's wall clock (a measurement, not a decision input).
    pub latency: Duration,
}

/// Counters a caller can export.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct ClientStats {
    pub calls: u64,
    pub answers: u64,
    pub timeouts: u64,
    pub unavailable: u64,
    pub malformed: u64,
    pub refused: u64,
    pub short_circuited: u64,
}

impl ClientStats {
    /// Counts a finished call by its outcome.
    pub fn count<T>(&mut self, r: &Result<T, L4Error>) {
        match r {
            Ok(_) => self.answers += 1,
            Err(L4Error::Deadline(_)) => self.timeouts += 1,
            Err(L4Error::Malformed(_)) => self.malformed += 1,
            Err(L4Error::Refused(_) | L4Error::Endpoint(..)) => self.refused += 1,
            Err(L4Error::CircuitOpen { .. }) => self.short_circuited += 1,
            Err(L4Error::Unavailable(_)) => self.unavailable += 1,
        }
    }
}
