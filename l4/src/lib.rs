//! # ati-l4 — L4 over the network (§3.3–3.4)
//!
//! L4 is advisory, deadline-bounded and never touches a sensor. This crate knows payloads
//! (`ati_core::escalation::Payload`), not modalities: a modality's own model is hosted by the
//! crate that knows it (the camera's `imagenet-l4` lives in `ati-l4-models`).
//!
//! - [`escalator`]: the one [`Escalator`] trait every L4 implements — what it accepts, `ask`
//!   with a deadline, its counters.
//! - [`escalate`]: `escalate(payload, budget)`: feasibility first, a deadline from the budget,
//!   and the answer merged only within its TTL, before the deadline, for the current scene.
//! - [`answer`]: the answer, the error and the counters; [`breaker`]: the circuit breaker, on the
//!   injected clock.
//! - [`client`]: L4 over the **Open Inference Protocol** (KServe v2) over gRPC — Triton, KServe,
//!   MLServer or `ati-l4`: ServerLive / ModelReady / ModelMetadata / ModelInfer with a deadline
//!   per call.
//! - [`vlm`]: L4 through a vision-language model behind an OpenAI-compatible chat-completions
//!   endpoint (llama.cpp, vLLM, Ollama), prompted for `{label, confidence}` JSON.
//! - [`local`]: a hosted model in this process, on a nice-19 thread.
//! - [`server`]: models behind OIP's `GRPCInferenceService`, with a configurable latency and loss
//!   profile for experiments and cross-request batching.
//! - [`tensor`]: OIP tensors ↔ Rust values (raw little-endian contents, BYTES with length prefixes).
//!
//! Image models take **UINT8 `[N, H, W, 3]` RGB** (`image`) and return `label` (BYTES `[N]`),
//! `class_id` (INT64 `[N]`) and `confidence` (FP32 `[N]`).

pub mod answer;
pub mod breaker;
pub mod client;
pub mod escalate;
pub mod escalator;
pub mod local;
pub mod server;
pub mod tensor;
pub mod vlm;

pub use answer::{Answer, ClientStats, L4Error};
pub use escalator::Escalator;
