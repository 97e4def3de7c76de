//! The consolidated lookup table: context → action, what L2 runs on in infer mode.

use serde::{Deserialize, Serialize};

use crate::clock::Timestamp;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TableEntry {
    pub arm: u16,
    /// Estimated reward of `arm` in this context when consolidated.
    pub value: f64,
    /// Pulls of the context when consolidated.
    pub visits: u32,
    pub consolidated_at: Timestamp,
}

/// One optional entry per context.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LookupTable {
    pub contexts: u16,
    pub arms: u16,
    pub entries: Vec<Option<TableEntry>>,
}

/// A table whose shape does not match its bandit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("table has {got} contexts, expected {expected}")]
    Contexts { expected: u16, got: usize },
    #[error("context {context}: arm {arm} is out of range (0..{arms})")]
    Arm { context: usize, arm: u16, arms: u16 },
    #[error("context {context}: value {value} is not finite")]
    Value { context: usize, value: f64 },
}

impl LookupTable {
    pub fn empty(contexts: u16, arms: u16) -> Self {
        Self { contexts, arms, entries: vec![None; usize::from(contexts)] }
    }
    #[inline]
    pub fn get(&self, context: u16) -> Option<&TableEntry> {
        self.entries.get(usize::from(context)).and_then(Option::as_ref)
    }
    pub fn consolidated(&self) -> usize {
        self.entries.iter().filter(|e| e.is_some()).count()
    }
    /// Checks the shape against a bandit of `contexts` × `arms`.
    pub fn validate(&self, contexts: u16, arms: u16) -> Result<(), TableError> {
        if self.entries.len() != usize::from(contexts) {
            return Err(TableError::Contexts { expected: contexts, got: self.entries.len() });
        }
        for (c, e) in self.entries.iter().enumerate() {
            if let Some(e) = e {
                if e.arm >= arms {
                    return Err(TableError::Arm { context: c, arm: e.arm, arms });
                }
                if !e.value.is_finite() {
                    return Err(TableError::Value { context: c, value: e.value });
                }
            }
        }
        Ok(())
    }
}
