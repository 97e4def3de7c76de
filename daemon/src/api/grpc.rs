//! The gRPC adapters (tonic): ati.v1 Decision, Policy and Telemetry over [`Hub`]'s operations,
//! plus `grpc.health.v1` and server reflection. Errors map to status codes here, once.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use ati_core::Setting;
use ati_core::calibration::Mode as CoreMode;
use ati_core::router::frame::{Conditions, Route as CoreRoute};
use ati_proto::v1 as pb;
use ati_proto::v1::decision_server::{Decision, DecisionServer};
use ati_proto::v1::policy_server::{Policy, PolicyServer};
use ati_proto::v1::telemetry_server::{Telemetry, TelemetryServer};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use crate::control::{self, ApiError, CellEdit, DecideInput, DecideOutput, KnobValue, ModalityInfo, TableView};
use crate::event::Event;
use crate::hub::Hub;
use ati_runtime::L3Answer;

impl From<ApiError> for Status {
    fn from(e: ApiError) -> Status {
        match e {
            ApiError::Invalid { .. } => Status::invalid_argument(e.to_string()),
            ApiError::Unauthenticated(m) => Status::unauthenticated(m),
            ApiError::PermissionDenied(m) => Status::permission_denied(m),
            ApiError::Store(_) | ApiError::Internal(_) => Status::internal(e.to_string()),
        }
    }
}

fn bearer<T>(r: &Request<T>) -> Option<&str> {
    r.metadata().get("authorization").and_then(|v| v.to_str().ok())
}

#[derive(Clone)]
pub struct Services {
    hub: Arc<Hub>,
    auth: Arc<super::auth::Auth>,
}

impl Services {
    pub fn new(hub: Arc<Hub>, auth: Arc<super::auth::Auth>) -> Self {
        Self { hub, auth }
    }

    fn read<T>(&self, r: &Request<T>) -> Result<(), Status> {
        Ok(self.auth.read(bearer(r))?)
    }

    fn mutation<T>(&self, r: &Request<T>) -> Result<(), Status> {
        Ok(self.auth.mutation(bearer(r))?)
    }
}

/// The tonic router with every service, size limits applied, and gRPC health's reporter (the
/// modalities' services `ati.{modality}` are set by [`crate::health::watch`]).
pub fn router(
    s: Services,
    max_bytes: usize,
) -> Result<(tonic::service::Routes, tonic_health::server::HealthReporter), Box<dyn std::error::Error + Send + Sync>> {
    let (health, health_svc) = tonic_health::server::health_reporter();
    let reporter = health.clone();
    // Reported SERVING from the start: the loops are running before the listener opens.
    tokio::spawn(async move {
        health.set_serving::<DecisionServer<Services>>().await;
        health.set_serving::<PolicyServer<Services>>().await;
        health.set_serving::<TelemetryServer<Services>>().await;
        health.set_serving::<ati_proto::v1::escalation_server::EscalationServer<Services>>().await;
    });
    // Both reflection versions: grpcurl speaks v1, grpcio-reflection's client v1alpha.
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let (reflection_v1, reflection_v1alpha) = (reflection().build_v1()?, reflection().build_v1alpha()?);
    let mut routes = tonic::service::Routes::new(health_svc);
    routes = routes
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(DecisionServer::new(s.clone()).max_decoding_message_size(max_bytes))
        .add_service(PolicyServer::new(s.clone()).max_decoding_message_size(max_bytes))
        .add_service(TelemetryServer::new(s.clone()).max_decoding_message_size(max_bytes))
        .add_service(ati_proto::v1::escalation_server::EscalationServer::new(s).max_decoding_message_size(max_bytes));
    Ok((routes, reporter))
}

fn knobs(v: &[KnobValue]) -> Option<pb::Setting> {
    Some(pb::Setting {
        knobs: v
            .iter()
            .map(|k| pb::Knob { name: k.name.clone(), value: k.value, index: u32::from(k.index), unit: k.unit.clone() })
            .collect(),
    })
}

fn qv(q: &ati_core::qv::QualityVector) -> pb::QualityVector {
    pb::QualityVector { metrics: q.iter().map(|(m, v)| (m.name().to_string(), v)).collect() }
}

fn l3(a: &L3Answer) -> pb::Inference {
    pb::Inference {
        label: a.label.clone(),
        class_id: a.class as u32,
        confidence: a.confidence,
        uncertainty: 1.0 - a.confidence,
        latency_ms: a.latency.as_secs_f64() * 1e3,
    }
}

fn route(r: &(CoreRoute, Conditions)) -> pb::RouteDecision {
    let (route, c) = r;
    pb::RouteDecision {
        route: match route {
            CoreRoute::Local => pb::Route::Local,
            CoreRoute::Escalate => pb::Route::Escalate,
            CoreRoute::Resample => pb::Route::Resample,
        } as i32,
        uncertain: c.uncertain,
        quality_ok: c.quality_ok,
        deadline_ok: c.deadline_ok,
        benefit_ok: c.benefit_ok,
    }
}

fn mode(m: CoreMode) -> i32 {
    match m {
        CoreMode::Learn => pb::Mode::Learn as i32,
        CoreMode::Infer => pb::Mode::Infer as i32,
    }
}

/// A `DecideRequest` as the control plane takes it (the payload checked for shape here, the rest
/// in [`Hub::decide`]).
pub fn decide_input(r: &pb::DecideRequest) -> Result<DecideInput, ApiError> {
    use ati_core::escalation::Payload;
    let mut readings: Vec<(String, f64)> = r.readings.iter().map(|(k, v)| (k.clone(), *v)).collect();
    readings.sort_by(|a, b| a.0.cmp(&b.0));
    let payload = match (&r.frame, &r.audio) {
        (Some(_), Some(_)) => return Err(crate::control::invalid("payload", "give a frame or audio, not both")),
        (Some(f), None) => Some(Payload::Image { width: f.width, height: f.height, channels: 3, data: f.rgb8.clone() }),
        (None, Some(a)) => {
            if a.pcm_s16le.len() % 2 != 0 {
                return Err(crate::control::invalid(
                    "audio.pcm_s16le",
                    format!("{} bytes: 16-bit samples need an even count", a.pcm_s16le.len()),
                ));
            }
            let samples = a.pcm_s16le.chunks_exact(2).map(|b| i16::from_le_bytes([b[0], b[1]])).collect();
            Some(Payload::Audio { sample_rate: a.sample_rate, samples })
        }
        (None, None) => None,
    };
    Ok(DecideInput {
        readings,
        previous: r
            .previous
            .as_ref()
            .map(|s| s.knobs.iter().map(|k| (k.name.clone(), k.value)).collect())
            .unwrap_or_default(),
        payload,
        deadline_ms: r.deadline_ms,
        rtt_ms: r.rtt_ms,
    })
}

/// A `PutTableRequest`'s cells as the control plane takes them (checked in [`Hub::edit_cells`]).
pub fn cell_edits(r: &pb::PutTableRequest) -> Vec<CellEdit> {
    r.cells
        .iter()
        .map(|c| CellEdit {
            context: i64::from(c.context),
            arm: (!c.clear).then_some(i64::from(c.arm)),
            clear: c.clear,
            value: c.value,
        })
        .collect()
}

fn decide_response(modality: &str, o: &DecideOutput) -> pb::DecideResponse {
    pb::DecideResponse {
        modality: modality.to_string(),
        at_ns: o.at.0 as i64,
        context: u32::from(o.context),
        arm: u32::from(o.arm),
        propensity: o.propensity,
        from_table: o.from_table,
        baseline: knobs(&o.baseline),
        setting: knobs(&o.setting),
        clamped: o.clamped,
        clamp_reasons: o.clamp_reasons.clone(),
        violations: o.violations.clone(),
        qv: o.qv.as_ref().map(qv),
        l3: o.l3.as_ref().map(l3),
        route: o.route.as_ref().map(route),
        detections: o.detections.iter().map(l3).collect(),
    }
}

fn info(i: &ModalityInfo) -> pb::ModalityInfo {
    pb::ModalityInfo {
        name: i.name.clone(),
        device: i.device.clone(),
        mode: mode(i.mode),
        contexts: u32::from(i.contexts),
        arms: u32::from(i.arms),
        consolidated: i.consolidated as u32,
        signals: i.signals.iter().map(|s| s.name.clone()).collect(),
        knobs: i.l2_knobs.clone(),
        dims: i
            .dims
            .iter()
            .map(|d| pb::ContextDim {
                name: d.name.clone(),
                signals: d.signals.clone(),
                edges: d.edges.iter().flatten().copied().collect(),
            })
            .collect(),
        arm_list: i
            .arm_offsets
            .iter()
            .enumerate()
            .map(|(a, o)| pb::Arm { id: a as u32, offsets: o.iter().map(|&x| i32::from(x)).collect() })
            .collect(),
        strategy: i.strategy.clone(),
        l3: i.l3,
        frames: i.frames,
        backend: i.backend.clone(),
        rate_hz: i.rate_hz,
        payload: i.payload.clone(),
        l3_model: i.l3_model.clone().unwrap_or_default(),
    }
}

fn table(t: &TableView) -> pb::Table {
    pb::Table {
        modality: t.modality.clone(),
        contexts: u32::from(t.contexts),
        arms: u32::from(t.arms),
        mode: mode(t.mode),
        cells: t
            .cells
            .iter()
            .map(|c| pb::Cell {
                context: u32::from(c.context),
                bins: c.bins.iter().map(|&b| u32::from(b)).collect(),
                consolidated: c.consolidated,
                arm: u32::from(c.arm),
                offsets: c.offsets.iter().map(|&o| i32::from(o)).collect(),
                value: c.value,
                visits: c.visits,
                consolidated_at_ns: c.consolidated_at_ns as i64,
                stats: c
                    .stats
                    .iter()
                    .map(|s| pb::ArmStat {
                        arm: u32::from(s.arm),
                        pulls: s.pulls,
                        mean: s.mean,
                        sd: s.sd.unwrap_or(f64::NAN),
                    })
                    .collect(),
            })
            .collect(),
    }
}

pub fn event(modality: &str, names: &[String], signals: &[String], e: &Event) -> pb::TelemetryEvent {
    pb::TelemetryEvent {
        modality: modality.to_string(),
        at_ns: e.at.0 as i64,
        frame: e.frame,
        setting: Some(pb::Setting {
            knobs: e
                .view
                .knobs()
                .iter()
                .zip(names)
                .map(|(k, n)| pb::Knob {
                    name: n.clone(),
                    value: k.value,
                    index: u32::from(k.index),
                    unit: String::new(),
                })
                .collect(),
        }),
        clamped: e.view.clamped(),
        context: u32::from(e.context),
        arm: u32::from(e.arm),
        qv: e.qv.as_ref().map(qv),
        l3: e.l3.as_ref().map(l3),
        route: e.route.as_ref().map(route),
        detections: e.detections.iter().map(l3).collect(),
        readings: signals.iter().cloned().zip(e.readings.iter().copied()).collect(),
        l4: e.l4.as_ref().map(|a| pb::Inference {
            label: a.label.clone(),
            class_id: 0,
            confidence: a.confidence as f32,
            uncertainty: 1.0 - a.confidence as f32,
            latency_ms: a.answered_at.since(a.origin).as_secs_f64() * 1e3,
        }),
    }
}

/// One decision for an RPC: inline without a payload (microseconds); with one, QV and L3 take
/// milliseconds, so on a blocking thread rather than an async worker.
async fn decide(
    hub: &Arc<Hub>,
    i: usize,
    m: &Arc<crate::hub::Modality>,
    input: DecideInput,
    prev: Option<Setting>,
) -> Result<crate::control::DecideOutput, ApiError> {
    if input.payload.is_none() {
        return hub.decide(i, m, &input, prev.as_ref());
    }
    let (hub, m) = (hub.clone(), m.clone());
    tokio::task::spawn_blocking(move || hub.decide(i, &m, &input, prev.as_ref()))
        .await
        .map_err(|e| ApiError::Internal(format!("decision task: {e}")))?
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl Decision for Services {
    async fn decide(&self, request: Request<pb::DecideRequest>) -> Result<Response<pb::DecideResponse>, Status> {
        self.read(&request)?;
        let r = request.into_inner();
        let (i, m) = self.hub.modality(&r.modality)?;
        let out = decide(&self.hub, i, m, decide_input(&r)?, None).await?;
        Ok(Response::new(decide_response(&r.modality, &out)))
    }

    type DecideStreamStream = BoxStream<pb::DecideResponse>;

    async fn decide_stream(
        &self,
        request: Request<Streaming<pb::DecideRequest>>,
    ) -> Result<Response<Self::DecideStreamStream>, Status> {
        self.read(&request)?;
        let mut inbound = request.into_inner();
        let hub = self.hub.clone();
        let (tx, rx) = mpsc::channel(64);
        tokio::spawn(async move {
            // Per stream and modality: the last enforced setting, for slew limits.
            let mut previous: Vec<(String, Setting)> = Vec::new();
            while let Some(msg) = inbound.next().await {
                let reply = match msg {
                    Err(e) => Err(e),
                    Ok(r) => async {
                        let (i, m) = hub.modality(&r.modality)?;
                        let prev = previous.iter().find(|(n, _)| *n == m.name).map(|(_, s)| *s);
                        let out = decide(&hub, i, m, decide_input(&r)?, prev).await?;
                        match previous.iter_mut().find(|(n, _)| *n == m.name) {
                            Some(p) => p.1 = out.enforced,
                            None => previous.push((m.name.clone(), out.enforced)),
                        }
                        Ok::<_, ApiError>(decide_response(&m.name, &out))
                    }
                    .await
                    .map_err(Status::from),
                };
                if tx.send(reply).await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn feedback(&self, request: Request<pb::FeedbackRequest>) -> Result<Response<pb::FeedbackResponse>, Status> {
        self.mutation(&request)?;
        let r = request.into_inner();
        let (_, m) = self.hub.modality(&r.modality)?;
        let (pulls, mean) = self.hub.feedback(m, i64::from(r.context), i64::from(r.arm), r.reward)?;
        Ok(Response::new(pb::FeedbackResponse { pulls, mean }))
    }
}

#[tonic::async_trait]
impl Policy for Services {
    async fn list_modalities(
        &self,
        request: Request<pb::ListModalitiesRequest>,
    ) -> Result<Response<pb::ListModalitiesResponse>, Status> {
        self.read(&request)?;
        let modalities = self.hub.modalities().iter().map(|m| info(&self.hub.info(m))).collect();
        Ok(Response::new(pb::ListModalitiesResponse { modalities }))
    }

    async fn get_table(&self, request: Request<pb::TableRequest>) -> Result<Response<pb::Table>, Status> {
        self.read(&request)?;
        let (_, m) = self.hub.modality(&request.get_ref().modality)?;
        Ok(Response::new(table(&self.hub.table(m))))
    }

    async fn put_table(&self, request: Request<pb::PutTableRequest>) -> Result<Response<pb::Table>, Status> {
        self.mutation(&request)?;
        let r = request.into_inner();
        let (_, m) = self.hub.modality(&r.modality)?;
        Ok(Response::new(table(&self.hub.edit_cells(m, &cell_edits(&r)).await?)))
    }

    async fn reset_table(&self, request: Request<pb::TableRequest>) -> Result<Response<pb::Table>, Status> {
        self.mutation(&request)?;
        let (_, m) = self.hub.modality(&request.get_ref().modality)?;
        Ok(Response::new(table(&self.hub.reset(m).await?)))
    }

    async fn set_mode(&self, request: Request<pb::SetModeRequest>) -> Result<Response<pb::ModalityInfo>, Status> {
        self.mutation(&request)?;
        let r = request.into_inner();
        let (_, m) = self.hub.modality(&r.modality)?;
        let mode = match pb::Mode::try_from(r.mode) {
            Ok(pb::Mode::Learn) => CoreMode::Learn,
            Ok(pb::Mode::Infer) => CoreMode::Infer,
            _ => return Err(control::invalid("mode", format!("{}: expected MODE_LEARN or MODE_INFER", r.mode)).into()),
        };
        Ok(Response::new(info(&self.hub.set_mode(m, mode).await?)))
    }

    async fn consolidate(
        &self,
        request: Request<pb::TableRequest>,
    ) -> Result<Response<pb::ConsolidateResponse>, Status> {
        self.mutation(&request)?;
        let (_, m) = self.hub.modality(&request.get_ref().modality)?;
        let (added, t) = self.hub.consolidate(m).await?;
        Ok(Response::new(pb::ConsolidateResponse { newly_consolidated: added as u32, table: Some(table(&t)) }))
    }

    async fn export_table(&self, request: Request<pb::TableRequest>) -> Result<Response<pb::TableJson>, Status> {
        self.read(&request)?;
        let (_, m) = self.hub.modality(&request.get_ref().modality)?;
        Ok(Response::new(pb::TableJson { json: self.hub.export(m)? }))
    }

    async fn import_table(&self, request: Request<pb::ImportTableRequest>) -> Result<Response<pb::Table>, Status> {
        self.mutation(&request)?;
        let r = request.into_inner();
        let (_, m) = self.hub.modality(&r.modality)?;
        Ok(Response::new(table(&self.hub.import(m, &r.json).await?)))
    }
}

#[tonic::async_trait]
impl Telemetry for Services {
    type SubscribeStream = BoxStream<pb::TelemetryEvent>;

    async fn subscribe(
        &self,
        request: Request<pb::SubscribeRequest>,
    ) -> Result<Response<Self::SubscribeStream>, Status> {
        self.read(&request)?;
        let r = request.into_inner();
        if !(r.max_hz.is_finite() && r.max_hz >= 0.0) {
            return Err(control::invalid("max_hz", format!("{} must be finite and >= 0", r.max_hz)).into());
        }
        let mut chosen = Vec::new();
        for name in &r.modalities {
            chosen.push(self.hub.modality(name)?.1.clone());
        }
        if chosen.is_empty() {
            chosen = self.hub.modalities().to_vec();
        }
        let (tx, rx) = mpsc::channel(256);
        let min_gap_ns = if r.max_hz > 0.0 { (1e9 / r.max_hz) as u64 } else { 0 };
        for m in chosen {
            let mut sub = m.subscribe();
            let tx = tx.clone();
            let hub = self.hub.clone();
            let (names, signals) = {
                let rt = m.episode_loop();
                let env = rt.reflex.envelope();
                (
                    env.knobs().iter().map(|k| k.name.clone()).collect::<Vec<_>>(),
                    env.signals().iter().map(|s| s.name.clone()).collect::<Vec<_>>(),
                )
            };
            let only_qv = r.only_with_qv;
            tokio::spawn(async move {
                let mut last: Option<u64> = None;
                loop {
                    let e = match sub.recv().await {
                        Ok(e) => e,
                        Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                            hub.servers().telemetry_dropped.fetch_add(n, Ordering::Relaxed);
                            continue;
                        }
                        Err(tokio::sync::broadcast::error::RecvError::Closed) => break,
                    };
                    if only_qv && e.qv.is_none() {
                        continue;
                    }
                    if last.is_some_and(|t| e.at.0.saturating_sub(t) < min_gap_ns) {
                        continue;
                    }
                    last = Some(e.at.0);
                    match tx.try_send(Ok(event(&m.name, &names, &signals, &e))) {
                        Ok(()) => {}
                        Err(mpsc::error::TrySendError::Full(_)) => {
                            hub.servers().telemetry_dropped.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(mpsc::error::TrySendError::Closed(_)) => break,
                    }
                }
            });
        }
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

#[tonic::async_trait]
impl ati_proto::v1::escalation_server::Escalation for Services {
    async fn escalate(&self, request: Request<pb::EscalateRequest>) -> Result<Response<pb::EscalateResponse>, Status> {
        use ati_core::escalation::{Budget, Dropped, EscalationRequest, Payload};
        use ati_l4::client::L4Error;
        use ati_l4::escalate::{NoAdvice, escalate};
        self.read(&request)?;
        let r = request.into_inner();
        let img = r.image.ok_or_else(|| Status::from(control::invalid("image", "required")))?;
        control::check_image("image", img.width, img.height, img.rgb8.len())?;
        for (k, v) in [("deadline_ms", r.deadline_ms), ("ttl_ms", r.ttl_ms), ("rtt_ms", r.rtt_ms)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(control::invalid(k, format!("{v} must be finite and >= 0")).into());
            }
        }
        let reply = |no: pb::NoAdvice, reason: String| pb::EscalateResponse {
            no_advice: no as i32,
            reason,
            origin_ns: r.origin_ns,
            ..Default::default()
        };
        let Some(l4) = self.hub.l4().cloned() else {
            return Ok(Response::new(reply(pb::NoAdvice::NoL4, "the daemon has no L4 ([escalation] l4)".into())));
        };
        let e = self.hub.escalation();
        let now = self.hub.clock().now();
        let origin = if r.origin_ns > 0 { ati_core::Timestamp(r.origin_ns as u64) } else { now };
        let ms = |v: f64, default: f64| Duration::from_secs_f64(if v > 0.0 { v } else { default } / 1e3);
        let req = EscalationRequest {
            id: origin.0,
            origin,
            scene: r.scene,
            payload: Payload::Image { width: img.width, height: img.height, channels: 3, data: img.rgb8 },
            budget: Budget { deadline: origin.after(ms(r.deadline_ms, e.deadline_ms)), max_bytes: 0 },
            ttl: ms(r.ttl_ms, e.ttl_ms),
        };
        let scene = r.scene;
        let out = escalate(
            l4.as_ref(),
            self.hub.clock().as_ref(),
            &req,
            ms(r.rtt_ms, e.rtt_ms),
            ms(0.0, e.l4_inference_ms),
            || scene,
        )
        .await;
        Ok(Response::new(match out {
            Ok(a) => pb::EscalateResponse {
                advised: true,
                label: a.label,
                confidence: a.confidence as f32,
                origin_ns: a.origin.0 as i64,
                answered_ns: a.answered_at.0 as i64,
                no_advice: pb::NoAdvice::Unspecified as i32,
                reason: String::new(),
            },
            Err(NoAdvice::Infeasible) => reply(pb::NoAdvice::Infeasible, NoAdvice::Infeasible.to_string()),
            Err(NoAdvice::Dropped(d @ (Dropped::Late { .. } | Dropped::PastDeadline))) => {
                reply(pb::NoAdvice::Late, d.to_string())
            }
            Err(NoAdvice::L4(x @ (L4Error::Unavailable(_) | L4Error::Deadline(_) | L4Error::CircuitOpen { .. }))) => {
                reply(pb::NoAdvice::L4Down, x.to_string())
            }
            Err(x) => reply(pb::NoAdvice::L4Error, x.to_string()),
        }))
    }

    async fn route(&self, request: Request<pb::RouteRequest>) -> Result<Response<pb::RouteDecision>, Status> {
        self.read(&request)?;
        let r = request.into_inner();
        if !(r.uncertainty.is_finite() && (0.0..=1.0).contains(&r.uncertainty)) {
            return Err(control::invalid("uncertainty", format!("{} must be in [0, 1]", r.uncertainty)).into());
        }
        let mut qv = ati_core::qv::QualityVector::new();
        for (k, v) in r.qv.map(|q| q.metrics).unwrap_or_default() {
            let m = ati_core::Metric::from_name(&k).ok_or_else(|| {
                Status::from(control::invalid(format!("qv.{}", control::quoted(&k)), "unknown metric"))
            })?;
            if !v.is_finite() {
                return Err(control::invalid(format!("qv.{k}"), format!("{v} is not finite")).into());
            }
            qv.set(m, v);
        }
        let now = self.hub.clock().now();
        Ok(Response::new(route(&self.hub.route_frame(now, &qv, 1.0 - r.uncertainty, r.deadline_ms, r.rtt_ms))))
    }
}
