//! The HTTP API (axum): status, goal, stop and resume, manual primitives,
//! calibration, the annotated frame, Prometheus metrics, health and readiness, and
//! the OpenAPI document generated from the handlers' types.
//!
//! It owns request parsing, authentication and the mapping of every refusal to a 4xx
//! JSON error; it must not decide anything about motion (it asks the mission actor
//! through a [`ControlHandle`]) and must never answer a bad request with a 5xx or
//! panic on one.

pub mod api;
pub mod fleet;
pub mod goals;
pub mod guard;
pub mod lab;
mod openapi;
pub mod serve;
pub mod trial;
pub mod tuning;
pub mod view_demand;
pub use openapi::{apply_auth, openapi, openapi_for, DocAuth};

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::{Body, Bytes};
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;
use tokio::sync::watch;
use utoipa::OpenApi;

use crate::control::{ControlError, ControlHandle, GoalSpec, PrimitiveInfo};
use crate::geometry::Rect;
use crate::metrics::{Gauges, Metrics};
use crate::status::{Status, StatusSnapshot};
use api::{Ack, ErrorBody, Health};

/// Environment variable that supplies (and overrides) the bearer token.
pub const TOKEN_ENV: &str = "BRITTLESTAR_TOKEN";

/// The `[http]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpConfig {
    /// Bearer token for mutating endpoints. Required when listening off loopback;
    /// the environment variable `BRITTLESTAR_TOKEN` overrides it. When set, it is
    /// enforced on loopback too.
    pub token: Option<String>,
    /// Largest accepted request body, bytes. A larger `Content-Length` gets 413 at
    /// once.
    pub body_limit_bytes: usize,
    /// With a token: reads (`/status`, `/events`, `/frame.jpg`, `/primitives`,
    /// `/metrics`) need it too. `/healthz`, `/readyz`, the page and the OpenAPI
    /// document stay open.
    pub read_requires_token: bool,
    /// Host names (or `name:port`; no port means the listening port) requests may
    /// use besides the listen address, `localhost`, `127.0.0.1` and `[::1]` on the
    /// listening port. Any other `Host` gets 421 (DNS rebinding), and a mutating
    /// request from another `Origin` gets 403.
    pub allowed_hosts: Vec<String>,
    /// Open connections at most; keep it well under the unit's `LimitNOFILE`.
    pub max_connections: usize,
    /// Of those, slots only `POST /stop` and `GET /status` may use.
    pub reserved_connections: usize,
    /// A request's headers must arrive within this, milliseconds.
    pub header_read_timeout_ms: u64,
    /// A connection that moves no byte for this long is closed, milliseconds.
    pub idle_timeout_ms: u64,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            token: None,
            body_limit_bytes: 16 * 1024,
            read_requires_token: false,
            allowed_hosts: Vec::new(),
            max_connections: 256,
            reserved_connections: 16,
            header_read_timeout_ms: 10_000,
            idle_timeout_ms: 60_000,
        }
    }
}

impl HttpConfig {
    /// The token in force, with surrounding spaces trimmed (empty means none).
    /// The environment's `BRITTLESTAR_TOKEN` took the config's place when the file
    /// was loaded ([`Self::apply_env`]); a config built in code has only its own.
    pub fn effective_token(&self) -> Option<String> {
        self.token
            .as_deref()
            .map(str::trim)
            .filter(|t| !t.is_empty())
            .map(str::to_string)
    }

    /// The environment's token over the file's, read once where a config file
    /// is loaded ([`crate::config::Config::load`]).
    pub fn apply_env(&mut self) {
        if let Ok(t) = std::env::var(TOKEN_ENV) {
            self.token = Some(t);
        }
    }

    /// The server's limits and timeouts.
    pub fn limits(&self) -> serve::ServeLimits {
        serve::ServeLimits {
            max_connections: self.max_connections,
            reserved_connections: self.reserved_connections,
            header_read_timeout: Duration::from_millis(self.header_read_timeout_ms),
            idle_timeout: Duration::from_millis(self.idle_timeout_ms),
        }
    }

    /// Validation: the key within `[http]` and what is wrong with it.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if let Some(t) = &self.token {
            if t.chars().any(char::is_control) {
                return Err((
                    "token",
                    "the token contains a control character, which no HTTP header can carry".into(),
                ));
            }
        }
        if self.body_limit_bytes == 0 {
            return Err(("body_limit_bytes", "must be at least 1".into()));
        }
        if self.max_connections < 2 {
            return Err(("max_connections", "must be at least 2".into()));
        }
        if self.reserved_connections == 0 || self.reserved_connections >= self.max_connections {
            return Err((
                "reserved_connections",
                format!(
                    "must be at least 1 and less than max_connections ({}), so that POST /stop                      always finds a slot and other requests can run too",
                    self.max_connections
                ),
            ));
        }
        for (key, ms) in [
            ("header_read_timeout_ms", self.header_read_timeout_ms),
            ("idle_timeout_ms", self.idle_timeout_ms),
        ] {
            if ms == 0 {
                return Err((key, "must be at least 1 ms".into()));
            }
        }
        for h in &self.allowed_hosts {
            guard::check_allowed_host(h).map_err(|m| ("allowed_hosts", m))?;
        }
        Ok(())
    }
}

/// Refusals to start the server.
#[derive(Debug, thiserror::Error)]
pub enum HttpError {
    #[error(
        "refusing to listen on {0} without a bearer token: set [http] token in the config \
         or the {TOKEN_ENV} environment variable, or listen on 127.0.0.1"
    )]
    TokenRequired(SocketAddr),
    #[error(
        "[http] read_requires_token is set but no token is configured: set [http] token or \
         the {TOKEN_ENV} environment variable"
    )]
    ReadTokenMissing,
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: String,
        source: std::io::Error,
    },
}

/// Checks that `read_requires_token` has a token to require.
pub fn check_read_token(config: &HttpConfig, token: Option<&str>) -> Result<(), HttpError> {
    if config.read_requires_token && token.is_none() {
        Err(HttpError::ReadTokenMissing)
    } else {
        Ok(())
    }
}

/// Checks that a non-loopback bind has a token.
pub fn check_bind(addr: SocketAddr, token: Option<&str>) -> Result<(), HttpError> {
    if addr.ip().is_loopback() || token.is_some() {
        Ok(())
    } else {
        Err(HttpError::TokenRequired(addr))
    }
}

/// One annotated camera frame, JPEG-encoded.
#[derive(Debug, Clone)]
pub struct JpegFrame {
    pub bytes: Bytes,
    pub seq: u64,
}

/// Everything the handlers need; cheap to clone.
#[derive(Clone)]
pub struct AppState {
    pub control: ControlHandle,
    pub status: watch::Receiver<StatusSnapshot>,
    pub frame: watch::Receiver<Option<JpegFrame>>,
    /// The latest raw camera frame, for the colour tuning (`/tune-colors`).
    pub raw_frame: watch::Receiver<Option<Arc<tuning::RawFrame>>>,
    /// Marked by every request for the view; the vision thread makes the
    /// annotated JPEG and the raw frame only while it is wanted.
    pub view: Arc<view_demand::ViewDemand>,
    pub metrics: Arc<Metrics>,
    /// Bearer token for mutating endpoints, if any.
    pub token: Option<Arc<str>>,
    /// Goals must lie inside this floor rectangle (world frame).
    pub tank: Rect,
    /// What the mission accepts, for the OpenAPI document's bounds: the area the
    /// planner reaches (the tank minus its margin) and the planner's tolerance.
    pub reachable: Rect,
    pub tolerance_m: f64,
    pub body_limit_bytes: usize,
    /// Reads need the token too (`[http] read_requires_token`).
    pub read_requires_token: bool,
    /// The hosts requests may name (`Host`, and `Origin` on mutations).
    pub allowed_hosts: Arc<guard::AllowedHosts>,
    /// Connection limits and timeouts.
    pub limits: serve::ServeLimits,
    /// The experiment runner's "ready" handshake (`/experiment`).
    pub experiment: Arc<lab::ExperimentGate>,
    /// The simulator's control port, only when the daemon runs on the
    /// simulator (`POST /sim/reset` exists only then).
    pub sim: Option<crate::sim::SimControl>,
    /// The rigs heard over Zenoh and a way to send them goals (`/fleet`), when
    /// `[zenoh] enabled`.
    pub fleet: Option<crate::fleet::FleetHandle>,
    /// The limits a trial library (`POST /trial`) is validated against: the
    /// daemon's `[safety]`, as its own library was.
    pub trial_limits: Arc<crate::safety::SafetyConfig>,
}

/// A 4xx answer with a JSON body.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
}

impl ApiError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }
    fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (
            self.status,
            Json(ErrorBody {
                error: self.message,
            }),
        )
            .into_response()
    }
}

impl From<ControlError> for ApiError {
    fn from(e: ControlError) -> Self {
        let status = StatusCode::from_u16(e.http_status()).unwrap_or(StatusCode::CONFLICT);
        Self::new(status, e.to_string())
    }
}

impl From<BytesRejection> for ApiError {
    fn from(r: BytesRejection) -> Self {
        let status = r.status();
        let status = if status.is_client_error() {
            status
        } else {
            StatusCode::BAD_REQUEST
        };
        if status == StatusCode::PAYLOAD_TOO_LARGE {
            Self::new(status, "the request body is too large")
        } else {
            Self::new(
                status,
                format!("cannot read the request body: {}", r.body_text()),
            )
        }
    }
}

/// Parses a `PUT /goal` body into a goal inside `tank` (the transports' one
/// validation, [`crate::control::parse_goal_body`]).
pub fn parse_goal(body: &[u8], tank: &Rect) -> Result<GoalSpec, ApiError> {
    crate::control::parse_goal_body(body, tank).map_err(|e| {
        let status = StatusCode::from_u16(e.status).unwrap_or(StatusCode::BAD_REQUEST);
        ApiError::new(status, e.message)
    })
}

fn ack(state: &AppState) -> Json<Ack> {
    Json(Ack {
        ok: true,
        state: state.status.borrow().status.state,
    })
}

/// The robot's state, pose, goal, link, camera, calibration and safety.
#[utoipa::path(get, path = "/status", responses((status = 200, body = Status)))]
async fn get_status(State(s): State<AppState>) -> Json<Status> {
    Json(s.status.borrow().at(Instant::now()))
}

/// Clears the goal; the robot stops. Idempotent.
#[utoipa::path(delete, path = "/goal", responses((status = 200, body = Ack)))]
async fn delete_goal(State(s): State<AppState>) -> Result<Json<Ack>, ApiError> {
    s.control.clear_goal().await?;
    Ok(ack(&s))
}

/// Latched e-stop: every SMA off until `POST /resume`.
#[utoipa::path(post, path = "/stop", responses((status = 200, body = Ack)))]
async fn post_stop(State(s): State<AppState>) -> Result<Json<Ack>, ApiError> {
    s.metrics.estops.inc();
    s.control.stop().await?;
    Ok(ack(&s))
}

/// Releases the e-stop latch (the robot stays idle until a new goal). Only the
/// stops taken before this resume are released: a `POST /stop` sent after it
/// stays in force (the answer's `state` is then still `estop`).
#[utoipa::path(post, path = "/resume", responses((status = 200, body = Ack), (status = 409, body = ErrorBody)))]
async fn post_resume(State(s): State<AppState>) -> Result<Json<Ack>, ApiError> {
    s.control.resume().await?;
    Ok(ack(&s))
}

/// The motion primitives of the library.
#[utoipa::path(get, path = "/primitives", responses((status = 200, body = [PrimitiveInfo])))]
async fn get_primitives(State(s): State<AppState>) -> Result<Json<Vec<PrimitiveInfo>>, ApiError> {
    Ok(Json(s.control.primitives().await?))
}

/// Runs one primitive by hand (only when idle).
#[utoipa::path(post, path = "/primitives/{name}/run", params(("name" = String, Path)),
    responses((status = 200, body = Ack), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
async fn post_run_primitive(
    State(s): State<AppState>,
    Path(name): Path<String>,
) -> Result<Json<Ack>, ApiError> {
    s.control.run_primitive(name).await?;
    Ok(ack(&s))
}

/// Re-estimates the floor homography from the markers in view.
#[utoipa::path(post, path = "/calibrate", responses((status = 200, body = Ack), (status = 409, body = ErrorBody)))]
async fn post_calibrate(State(s): State<AppState>) -> Result<Json<Ack>, ApiError> {
    s.control.calibrate().await?;
    Ok(ack(&s))
}

/// How long a request for the view after a quiet spell waits for a fresh
/// picture (the vision thread makes one on its next frame).
pub const VIEW_WAIT: Duration = Duration::from_secs(1);

/// The latest annotated camera frame.
#[utoipa::path(get, path = "/frame.jpg", responses((status = 200, content_type = "image/jpeg"), (status = 404, body = ErrorBody)))]
async fn get_frame(State(s): State<AppState>) -> Result<Response, ApiError> {
    let frame = view_demand::fresh(&s.frame, &s.view, VIEW_WAIT).await;
    let Some(frame) = frame else {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "no camera frame yet; try again in a moment",
        ));
    };
    let mut res = Response::new(Body::from(frame.bytes));
    let h = res.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static("image/jpeg"));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    if let Ok(v) = HeaderValue::from_str(&frame.seq.to_string()) {
        h.insert("x-frame-seq", v);
    }
    Ok(res)
}

/// Prometheus text exposition.
#[utoipa::path(get, path = "/metrics", responses((status = 200, content_type = "text/plain")))]
async fn get_metrics(State(s): State<AppState>) -> Response {
    let snap = s.status.borrow().clone();
    let st = &snap.status;
    let g = Gauges {
        link_up: st.link.state == "up",
        link_frames_tx: st.link.frames_tx,
        link_frames_rx: st.link.frames_rx,
        link_decode_errors: snap.decode_errors.clone(),
        link_retries: st.link.retries,
        link_timeouts: st.link.timeouts,
        link_reconnects: st.link.reconnects,
        estop: st.safety.estop,
        sma_on: st.safety.on_mask,
        pose_age_s: snap
            .pose_at
            .map(|at| Instant::now().saturating_duration_since(at).as_secs_f64()),
        state: st.state.as_str(),
    };
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        s.metrics.render(&g),
    )
        .into_response()
}

/// Liveness: the HTTP server answers.
#[utoipa::path(get, path = "/healthz", responses((status = 200, body = Health)))]
async fn get_healthz() -> Json<Health> {
    Json(Health {
        ok: true,
        waiting_for: Vec::new(),
    })
}

/// Readiness: link up, camera delivering, floor calibrated.
#[utoipa::path(get, path = "/readyz", responses((status = 200, body = Health), (status = 503, body = Health)))]
async fn get_readyz(State(s): State<AppState>) -> Response {
    let waiting_for = s.status.borrow().waiting_for.clone();
    let ok = waiting_for.is_empty();
    let code = if ok {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (code, Json(Health { ok, waiting_for })).into_response()
}

/// This document, as this daemon's bounds and token settings make it.
#[utoipa::path(get, path = "/openapi.json", responses((status = 200, description = "The OpenAPI 3.1 document", content_type = "application/json")))]
async fn get_openapi(State(s): State<AppState>) -> Response {
    let mut api = openapi_for(&s.reachable, &s.tank, s.tolerance_m);
    let auth = match (&s.token, s.read_requires_token) {
        (None, _) => DocAuth::Open,
        (Some(_), false) => DocAuth::Mutations,
        (Some(_), true) => DocAuth::Everything,
    };
    apply_auth(&mut api, auth);
    match api.to_json() {
        Ok(text) => ([(header::CONTENT_TYPE, "application/json")], text).into_response(),
        // The daemon failed to write its own document: a server error, not "not found".
        Err(e) => ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("the OpenAPI document could not be written: {e}"),
        )
        .into_response(),
    }
}

/// Turns axum's own plain-text 4xx (405, unmatched routes...) into JSON errors, and
/// counts client errors.
async fn json_errors(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let method = req.method().clone();
    let path = req.uri().path().to_string();
    let res = next.run(req).await;
    let status = res.status();
    if !status.is_client_error() {
        return res;
    }
    s.metrics.http_client_errors.inc();
    let is_json = res
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if is_json {
        return res;
    }
    let msg = match status {
        StatusCode::NOT_FOUND => {
            format!("no such endpoint: {method} {path}; see GET /openapi.json")
        }
        StatusCode::METHOD_NOT_ALLOWED => {
            format!("{method} is not allowed on {path}; see GET /openapi.json")
        }
        StatusCode::PAYLOAD_TOO_LARGE => "the request body is too large".to_string(),
        _ => status
            .canonical_reason()
            .unwrap_or("bad request")
            .to_string(),
    };
    let mut out = ApiError::new(status, msg).into_response();
    for (k, v) in res.headers() {
        if k != header::CONTENT_TYPE && k != header::CONTENT_LENGTH {
            out.headers_mut().insert(k.clone(), v.clone());
        }
    }
    out
}

async fn not_found() -> StatusCode {
    StatusCode::NOT_FOUND
}

/// The full router. The guard (Host, cross-site, declared length) runs before
/// routing; the token layers sit on the matched method handlers, so a wrong
/// method is a 405 whatever the credentials.
pub fn router(state: AppState) -> Router {
    let auth = middleware::from_fn_with_state(state.clone(), guard::require_token);
    let mutating = Router::new()
        .route(
            "/goal",
            put(goals::put_goal)
                .delete(delete_goal)
                .route_layer(auth.clone()),
        )
        .route(
            "/mission",
            put(goals::put_mission)
                .delete(goals::delete_mission)
                .route_layer(auth.clone()),
        )
        .route("/stop", post(post_stop).route_layer(auth.clone()))
        .route("/resume", post(post_resume).route_layer(auth.clone()))
        .route(
            "/primitives/{name}/run",
            post(post_run_primitive).route_layer(auth.clone()),
        )
        .route("/calibrate", post(post_calibrate).route_layer(auth));
    let reads = Router::new()
        .route("/status", get(get_status))
        .route("/goal", get(goals::get_goal))
        .route("/goals", get(goals::get_goals))
        .route("/primitives", get(get_primitives))
        .route("/frame.jpg", get(get_frame))
        .route("/metrics", get(get_metrics))
        // The page's server-sent status events.
        .merge(crate::web::events_route_map(
            state.status.clone(),
            |s: &StatusSnapshot| {
                serde_json::to_value(s.at(Instant::now())).unwrap_or(serde_json::Value::Null)
            },
        ))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            guard::require_read_token,
        ));
    Router::new()
        .route("/healthz", get(get_healthz))
        .route("/readyz", get(get_readyz))
        .route("/openapi.json", get(get_openapi))
        .merge(reads)
        .merge(mutating)
        // `/experiment`, and `/sim/reset` on the simulator only.
        .merge(lab::routes(&state))
        // `/fleet`: the rigs heard over Zenoh (src/http/fleet.rs).
        .merge(fleet::routes(&state))
        // The page's colour tuning (`/tune-colors...`).
        .merge(tuning::routes(&state))
        // Rig mode's trials (`/trial`, src/http/trial.rs).
        .merge(trial::routes(&state))
        // The live page (`GET /`, its assets).
        .merge(crate::web::routes())
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(state.body_limit_bytes))
        .layer(middleware::from_fn_with_state(state.clone(), guard::guard))
        .layer(middleware::from_fn_with_state(state.clone(), json_errors))
        .with_state(state)
}

/// Serves the API on `listener` until `shutdown` resolves (connection limits and
/// timeouts from `state.limits`, see [`serve::serve`]).
pub async fn serve(
    listener: TcpListener,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let limits = state.limits;
    serve::serve(listener, router(state), limits, shutdown).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::FollowTarget;
    use crate::geometry::Vec2;

    /// The test tank of every HTTP unit test (`http::goals` too).
    pub(super) fn tank() -> Rect {
        Rect {
            min: Vec2::new(-0.5, -0.3),
            max: Vec2::new(0.5, 0.3),
        }
    }

    #[test]
    fn goal_parsing_accepts_points_and_follow() {
        assert_eq!(
            parse_goal(br#"{"x_m":0.15,"y_m":0.05}"#, &tank()),
            Ok(GoalSpec::Point {
                x_m: 0.15,
                y_m: 0.05
            })
        );
        assert_eq!(
            parse_goal(br#" {"follow":"goal_marker"} "#, &tank()),
            Ok(GoalSpec::Follow {
                follow: FollowTarget::GoalMarker
            })
        );
    }

    #[test]
    fn goal_parsing_refuses_every_bad_shape_with_4xx() {
        let cases: &[(&[u8], u16, &str)] = &[
            (b"", 400, "empty"),
            (b"{", 400, "malformed"),
            (b"[1,2]", 400, "object"),
            (br#"{"x_m":1e999,"y_m":0}"#, 400, "malformed"),
            (br#"{"x_m":NaN,"y_m":0}"#, 400, "malformed"),
            (br#"{"x_m":"0.1","y_m":0}"#, 400, "number"),
            (br#"{"x_m":0.1}"#, 400, "missing `y_m`"),
            (br#"{"x_m":0.1,"y_m":0,"z_m":1}"#, 400, "z_m"),
            (br#"{"x_m":2.0,"y_m":0}"#, 422, "outside the tank"),
            (br#"{"follow":"duck"}"#, 422, "goal_marker"),
            (br#"{"follow":"goal_marker","x_m":1}"#, 400, "unexpected"),
        ];
        for (body, code, needle) in cases {
            let e = parse_goal(body, &tank()).unwrap_err();
            assert_eq!(
                e.status.as_u16(),
                *code,
                "{:?}: {e:?}",
                String::from_utf8_lossy(body)
            );
            assert!(
                e.message.contains(needle),
                "{:?}: {}",
                String::from_utf8_lossy(body),
                e.message
            );
        }
    }

    #[test]
    fn off_loopback_needs_a_token() {
        let lo: SocketAddr = "127.0.0.1:8080".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        assert!(check_bind(lo, None).is_ok());
        assert!(check_bind(any, None).is_err());
        assert!(check_bind(any, Some("t")).is_ok());
        assert!(check_bind("[::1]:1".parse().unwrap(), None).is_ok());
    }

    #[test]
    fn a_configured_token_is_trimmed_and_read_protection_needs_one() {
        let mut c = HttpConfig {
            token: Some("  s3cret \t".into()),
            ..HttpConfig::default()
        };
        assert_eq!(c.effective_token().as_deref(), Some("s3cret"));
        c.token = Some("   ".into());
        assert_eq!(c.effective_token(), None);
        c.read_requires_token = true;
        assert!(matches!(
            check_read_token(&c, None),
            Err(HttpError::ReadTokenMissing)
        ));
        assert!(check_read_token(&c, Some("t")).is_ok());
    }

    #[test]
    fn openapi_is_complete_with_one_error_shape_and_a_strict_goal() {
        let reach = Rect {
            min: Vec2::new(-0.38, -0.18),
            max: Vec2::new(0.38, 0.18),
        };
        let v: serde_json::Value =
            serde_json::from_str(&openapi_for(&reach, &tank(), 0.03).to_json().unwrap()).unwrap();
        for (path, method) in [
            ("/events", "get"),
            ("/", "get"),
            ("/assets/{file}", "get"),
            ("/openapi.json", "get"),
        ] {
            assert!(
                v["paths"][path][method].is_object(),
                "{method} {path} missing"
            );
        }
        assert!(
            v["paths"]["/events"]["get"]["responses"]["200"]["content"]["text/event-stream"]
                .is_object()
        );
        // The page and the probes need no token.
        assert!(v["paths"]["/assets/{file}"]["get"]["responses"]["401"].is_null());
        // Every 4xx everywhere has the one error shape.
        for (path, item) in v["paths"].as_object().unwrap() {
            for (method, op) in item.as_object().unwrap() {
                for (code, r) in op["responses"].as_object().unwrap() {
                    if code.starts_with('4') || code == "503" && path != "/readyz" {
                        assert_eq!(
                            r["content"]["application/json"]["schema"]["$ref"],
                            "#/components/schemas/ErrorBody",
                            "{method} {path} {code}"
                        );
                    }
                }
            }
        }
        // The goal: two alternatives that exclude each other, bounded by the tank.
        let s = &v["components"]["schemas"];
        assert_eq!(s["GoalRequest"]["oneOf"].as_array().map(Vec::len), Some(2));
        for alt in ["GoalPoint", "GoalFollow"] {
            assert_eq!(s[alt]["additionalProperties"], false, "{alt}: {}", s[alt]);
        }
        assert_eq!(s["GoalPoint"]["properties"]["x_m"]["minimum"], -0.38);
        assert_eq!(s["GoalPoint"]["properties"]["y_m"]["maximum"], 0.18);
        assert_eq!(s["Waypoint"]["properties"]["tolerance_m"]["minimum"], 0.03);
        assert_eq!(
            s["MissionRequest"]["properties"]["waypoints"]["minItems"],
            1
        );
        assert_eq!(s["MissionRequest"]["properties"]["tag"]["maxLength"], 64);
        // The lab's bodies: what the handlers refuse is outside the document.
        let t = tank();
        assert_eq!(s["SimReset"]["properties"]["x_m"]["minimum"], t.min.x);
        assert_eq!(s["SimReset"]["properties"]["y_m"]["maximum"], t.max.y);
        assert_eq!(s["ExperimentWait"]["properties"]["trial"]["minLength"], 1);
        assert_eq!(
            s["PlannerChoice"]["properties"]["kind"]["enum"],
            serde_json::json!(["greedy", "learned"])
        );
        assert_eq!(
            s["GoalPoint"]["required"],
            serde_json::json!(["x_m", "y_m"])
        );
        // The reset's ball path: its four kinds, closed, every point in the tank.
        assert_eq!(
            s["SimReset"]["properties"]["goal_path"]["oneOf"][1]["$ref"],
            "#/components/schemas/GoalPath",
            "{}",
            s["SimReset"]
        );
        let kinds = s["GoalPath"]["oneOf"].as_array().expect("GoalPath oneOf");
        let kind_of = |k: &serde_json::Value| k["properties"]["kind"]["enum"][0].clone();
        assert_eq!(
            kinds.iter().map(kind_of).collect::<Vec<_>>(),
            ["fixed", "line", "circle", "waypoints"]
        );
        for k in kinds {
            assert_eq!(k["additionalProperties"], false, "{k}");
            assert!(
                k["required"]
                    .as_array()
                    .is_some_and(|r| r.contains(&"kind".into())),
                "{k}"
            );
        }
        assert_eq!(kinds[0]["properties"]["x_m"]["maximum"], t.max.x);
        let point = &kinds[1]["properties"]["from_m"];
        assert_eq!(point["prefixItems"][0]["minimum"], t.min.x);
        assert_eq!(point["prefixItems"][1]["maximum"], t.max.y);
        assert_eq!(
            (&point["minItems"], &point["items"]),
            (&2.into(), &false.into())
        );
        assert_eq!(kinds[2]["properties"]["center_m"], *point);
        let points = &kinds[3]["properties"]["points_m"];
        assert_eq!((&points["items"], &points["minItems"]), (point, &1.into()));
    }

    #[test]
    fn openapi_lists_every_endpoint() {
        let doc = openapi().to_json().unwrap();
        for p in [
            "/status",
            "/goal",
            "/goals",
            "/mission",
            "/stop",
            "/resume",
            "/primitives/{name}/run",
            "/frame.jpg",
            "/readyz",
            "/trial",
        ] {
            assert!(doc.contains(&format!("\"{p}\"")), "{p} missing");
        }
        // The guard's answers are documented on the routes they can come from.
        let v: serde_json::Value = serde_json::from_str(&doc).unwrap();
        for code in ["401", "403", "413", "421"] {
            assert!(
                v["paths"]["/stop"]["post"]["responses"][code].is_object(),
                "POST /stop lacks {code}"
            );
        }
        assert!(v["paths"]["/status"]["get"]["responses"]["421"].is_object());
        assert_eq!(
            v["components"]["securitySchemes"]["bearer"]["scheme"], "bearer",
            "{doc}"
        );
        for (path, method) in [
            ("/resume", "post"),
            ("/calibrate", "post"),
            ("/primitives/{name}/run", "post"),
            ("/goal", "put"),
            ("/goal", "delete"),
            ("/trial", "post"),
            ("/trial", "delete"),
        ] {
            let op = &v["paths"][path][method];
            assert!(
                op["responses"]["401"].is_object(),
                "{method} {path} lacks 401"
            );
            assert!(
                op["responses"]["503"].is_null(),
                "{method} {path}: a command keeps reserved slots, never 503"
            );
            assert!(op["responses"]["505"].is_object(), "{method} {path}");
            assert!(op["responses"]["431"].is_object(), "{method} {path}");
            assert_eq!(op["security"][0]["bearer"], serde_json::json!([]));
        }
        assert!(v["paths"]["/stop"]["post"]["responses"]["503"].is_null());
        assert!(v["paths"]["/status"]["get"]["responses"]["503"].is_null());
        assert!(v["paths"]["/metrics"]["get"]["responses"]["503"].is_object());
        assert!(v["paths"]["/events"]["get"]["responses"]["503"].is_object());
    }

    /// The served document says what this daemon's token settings require.
    #[test]
    fn the_served_document_follows_the_token_setting() {
        let doc = |auth| {
            let mut api = openapi();
            apply_auth(&mut api, auth);
            serde_json::from_str::<serde_json::Value>(&api.to_json().unwrap()).unwrap()
        };
        let anonymous = serde_json::json!([{}]);
        let bearer = serde_json::json!([{"bearer": []}]);
        let open = doc(DocAuth::Open);
        for (path, method) in [("/goal", "put"), ("/stop", "post"), ("/status", "get")] {
            let op = &open["paths"][path][method];
            assert_eq!(op["security"], anonymous, "{method} {path}");
            assert!(op["responses"]["401"].is_null(), "{method} {path}");
        }
        let mutations = doc(DocAuth::Mutations);
        assert_eq!(mutations["paths"]["/goal"]["put"]["security"], bearer);
        assert!(mutations["paths"]["/goal"]["put"]["responses"]["401"].is_object());
        assert_eq!(mutations["paths"]["/status"]["get"]["security"], anonymous);
        assert!(mutations["paths"]["/status"]["get"]["responses"]["401"].is_null());
        let all = doc(DocAuth::Everything);
        assert_eq!(all["paths"]["/status"]["get"]["security"], bearer);
        assert!(all["paths"]["/status"]["get"]["responses"]["401"].is_object());
        // The probes, the page and the document never need one.
        for d in [&open, &mutations, &all] {
            assert_eq!(d["paths"]["/healthz"]["get"]["security"], anonymous);
            assert_eq!(d["paths"]["/openapi.json"]["get"]["security"], anonymous);
        }
    }
}
