//! # ati-l4 — L4 over the network (§3.3–3.4)
//!
//! L4 speaks the **Open Inference Protocol** (KServe v2) over gRPC, so ATI escalates to Triton,
//! KServe or MLServer as well as to the reference server shipped here.
//!
//! - [`tensor`]: OIP tensors ↔ Rust values (raw little-endian contents, BYTES with length prefixes).
//! - [`client`]: the daemon's L4 client — ServerLive / ModelReady / ModelMetadata / ModelInfer with a
//!   deadline per call, and a circuit breaker that fails fast while a server is down.
//! - [`escalate`]: `escalate(payload, budget)`: feasibility first, a deadline from the budget,
//!   and the answer merged only within its TTL, before the deadline, for the current scene.
//! - [`server`]: `ati-l4`'s service: models behind `GRPCInferenceService`, with a configurable
//!   latency and loss profile for experiments; [`server::ImagenetL4`] hosts the higher-capacity
//!   classifier (EfficientNet-Lite0 with test-time augmentation) as `imagenet-l4`.
//! - [`vlm`]: L4 through a vision-language model behind an OpenAI-compatible chat-completions
//!   endpoint (llama.cpp, vLLM, Ollama), prompted for `{label, confidence}` JSON.
//!
//! Model `imagenet-l4` takes **UINT8 `[N, H, W, 3]` RGB** (`image`) and returns `label` (BYTES
//! `[N]`), `class_id` (INT64 `[N]`) and `confidence` (FP32 `[N]`).

pub mod client;
pub mod escalate;
pub mod server;
pub mod tensor;
pub mod vlm;
