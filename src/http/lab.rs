//! The lab's endpoints for scripted experiments: the planner choice
//! (`GET`/`PUT /planner`, planners A/B), the operator's "ready"
//! handshake (`GET`/`PUT /experiment`, `POST /experiment/ready`, held in an
//! [`ExperimentGate`]) and, only when the daemon runs on the simulator,
//! `POST /sim/reset`, which clears the goal and puts the simulated robot down at
//! a trial's start through the simulator's control port ([`SimControl`]).
//!
//! It owns the gate's small state and these bodies; it must not decide motion
//! (the goal is cleared through the [`crate::control::ControlHandle`]) and must
//! not read simulator state: where the robot is comes from the camera as
//! always, the control port only answers where it put the robot.

use std::sync::Mutex;
use std::time::Duration;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::State;
use axum::http::StatusCode;
use axum::middleware;
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::api::ErrorBody;
use super::{guard, ApiError, AppState};
use crate::control::MissionState;
use crate::geometry::{Pose2, Vec2};
use crate::planner::PlannerKind;
use crate::sim::{GoalPath, Placement, SimControl};

/// `GET /experiment`: whether an experiment waits for the operator.
#[derive(Debug, Clone, Default, PartialEq, Serialize, ToSchema)]
pub struct ExperimentView {
    /// An experiment runner waits for the operator's "ready" (the page shows a
    /// button; `POST /experiment/ready` answers it).
    pub waiting_for_ready: bool,
    /// The experiment that waits (its name), if any.
    pub experiment: Option<String>,
    /// The trial that waits to start (its tag), if any.
    pub trial: Option<String>,
    /// The operator said ready since the last `PUT /experiment`.
    pub ready: bool,
}

/// The `PUT /experiment` body: the runner starts or stops waiting.
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExperimentWait {
    /// `true`: wait for the operator from now on (and forget an earlier
    /// "ready"); `false`: stop waiting (e.g. the terminal's key came first).
    pub waiting: bool,
    #[serde(default)]
    pub experiment: Option<String>,
    #[serde(default)]
    pub trial: Option<String>,
}

/// The operator-ready handshake between an experiment runner and the page.
#[derive(Debug, Default)]
pub struct ExperimentGate {
    view: Mutex<ExperimentView>,
}

impl ExperimentGate {
    pub fn view(&self) -> ExperimentView {
        self.lock().clone()
    }

    /// The runner starts (or stops) waiting.
    pub fn set(&self, w: ExperimentWait) -> ExperimentView {
        let mut v = self.lock();
        *v = if w.waiting {
            ExperimentView {
                waiting_for_ready: true,
                experiment: w.experiment,
                trial: w.trial,
                ready: false,
            }
        } else {
            ExperimentView {
                ready: v.ready,
                ..ExperimentView::default()
            }
        };
        v.clone()
    }

    /// The operator says ready; refused when nothing waits.
    pub fn ready(&self) -> Result<ExperimentView, ApiError> {
        let mut v = self.lock();
        if !v.waiting_for_ready {
            return Err(ApiError::new(
                StatusCode::CONFLICT,
                "no experiment is waiting for ready (GET /experiment)",
            ));
        }
        v.waiting_for_ready = false;
        v.ready = true;
        Ok(v.clone())
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, ExperimentView> {
        self.view.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The `POST /sim/reset` body.
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SimReset {
    /// Where to put the robot (world frame, metres; inside the tank).
    pub x_m: f64,
    pub y_m: f64,
    /// Its heading, degrees.
    #[serde(default)]
    pub theta_deg: f64,
    /// Restart the simulated robot's noise from this seed (same seed, same
    /// trial); absent: the noise goes on. An integer in 0..=2^53-1 (the
    /// integers every JSON client holds exactly; `7.0` is 7).
    #[serde(default, deserialize_with = "seed_in_json_range")]
    #[schema(minimum = 0, maximum = 9007199254740991.0)]
    pub seed: Option<u64>,
    /// The floating goal ball's path from now on (world frame; `kind` is
    /// `fixed`, `line`, `circle` or `waypoints`, as `[camera.goal_path]`), its
    /// clock starting now; absent: no ball. Every point is bounded by the tank
    /// in the served document; a circle must also stay inside it (422).
    #[serde(default)]
    pub goal_path: Option<GoalPath>,
}

/// The largest seed: 2^53 - 1, the last integer a JSON number holds exactly
/// in every client.
pub const MAX_SEED: u64 = (1 << 53) - 1;

/// A seed given as a JSON integer, or as a number with no fraction (`7.0`),
/// in 0..=[`MAX_SEED`].
fn seed_in_json_range<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
    use serde::de::Error;
    let Some(n) = Option::<serde_json::Number>::deserialize(d)? else {
        return Ok(None);
    };
    let seed = match (n.as_u64(), n.as_f64()) {
        (Some(u), _) => Some(u),
        (None, Some(f)) if f.fract() == 0.0 && (0.0..=MAX_SEED as f64).contains(&f) => {
            Some(f as u64)
        }
        _ => None,
    };
    match seed {
        Some(s) if s <= MAX_SEED => Ok(Some(s)),
        _ => Err(D::Error::custom(format!(
            "`seed` must be an integer in 0..={MAX_SEED}, got {n}"
        ))),
    }
}

/// The answer to `POST /sim/reset`: where the simulator put the robot (inside
/// the walls). The tracker sees it there within a few frames.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct SimResetAck {
    pub ok: bool,
    pub state: MissionState,
    pub x_m: f64,
    pub y_m: f64,
    pub theta_deg: f64,
}

/// `GET /planner` and the answer to `PUT /planner`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct PlannerView {
    /// The planner in use: `greedy` (the paper's Algorithm 1) or `learned`.
    pub kind: String,
    /// What `PUT /planner` accepts.
    pub available: Vec<String>,
}

/// The `PUT /planner` body.
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PlannerChoice {
    /// `greedy` or `learned`.
    pub kind: String,
}

/// The planners `PUT /planner` takes (the OpenAPI document's enum too).
pub const PLANNER_CHOICES: [&str; 2] = ["greedy", "learned"];

fn planner_view(kind: PlannerKind) -> Json<PlannerView> {
    Json(PlannerView {
        kind: kind.as_str().into(),
        available: PLANNER_CHOICES.iter().map(|k| k.to_string()).collect(),
    })
}

/// The planner in use.
#[utoipa::path(get, path = "/planner", responses((status = 200, body = PlannerView)))]
pub async fn get_planner(State(s): State<AppState>) -> Result<Json<PlannerView>, ApiError> {
    Ok(planner_view(s.control.planner(None).await?))
}

/// Chooses the planner for the next goals (planners A/B). Only with no goal set
/// (409 otherwise). A planner switched away from keeps what it learned.
#[utoipa::path(put, path = "/planner", request_body = PlannerChoice,
    responses((status = 200, body = PlannerView), (status = 400, body = ErrorBody),
              (status = 409, description = "a goal is set", body = ErrorBody),
              (status = 422, description = "not a planner the daemon has", body = ErrorBody)))]
pub async fn put_planner(
    State(s): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<PlannerView>, ApiError> {
    let c: PlannerChoice = json_body(body, r#"send {"kind": "greedy" | "learned"}"#)?;
    let kind = match c.kind.parse::<PlannerKind>() {
        Ok(PlannerKind::Oracle) => return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "the oracle planner knows the simulator's truth: only `brittlestar sim-bench` has it",
        )),
        Ok(k) => k,
        Err(e) => return Err(ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e)),
    };
    Ok(planner_view(s.control.planner(Some(kind)).await?))
}

fn json_body<T: serde::de::DeserializeOwned>(
    body: Result<Bytes, BytesRejection>,
    shape: &str,
) -> Result<T, ApiError> {
    let body = body?;
    serde_json::from_slice(&body).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("line {} column {}: {e}; {shape}", e.line(), e.column()),
        )
    })
}

/// Whether an experiment waits for the operator's "ready".
#[utoipa::path(get, path = "/experiment", responses((status = 200, body = ExperimentView)))]
pub async fn get_experiment(State(s): State<AppState>) -> Json<ExperimentView> {
    Json(s.experiment.view())
}

/// An experiment runner starts (`waiting: true`, with the trial) or stops
/// waiting for the operator.
#[utoipa::path(put, path = "/experiment", request_body = ExperimentWait,
    responses((status = 200, body = ExperimentView), (status = 400, body = ErrorBody)))]
pub async fn put_experiment(
    State(s): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<ExperimentView>, ApiError> {
    let w: ExperimentWait = json_body(
        body,
        r#"send {"waiting": <bool>, "experiment": <string, optional>, "trial": <string, optional>}"#,
    )?;
    for t in [&w.experiment, &w.trial].into_iter().flatten() {
        super::goals::check_tag(t)?;
    }
    Ok(Json(s.experiment.set(w)))
}

/// The operator is ready: the waiting experiment starts its trial (the page's
/// "ready" button). 409 when nothing waits.
#[utoipa::path(post, path = "/experiment/ready",
    responses((status = 200, body = ExperimentView), (status = 409, body = ErrorBody)))]
pub async fn post_experiment_ready(
    State(s): State<AppState>,
) -> Result<Json<ExperimentView>, ApiError> {
    Ok(Json(s.experiment.ready()?))
}

/// Simulator only (404 on a rig): clears the goal (the robot stops), then puts
/// the simulated robot down at rest at the given pose, optionally restarting
/// its noise from `seed`, so each trial of an experiment starts at its seeded
/// start. 409 while a primitive run by hand still holds the robot.
#[utoipa::path(post, path = "/sim/reset", request_body = SimReset,
    responses((status = 200, body = SimResetAck), (status = 400, body = ErrorBody),
              (status = 404, description = "not on the simulator", body = ErrorBody),
              (status = 409, body = ErrorBody),
              (status = 422, description = "outside the tank", body = ErrorBody)))]
pub async fn post_sim_reset(
    State(s): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<SimResetAck>, ApiError> {
    let Some(sim) = s.sim.clone() else {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "POST /sim/reset exists only on the simulator ([link] port = \"sim\")",
        ));
    };
    let r: SimReset = json_body(
        body,
        r#"send {"x_m": <m>, "y_m": <m>, "theta_deg": <deg, optional>, "seed": <integer 0..=2^53-1, optional>}"#,
    )?;
    if ![r.x_m, r.y_m, r.theta_deg].iter().all(|v| v.is_finite()) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "x_m, y_m and theta_deg must be finite",
        ));
    }
    if !s.tank.contains(Vec2::new(r.x_m, r.y_m)) {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "({}, {}) m is outside the tank: x_m in [{}, {}], y_m in [{}, {}]",
                r.x_m, r.y_m, s.tank.min.x, s.tank.max.x, s.tank.min.y, s.tank.max.y
            ),
        ));
    }
    if let Some(path) = &r.goal_path {
        if matches!(path, GoalPath::Waypoints { points_m, .. } if points_m.is_empty()) {
            return Err(ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "goal_path: waypoints need at least one point in points_m",
            ));
        }
        // The ball must stay in the tank (checked over its first ten minutes).
        if let Some(t) = (0..=600).find(|t| !s.tank.contains(path.goal_at(f64::from(*t)))) {
            return Err(ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("goal_path leaves the tank (at {t} s)"),
            ));
        }
    }
    // A primitive run by hand is not a goal: the reset does not stop it.
    if s.status.borrow().status.state == MissionState::Manual {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "a primitive run by hand is moving the robot (state manual); try again when it \
             has ended (state idle)",
        ));
    }
    s.control.clear_goal().await?;
    // The goal's primitive is aborted with every SMA off; wait for it to wind
    // down (`primitive_running`) and the robot to report everything off.
    let mut settled = false;
    for _ in 0..40 {
        let (running, on) = {
            let st = s.status.borrow();
            (st.status.primitive_running, st.status.safety.on_mask)
        };
        if on == 0 && !running {
            settled = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    if !settled {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "the robot is still moving after the goal was cleared; try again when it is idle",
        ));
    }
    place(&sim, &r, &s).await
}

async fn place(
    sim: &SimControl,
    r: &SimReset,
    s: &AppState,
) -> Result<Json<SimResetAck>, ApiError> {
    let at = Placement {
        pose: Pose2 {
            position: Vec2::new(r.x_m, r.y_m),
            theta_rad: r.theta_deg.to_radians(),
        },
        noise_seed: r.seed,
        goal_path: r.goal_path.clone(),
    };
    let placed = tokio::time::timeout(Duration::from_secs(2), sim.place(at))
        .await
        .ok()
        .and_then(Result::ok)
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "the simulator did not place the robot within 2 s",
            )
        })?;
    Ok(Json(SimResetAck {
        ok: true,
        state: s.status.borrow().status.state,
        x_m: placed.position.x,
        y_m: placed.position.y,
        theta_deg: placed.theta_rad.to_degrees(),
    }))
}

/// The lab's routes; `/sim/reset` only when the daemon owns a simulated robot
/// (elsewhere it is an unknown path: 404).
pub fn routes(state: &AppState) -> Router<AppState> {
    let auth = middleware::from_fn_with_state(state.clone(), guard::require_token);
    let read = middleware::from_fn_with_state(state.clone(), guard::require_read_token);
    let mut r = Router::new()
        .route(
            "/experiment",
            get(get_experiment)
                .route_layer(read.clone())
                .merge(axum::routing::put(put_experiment).route_layer(auth.clone())),
        )
        .route(
            "/planner",
            get(get_planner)
                .route_layer(read.clone())
                .merge(axum::routing::put(put_planner).route_layer(auth.clone())),
        )
        .route(
            "/experiment/ready",
            post(post_experiment_ready).route_layer(auth.clone()),
        );
    if state.sim.is_some() {
        r = r.route("/sim/reset", post(post_sim_reset).route_layer(auth));
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seed_is_an_exact_json_integer() {
        let seed = |body: &str| serde_json::from_str::<SimReset>(body).map(|r| r.seed);
        assert_eq!(seed(r#"{"x_m":0,"y_m":0,"seed":7}"#).unwrap(), Some(7));
        assert_eq!(
            seed(r#"{"x_m":0,"y_m":0,"seed":870914.0}"#).unwrap(),
            Some(870914)
        );
        assert_eq!(seed(r#"{"x_m":0,"y_m":0,"seed":null}"#).unwrap(), None);
        assert_eq!(seed(r#"{"x_m":0,"y_m":0}"#).unwrap(), None);
        let max = format!(r#"{{"x_m":0,"y_m":0,"seed":{MAX_SEED}}}"#);
        assert_eq!(seed(&max).unwrap(), Some(MAX_SEED));
        for bad in [
            "9007199254740992",
            "9223372036854775808",
            "-1",
            "1.5",
            "1e300",
        ] {
            let e = seed(&format!(r#"{{"x_m":0,"y_m":0,"seed":{bad}}}"#)).unwrap_err();
            assert!(
                e.to_string().contains("`seed` must be an integer"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn ready_answers_only_a_waiting_runner_and_is_forgotten_on_the_next_wait() {
        let g = ExperimentGate::default();
        assert_eq!(g.ready().unwrap_err().status, StatusCode::CONFLICT);
        let v = g.set(ExperimentWait {
            waiting: true,
            experiment: Some("fig5".into()),
            trial: Some("fig5-t0-r0".into()),
        });
        assert!(v.waiting_for_ready && !v.ready);
        let v = g.ready().unwrap();
        assert!(!v.waiting_for_ready && v.ready);
        assert_eq!(g.ready().unwrap_err().status, StatusCode::CONFLICT);
        let v = g.set(ExperimentWait {
            waiting: true,
            experiment: None,
            trial: Some("t1".into()),
        });
        assert!(!v.ready, "an earlier ready does not start the next trial");
        let v = g.set(ExperimentWait {
            waiting: false,
            experiment: None,
            trial: None,
        });
        assert!(!v.waiting_for_ready && v.trial.is_none());
    }
}
