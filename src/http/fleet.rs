//! The fleet's endpoints: `GET /fleet` (the page, `web/fleet.html`),
//! `GET /fleet/rigs` (every rig this daemon hears over Zenoh) and
//! `PUT /fleet/rigs/{rig}/goal` (a goal sent to one rig over Zenoh, answered with
//! that rig's reply).
//!
//! It parses and answers; the Zenoh shell carries the goal ([`FleetHandle`]) and
//! the rig itself decides. It must not keep state of its own.

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::middleware;
use axum::routing::{get, put};
use axum::{Json, Router};

use super::api::ErrorBody;
use super::{guard, ApiError, AppState};
use crate::fleet::{CommandReply, FleetError, FleetHandle, FleetView};

fn handle(s: &AppState) -> Result<&FleetHandle, ApiError> {
    s.fleet.as_ref().ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "Zenoh is off on this daemon: set [zenoh] enabled = true (docs/zenoh.md)",
        )
    })
}

/// The rigs heard over Zenoh: name, live or gone, mission state, pose, link.
#[utoipa::path(get, path = "/fleet/rigs",
    responses((status = 200, body = FleetView), (status = 404, description = "Zenoh is off on this daemon", body = ErrorBody)))]
pub async fn get_rigs(State(s): State<AppState>) -> Result<Json<FleetView>, ApiError> {
    Ok(Json(handle(&s)?.current()))
}

/// Sends a goal (`{"x_m", "y_m"}` or `{"follow": "goal_marker"}`, as `PUT /goal`)
/// to `rig` over Zenoh with this daemon's `[zenoh] token`. 200 carries the rig's
/// reply, accepted or not (`ok`, and the status the rig's HTTP would have given);
/// 504 when the rig did not answer within 3 s.
#[utoipa::path(put, path = "/fleet/rigs/{rig}/goal", params(("rig" = String, Path, description = "The rig's name")),
    request_body = super::api::GoalRequest,
    responses((status = 200, body = CommandReply), (status = 400, body = ErrorBody),
              (status = 404, description = "Zenoh is off on this daemon", body = ErrorBody),
              (status = 504, description = "The rig did not answer", body = ErrorBody)))]
pub async fn put_rig_goal(
    State(s): State<AppState>,
    Path(rig): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<CommandReply>, ApiError> {
    let fleet = handle(&s)?.clone();
    let body = body?;
    crate::fleet::check_rig_name(&rig).map_err(|m| ApiError::new(StatusCode::BAD_REQUEST, m))?;
    let goal: serde_json::Value = serde_json::from_slice(&body).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!(
                "malformed JSON at line {} column {}: {e}",
                e.line(),
                e.column()
            ),
        )
    })?;
    if !goal.is_object() {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            r#"the body must be a JSON object: {"x_m": <number>, "y_m": <number>} or {"follow": "goal_marker"}"#,
        ));
    }
    match fleet.send_goal(&rig, goal).await {
        Ok(reply) => Ok(Json(reply)),
        Err(FleetError::BadRequest(m)) => Err(ApiError::new(StatusCode::BAD_REQUEST, m)),
        Err(e) => Err(ApiError::new(StatusCode::GATEWAY_TIMEOUT, e.to_string())),
    }
}

/// The fleet's routes (the page is [`crate::web::fleet`]).
pub fn routes(state: &AppState) -> Router<AppState> {
    let auth = middleware::from_fn_with_state(state.clone(), guard::require_token);
    let read = middleware::from_fn_with_state(state.clone(), guard::require_read_token);
    Router::new()
        .route("/fleet", get(crate::web::fleet))
        .route("/fleet/rigs", get(get_rigs).route_layer(read))
        .route(
            "/fleet/rigs/{rig}/goal",
            put(put_rig_goal).route_layer(auth),
        )
}
