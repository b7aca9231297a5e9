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

/// The `PUT /goal` body, for the OpenAPI document (parsed by hand for precise errors).
#[derive(Debug, Clone, serde::Deserialize, ToSchema)]
#[serde(untagged)]
#[allow(dead_code)]
pub enum GoalRequest {
    /// A point in the world frame, inside the area the planner can reach.
    Point {
        x_m: f64,
        y_m: f64,
        /// Names the goal's recording and result: 1 to 64 of `[A-Za-z0-9_.-]`.
        #[serde(default)]
        tag: Option<String>,
    },
    /// `{"follow": "goal_marker"}`.
    Follow {
        follow: crate::control::FollowTarget,
        #[serde(default)]
        tag: Option<String>,
    },
}
