//! The emulated phone: its identity, the sandbox that stands for its `/data/local/tmp`, and the
//! agent's world it can start.

use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use crate::agent::World;

/// The folder a shell user may write to on a phone; the sandbox stands for it.
pub const DEVICE_TMP: &str = "/data/local/tmp";

/// What the emulated phone is: its identity, its sandbox and the agent it can start.
pub struct Phone {
    pub model: String,
    pub sandbox: PathBuf,
    pub world: Arc<World>,
}

impl Phone {
    pub fn new(model: impl Into<String>, sandbox: PathBuf, world: Arc<World>) -> Self {
        Self { model: model.into(), sandbox, world }
    }

    pub(crate) fn banner(&self) -> Vec<u8> {
        let model = self.model.replace([' ', ';', '='], "_");
        format!(
            "device::ro.product.name=ati_phone_sim;ro.product.model={model};ro.product.device=ati_phone_sim;\
            features=shell_v2,cmd"
        )
        .into_bytes()
    }

    /// The sandbox path of a device path under /data/local/tmp (`None`: outside it, or `..`).
    pub fn map(&self, device_path: &str) -> Option<PathBuf> {
        let rest = device_path.strip_prefix(DEVICE_TMP)?;
        let rest = Path::new(rest.trim_start_matches('/'));
        if rest.components().any(|c| !matches!(c, Component::Normal(_))) {
            return None;
        }
        Some(self.sandbox.join(rest))
    }
}
