//! The trial endpoints of rig mode (`learn-primitives --url`, docs/learning.md):
//! `POST /trial` takes a trial library (the text of a primitives TOML file) and
//! which of its primitives to play how many times; `GET /trial` is the current
//! or last trial with what the camera measured; `DELETE /trial` ends it.
//!
//! It parses the body and puts the library through the daemon's own loader and
//! safety validation against the daemon's `[safety]` ([`trial::load_library`],
//! on the blocking pool); a library that breaks a rule is refused with 422 and
//! the rule. It must not play anything itself: the accepted plan goes to the
//! mission actor ([`crate::control::ControlHandle::start_trial`]), whose pilot
//! core plays it through the executor and the safety supervisor. A trial library
//! never replaces the daemon's own.

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::State;
use axum::http::StatusCode;
use axum::middleware;
use axum::routing::get;
use axum::{Json, Router};
use serde::Deserialize;
use utoipa::ToSchema;

use super::api::ErrorBody;
use super::{guard, ApiError, AppState};
use crate::trial::{self, TrialView};

/// The `POST /trial` body.
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TrialRequest {
    /// The trial library: the text of a primitives TOML file, in the format of
    /// `config/primitives.toml` (`[timing]`, `[template]`, `[[primitives]]`), at
    /// most 10 primitives. Loaded and validated as the daemon's own library is
    /// at start-up.
    #[schema(min_length = 1)]
    pub library: String,
    /// Which of its primitives to play, each named once, in this order (default:
    /// all of them, in file order).
    #[serde(default)]
    #[schema(min_items = 1, max_items = 10)]
    pub primitives: Option<Vec<String>>,
    /// Back-to-back iterations of each; primitives times iterations at most 25.
    #[schema(minimum = 1, maximum = 5)]
    #[serde(deserialize_with = "whole_count")]
    pub iterations: u32,
}

/// A whole number: JSON Schema's `integer` admits `2.0`, so the body may too;
/// a fraction, a negative or a number past `u32` is refused (the range itself
/// is checked with its own message).
fn whole_count<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    let v = f64::deserialize(d)?;
    if v.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(&v) {
        Ok(v as u32)
    } else {
        Err(serde::de::Error::custom(format!(
            "{v} is not a whole number of iterations"
        )))
    }
}

const SHAPE: &str = r#"send {"library": "<primitives TOML>", "primitives": ["lead0", ...] (optional), "iterations": 1..5}"#;

/// Plays a trial library's primitives back to back, measured by the camera
/// (only when idle: no goal, mission, manual primitive or other trial; link up
/// and the robot in view). Answers at once with the running trial; poll
/// `GET /trial` for its iterations. The daemon's own library stays in use.
#[utoipa::path(post, path = "/trial", request_body = TrialRequest,
    responses((status = 202, description = "the trial runs", body = TrialView),
              (status = 400, description = "not a trial body", body = ErrorBody),
              (status = 409, description = "not idle, e-stop latched, link down or the robot not in view", body = ErrorBody),
              (status = 422, description = "the library is refused by the loader or the safety validation (the message names the rule), or names an unknown primitive", body = ErrorBody)))]
pub async fn post_trial(
    State(s): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<TrialView>), ApiError> {
    let body = body?;
    let req: TrialRequest = serde_json::from_slice(&body).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("line {} column {}: {e}; {SHAPE}", e.line(), e.column()),
        )
    })?;
    let unprocessable = |m: String| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, m);
    // The bounds first: they are cheap, and bound the validation's work.
    if !(1..=trial::MAX_TRIAL_ITERATIONS).contains(&req.iterations) {
        return Err(unprocessable(format!(
            "iterations must be 1 to {}, got {}",
            trial::MAX_TRIAL_ITERATIONS,
            req.iterations
        )));
    }
    let limits = s.trial_limits.clone();
    let TrialRequest {
        library,
        primitives,
        iterations,
    } = req;
    let plan = tokio::task::spawn_blocking(move || {
        let lib = trial::load_library(&library, &limits)?;
        trial::plan(&lib, primitives.as_deref(), iterations)
    })
    .await
    .map_err(|e| unprocessable(format!("the trial library could not be checked: {e}")))?
    .map_err(unprocessable)?;
    let view = s.control.start_trial(plan).await?;
    Ok((StatusCode::ACCEPTED, Json(view)))
}

/// The current or last trial: its state, every measured iteration (camera
/// poses at launch and after the settle tail, the displacement in the robot's
/// frame, the cycle) and each primitive's figures. 404 before the first trial.
#[utoipa::path(get, path = "/trial",
    responses((status = 200, body = TrialView), (status = 404, body = ErrorBody)))]
pub async fn get_trial(State(s): State<AppState>) -> Result<Json<TrialView>, ApiError> {
    s.control.trial().await?.map(Json).ok_or_else(no_trial)
}

/// Ends the running trial: the iteration in flight is aborted with every SMA
/// off; the trial as it ended (idempotent). 404 before the first trial.
#[utoipa::path(delete, path = "/trial",
    responses((status = 200, body = TrialView), (status = 404, body = ErrorBody)))]
pub async fn delete_trial(State(s): State<AppState>) -> Result<Json<TrialView>, ApiError> {
    s.control
        .cancel_trial()
        .await?
        .map(Json)
        .ok_or_else(no_trial)
}

fn no_trial() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no trial has run since the daemon started (POST /trial starts one)",
    )
}

/// `/trial`: the command (`POST`, `DELETE`) behind the token, the read behind
/// the read token.
pub fn routes(state: &AppState) -> Router<AppState> {
    let auth = middleware::from_fn_with_state(state.clone(), guard::require_token);
    let read = middleware::from_fn_with_state(state.clone(), guard::require_read_token);
    Router::new().route(
        "/trial",
        get(get_trial).route_layer(read).merge(
            axum::routing::post(post_trial)
                .delete(delete_trial)
                .route_layer(auth),
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_body_is_strict() {
        let ok: TrialRequest =
            serde_json::from_str(r#"{"library":"x","iterations":2}"#).expect("a body");
        // JSON Schema's integer admits 2.0 (schemathesis sends it).
        let whole: TrialRequest =
            serde_json::from_str(r#"{"library":"x","iterations":2.0}"#).expect("a body");
        assert_eq!(whole.iterations, 2);
        assert_eq!(ok.primitives, None);
        for bad in [
            r#"{"library":"x"}"#,
            r#"{"library":"x","iterations":-1}"#,
            r#"{"library":"x","iterations":2.5}"#,
            r#"{"library":"x","iterations":2,"extra":1}"#,
            r#"{"library":1,"iterations":2}"#,
        ] {
            assert!(serde_json::from_str::<TrialRequest>(bad).is_err(), "{bad}");
        }
    }
}
