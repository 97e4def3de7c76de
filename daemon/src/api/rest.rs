//! The REST API (axum) behind the dashboard in `web/`: JSON over [`Hub`]'s operations, the
//! OpenAPI document, Prometheus `/metrics`, and the dashboard's static files (embedded).

use std::sync::Arc;
use std::time::Duration;

use axum::extract::rejection::JsonRejection;
use axum::extract::{DefaultBodyLimit, Path, Query, Request, State};
use axum::http::{HeaderMap, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::json;

use super::auth::Auth;
use crate::control::{ApiError, CellEdit, invalid, parse_mode};
use crate::hub::{Hub, Modality};

#[derive(Clone)]
struct Ctx {
    hub: Arc<Hub>,
    auth: Arc<Auth>,
    timeout: Duration,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (code, field) = match &self {
            ApiError::Invalid { field, .. } => (StatusCode::BAD_REQUEST, Some(field.clone())),
            ApiError::Unauthenticated(_) => (StatusCode::UNAUTHORIZED, None),
            ApiError::PermissionDenied(_) => (StatusCode::FORBIDDEN, None),
            ApiError::Store(_) | ApiError::Internal(_) => (StatusCode::INTERNAL_SERVER_ERROR, None),
        };
        (code, Json(json!({ "error": self.to_string(), "field": field }))).into_response()
    }
}

type ApiResult<T> = Result<Json<T>, ApiError>;

fn body<T>(b: Result<Json<T>, JsonRejection>) -> Result<T, ApiError> {
    b.map(|Json(v)| v).map_err(|e| invalid("body", e.body_text()))
}

pub fn router(hub: Arc<Hub>, auth: Arc<Auth>, max_bytes: usize, timeout: Duration) -> Router {
    let ctx = Ctx { hub, auth, timeout };
    let api = Router::new()
        .route("/api/v1/auth", get(whoami))
        .route("/api/v1/modalities", get(list))
        .route("/api/v1/modalities/{m}", get(one))
        .route("/api/v1/modalities/{m}/table", get(table).patch(patch_table))
        .route("/api/v1/modalities/{m}/table/cells/{context}", put(put_cell).delete(clear_cell))
        .route("/api/v1/modalities/{m}/table/export", get(export))
        .route("/api/v1/modalities/{m}/table/import", post(import))
        .route("/api/v1/modalities/{m}/reset", post(reset))
        .route("/api/v1/modalities/{m}/mode", put(set_mode))
        .route("/api/v1/modalities/{m}/consolidate", post(consolidate))
        .route("/api/v1/modalities/{m}/qv", get(qv_history))
        .route("/api/v1/modalities/{m}/live", get(live))
        .route("/api/v1/modalities/{m}/frame", get(frame))
        .route("/metrics", get(metrics))
        .layer(middleware::from_fn_with_state(ctx.clone(), authorize));
    Router::new()
        .merge(api)
        .route("/", get(|| async { static_file("index.html") }))
        .route("/app.js", get(|| async { static_file("app.js") }))
        .route("/style.css", get(|| async { static_file("style.css") }))
        .route("/vendor/uPlot.iife.min.js", get(|| async { static_file("uPlot.iife.min.js") }))
        .route("/vendor/uPlot.min.css", get(|| async { static_file("uPlot.min.css") }))
        .route("/openapi.json", get(|| async { ([(header::CONTENT_TYPE, "application/json")], OPENAPI) }))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/livez", get(|| async { "alive\n" }))
        .fallback(|| async {
            ApiError::Invalid { field: "path".into(), reason: "no such endpoint (see /openapi.json)".into() }
                .into_response_with(StatusCode::NOT_FOUND)
        })
        .layer(middleware::from_fn_with_state(ctx.clone(), deadline))
        .layer(middleware::from_fn(same_origin))
        .layer(DefaultBodyLimit::max(max_bytes))
        .with_state(ctx)
}

trait WithStatus {
    fn into_response_with(self, code: StatusCode) -> Response;
}

impl WithStatus for ApiError {
    fn into_response_with(self, code: StatusCode) -> Response {
        let mut r = self.into_response();
        *r.status_mut() = code;
        r
    }
}

/// `ok`, or `degraded: …` while the store cannot be written (the loops and the APIs go on; the
/// decisions are held and retried). Always 200: the daemon is up and its loops run.
async fn healthz(State(ctx): State<Ctx>) -> String {
    let hub = &ctx.hub;
    if hub.decisions().stats().writable {
        "ok\n".into()
    } else {
        let pending = hub.decisions().stats().pending;
        format!("degraded: the store cannot be written; {pending} decisions held in memory and retried\n")
    }
}

/// 200 `ready` while every modality serves and the store takes writes; else 503 with one line
/// per reason (`camera: the device's link is down`).
async fn readyz(State(ctx): State<Ctx>) -> Response {
    match crate::health::not_ready(&ctx.hub) {
        None => "ready\n".into_response(),
        Some(why) => (StatusCode::SERVICE_UNAVAILABLE, why.join("\n") + "\n").into_response(),
    }
}

async fn authorize(State(ctx): State<Ctx>, req: Request, next: Next) -> Response {
    let h = req.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
    let ok = if matches!(*req.method(), Method::GET | Method::HEAD) { ctx.auth.read(h) } else { ctx.auth.mutation(h) };
    match ok {
        Ok(()) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}

/// A browser's mutating request from another site is refused before it reaches the token check
/// (`Sec-Fetch-Site`, or an `Origin` that is not the `Host` it was sent to); clients that are not
/// browsers send neither header. Every response tells the browser to send no Referer (the page's
/// address never leaves it), not to sniff types and not to be framed.
async fn same_origin(req: Request, next: Next) -> Response {
    if !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS)
        && let Some(why) = cross_origin(req.headers())
    {
        return ApiError::PermissionDenied(format!("cross-origin request refused: {why}")).into_response();
    }
    let mut r = next.run(req).await;
    let h = r.headers_mut();
    h.insert(header::REFERRER_POLICY, header::HeaderValue::from_static("no-referrer"));
    h.insert(header::X_CONTENT_TYPE_OPTIONS, header::HeaderValue::from_static("nosniff"));
    h.insert(header::X_FRAME_OPTIONS, header::HeaderValue::from_static("DENY"));
    r
}

/// Why a request's headers say it came from another site, if they do.
fn cross_origin(h: &HeaderMap) -> Option<String> {
    let site = h.get("sec-fetch-site").map(|v| v.to_str().unwrap_or("(not text)"));
    if let Some(s) = site.filter(|s| !matches!(*s, "same-origin" | "none")) {
        return Some(format!("Sec-Fetch-Site is {s}"));
    }
    let origin = h.get(header::ORIGIN)?;
    let host = h.get(header::HOST).and_then(|v| v.to_str().ok()).unwrap_or("");
    let o = origin.to_str().unwrap_or("(not text)");
    let authority = o.strip_prefix("http://").or_else(|| o.strip_prefix("https://"));
    if authority.is_some_and(|a| !host.is_empty() && a.eq_ignore_ascii_case(host)) {
        None
    } else {
        Some(format!("Origin {o} is not this server ({host})"))
    }
}

async fn deadline(State(ctx): State<Ctx>, req: Request, next: Next) -> Response {
    match tokio::time::timeout(ctx.timeout, next.run(req)).await {
        Ok(r) => r,
        Err(_) => ApiError::Internal(format!("request took longer than {} ms", ctx.timeout.as_millis()))
            .into_response_with(StatusCode::SERVICE_UNAVAILABLE),
    }
}

const WEB_INDEX: &str = include_str!("../../../web/index.html");
const WEB_JS: &str = include_str!("../../../web/app.js");
const WEB_CSS: &str = include_str!("../../../web/style.css");
/// uPlot 1.6.32 (MIT, web/vendor/uPlot.LICENSE): the dashboard's time-series charts.
const UPLOT_JS: &str = include_str!("../../../web/vendor/uPlot.iife.min.js");
const UPLOT_CSS: &str = include_str!("../../../web/vendor/uPlot.min.css");
const OPENAPI: &str = include_str!("../../../web/openapi.json");

fn static_file(name: &str) -> Response {
    let (ct, body) = match name {
        "index.html" => ("text/html; charset=utf-8", WEB_INDEX),
        "app.js" => ("text/javascript; charset=utf-8", WEB_JS),
        "uPlot.iife.min.js" => ("text/javascript; charset=utf-8", UPLOT_JS),
        "uPlot.min.css" => ("text/css; charset=utf-8", UPLOT_CSS),
        _ => ("text/css; charset=utf-8", WEB_CSS),
    };
    ([(header::CONTENT_TYPE, ct), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

fn find<'a>(ctx: &'a Ctx, name: &str) -> Result<&'a Arc<Modality>, ApiError> {
    Ok(ctx.hub.modality(name)?.1)
}

/// What the caller's token allows: `{"scope": "read" | "write" | null, "reads_open": bool}`
/// (null: no token, and reads are open). The dashboard greys out what the token may not do.
async fn whoami(State(ctx): State<Ctx>, headers: axum::http::HeaderMap) -> ApiResult<serde_json::Value> {
    let h = headers.get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
    let scope = ctx.auth.allows(h)?;
    Ok(Json(json!({ "scope": scope, "reads_open": ctx.auth.reads_open })))
}

async fn list(State(ctx): State<Ctx>) -> ApiResult<serde_json::Value> {
    let v: Vec<_> = ctx.hub.modalities().iter().map(|m| ctx.hub.info(m)).collect();
    Ok(Json(json!({ "modalities": v })))
}

async fn one(State(ctx): State<Ctx>, Path(m): Path<String>) -> ApiResult<crate::control::ModalityInfo> {
    Ok(Json(ctx.hub.info(find(&ctx, &m)?)))
}

async fn table(State(ctx): State<Ctx>, Path(m): Path<String>) -> ApiResult<crate::control::TableView> {
    Ok(Json(ctx.hub.table(find(&ctx, &m)?)))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Patch {
    cells: Vec<CellEdit>,
}

async fn patch_table(
    State(ctx): State<Ctx>,
    Path(m): Path<String>,
    b: Result<Json<Patch>, JsonRejection>,
) -> ApiResult<crate::control::TableView> {
    let p = body(b)?;
    Ok(Json(ctx.hub.edit_cells(find(&ctx, &m)?, &p.cells).await?))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CellBody {
    arm: i64,
    #[serde(default)]
    value: Option<f64>,
}

fn context_param(s: &str) -> Result<i64, ApiError> {
    s.parse().map_err(|_| invalid("context", format!("`{s}` is not an integer")))
}

async fn put_cell(
    State(ctx): State<Ctx>,
    Path((m, c)): Path<(String, String)>,
    b: Result<Json<CellBody>, JsonRejection>,
) -> ApiResult<crate::control::TableView> {
    let context = context_param(&c)?;
    let cb = body(b)?;
    let edit = CellEdit { context, arm: Some(cb.arm), clear: false, value: cb.value };
    Ok(Json(ctx.hub.edit_cells(find(&ctx, &m)?, &[edit]).await.map_err(unprefix)?))
}

async fn clear_cell(
    State(ctx): State<Ctx>,
    Path((m, c)): Path<(String, String)>,
) -> ApiResult<crate::control::TableView> {
    let edit = CellEdit { context: context_param(&c)?, arm: None, clear: true, value: None };
    Ok(Json(ctx.hub.edit_cells(find(&ctx, &m)?, &[edit]).await.map_err(unprefix)?))
}

/// A single-cell route has no `cells[0]`: name the field as the route spells it.
fn unprefix(e: ApiError) -> ApiError {
    match e {
        ApiError::Invalid { field, reason } => {
            ApiError::Invalid { field: field.trim_start_matches("cells[0].").to_string(), reason }
        }
        e => e,
    }
}

async fn export(State(ctx): State<Ctx>, Path(m): Path<String>) -> Result<Response, ApiError> {
    let j = ctx.hub.export(find(&ctx, &m)?)?;
    Ok(([(header::CONTENT_TYPE, "application/json")], j).into_response())
}

async fn import(State(ctx): State<Ctx>, Path(m): Path<String>, b: String) -> ApiResult<crate::control::TableView> {
    Ok(Json(ctx.hub.import(find(&ctx, &m)?, &b).await?))
}

async fn reset(State(ctx): State<Ctx>, Path(m): Path<String>) -> ApiResult<crate::control::TableView> {
    Ok(Json(ctx.hub.reset(find(&ctx, &m)?).await?))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ModeBody {
    mode: String,
}

async fn set_mode(
    State(ctx): State<Ctx>,
    Path(m): Path<String>,
    b: Result<Json<ModeBody>, JsonRejection>,
) -> ApiResult<crate::control::ModalityInfo> {
    let mode = parse_mode(&body(b)?.mode)?;
    Ok(Json(ctx.hub.set_mode(find(&ctx, &m)?, mode).await?))
}

async fn consolidate(State(ctx): State<Ctx>, Path(m): Path<String>) -> ApiResult<serde_json::Value> {
    let (added, t) = ctx.hub.consolidate(find(&ctx, &m)?).await?;
    Ok(Json(json!({ "newly_consolidated": added, "table": t })))
}

#[derive(Deserialize)]
struct Since {
    #[serde(default)]
    since_frame: Option<u64>,
}

type SinceQuery = Result<Query<Since>, axum::extract::rejection::QueryRejection>;

fn since(q: SinceQuery) -> Result<Since, ApiError> {
    q.map(|Query(q)| q).map_err(|e| invalid("since_frame", e.body_text()))
}

/// A page asked for `m`'s frames: the loop keeps them for the next few seconds.
fn watch_frames(ctx: &Ctx, m: &Modality) {
    m.want_frame(ctx.hub.uptime_ms());
}

async fn qv_history(State(ctx): State<Ctx>, Path(m): Path<String>, q: SinceQuery) -> ApiResult<serde_json::Value> {
    let q = since(q)?;
    let m = find(&ctx, &m)?;
    let h = m.history();
    let points: Vec<_> = h.iter().filter(|p| q.since_frame.is_none_or(|s| p.frame > s)).cloned().collect();
    let units: serde_json::Map<String, serde_json::Value> =
        ati_core::qv::Metric::ALL.iter().map(|q| (q.name().to_string(), json!(q.unit()))).collect();
    Ok(Json(json!({ "modality": m.name, "points": points, "units": units })))
}

/// The live view of a modality: its settings beside L1's baseline and L2's arm (about ten points
/// a second, the last 30 s; `since_frame` for what is new), detections, escalations and their
/// outcomes, the backend's gauges (the IMU's attitude), e-stops, and the latest frame's
/// metadata (its pixels at `/frame`).
async fn live(State(ctx): State<Ctx>, Path(m): Path<String>, q: SinceQuery) -> ApiResult<serde_json::Value> {
    use std::sync::atomic::Ordering::Relaxed;
    let q = since(q)?;
    let m = find(&ctx, &m)?;
    if m.payload() == ati_runtime::PayloadKind::Image {
        watch_frames(&ctx, m);
    }
    let (knobs, signals) = {
        let rt = m.episode_loop();
        let env = rt.reflex.envelope();
        let knobs: Vec<_> = env.knobs().iter().map(|k| json!({ "name": k.name, "unit": k.unit.to_string() })).collect();
        let signals: Vec<_> = env.signals().iter().map(|s| s.name.clone()).collect();
        (knobs, signals)
    };
    let gauges: Vec<_> = m
        .runtime
        .gauges()
        .map(|g| g.read())
        .unwrap_or_default()
        .into_iter()
        .map(|g| json!({ "name": g.name, "value": g.value }))
        .collect();
    let (qv, clipped_recent) = {
        let h = m.history();
        let clipped =
            h.iter().filter(|p| p.qv.get(ati_core::qv::Metric::ClippingRatio).is_some_and(|v| v > 0.0)).count();
        (h.back().map(|p| p.qv), clipped)
    };
    let (c, l4) = (&m.counters, &m.escalation.counters);
    let (points, detections, escalations, frame) = {
        let live = m.live();
        let points: Vec<_> =
            live.points.iter().filter(|p| q.since_frame.is_none_or(|s| p.frame > s)).cloned().collect();
        (points, live.detections.iter().cloned().collect::<Vec<_>>(), m.escalation.recent(), live.frame.clone())
    };
    let image = frame.as_ref().map(|f| {
        json!({ "frame": f.frame, "at_ns": f.at_ns, "width": f.image.width,
        "height": f.image.height, "setting": f.setting, "qv": f.qv, "l3": f.l3.as_ref().map(|(l,
            p)| json!({ "label": l, "confidence": p })) })
    });
    Ok(Json(json!({
        "modality": m.name,
        "backend": m.runtime.caps.kind,
        "rate_hz": 1.0 / m.runtime.caps.period.as_secs_f64(),
        "knobs": knobs,
        "signals": signals,
        "frames": c.frames.load(Relaxed),
        "estops": c.violations.load(Relaxed),
        "in_estop": m.in_estop(),
        "detections_total": c.detections.load(Relaxed),
        "l4": { "sent": l4.sent.load(Relaxed), "merged": l4.merged.load(Relaxed),
            "dropped": l4.dropped.load(Relaxed), "failed": l4.failed.load(Relaxed),
                "infeasible": l4.infeasible.load(Relaxed), "busy": l4.busy.load(Relaxed) },
        "points": points,
        "detections": detections,
        "escalations": escalations,
        "gauges": gauges,
        "qv": qv,
        "clipped_recent": clipped_recent,
        "image": image,
    })))
}

/// The latest measured frame as a JPEG. Asking starts the loop keeping frames for a few seconds
/// (it copies none while no page watches); the first call may find none yet (404).
async fn frame(State(ctx): State<Ctx>, Path(m): Path<String>) -> Result<Response, ApiError> {
    let m = find(&ctx, &m)?.clone();
    if m.payload() != ati_runtime::PayloadKind::Image {
        return Err(invalid("modality", format!("`{}` has no frames (its payload is {})", m.name, m.payload().name())));
    }
    watch_frames(&ctx, &m);
    let Some(f) = m.live().frame.clone() else {
        return Ok((
            StatusCode::NOT_FOUND,
            Json(json!({ "error": "no frame yet: the loop keeps frames once a page asks; try again" })),
        )
            .into_response());
    };
    let jpeg = tokio::task::spawn_blocking(move || {
        let mut out = Vec::new();
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 85);
        image::ImageEncoder::write_image(
            enc,
            &f.image.rgb,
            f.image.width,
            f.image.height,
            image::ExtendedColorType::Rgb8,
        )
        .map(|_| (out, f.frame))
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?
    .map_err(|e| ApiError::Internal(format!("encoding the frame: {e}")))?;
    let (bytes, n) = jpeg;
    Ok((
        [
            (header::CONTENT_TYPE, "image/jpeg".to_string()),
            (header::CACHE_CONTROL, "no-store".to_string()),
            (header::HeaderName::from_static("x-ati-frame"), n.to_string()),
        ],
        bytes,
    )
        .into_response())
}

async fn metrics(State(ctx): State<Ctx>, h: HeaderMap) -> Response {
    use super::metrics::{Format, render};
    let format = Format::negotiate(h.get(header::ACCEPT).and_then(|v| v.to_str().ok()));
    ([(header::CONTENT_TYPE, format.content_type())], render(&ctx.hub, format)).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&'static str, &'static str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(*k, header::HeaderValue::from_static(v));
        }
        h
    }

    #[test]
    fn a_request_from_this_dashboard_or_from_no_browser_is_same_origin() {
        assert_eq!(cross_origin(&headers(&[("host", "127.0.0.1:8080")])), None);
        assert_eq!(
            cross_origin(&headers(&[
                ("host", "127.0.0.1:8080"),
                ("origin", "http://127.0.0.1:8080"),
                ("sec-fetch-site", "same-origin")
            ])),
            None
        );
    }

    #[test]
    fn another_site_or_port_is_refused_by_name() {
        let e = cross_origin(&headers(&[("host", "127.0.0.1:8080"), ("origin", "http://evil.example")])).unwrap();
        assert_eq!(e, "Origin http://evil.example is not this server (127.0.0.1:8080)");
        assert!(cross_origin(&headers(&[("host", "127.0.0.1:8080"), ("origin", "http://127.0.0.1:9999")])).is_some());
        assert!(cross_origin(&headers(&[("host", "127.0.0.1:8080"), ("origin", "null")])).is_some());
        let e = cross_origin(&headers(&[("host", "127.0.0.1:8080"), ("sec-fetch-site", "cross-site")])).unwrap();
        assert_eq!(e, "Sec-Fetch-Site is cross-site");
    }
}
