//! The async shell over the Zenoh session (only with the `zenoh` cargo feature):
//! opening the session from `[zenoh]`, the rig loop (publishes pose, status,
//! events, goal feedback and frames; answers status queries; obeys goals and
//! stops that [`command::decide`] accepts, through the [`ControlHandle`]) and the
//! observer loop (fills the [`FleetTable`] from every rig's keys and liveliness
//! tokens, and carries [`FleetGoal`]s out and their replies back).
//!
//! It only routes: every rule is in the sans-IO modules beside it. It takes the
//! daemon's watch channels and control handle and nothing else, and must not
//! block the runtime or panic on what it receives.

use std::collections::HashMap;
use std::time::{Duration, Instant, SystemTime};

use ::zenoh::bytes::Encoding;
use ::zenoh::sample::SampleKind;
use ::zenoh::Session;
use anyhow::anyhow;
use tokio::sync::{mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};

use super::command::{self, Command, CommandPolicy};
use super::config::{check_rig_name, ZenohConfig, ZenohMode};
use super::keys::{self, key};
use super::payload::{pose_msg, EventTracker, RateGate};
use super::table::FleetTable;
use super::RigInputs;
use crate::control::GoalFeedback;
use crate::fleet::{CommandReply, FleetError, FleetGoal, FleetHandle, FleetView};
use crate::geometry::Rect;

/// How long a goal sent to a rig waits for its reply.
pub const REPLY_TIMEOUT: Duration = Duration::from_secs(3);
/// Status (and goal feedback) go out at most this often, and at least every
/// [`HEARTBEAT`] while nothing changes.
const STATUS_HZ: f64 = 5.0;
const HEARTBEAT: Duration = Duration::from_secs(1);

fn zerr(e: ::zenoh::Error) -> anyhow::Error {
    anyhow!("zenoh: {e}")
}

/// The session `[zenoh]` describes: mode, endpoints, scouting.
pub async fn open_session(cfg: &ZenohConfig) -> anyhow::Result<Session> {
    let mut c = ::zenoh::Config::default();
    let set = |c: &mut ::zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("zenoh config `{k}` = {v}: {e}"))
    };
    set(&mut c, "mode", json(cfg.mode.as_str()))?;
    set(&mut c, "connect/endpoints", json(&cfg.connect))?;
    set(&mut c, "listen/endpoints", json(&cfg.listen))?;
    set(
        &mut c,
        "scouting/multicast/enabled",
        json(&cfg.multicast_scouting),
    )?;
    if cfg.mode == ZenohMode::Client {
        // A client whose router is not up yet keeps trying instead of failing.
        set(&mut c, "connect/timeout_ms", "-1".into())?;
    }
    let what = format!(
        "{} connect {:?} listen {:?} multicast scouting {}",
        cfg.mode.as_str(),
        cfg.connect,
        cfg.listen,
        if cfg.multicast_scouting { "on" } else { "off" }
    );
    let session = ::zenoh::open(c)
        .await
        .map_err(|e| anyhow!("cannot open the Zenoh session ({what}): {e}"))?;
    info!(zid = %session.zid(), "zenoh session open: {what}");
    Ok(session)
}

/// JSON text of a config value.
fn json<T: serde::Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| "null".into())
}

async fn put_json(session: &Session, key: &str, value: &impl serde::Serialize) {
    let Ok(bytes) = serde_json::to_vec(value) else {
        return;
    };
    if let Err(e) = session
        .put(key, bytes)
        .encoding(Encoding::APPLICATION_JSON)
        .await
    {
        debug!("zenoh put {key}: {e}");
    }
}

/// The daemon's Zenoh actor: the rig loop and the observer on one session,
/// until `cancel`; then the session closes (its liveliness token goes away).
pub async fn spawn_rig(
    cfg: &ZenohConfig,
    tank: Rect,
    inputs: RigInputs,
    cancel: CancellationToken,
) -> anyhow::Result<(FleetHandle, tokio::task::JoinHandle<()>)> {
    let rig = cfg.rig_name();
    check_rig_name(&rig).map_err(|m| anyhow!("[zenoh] rig: {m}"))?;
    let session = open_session(cfg).await?;
    let policy = CommandPolicy {
        token: cfg.effective_token(),
        trusted: cfg.trusted,
        tank,
    };
    if policy.token.is_none() && !policy.trusted {
        warn!(
            "[zenoh] has no token and trusted = false: this rig obeys no goal or stop over Zenoh"
        );
    }
    let rig_loop = RigLoop::declare(&session, &rig, cfg, policy, inputs).await?;
    let (handle, observer) = Observer::declare(&session, Some(rig.clone()), cfg).await?;
    info!(rig = %rig, "zenoh: publishing on brittlestar/{rig}/*");
    let task = tokio::spawn(async move {
        tokio::join!(rig_loop.run(cancel.clone()), observer.run(cancel));
        if let Err(e) = session.close().await {
            debug!("zenoh close: {e}");
        }
    });
    Ok((handle, task))
}

/// `brittlestar fleet`: the observer alone (no rig of its own).
pub async fn observe(
    cfg: &ZenohConfig,
    cancel: CancellationToken,
) -> anyhow::Result<(FleetHandle, tokio::task::JoinHandle<()>)> {
    let session = open_session(cfg).await?;
    let (handle, observer) = Observer::declare(&session, None, cfg).await?;
    let task = tokio::spawn(async move {
        observer.run(cancel).await;
        if let Err(e) = session.close().await {
            debug!("zenoh close: {e}");
        }
    });
    Ok((handle, task))
}

type Sub<T> = ::zenoh::pubsub::Subscriber<::zenoh::handlers::FifoChannelHandler<T>>;

struct RigLoop {
    session: Session,
    rig: String,
    policy: CommandPolicy,
    inputs: RigInputs,
    frame_gate: RateGate,
    /// `1 / frame_rate_hz`; `None`: no frames are published.
    frame_period: Option<Duration>,
    goals: Sub<::zenoh::sample::Sample>,
    stops: Sub<::zenoh::sample::Sample>,
    queries:
        ::zenoh::query::Queryable<::zenoh::handlers::FifoChannelHandler<::zenoh::query::Query>>,
    _alive: ::zenoh::liveliness::LivelinessToken,
}

impl RigLoop {
    async fn declare(
        session: &Session,
        rig: &str,
        cfg: &ZenohConfig,
        policy: CommandPolicy,
        inputs: RigInputs,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            session: session.clone(),
            rig: rig.to_string(),
            policy,
            inputs,
            frame_gate: RateGate::per_second(cfg.frame_rate_hz),
            frame_period: (cfg.frame_rate_hz > 0.0)
                .then(|| Duration::from_secs_f64(1.0 / cfg.frame_rate_hz)),
            goals: session
                .declare_subscriber(key(rig, keys::GOAL))
                .await
                .map_err(zerr)?,
            stops: session
                .declare_subscriber(key(rig, keys::STOP))
                .await
                .map_err(zerr)?,
            queries: session
                .declare_queryable(key(rig, keys::STATUS))
                .await
                .map_err(zerr)?,
            _alive: session
                .liveliness()
                .declare_token(key(rig, keys::ALIVE))
                .await
                .map_err(zerr)?,
        })
    }

    async fn run(mut self, cancel: CancellationToken) {
        let k = |leaf| key(&self.rig, leaf);
        let ros_pose_key = k(keys::ROS_POSE);
        let (pose_key, status_key, events_key, feedback_key, frame_key) = (
            k(keys::POSE),
            k(keys::STATUS),
            k(keys::EVENTS),
            k(keys::FEEDBACK),
            k(keys::FRAME),
        );
        let mut status_gate = RateGate::per_second(STATUS_HZ);
        let mut events = EventTracker::default();
        let mut last_pose_at = None;
        let mut pose_seq = 0u64;
        let mut last_feedback: Option<GoalFeedback> = None;
        let mut last_status_sent = Instant::now();
        let mut heartbeat = tokio::time::interval(HEARTBEAT);
        heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        // The vision thread makes the annotated view only while it is wanted
        // (`http::view_demand`): ask for it at the frame rate, as a viewer would.
        let mut want_frames = self.frame_period.map(|p| {
            let mut i = tokio::time::interval(p);
            i.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            i
        });
        self.inputs.status.mark_changed();
        loop {
            tokio::select! {
                () = cancel.cancelled() => break,
                changed = self.inputs.status.changed() => {
                    if changed.is_err() { break; }
                    let snap = self.inputs.status.borrow_and_update().clone();
                    let now = Instant::now();
                    if let Some(m) = pose_msg(&self.rig, pose_seq, &snap, last_pose_at, now, SystemTime::now()) {
                        pose_seq += 1;
                        last_pose_at = snap.pose_at;
                        put_json(&self.session, &pose_key, &m).await;
                        let cdr = super::cdr::pose_stamped(m.stamp_ns, m.frame_id, m.pose.x_m, m.pose.y_m, m.pose.theta_deg.to_radians());
                        if let Err(e) = self.session.put(ros_pose_key.as_str(), cdr).encoding(Encoding::APPLICATION_CDR).await {
                            debug!("zenoh put {ros_pose_key}: {e}");
                        }
                    }
                    let status = snap.at(now);
                    for ev in events.observe(&status) {
                        put_json(&self.session, &events_key, &ev).await;
                    }
                    if status_gate.due(now) {
                        if status.goal_feedback != last_feedback {
                            if let Some(fb) = &status.goal_feedback {
                                put_json(&self.session, &feedback_key, fb).await;
                            }
                            last_feedback = status.goal_feedback.clone();
                        }
                        put_json(&self.session, &status_key, &status).await;
                        last_status_sent = now;
                    }
                }
                _ = heartbeat.tick() => {
                    let now = Instant::now();
                    if now.saturating_duration_since(last_status_sent) >= HEARTBEAT {
                        let status = self.inputs.status.borrow().at(now);
                        put_json(&self.session, &status_key, &status).await;
                        last_status_sent = now;
                    }
                }
                _ = async { want_frames.as_mut()?.tick().await; Some(()) }, if want_frames.is_some() => {
                    self.inputs.view.want_at(Instant::now());
                }
                changed = self.inputs.frames.changed() => {
                    if changed.is_err() { break; }
                    let frame = self.inputs.frames.borrow_and_update().clone();
                    if let Some(f) = frame {
                        if self.frame_gate.due(Instant::now()) {
                            let put = self.session.put(frame_key.as_str(), f.bytes.to_vec())
                                .encoding(Encoding::IMAGE_JPEG);
                            if let Err(e) = put.await {
                                debug!("zenoh put {frame_key}: {e}");
                            }
                        }
                    }
                }
                Ok(sample) = self.goals.recv_async() => {
                    let reply = self.obey(&sample.payload().to_bytes(), false).await;
                    put_json(&self.session, &k(keys::GOAL_REPLY), &reply).await;
                }
                Ok(sample) = self.stops.recv_async() => {
                    let reply = self.obey(&sample.payload().to_bytes(), true).await;
                    put_json(&self.session, &k(keys::STOP_REPLY), &reply).await;
                }
                Ok(query) = self.queries.recv_async() => {
                    let status = self.inputs.status.borrow().at(Instant::now());
                    if let Ok(bytes) = serde_json::to_vec(&status) {
                        let ke = query.key_expr().clone();
                        if let Err(e) = query.reply(ke, bytes).encoding(Encoding::APPLICATION_JSON).await {
                            debug!("zenoh status query reply: {e}");
                        }
                    }
                }
            }
        }
    }

    /// A goal or stop from the network: decided, then asked of the mission.
    async fn obey(&self, payload: &[u8], stop: bool) -> CommandReply {
        let accepted = match command::decide(&self.policy, payload, stop) {
            Ok(a) => a,
            Err(refusal) => {
                warn!(
                    rig = %self.rig,
                    status = refusal.status,
                    "zenoh {} refused: {}",
                    if stop { "stop" } else { "goal" },
                    refusal.error.as_deref().unwrap_or("")
                );
                return refusal;
            }
        };
        let result = match accepted.command {
            Command::Goal(goal) => {
                info!(rig = %self.rig, ?goal, "zenoh goal");
                self.inputs.control.set_goal(goal, None).await.map(Some)
            }
            Command::Stop => {
                info!(rig = %self.rig, "zenoh stop");
                self.inputs.control.stop().await.map(|()| None)
            }
        };
        let state = self.inputs.status.borrow().status.state;
        command::answered(accepted.request_id, result, state)
    }
}

/// A goal sent, waiting for its rig's reply.
struct Pending {
    deadline: Instant,
    rig: String,
    reply: oneshot::Sender<Result<CommandReply, FleetError>>,
}

struct Observer {
    table: FleetTable,
    view: watch::Sender<FleetView>,
    goals: mpsc::Receiver<FleetGoal>,
    session: Session,
    token: Option<String>,
    poses: Sub<::zenoh::sample::Sample>,
    statuses: Sub<::zenoh::sample::Sample>,
    replies: Sub<::zenoh::sample::Sample>,
    alive: Sub<::zenoh::sample::Sample>,
    pending: HashMap<String, Pending>,
    next_id: u64,
    id_prefix: String,
}

impl Observer {
    async fn declare(
        session: &Session,
        this_rig: Option<String>,
        cfg: &ZenohConfig,
    ) -> anyhow::Result<(FleetHandle, Self)> {
        let table = FleetTable::new(this_rig, Duration::from_millis(cfg.gone_after_ms));
        let (view_tx, view_rx) = watch::channel(table.view(Instant::now()));
        let (goals_tx, goals_rx) = mpsc::channel(16);
        let sub = |leaf: &str| session.declare_subscriber(keys::every_rig(leaf));
        let observer = Self {
            table,
            view: view_tx,
            goals: goals_rx,
            session: session.clone(),
            token: cfg.effective_token(),
            poses: sub(keys::POSE).await.map_err(zerr)?,
            statuses: sub(keys::STATUS).await.map_err(zerr)?,
            replies: sub(keys::GOAL_REPLY).await.map_err(zerr)?,
            alive: session
                .liveliness()
                .declare_subscriber(keys::every_rig(keys::ALIVE))
                .history(true)
                .await
                .map_err(zerr)?,
            pending: HashMap::new(),
            next_id: 0,
            id_prefix: format!("{}-{}", session.zid(), std::process::id()),
        };
        Ok((
            FleetHandle {
                view: view_rx,
                goals: goals_tx,
            },
            observer,
        ))
    }

    fn publish_view(&self) {
        let v = self.table.view(Instant::now());
        self.view.send_if_modified(|cur| {
            if *cur == v {
                false
            } else {
                *cur = v;
                true
            }
        });
    }

    async fn run(mut self, cancel: CancellationToken) {
        let mut tick = tokio::time::interval(Duration::from_millis(250));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tokio::select! {
                () = cancel.cancelled() => break,
                Ok(s) = self.poses.recv_async() => {
                    if let Some(rig) = keys::rig_of(s.key_expr().as_str(), keys::POSE) {
                        self.table.on_pose(rig, &s.payload().to_bytes(), Instant::now());
                    }
                }
                Ok(s) = self.statuses.recv_async() => {
                    if let Some(rig) = keys::rig_of(s.key_expr().as_str(), keys::STATUS) {
                        self.table.on_status(rig, &s.payload().to_bytes(), Instant::now());
                    }
                }
                Ok(s) = self.alive.recv_async() => {
                    if let Some(rig) = keys::rig_of(s.key_expr().as_str(), keys::ALIVE) {
                        self.table.on_alive(rig, s.kind() == SampleKind::Put, Instant::now());
                        self.publish_view();
                    }
                }
                Ok(s) = self.replies.recv_async() => {
                    let Ok(reply) = serde_json::from_slice::<CommandReply>(&s.payload().to_bytes()) else {
                        continue;
                    };
                    let from = keys::rig_of(s.key_expr().as_str(), keys::GOAL_REPLY);
                    let id = reply.request_id.clone().unwrap_or_default();
                    if let Some(p) = self.pending.remove(&id) {
                        if from == Some(p.rig.as_str()) {
                            let _ = p.reply.send(Ok(reply));
                        } else {
                            self.pending.insert(id, p);
                        }
                    }
                }
                Some(goal) = self.goals.recv() => self.send_goal(goal).await,
                _ = tick.tick() => {
                    let now = Instant::now();
                    let expired: Vec<String> = self
                        .pending
                        .iter()
                        .filter(|(_, p)| p.deadline <= now)
                        .map(|(id, _)| id.clone())
                        .collect();
                    for id in expired {
                        if let Some(p) = self.pending.remove(&id) {
                            let _ = p.reply.send(Err(FleetError::NoReply(p.rig, REPLY_TIMEOUT)));
                        }
                    }
                    self.publish_view();
                }
            }
        }
    }

    async fn send_goal(&mut self, g: FleetGoal) {
        if let Err(m) = check_rig_name(&g.rig) {
            let _ = g.reply.send(Err(FleetError::BadRequest(m)));
            return;
        }
        let serde_json::Value::Object(mut body) = g.goal else {
            let _ = g.reply.send(Err(FleetError::BadRequest(
                r#"the goal must be a JSON object: {"x_m": <number>, "y_m": <number>} or {"follow": "goal_marker"}"#.into(),
            )));
            return;
        };
        self.next_id += 1;
        let id = format!("{}-{}", self.id_prefix, self.next_id);
        body.insert("request_id".into(), id.clone().into());
        if let Some(t) = &self.token {
            body.insert("token".into(), t.clone().into());
        }
        put_json(&self.session, &key(&g.rig, keys::GOAL), &body).await;
        self.pending.insert(
            id,
            Pending {
                deadline: Instant::now() + REPLY_TIMEOUT,
                rig: g.rig,
                reply: g.reply,
            },
        );
    }
}
