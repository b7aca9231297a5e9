//! The JSON bodies of the HTTP API that are HTTP's own: the error body, the
//! command acknowledgement, health and readiness, and the `PUT /goal` request for
//! the OpenAPI document. The status document is [`crate::status::Status`]. They
//! are the contract with the page, scripts and the OpenAPI document (derived from
//! these types); they must not carry behaviour.

use serde::Serialize;
use utoipa::ToSchema;

use crate::control::MissionState;

/// The body of every 4xx answer.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ErrorBody {
    /// What was wrong and what to do about it.
    pub error: String,
}

/// The body of successful commands.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Ack {
    pub ok: bool,
    pub state: MissionState,
}

/// `GET /healthz` and `GET /readyz`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Health {
    pub ok: bool,
    /// What is not ready yet (empty when ready).
    pub waiting_for: Vec<String>,
}

/// The `PUT /goal` body, for the OpenAPI document (parsed by hand for precise
/// errors, with the same rules): a point or a target to follow, never both.
/// Each alternative forbids other keys, so a body matches at most one.
#[derive(Debug, Clone, serde::Deserialize, ToSchema)]
#[serde(untagged)]
#[allow(dead_code)]
pub enum GoalRequest {
    Point(GoalPoint),
    Follow(GoalFollow),
}

/// A point in the world frame, metres. The daemon's document bounds it by the
/// area the planner can reach (the tank minus its margin); a point outside it
/// gets 422 naming that area.
#[derive(Debug, Clone, serde::Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct GoalPoint {
    pub x_m: f64,
    pub y_m: f64,
    /// Names the goal's recording and result: 1 to 64 of `[A-Za-z0-9_.-]`.
    #[serde(default)]
    pub tag: Option<String>,
}

/// `{"follow": "goal_marker"}`: the goal marker, wherever the camera sees it.
#[derive(Debug, Clone, serde::Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct GoalFollow {
    pub follow: crate::control::FollowTarget,
    /// As for a point.
    #[serde(default)]
    pub tag: Option<String>,
}
