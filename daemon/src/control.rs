//! The control plane's operations, shared by the gRPC services and the REST API: describe
//! modalities, read and edit lookup tables, switch mode, consolidate, and one-off decisions.
//! Every check that names a bad field lives here, once; the adapters only translate.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use ati_core::calibration::Mode;
use ati_core::calibration::table::{LookupTable, TableEntry};
use ati_core::envelope::clamp_names;
use ati_core::escalation::Payload;
use ati_core::qv::QualityVector;
use ati_core::router::frame::{Conditions, Route};
use ati_core::{Setting, Timestamp};
use ati_runtime::episode::EpisodeLoop;
use ati_runtime::{L3Answer, PayloadKind};
use serde::{Deserialize, Serialize};

use crate::hub::{Hub, Modality};
use crate::store::{LoggedDecision, StoreError};

/// A request the control plane refuses, or a failure behind it.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// A bad argument; `field` names it as the request spells it.
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{0}")]
    Unauthenticated(String),
    #[error("{0}")]
    PermissionDenied(String),
    #[error("store: {0}")]
    Store(#[from] StoreError),
    #[error("{0}")]
    Internal(String),
}

pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ApiError {
    ApiError::Invalid { field: field.into(), reason: reason.into() }
}

#[derive(Debug, Clone, Serialize)]
pub struct SignalInfo {
    pub name: String,
    pub unit: String,
    pub min: f64,
    pub max: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct KnobInfo {
    pub name: String,
    pub unit: String,
    pub values: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct DimInfo {
    pub name: String,
    pub signals: Vec<String>,
    pub edges: Vec<Vec<f64>>,
    pub bins: u16,
}

#[derive(Debug, Clone, Serialize)]
pub struct ModalityInfo {
    pub name: String,
    pub device: String,
    pub mode: Mode,
    pub contexts: u16,
    pub arms: u16,
    pub consolidated: usize,
    pub signals: Vec<SignalInfo>,
    pub knobs: Vec<KnobInfo>,
    /// The knobs L2 moves.
    pub l2_knobs: Vec<String>,
    pub dims: Vec<DimInfo>,
    /// Each arm's offsets, in grid steps per L2 knob.
    pub arm_offsets: Vec<Vec<i8>>,
    pub strategy: String,
    pub l3: bool,
    /// The L3 model, if any.
    pub l3_model: Option<String>,
    /// The backend kind (`sim_camera`, `scenario`, `cpal`, …).
    pub backend: String,
    /// Its tick rate, Hz.
    pub rate_hz: f64,
    /// What `Decide` takes as a payload for it: none, image or audio.
    pub payload: String,
    pub frames: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ArmStatView {
    pub arm: u16,
    pub pulls: u32,
    pub mean: f64,
    /// `null` below two pulls.
    pub sd: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CellView {
    pub context: u16,
    pub bins: Vec<u16>,
    pub consolidated: bool,
    /// The table's arm, else the greedy arm so far.
    pub arm: u16,
    pub offsets: Vec<i8>,
    pub value: f64,
    pub visits: u32,
    pub consolidated_at_ns: u64,
    pub stats: Vec<ArmStatView>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TableView {
    pub modality: String,
    pub contexts: u16,
    pub arms: u16,
    pub mode: Mode,
    pub dims: Vec<String>,
    pub cells: Vec<CellView>,
}

/// One cell edit: set `arm` (with `value`, default the arm's mean), or `clear` the cell.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellEdit {
    pub context: i64,
    #[serde(default)]
    pub arm: Option<i64>,
    #[serde(default)]
    pub clear: bool,
    #[serde(default)]
    pub value: Option<f64>,
}

/// A one-off decision request.
#[derive(Debug, Clone, Default)]
pub struct DecideInput {
    pub readings: Vec<(String, f64)>,
    /// Knob name → physical value of the setting in force (and of the frame's capture).
    pub previous: Vec<(String, f64)>,
    /// An RGB frame (`Image`) or audio (`Audio`), for the QV, L3 and the router.
    pub payload: Option<Payload>,
    pub deadline_ms: f64,
    pub rtt_ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct KnobValue {
    pub name: String,
    pub value: f64,
    pub index: u16,
    pub unit: String,
}

#[derive(Debug, Clone)]
pub struct DecideOutput {
    pub at: Timestamp,
    pub context: u16,
    pub arm: u16,
    pub propensity: f64,
    pub from_table: bool,
    pub baseline: Vec<KnobValue>,
    pub setting: Vec<KnobValue>,
    /// The enforced setting, to carry as `previous` on a stream.
    pub enforced: Setting,
    pub clamped: bool,
    pub clamp_reasons: Vec<String>,
    pub violations: Vec<String>,
    pub qv: Option<QualityVector>,
    pub l3: Option<L3Answer>,
    /// Keywords (or other discrete events) L3 detected in the payload.
    pub detections: Vec<L3Answer>,
    pub route: Option<(Route, Conditions)>,
}

fn mode_name(m: Mode) -> &'static str {
    match m {
        Mode::Learn => "learn",
        Mode::Infer => "infer",
    }
}

pub fn parse_mode(s: &str) -> Result<Mode, ApiError> {
    match s {
        "learn" => Ok(Mode::Learn),
        "infer" => Ok(Mode::Infer),
        _ => Err(invalid("mode", format!("`{}`: expected learn or infer", quoted(s)))),
    }
}

/// A client's string as an error message repeats it: at most 64 characters, so that a huge name
/// does not make a huge status (gRPC carries it in a header; clients cap headers at 8–16 KiB).
pub fn quoted(s: &str) -> String {
    const MAX: usize = 64;
    match s.char_indices().nth(MAX) {
        None => s.to_string(),
        Some((cut, _)) => format!("{}… ({} bytes)", &s[..cut], s.len()),
    }
}

impl Hub {
    /// The modality called `name`, or INVALID_ARGUMENT naming `modality`.
    pub fn modality(&self, name: &str) -> Result<(usize, &Arc<Modality>), ApiError> {
        self.find(name).ok_or_else(|| {
            let known: Vec<&str> = self.modalities().iter().map(|m| m.name.as_str()).collect();
            invalid("modality", format!("no modality `{}` (have: {})", quoted(name), known.join(", ")))
        })
    }

    pub fn info(&self, m: &Modality) -> ModalityInfo {
        let rt = m.episode_loop();
        let env = rt.reflex.envelope();
        let l2 = &rt.l2;
        let signal_name = |i: usize| env.signals().get(i).map(|s| s.name.clone()).unwrap_or_default();
        ModalityInfo {
            name: m.name.clone(),
            device: env.device().to_string(),
            mode: l2.bandit.mode(),
            contexts: l2.bandit.contexts(),
            arms: l2.bandit.arms(),
            consolidated: l2.bandit.table().consolidated(),
            signals: env
                .signals()
                .iter()
                .map(|s| SignalInfo { name: s.name.clone(), unit: s.unit.to_string(), min: s.min, max: s.max })
                .collect(),
            knobs: env
                .knobs()
                .iter()
                .map(|k| KnobInfo { name: k.name.clone(), unit: k.unit.to_string(), values: k.grid.values().to_vec() })
                .collect(),
            l2_knobs: l2.arms.knob_names().to_vec(),
            dims: l2
                .contexts
                .dims()
                .iter()
                .map(|d| DimInfo {
                    name: d.name.clone(),
                    signals: d.signals().iter().map(|&i| signal_name(i)).collect(),
                    edges: d.edges().to_vec(),
                    bins: d.bins(),
                })
                .collect(),
            arm_offsets: (0..l2.bandit.arms()).map(|a| l2.arms.offsets(a).to_vec()).collect(),
            strategy: format!("{:?}", l2.bandit.strategy()),
            l3: m.has_l3(),
            l3_model: m.runtime.caps.l3.clone(),
            backend: m.runtime.caps.kind.to_string(),
            rate_hz: 1.0 / m.runtime.caps.period.as_secs_f64().max(1e-9),
            payload: m.payload().name().to_string(),
            frames: m.counters.frames.load(Ordering::Relaxed),
        }
    }

    pub fn table(&self, m: &Modality) -> TableView {
        table_view(&m.name, &m.episode_loop())
    }

    /// Applies cell edits (all or none), persists the table, returns it.
    pub async fn edit_cells(&self, m: &Modality, edits: &[CellEdit]) -> Result<TableView, ApiError> {
        if edits.is_empty() {
            return Err(invalid("cells", "no cell edits given"));
        }
        let now = self.clock().now();
        {
            let mut rt = m.episode_loop();
            let b = &rt.l2.bandit;
            let (contexts, arms) = (b.contexts(), b.arms());
            let mut t = b.table().clone();
            for (i, e) in edits.iter().enumerate() {
                let c = u16::try_from(e.context).ok().filter(|c| *c < contexts).ok_or_else(|| {
                    invalid(format!("cells[{i}].context"), format!("{} is out of range 0..{contexts}", e.context))
                })?;
                if e.clear {
                    t.entries[usize::from(c)] = None;
                    continue;
                }
                let arm = e.arm.ok_or_else(|| invalid(format!("cells[{i}].arm"), "needed unless `clear` is set"))?;
                let arm = u16::try_from(arm)
                    .ok()
                    .filter(|a| *a < arms)
                    .ok_or_else(|| invalid(format!("cells[{i}].arm"), format!("{arm} is out of range 0..{arms}")))?;
                let st = b.stats(c)[usize::from(arm)];
                let value = e.value.unwrap_or(st.mean());
                if !value.is_finite() {
                    return Err(invalid(format!("cells[{i}].value"), format!("{value} is not finite")));
                }
                let visits = b.stats(c).iter().map(|s| s.pulls).sum();
                t.entries[usize::from(c)] = Some(TableEntry { arm, value, visits, consolidated_at: now });
            }
            rt.l2.bandit.set_table(t).map_err(|e| invalid("cells", e.to_string()))?;
        }
        self.persist_table(m).await?;
        Ok(self.table(m))
    }

    /// Clears the table and the statistics.
    pub async fn reset(&self, m: &Modality) -> Result<TableView, ApiError> {
        m.episode_loop().l2.bandit.reset();
        self.persist_table(m).await?;
        self.persist_stats(m).await?;
        Ok(self.table(m))
    }

    pub async fn set_mode(&self, m: &Modality, mode: Mode) -> Result<ModalityInfo, ApiError> {
        m.episode_loop().l2.bandit.set_mode(mode);
        self.store().set_mode(&m.name, mode).await?;
        Ok(self.info(m))
    }

    /// Runs the consolidation rule now; returns how many contexts it added.
    pub async fn consolidate(&self, m: &Modality) -> Result<(usize, TableView), ApiError> {
        let now = self.clock().now();
        let added = {
            let mut rt = m.episode_loop();
            let before = rt.l2.bandit.table().consolidated();
            rt.l2.bandit.consolidate(now).saturating_sub(before)
        };
        self.persist_table(m).await?;
        Ok((added, self.table(m)))
    }

    /// The table in `atid table export`'s JSON format.
    pub fn export(&self, m: &Modality) -> Result<String, ApiError> {
        serde_json::to_string_pretty(m.episode_loop().l2.bandit.table()).map_err(|e| ApiError::Internal(e.to_string()))
    }

    pub async fn import(&self, m: &Modality, json: &str) -> Result<TableView, ApiError> {
        let t: LookupTable =
            serde_json::from_str(json).map_err(|e| invalid("json", format!("not a lookup table: {e}")))?;
        m.episode_loop().l2.bandit.set_table(t).map_err(|e| invalid("json", e.to_string()))?;
        self.persist_table(m).await?;
        Ok(self.table(m))
    }

    pub fn feedback(&self, m: &Modality, context: i64, arm: i64, reward: f64) -> Result<(u32, f64), ApiError> {
        let mut rt = m.episode_loop();
        let b = &mut rt.l2.bandit;
        let c = u16::try_from(context)
            .ok()
            .filter(|c| *c < b.contexts())
            .ok_or_else(|| invalid("context", format!("{context} is out of range 0..{}", b.contexts())))?;
        let a = u16::try_from(arm)
            .ok()
            .filter(|a| *a < b.arms())
            .ok_or_else(|| invalid("arm", format!("{arm} is out of range 0..{}", b.arms())))?;
        if !reward.is_finite() {
            return Err(invalid("reward", format!("{reward} is not finite")));
        }
        b.update(c, a, reward).map_err(|e| invalid("reward", e.to_string()))?;
        let s = b.stats(c)[usize::from(a)];
        Ok((s.pulls, s.mean()))
    }

    async fn persist_table(&self, m: &Modality) -> Result<(), ApiError> {
        let (table, offsets) = {
            let rt = m.episode_loop();
            let l2 = &rt.l2;
            (l2.bandit.table().clone(), (0..l2.bandit.arms()).map(|a| l2.arms.offsets(a).to_vec()).collect::<Vec<_>>())
        };
        self.store().save_table(&m.name, &table, &|a| offsets.get(usize::from(a)).cloned().unwrap_or_default()).await?;
        Ok(())
    }

    async fn persist_stats(&self, m: &Modality) -> Result<(), ApiError> {
        let bandit = m.episode_loop().l2.bandit.clone();
        self.store().save_stats(&m.name, &bandit).await?;
        Ok(())
    }

    /// One decision for a client: readings → context → L2 arm → L1 baseline + offsets → L1
    /// enforcement; with a frame, also its QV, L3 on it and the router's decision. The decision
    /// is logged with its propensity.
    pub fn decide(
        &self,
        index: usize,
        m: &Modality,
        input: &DecideInput,
        previous: Option<&Setting>,
    ) -> Result<DecideOutput, ApiError> {
        let at = self.clock().now();
        if let Some(p) = &input.payload {
            check_payload(m, p)?;
        }
        let mut guard = m.episode_loop();
        let rt = &mut *guard;
        let env = rt.reflex.envelope();
        let mut values = vec![0.0; env.signals().len()];
        let mut given = vec![false; values.len()];
        for (name, v) in &input.readings {
            let i = env.signal_index(name).ok_or_else(|| {
                let known: Vec<&str> = env.signals().iter().map(|s| s.name.as_str()).collect();
                invalid(format!("readings.{}", quoted(name)), format!("no such signal (have: {})", known.join(", ")))
            })?;
            values[i] = *v;
            given[i] = true;
        }
        if let Some(i) = given.iter().position(|g| !g) {
            return Err(invalid(format!("readings.{}", env.signals()[i].name), "missing"));
        }
        let readings =
            env.readings(&values).map_err(|e| invalid(format!("readings.{}", reading_field(&e)), e.to_string()))?;
        // `previous` by physical value, snapped to each knob's grid (unnamed knobs at their defaults).
        let previous_setting = if input.previous.is_empty() {
            previous.cloned()
        } else {
            let mut v = env.values(&env.defaults());
            for (name, x) in &input.previous {
                let k = env
                    .knob_index(name)
                    .ok_or_else(|| invalid(format!("previous.{}", quoted(name)), "no such knob"))?;
                if !x.is_finite() {
                    return Err(invalid(format!("previous.{name}"), format!("{x} is not finite")));
                }
                v[k] = *x;
            }
            let idx: Vec<u16> =
                env.nearest(&v[..env.knobs().len()]).indices().iter().map(|&i| i.max(0) as u16).collect();
            Some(Setting::from_indices(&idx).unwrap_or_else(|| env.defaults()))
        };
        let d = rt.l2.decide(&rt.reflex, &readings, previous_setting.as_ref());
        let view = d.view(&rt.reflex);
        let setting = d.enforcement.setting();
        let named = |asked: bool| -> Vec<KnobValue> {
            env.knobs()
                .iter()
                .zip(view.knobs())
                .map(|(k, v)| {
                    let (index, value) = if asked { (v.asked_index, v.asked_value) } else { (v.index, v.value) };
                    KnobValue { name: k.name.clone(), value, index, unit: k.unit.to_string() }
                })
                .collect()
        };
        let (choice, context) = (d.choice, d.choice.context);
        let mut out = DecideOutput {
            at,
            context,
            arm: choice.arm,
            propensity: choice.propensity,
            from_table: choice.from_table,
            baseline: named(true),
            setting: named(false),
            enforced: setting,
            clamped: view.clamped(),
            clamp_reasons: clamp_names(view.clamp_bits()).into_iter().map(String::from).collect(),
            violations: view.violated(env).map(String::from).collect(),
            qv: None,
            l3: None,
            detections: Vec::new(),
            route: None,
        };
        let row = LoggedDecision {
            at,
            context,
            arm: choice.arm,
            propensity: choice.propensity,
            reward: None,
            setting: setting.indices().to_vec(),
            clamped: out.clamped,
        };
        // The payload was captured with the setting in force (`previous`), else the new one.
        let taken_values = env.values(previous_setting.as_ref().unwrap_or(&setting));
        drop(guard);
        m.counters.rpc_decisions.fetch_add(1, Ordering::Relaxed);
        self.decisions().from_rpc(index, row);
        if let Some(p) = &input.payload {
            let a = m
                .runtime
                .analyser()
                .ok_or_else(|| invalid("payload", format!("modality `{}` takes no payload", m.name)))?;
            let obs = a.analyse(p, &taken_values).map_err(|e| match e {
                ati_runtime::BackendError::Payload(r) => invalid("payload", r),
                other => ApiError::Internal(other.to_string()),
            })?;
            if let (Some(qv), Some(l3)) = (&obs.qv, &obs.l3) {
                out.route = Some(self.route_frame(at, qv, f64::from(l3.confidence), input.deadline_ms, input.rtt_ms));
            }
            out.qv = obs.qv;
            out.l3 = obs.l3;
            out.detections = obs.detections;
        }
        Ok(out)
    }

    /// §3.4's router on one frame with the daemon's escalation settings (request values override).
    pub fn route_frame(
        &self,
        now: Timestamp,
        qv: &QualityVector,
        confidence: f64,
        deadline_ms: f64,
        rtt_ms: f64,
    ) -> (Route, Conditions) {
        self.router().route(now, qv, confidence, deadline_ms, rtt_ms)
    }
}

/// An RGB frame's size (`field` names it as the request does): 1..=8192 pixels a side, w×h×3 bytes.
pub fn check_image(field: &str, width: u32, height: u32, bytes: usize) -> Result<(), ApiError> {
    let (w, h) = (width as usize, height as usize);
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        return Err(invalid(field, format!("{w}×{h}: width and height must be 1..=8192")));
    }
    if bytes != w * h * 3 {
        return Err(invalid(format!("{field}.rgb8"), format!("{bytes} bytes, expected {w}×{h}×3 = {}", w * h * 3)));
    }
    Ok(())
}

/// Longest audio a `Decide` may carry, samples (10 s at 16 kHz).
const MAX_AUDIO_SAMPLES: usize = 160_000;

/// A payload's shape, size and kind against what the modality takes.
fn check_payload(m: &Modality, p: &Payload) -> Result<(), ApiError> {
    let want = m.payload();
    let got = PayloadKind::of(p);
    if want == PayloadKind::None {
        return Err(invalid("payload", format!("modality `{}` takes no payload", m.name)));
    }
    if got != want {
        return Err(invalid(
            "payload",
            format!("modality `{}` takes {} payloads, got {}", m.name, want.name(), got.name()),
        ));
    }
    match p {
        Payload::Image { width, height, data, .. } => check_image("frame", *width, *height, data.len())?,
        Payload::Audio { samples, .. } => {
            if samples.len() > MAX_AUDIO_SAMPLES {
                return Err(invalid(
                    "audio.samples",
                    format!("{} samples: at most {MAX_AUDIO_SAMPLES} (10 s at 16 kHz)", samples.len()),
                ));
            }
        }
        Payload::Tensor { .. } => {}
    }
    p.validate().map_err(|r| invalid("payload", r))
}

fn reading_field(e: &ati_core::ReadingError) -> &str {
    use ati_core::ReadingError as E;
    match e {
        E::UnknownSignal(s) | E::NotFinite { signal: s, .. } | E::OutOfRange { signal: s, .. } | E::Missing(s) => s,
        E::WrongCount { .. } => "",
    }
}

fn table_view(name: &str, rt: &EpisodeLoop) -> TableView {
    let l2 = &rt.l2;
    let b = &l2.bandit;
    let cells = (0..b.contexts())
        .map(|c| {
            let st = b.stats(c);
            let entry = b.table().get(c);
            let greedy = b.greedy(c);
            let arm = entry.map_or(greedy, |e| e.arm);
            CellView {
                context: c,
                bins: l2.contexts.decompose(c),
                consolidated: entry.is_some(),
                arm,
                offsets: l2.arms.offsets(arm).to_vec(),
                value: entry.map_or(st[usize::from(arm)].mean(), |e| e.value),
                visits: entry.map_or_else(|| st.iter().map(|s| s.pulls).sum(), |e| e.visits),
                consolidated_at_ns: entry.map_or(0, |e| e.consolidated_at.0),
                stats: st
                    .iter()
                    .enumerate()
                    .map(|(a, s)| ArmStatView {
                        arm: a as u16,
                        pulls: s.pulls,
                        mean: s.mean(),
                        sd: Some(s.sd()).filter(|v| v.is_finite()),
                    })
                    .collect(),
            }
        })
        .collect();
    TableView {
        modality: name.to_string(),
        contexts: b.contexts(),
        arms: b.arms(),
        mode: b.mode(),
        dims: l2.contexts.dims().iter().map(|d| d.name.clone()).collect(),
        cells,
    }
}

/// The mode's wire name.
pub fn mode_str(m: Mode) -> &'static str {
    mode_name(m)
}

#[cfg(test)]
mod tests {
    use super::quoted;

    #[test]
    fn a_long_client_string_is_cut_in_messages() {
        assert_eq!(quoted("camera"), "camera");
        let long = "é".repeat(40_000);
        let q = quoted(&long);
        assert_eq!(q, format!("{}… (80000 bytes)", "é".repeat(64)));
    }
}
