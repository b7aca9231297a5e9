//! The fleet: what one daemon (or `brittlestar fleet`) knows of every rig it hears
//! over Zenoh ([`FleetView`], each rig's pose, mission state and link), the answer
//! a rig gives a command ([`CommandReply`]), and the [`FleetHandle`] through which
//! HTTP's `/fleet` and the command read the view and send a rig a goal. Also the
//! command's text table.
//!
//! It is the contract between the Zenoh shell (`src/zenoh/`), which fills the view
//! and carries goals, and its users (HTTP, `main.rs`); it imports neither side and
//! must not open a network session or decide whether a rig obeys.

use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, oneshot, watch};
use utoipa::ToSchema;

/// A rig's pose as the fleet shows it (world frame of that rig's tank).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FleetPose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_deg: f64,
}

/// One rig heard over Zenoh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RigView {
    pub rig: String,
    /// Heard from within `gone_after_ms` and its liveliness token present.
    pub live: bool,
    /// Since the last sample (pose or status) from it, milliseconds.
    pub last_heard_ms: u64,
    /// Its mission state (`GET /status`'s `state`), once a status arrived.
    pub state: Option<String>,
    pub pose: Option<FleetPose>,
    /// Its serial link to the robot (`up`, `down`, ...), once a status arrived.
    pub link: Option<String>,
    /// Its active goal's id.
    pub goal_id: Option<u64>,
    /// Distance to its goal, metres.
    pub distance_m: Option<f64>,
}

/// `GET /fleet/rigs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema, Default)]
pub struct FleetView {
    /// This daemon's own rig name (`null` for `brittlestar fleet`).
    pub this_rig: Option<String>,
    /// A rig not heard from for this long is shown gone, milliseconds.
    pub gone_after_ms: u64,
    /// Every rig heard since start, by name.
    pub rigs: Vec<RigView>,
}

/// A rig's answer to a goal or a stop, on `brittlestar/<rig>/goal/reply` (or
/// `stop/reply`); `/fleet` and `fleet --goal` pass it on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CommandReply {
    /// The `request_id` the command carried (`null` if it had none).
    pub request_id: Option<String>,
    pub ok: bool,
    /// What HTTP would have answered: 200, or 400 (malformed), 401 (no or wrong
    /// token), 409 (refused in this state), 413 (too large), 422 (unreachable).
    pub status: u16,
    /// The new goal's id (accepted goals).
    pub goal_id: Option<u64>,
    /// The rig's mission state after the command.
    pub state: Option<String>,
    /// Why it was refused.
    pub error: Option<String>,
}

/// Refusals of [`FleetHandle::send_goal`] before a rig answered.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FleetError {
    #[error("the Zenoh session has ended")]
    Closed,
    #[error("rig `{0}` did not answer within {1:?}")]
    NoReply(String, Duration),
    #[error("{0}")]
    BadRequest(String),
}

/// A goal for a rig, on its way to the Zenoh shell.
#[derive(Debug)]
pub struct FleetGoal {
    pub rig: String,
    /// The goal body (`{"x_m", "y_m"}` or `{"follow": "goal_marker"}`); the shell
    /// adds the token and a request id.
    pub goal: serde_json::Value,
    pub reply: oneshot::Sender<Result<CommandReply, FleetError>>,
}

/// The fleet view and a way to send goals; cheap to clone.
#[derive(Clone, Debug)]
pub struct FleetHandle {
    pub view: watch::Receiver<FleetView>,
    pub goals: mpsc::Sender<FleetGoal>,
}

impl FleetHandle {
    /// Sends `goal` to `rig` and waits for its answer (the shell's bound).
    pub async fn send_goal(
        &self,
        rig: &str,
        goal: serde_json::Value,
    ) -> Result<CommandReply, FleetError> {
        let (tx, rx) = oneshot::channel();
        self.goals
            .send(FleetGoal {
                rig: rig.to_string(),
                goal,
                reply: tx,
            })
            .await
            .map_err(|_| FleetError::Closed)?;
        rx.await.map_err(|_| FleetError::Closed)?
    }

    /// The view now.
    pub fn current(&self) -> FleetView {
        self.view.borrow().clone()
    }
}

/// `brittlestar fleet`: list the rigs heard over Zenoh, or send one a goal.
#[derive(Debug, Clone, clap::Args)]
pub struct FleetArgs {
    /// A daemon config whose `[zenoh]` section (mode, endpoints, scouting, token)
    /// to join with; without it: a peer with multicast scouting.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Endpoints to connect to (added to the config's), e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoints to listen on (added to the config's).
    #[arg(long)]
    pub listen: Vec<String>,
    /// No multicast scouting: only the endpoints.
    #[arg(long)]
    pub no_scouting: bool,
    /// How long to listen before printing, milliseconds; with `--goal`, the most
    /// to wait for RIG to be heard before sending (it is sent as soon as it is).
    #[arg(long, default_value_t = 1500)]
    pub wait_ms: u64,
    /// Print the view as JSON (`GET /fleet/rigs`'s document) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Send RIG a goal at (X, Y) metres in its world frame, print its reply (exit 1
    /// when refused). The token comes from the config or BRITTLESTAR_ZENOH_TOKEN.
    #[arg(long, num_args = 3, value_names = ["RIG", "X", "Y"], allow_hyphen_values = true)]
    pub goal: Option<Vec<String>>,
}

/// The command once joined: prints the view after listening `wait_ms`, or sends
/// the goal as soon as its rig is heard (at most `wait_ms` later; then it is sent
/// anyway, and no reply within the shell's bound is the error). Returns the exit
/// code.
pub async fn run(args: &FleetArgs, fleet: FleetHandle) -> anyhow::Result<u8> {
    let wait = Duration::from_millis(args.wait_ms);
    if let Some(goal) = &args.goal {
        let [rig, x, y] = goal.as_slice() else {
            anyhow::bail!("--goal takes RIG X Y");
        };
        let num = |v: &str| {
            v.parse::<f64>()
                .map_err(|_| anyhow::anyhow!("--goal: {v:?} is not a number of metres"))
        };
        let body = serde_json::json!({"x_m": num(x)?, "y_m": num(y)?});
        if !heard(&fleet, rig, wait).await {
            tracing::warn!("{rig} not heard within {} ms; sending anyway", args.wait_ms);
        }
        let reply = fleet.send_goal(rig, body).await?;
        println!("{}", serde_json::to_string(&reply)?);
        return Ok(if reply.ok { 0 } else { 1 });
    }
    tokio::time::sleep(wait).await;
    let view = fleet.current();
    if args.json {
        println!("{}", serde_json::to_string(&view)?);
    } else {
        print!("{}", render_table(&view));
    }
    Ok(0)
}

/// Whether `rig` is live in the fleet's view now or becomes so within `within`.
async fn heard(fleet: &FleetHandle, rig: &str, within: Duration) -> bool {
    let mut view = fleet.view.clone();
    let live = async {
        view.wait_for(|v| v.rigs.iter().any(|r| r.rig == rig && r.live))
            .await
            .is_ok()
    };
    tokio::time::timeout(within, live).await.unwrap_or(false)
}

/// Whether `name` can be a `<rig>`: 1 to 64 characters of `[A-Za-z0-9_.-]` (no
/// `/`, and none of Zenoh's wildcard or verbatim characters `*`, `$`, `?`, `#`, `@`).
pub fn check_rig_name(name: &str) -> Result<(), String> {
    if crate::control::is_short_name(name) {
        Ok(())
    } else {
        Err(format!(
            "a rig name is 1 to 64 characters of [A-Za-z0-9_.-], got {name:?}"
        ))
    }
}

/// The table `brittlestar fleet` prints.
pub fn render_table(view: &FleetView) -> String {
    let mut out = format!(
        "{:<20} {:<5} {:<8} {:<8} {:>8} {:>8} {:>7} {:>9}\n",
        "RIG", "SEEN", "STATE", "LINK", "X_M", "Y_M", "THETA", "HEARD_MS"
    );
    if view.rigs.is_empty() {
        out.push_str("(no rig heard)\n");
    }
    for r in &view.rigs {
        let num = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |v| format!("{v:.p$}"));
        out.push_str(&format!(
            "{:<20} {:<5} {:<8} {:<8} {:>8} {:>8} {:>7} {:>9}\n",
            r.rig,
            if r.live { "live" } else { "gone" },
            r.state.as_deref().unwrap_or("-"),
            r.link.as_deref().unwrap_or("-"),
            num(r.pose.as_ref().map(|p| p.x_m), 3),
            num(r.pose.as_ref().map(|p| p.y_m), 3),
            num(r.pose.as_ref().map(|p| p.theta_deg), 1),
            r.last_heard_ms,
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_shows_live_and_gone_rigs() {
        let view = FleetView {
            this_rig: None,
            gone_after_ms: 3000,
            rigs: vec![
                RigView {
                    rig: "tank-1".into(),
                    live: true,
                    last_heard_ms: 40,
                    state: Some("seeking".into()),
                    pose: Some(FleetPose {
                        x_m: 0.1234,
                        y_m: -0.05,
                        theta_deg: 12.34,
                    }),
                    link: Some("up".into()),
                    goal_id: Some(1),
                    distance_m: Some(0.1),
                },
                RigView {
                    rig: "tank-2".into(),
                    live: false,
                    last_heard_ms: 4100,
                    state: None,
                    pose: None,
                    link: None,
                    goal_id: None,
                    distance_m: None,
                },
            ],
        };
        let t = render_table(&view);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 3, "{t}");
        assert!(lines[1].starts_with("tank-1") && lines[1].contains("live"));
        assert!(lines[1].contains("0.123") && lines[1].contains("12.3"));
        assert!(lines[2].contains("gone") && lines[2].contains("4100"));
        assert!(render_table(&FleetView::default()).contains("no rig heard"));
    }
}
