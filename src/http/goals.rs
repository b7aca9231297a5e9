//! The goal lifecycle's endpoints: `PUT /goal` (answering with the goal's id),
//! `GET /goal` (the active goal's feedback and the last result), `GET /goals`
//! (the results of the last goals), `PUT /mission` and `DELETE /mission`
//! (waypoints). They parse and answer; the mission actor decides (through the
//! [`crate::control::ControlHandle`]), so a goal the planner cannot reach gets
//! its 422 from [`crate::pilot::Mission`]. They must not keep state of their own.

use std::time::Instant;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use super::api::ErrorBody;
use super::{parse_goal, ApiError, AppState};
use crate::control::{GoalFeedback, GoalId, GoalRecord, MissionRequest, MissionState};

/// The answer to `PUT /goal` and `PUT /mission`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct GoalAck {
    pub ok: bool,
    pub state: MissionState,
    /// The new goal's id (in `GET /goal`, `GET /goals` and the recording).
    pub goal_id: GoalId,
}

/// `GET /goal`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct GoalView {
    /// The active goal (`null` when none is set).
    pub active: Option<GoalFeedback>,
    /// The result of the goal that ended last.
    pub last: Option<GoalRecord>,
}

/// `GET /goals`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct GoalsView {
    /// The results of the last goals (at most 32), oldest first.
    pub goals: Vec<GoalRecord>,
}

/// A tag names a trial in file names: short, and only `[A-Za-z0-9_.-]`.
pub fn check_tag(tag: &str) -> Result<(), ApiError> {
    if crate::control::is_short_name(tag) {
        Ok(())
    } else {
        Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("`tag` must be 1 to 64 characters of [A-Za-z0-9_.-], got {tag:?}"),
        ))
    }
}

/// Splits the optional `tag` off a `PUT /goal` body, then parses the goal.
pub fn parse_tagged_goal(
    body: &[u8],
    tank: &crate::geometry::Rect,
) -> Result<(crate::control::GoalSpec, Option<String>), ApiError> {
    let mut tag = None;
    if let Ok(serde_json::Value::Object(mut obj)) = serde_json::from_slice(body) {
        if let Some(t) = obj.remove("tag") {
            let rest = serde_json::to_vec(&obj).unwrap_or_default();
            if t.is_null() {
                return parse_goal(&rest, tank).map(|g| (g, None));
            }
            let Some(t) = t.as_str() else {
                return Err(ApiError::new(
                    StatusCode::BAD_REQUEST,
                    "`tag` must be a string",
                ));
            };
            check_tag(t)?;
            tag = Some(t.to_string());
            return parse_goal(&rest, tank).map(|g| (g, tag));
        }
    }
    parse_goal(body, tank).map(|g| (g, tag))
}

fn goal_ack(s: &AppState, goal_id: GoalId) -> Json<GoalAck> {
    Json(GoalAck {
        ok: true,
        state: s.status.borrow().status.state,
        goal_id,
    })
}

/// Sets the goal: a point in the tank (world frame, metres) or the goal marker,
/// with an optional `tag`. A point the planner cannot reach (outside the tank
/// minus its margin) gets 422 naming the reachable rectangle. A goal already set
/// ends `superseded`.
#[utoipa::path(put, path = "/goal", request_body = super::api::GoalRequest,
    responses((status = 200, body = GoalAck), (status = 400, body = ErrorBody), (status = 409, body = ErrorBody),
              (status = 422, description = "outside the tank or the area the planner can reach", body = ErrorBody)))]
pub async fn put_goal(
    State(s): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<GoalAck>, ApiError> {
    let (goal, tag) = parse_tagged_goal(&body?, &s.tank)?;
    let id = s.control.set_goal(goal, tag).await?;
    Ok(goal_ack(&s, id))
}

/// The active goal's feedback (id, plan, active waypoint, distance, primitives,
/// elapsed time, ETA) and the last goal's result.
#[utoipa::path(get, path = "/goal", responses((status = 200, body = GoalView)))]
pub async fn get_goal(State(s): State<AppState>) -> Json<GoalView> {
    let st = s.status.borrow().at(Instant::now());
    Json(GoalView {
        active: st.goal_feedback,
        last: st.last_goal,
    })
}

/// The results of the last goals, oldest first.
#[utoipa::path(get, path = "/goals", responses((status = 200, body = GoalsView)))]
pub async fn get_goals(State(s): State<AppState>) -> Json<GoalsView> {
    Json(GoalsView {
        goals: s.status.borrow().goals.clone(),
    })
}

/// Runs waypoints in order, each with its tolerance and dwell; `loop` starts
/// again at the first. Every waypoint must lie where the planner can reach
/// (else 422). A goal already set ends `superseded`.
#[utoipa::path(put, path = "/mission", request_body = MissionRequest,
    responses((status = 200, body = GoalAck), (status = 400, body = ErrorBody), (status = 409, body = ErrorBody),
              (status = 422, description = "a waypoint the planner cannot reach, a tolerance below the planner's, a dwell out of range, no or too many waypoints", body = ErrorBody)))]
pub async fn put_mission(
    State(s): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<GoalAck>, ApiError> {
    let m = parse_mission(&body?)?;
    let id = s.control.set_mission(m).await?;
    Ok(goal_ack(&s, id))
}

/// Parses a `PUT /mission` body and checks its tag; the waypoints are checked
/// against the reachable area by the mission ([`crate::pilot::Mission`]).
pub fn parse_mission(body: &[u8]) -> Result<MissionRequest, ApiError> {
    const SHAPE: &str = r#"send {"waypoints": [{"x_m": <m>, "y_m": <m>, "tolerance_m": <m, optional>, "dwell_s": <s, optional>}, ...], "loop": <bool, optional>, "tag": <string, optional>}"#;
    let m: MissionRequest = serde_json::from_slice(body).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("line {} column {}: {e}; {SHAPE}", e.line(), e.column()),
        )
    })?;
    if let Some(t) = &m.tag {
        check_tag(t)?;
    }
    Ok(m)
}

/// Cancels the goal or mission (as `DELETE /goal`); the robot stops. Idempotent.
#[utoipa::path(delete, path = "/mission", responses((status = 200, body = super::api::Ack)))]
pub async fn delete_mission(State(s): State<AppState>) -> Result<Json<super::api::Ack>, ApiError> {
    s.control.clear_goal().await?;
    Ok(super::ack(&s))
}

#[cfg(test)]
mod tests {
    use super::super::tests::tank;
    use super::*;
    use crate::geometry::Vec2;

    #[test]
    fn a_goal_may_carry_a_tag() {
        let (g, t) = parse_tagged_goal(br#"{"x_m":0.1,"y_m":0,"tag":"fig5-3"}"#, &tank()).unwrap();
        assert_eq!(g.point(), Some(Vec2::new(0.1, 0.0)));
        assert_eq!(t.as_deref(), Some("fig5-3"));
        let (_, t) = parse_tagged_goal(br#"{"x_m":0.1,"y_m":0}"#, &tank()).unwrap();
        assert_eq!(t, None);
        // `null` is no tag, as the OpenAPI document's optional string says.
        let (_, t) = parse_tagged_goal(br#"{"x_m":0.1,"y_m":0,"tag":null}"#, &tank()).unwrap();
        assert_eq!(t, None);
        for bad in [
            &br#"{"x_m":0.1,"y_m":0,"tag":"../x"}"#[..],
            br#"{"x_m":0.1,"y_m":0,"tag":7}"#,
            br#"{"x_m":0.1,"y_m":0,"tag":""}"#,
        ] {
            assert_eq!(parse_tagged_goal(bad, &tank()).unwrap_err().status, 400);
        }
    }
}
