//! Live Foxglove: `[foxglove] listen` serves the robot's channels of a recording
//! (`/robot/pose`, `/robot/pose_in_frame`, `/tf`, `/goal`, `/scene`) live over
//! Foxglove's WebSocket protocol (the `foxglove` crate's server; subprotocols
//! `foxglove.sdk.v1` and `foxglove.sdk.v1.1`, and `foxglove.websocket.v1`, the same
//! protocol under its older name, which older Foxglove apps and Lichtblick offer),
//! fed from the daemon's status watch.
//! The bytes come from the recorder's encoders ([`crate::recorder::channels`]), so
//! a live message and a recorded one are the same bytes. A client's published point
//! (a JSON client channel, `geometry_msgs/PointStamped`-like `{"point": {"x", "y"}}`
//! or `{"x", "y"}`, world frame) sets the goal through the control handle, validated
//! exactly as `PUT /goal`; the client gets a status message with the outcome.
//! Clients connect through a gate on the public address (the server listens on an
//! ephemeral loopback port behind it) that, with a token in force (required off
//! loopback), checks it (`?token=` in the URL or `Authorization: Bearer`) before the
//! WebSocket handshake reaches the server; that renames an offered
//! `foxglove.websocket.v1` to `foxglove.sdk.v1` for the server and back in its
//! answer; and that answers an upgrade offering neither with a 400 naming the
//! subprotocols it speaks.
//!
//! It only serves and forwards; it must not decide anything (the mission does) and
//! must not block the daemon (logging to a channel never waits for a client).

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use foxglove::websocket::{Capability, Client, ClientChannel, ServerListener, Status, StatusLevel};
use foxglove::{Context, RawChannel, Schema, WebSocketServer};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::{debug, info, warn};

use crate::control::{ControlHandle, GoalSpec};
use crate::geometry::Rect;
use crate::recorder::channels::{self, FloorMarker, Topic};
use crate::status::StatusSnapshot;

/// The `[foxglove]` section.
#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct FoxgloveConfig {
    /// Where the live WebSocket server listens (`"127.0.0.1:8765"`); unset: off.
    /// Off loopback a bearer token (`[http] token` or `BRITTLESTAR_TOKEN`) is
    /// required, as for the HTTP API.
    pub listen: Option<SocketAddr>,
}

/// Why the live server did not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(
        "{file}: [foxglove] listen = \"{addr}\" is off loopback and no bearer token is \
         configured: set [http] token in the config or BRITTLESTAR_TOKEN in the \
         environment, or listen on a loopback address"
    )]
    NoToken { file: String, addr: SocketAddr },
    #[error("cannot listen on {addr} for Foxglove: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("the Foxglove server: {0}")]
    Server(#[from] foxglove::FoxgloveError),
}

/// The channels served live, in the recorder's encodings.
pub const LIVE_TOPICS: [Topic; 7] = [
    Topic::Pose,
    Topic::PoseInFrame,
    Topic::Tf,
    Topic::Goal,
    Topic::Scene,
    Topic::Smas,
    Topic::Limbs,
];

/// How often the fixed scene (tank, markers) and the goal are sent again, so a
/// client that subscribes later still gets them.
const SCENE_PERIOD: Duration = Duration::from_secs(1);

/// What the live server reads and commands.
pub struct Feed {
    pub status: watch::Receiver<StatusSnapshot>,
    pub control: ControlHandle,
    /// The tank's floor (the goal's validation and the scene).
    pub tank: Rect,
    pub markers: Vec<FloorMarker>,
    /// The config file (for the error message).
    pub config_file: String,
}

/// Checks that an off-loopback listen address has a token.
pub fn check_bind(file: &str, addr: SocketAddr, token: Option<&str>) -> Result<(), LiveError> {
    if addr.ip().is_loopback() || token.is_some() {
        Ok(())
    } else {
        Err(LiveError::NoToken {
            file: file.into(),
            addr,
        })
    }
}

/// Starts the server when `[foxglove] listen` is set; where it listens.
pub async fn start(
    config: &FoxgloveConfig,
    token: Option<Arc<str>>,
    feed: Feed,
    cancel: CancellationToken,
    tracker: &TaskTracker,
) -> Result<Option<SocketAddr>, LiveError> {
    let Some(listen) = config.listen else {
        return Ok(None);
    };
    check_bind(&feed.config_file, listen, token.as_deref())?;
    let ctx = Context::new();
    let mut live = Vec::new();
    for topic in LIVE_TOPICS {
        let s = topic.spec();
        let ch = ctx
            .channel_builder(s.topic)
            .message_encoding(s.message_encoding)
            .schema(Schema::new(s.schema_name, s.schema_encoding, s.schema))
            .build_raw()?;
        live.push((topic, ch));
    }
    // The gate owns the public address; the server sits behind it on loopback.
    let gate = TcpListener::bind(listen)
        .await
        .map_err(|source| LiveError::Bind {
            addr: listen,
            source,
        })?;
    let (host, port) = (IpAddr::V4(Ipv4Addr::LOCALHOST), 0);
    let listener = GoalListener {
        control: feed.control.clone(),
        tank: feed.tank,
        rt: tokio::runtime::Handle::current(),
    };
    let server = WebSocketServer::new()
        .name("brittlestar")
        .context(&ctx)
        .bind(host.to_string(), port)
        .capabilities([Capability::ClientPublish])
        .supported_encodings(["json"])
        .listener(Arc::new(listener))
        .start()
        .await?;
    let inner = SocketAddr::new(host, server.port());
    let addr = gate.local_addr().map_err(|source| LiveError::Bind {
        addr: listen,
        source,
    })?;
    tracker.spawn(run_gate(gate, inner, token, cancel.clone()));
    let c = cancel.clone();
    tracker.spawn(async move {
        // The server and the channels hold the context weakly: it lives as long as
        // the feed (dropped with `start`'s frame, no client would get a channel).
        let _ctx = ctx;
        feed_loop(feed, live, c).await;
        server.stop().wait().await;
    });
    info!("Foxglove live server on ws://{addr}");
    Ok(Some(addr))
}

fn unix_ns_at(at: Instant, now: Instant) -> u64 {
    let wall = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
        .saturating_sub(now.saturating_duration_since(at));
    u64::try_from(wall.as_nanos()).unwrap_or(u64::MAX)
}

/// Sends each new pose, goal and the scene to the live channels until cancelled.
async fn feed_loop(mut feed: Feed, live: Vec<(Topic, Arc<RawChannel>)>, cancel: CancellationToken) {
    let send = |topic: Topic, data: &[u8]| {
        if let Some((_, ch)) = live.iter().find(|(t, _)| *t == topic) {
            ch.log(data);
        }
    };
    let mut last_pose_at = None;
    let mut last_goal: Option<GoalSpec> = None;
    let mut robot: Option<[f64; 2]> = None;
    let mut last_smas: Option<u32> = None;
    let mut tick = tokio::time::interval(SCENE_PERIOD);
    loop {
        let scene_due = tokio::select! {
            () = cancel.cancelled() => break,
            r = feed.status.changed() => {
                if r.is_err() { break; }
                false
            }
            _ = tick.tick() => true,
        };
        let now = Instant::now();
        let (pose, pose_at, goal, state, on_mask) = {
            let s = feed.status.borrow_and_update();
            (
                s.status.pose.clone(),
                s.pose_at,
                s.status.goal,
                s.status.state,
                s.status.safety.on_mask,
            )
        };
        // The springs as the link last reported them: sent when they change and
        // with the scene, so a late client gets them too.
        if last_smas != Some(on_mask) || scene_due {
            last_smas = Some(on_mask);
            send(Topic::Smas, &channels::sma_states_json(on_mask));
            send(
                Topic::Limbs,
                &channels::limbs_scene(unix_ns_at(now, now), on_mask),
            );
        }
        if let (Some(p), Some(at)) = (pose, pose_at) {
            if last_pose_at != Some(at) {
                last_pose_at = Some(at);
                let t = unix_ns_at(at, now);
                robot = Some([p.x_m, p.y_m]);
                send(
                    Topic::Pose,
                    &channels::pose_json(p.x_m, p.y_m, p.theta_deg, p.quality, state.as_str()),
                );
                let (pif, tf) = channels::robot_pose(t, p.x_m, p.y_m, p.theta_deg);
                send(Topic::PoseInFrame, &pif);
                send(Topic::Tf, &tf);
            }
        }
        let t = unix_ns_at(now, now);
        let goal_changed = goal != last_goal;
        last_goal = goal;
        if scene_due || goal_changed {
            send(
                Topic::Scene,
                &channels::scene_fixed(t, feed.tank, &feed.markers),
            );
            if let Some(GoalSpec::Point { x_m, y_m }) = goal {
                send(Topic::Goal, &channels::goal_json(x_m, y_m, false));
                send(
                    Topic::Scene,
                    &channels::scene_goal(t, [x_m, y_m], robot, None),
                );
            }
        }
    }
    debug!("Foxglove live feed stopped");
}

/// A client's published point, as a goal request body (`PUT /goal`'s shape).
fn goal_body(payload: &[u8]) -> Result<Vec<u8>, String> {
    let v: Value = serde_json::from_slice(payload)
        .map_err(|e| format!("the published message is not JSON: {e}"))?;
    let frame = v
        .pointer("/header/frame_id")
        .or_else(|| v.get("frame_id"))
        .and_then(Value::as_str)
        .unwrap_or(channels::WORLD_FRAME);
    if !frame.is_empty() && frame != channels::WORLD_FRAME {
        return Err(format!(
            "the point is in frame {frame:?}; only {:?} (the tank's floor) sets a goal",
            channels::WORLD_FRAME
        ));
    }
    let p = v.get("point").unwrap_or(&v);
    match (
        p.get("x").and_then(Value::as_f64),
        p.get("y").and_then(Value::as_f64),
    ) {
        (Some(x), Some(y)) => {
            Ok(serde_json::to_vec(&serde_json::json!({"x_m": x, "y_m": y})).unwrap_or_default())
        }
        _ => Err(
            "publish {\"point\": {\"x\": <m>, \"y\": <m>}} (geometry_msgs/PointStamped) or \
             {\"x\": <m>, \"y\": <m>}"
                .into(),
        ),
    }
}

/// Client publishes: a point sets the goal (through the control handle).
struct GoalListener {
    control: ControlHandle,
    tank: Rect,
    rt: tokio::runtime::Handle,
}

impl ServerListener for GoalListener {
    fn on_message_data(&self, client: Client, channel: &ClientChannel, payload: &[u8]) {
        let goal = goal_body(payload)
            .and_then(|body| crate::http::parse_goal(&body, &self.tank).map_err(|e| e.message));
        let goal = match goal {
            Ok(g) => g,
            Err(e) => {
                warn!(topic = %channel.topic, "Foxglove publish refused: {e}");
                client.send_status(Status::new(
                    StatusLevel::Error,
                    format!("goal refused: {e}"),
                ));
                return;
            }
        };
        let control = self.control.clone();
        self.rt.spawn(async move {
            let status = match control.set_goal(goal, None).await {
                Ok(id) => Status::new(StatusLevel::Info, format!("goal set: id {id}")),
                Err(e) => Status::new(StatusLevel::Error, format!("goal refused: {e}")),
            };
            client.send_status(status);
        });
    }
}

/// The longest request head the gate reads before the handshake.
const HEAD_LIMIT: usize = 16 * 1024;
const HEAD_TIMEOUT: Duration = Duration::from_secs(5);

/// Accepts on the public address; a connection whose upgrade request carries the
/// token (when one is set) and a subprotocol the server speaks is spliced to the
/// server, any other gets 401 or 400 and is closed.
async fn run_gate(
    gate: TcpListener,
    inner: SocketAddr,
    token: Option<Arc<str>>,
    cancel: CancellationToken,
) {
    loop {
        let (sock, peer) = tokio::select! {
            () = cancel.cancelled() => break,
            r = gate.accept() => match r {
                Ok(x) => x,
                Err(e) => {
                    warn!("Foxglove gate: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
        };
        let token = token.clone();
        let c = cancel.clone();
        tokio::spawn(async move {
            tokio::select! {
                () = c.cancelled() => {}
                r = splice(sock, inner, token.as_deref()) => if let Err(e) = r {
                    debug!(%peer, "Foxglove gate: {e}");
                }
            }
        });
    }
}

async fn splice(
    mut sock: TcpStream,
    inner: SocketAddr,
    token: Option<&str>,
) -> std::io::Result<()> {
    let mut head = Vec::with_capacity(1024);
    let mut buf = [0u8; 2048];
    let end = tokio::time::timeout(HEAD_TIMEOUT, async {
        loop {
            let n = sock.read(&mut buf).await?;
            if n == 0 {
                return Err(std::io::Error::other("closed before the request head"));
            }
            head.extend_from_slice(&buf[..n]);
            if let Some(i) = head.windows(4).position(|w| w == b"\r\n\r\n") {
                return Ok(i + 4);
            }
            if head.len() > HEAD_LIMIT {
                return Err(std::io::Error::other("request head too long"));
            }
        }
    })
    .await
    .map_err(|_| std::io::Error::other("no request head in time"))??;
    if token.is_some_and(|t| !head_has_token(&head[..end], t)) {
        let body = r#"{"error":"the Foxglove server needs the token: ws://HOST:PORT/?token=<token> or Authorization: Bearer <token>"}"#;
        return refuse(&mut sock, "401 Unauthorized", body).await;
    }
    let legacy = match negotiate(&head[..end]) {
        Negotiation::Pass => false,
        Negotiation::Legacy => true,
        Negotiation::Unsupported(offered) => {
            let body = serde_json::json!({
                "error": format!(
                    "no Foxglove WebSocket subprotocol offered (Sec-WebSocket-Protocol: {offered:?}): \
                     this server speaks {}, {} and {} (the same protocol under its older name)",
                    SUBPROTOCOL_V1_1, SUBPROTOCOL_V1, SUBPROTOCOL_LEGACY
                )
            })
            .to_string();
            return refuse(&mut sock, "400 Bad Request", &body).await;
        }
    };
    let mut up = TcpStream::connect(inner).await?;
    if !legacy {
        up.write_all(&head).await?;
        tokio::io::copy_bidirectional(&mut sock, &mut up).await?;
        return Ok(());
    }
    // `foxglove.websocket.v1` is `foxglove.sdk.v1` under its old name: the server
    // hears the new name, the client reads the name it offered.
    let mut request = rename_subprotocol(&head[..end], SUBPROTOCOL_V1);
    request.extend_from_slice(&head[end..]);
    up.write_all(&request).await?;
    let mut reply = Vec::with_capacity(512);
    let end = tokio::time::timeout(HEAD_TIMEOUT, async {
        loop {
            let n = up.read(&mut buf).await?;
            if n == 0 {
                return Err(std::io::Error::other("the server closed before its answer"));
            }
            reply.extend_from_slice(&buf[..n]);
            if let Some(i) = reply.windows(4).position(|w| w == b"\r\n\r\n") {
                return Ok(i + 4);
            }
            if reply.len() > HEAD_LIMIT {
                return Err(std::io::Error::other("answer head too long"));
            }
        }
    })
    .await
    .map_err(|_| std::io::Error::other("no answer head in time"))??;
    let mut answer = rename_subprotocol(&reply[..end], SUBPROTOCOL_LEGACY);
    answer.extend_from_slice(&reply[end..]);
    sock.write_all(&answer).await?;
    tokio::io::copy_bidirectional(&mut sock, &mut up).await?;
    Ok(())
}

/// The subprotocols the `foxglove` crate's server negotiates.
const SUBPROTOCOL_V1: &str = "foxglove.sdk.v1";
const SUBPROTOCOL_V1_1: &str = "foxglove.sdk.v1.1";
/// The same protocol as `foxglove.sdk.v1` under the name older clients (Foxglove
/// before the SDK, Lichtblick) offer.
const SUBPROTOCOL_LEGACY: &str = "foxglove.websocket.v1";

async fn refuse(sock: &mut TcpStream, status: &str, body: &str) -> std::io::Result<()> {
    let reply = format!(
        "HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
        body.len()
    );
    sock.write_all(reply.as_bytes()).await?;
    sock.shutdown().await
}

/// What the gate does with a request head's subprotocols.
#[derive(Debug, PartialEq, Eq)]
enum Negotiation {
    /// Not a WebSocket upgrade, or one offering a name the server speaks.
    Pass,
    /// An upgrade offering only `foxglove.websocket.v1`.
    Legacy,
    /// An upgrade offering none of them (what it offered).
    Unsupported(String),
}

/// The header lines of a head, after the request or status line.
fn header_lines(head: &[u8]) -> impl Iterator<Item = (String, String)> + '_ {
    head.split(|&b| b == b'\n').skip(1).filter_map(|l| {
        let l = String::from_utf8_lossy(l);
        let (k, v) = l.trim_end_matches('\r').split_once(':')?;
        Some((k.trim().to_ascii_lowercase(), v.trim().to_string()))
    })
}

fn negotiate(head: &[u8]) -> Negotiation {
    let upgrade =
        header_lines(head).any(|(k, v)| k == "upgrade" && v.eq_ignore_ascii_case("websocket"));
    if !upgrade {
        return Negotiation::Pass;
    }
    let offered: Vec<String> = header_lines(head)
        .filter(|(k, _)| k == "sec-websocket-protocol")
        .flat_map(|(_, v)| {
            v.split(',')
                .map(|p| p.trim().to_string())
                .collect::<Vec<_>>()
        })
        .filter(|p| !p.is_empty())
        .collect();
    if offered
        .iter()
        .any(|p| p == SUBPROTOCOL_V1 || p == SUBPROTOCOL_V1_1)
    {
        Negotiation::Pass
    } else if offered.iter().any(|p| p == SUBPROTOCOL_LEGACY) {
        Negotiation::Legacy
    } else {
        Negotiation::Unsupported(offered.join(", "))
    }
}

/// `head` with its `Sec-WebSocket-Protocol` header(s) replaced by one naming `to`.
fn rename_subprotocol(head: &[u8], to: &str) -> Vec<u8> {
    let mut out = Vec::with_capacity(head.len() + 8);
    let mut done = false;
    let body = head.strip_suffix(b"\r\n\r\n").unwrap_or(head);
    for (i, line) in body.split(|&b| b == b'\n').enumerate() {
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        let is_protocol = i > 0
            && line.iter().position(|&b| b == b':').is_some_and(|c| {
                line[..c]
                    .trim_ascii()
                    .eq_ignore_ascii_case(b"sec-websocket-protocol")
            });
        if is_protocol {
            if !done {
                out.extend_from_slice(format!("Sec-WebSocket-Protocol: {to}\r\n").as_bytes());
                done = true;
            }
            continue;
        }
        out.extend_from_slice(line);
        out.extend_from_slice(b"\r\n");
    }
    out.extend_from_slice(b"\r\n");
    out
}

/// Whether an HTTP request head carries `token` (`?token=` in the target, or a
/// bearer `Authorization` header), compared by [`crate::auth`].
fn head_has_token(head: &[u8], token: &str) -> bool {
    let text = String::from_utf8_lossy(head);
    let mut lines = text.split("\r\n");
    let target = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .unwrap_or_default();
    let from_query = target
        .split_once('?')
        .map(|(_, q)| q)
        .unwrap_or_default()
        .split('&')
        .find_map(|kv| kv.strip_prefix("token="))
        .map(str::to_owned);
    let from_header = lines.find_map(|l| {
        let (k, v) = l.split_once(':')?;
        if !k.trim().eq_ignore_ascii_case("authorization") {
            return None;
        }
        crate::auth::bearer_credentials(v).map(str::to_owned)
    });
    [from_query, from_header]
        .into_iter()
        .flatten()
        .any(|got| crate::auth::same_secret(token, &got))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_loopback_needs_a_token() {
        let lan: SocketAddr = "0.0.0.0:8765".parse().unwrap();
        let lo: SocketAddr = "127.0.0.1:8765".parse().unwrap();
        let e = check_bind("c.toml", lan, None).unwrap_err().to_string();
        assert!(
            e.contains("c.toml") && e.contains("[foxglove] listen"),
            "{e}"
        );
        assert!(check_bind("c.toml", lan, Some("t")).is_ok());
        assert!(check_bind("c.toml", lo, None).is_ok());
    }

    #[test]
    fn the_gate_renames_the_legacy_subprotocol_and_refuses_unknown_ones() {
        let up = |p: &str| {
            format!(
                "GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
                 Sec-WebSocket-Protocol: {p}\r\nSec-WebSocket-Key: k\r\n\r\n"
            )
        };
        assert_eq!(
            negotiate(up("foxglove.sdk.v1").as_bytes()),
            Negotiation::Pass
        );
        assert_eq!(
            negotiate(up("foxglove.websocket.v1, foxglove.sdk.v1.1").as_bytes()),
            Negotiation::Pass
        );
        assert_eq!(
            negotiate(up("foxglove.websocket.v1").as_bytes()),
            Negotiation::Legacy
        );
        assert_eq!(
            negotiate(up("ros2, foxglove.sdk.v2").as_bytes()),
            Negotiation::Unsupported("ros2, foxglove.sdk.v2".into())
        );
        // A plain request (no upgrade) is the server's to answer.
        assert_eq!(
            negotiate(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n"),
            Negotiation::Pass
        );
        let renamed = rename_subprotocol(up("foxglove.websocket.v1").as_bytes(), SUBPROTOCOL_V1);
        assert_eq!(
            String::from_utf8(renamed).unwrap(),
            up("foxglove.sdk.v1"),
            "only the header changes"
        );
        let answer = b"HTTP/1.1 101 Switching Protocols\r\nupgrade: websocket\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n";
        assert_eq!(
            String::from_utf8(rename_subprotocol(answer, SUBPROTOCOL_LEGACY)).unwrap(),
            "HTTP/1.1 101 Switching Protocols\r\nupgrade: websocket\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n"
        );
    }

    #[test]
    fn the_token_is_read_from_the_query_or_a_bearer_header() {
        let q = b"GET /?a=1&token=s3cret HTTP/1.1\r\nHost: x\r\n\r\n";
        assert!(head_has_token(q, "s3cret"));
        assert!(!head_has_token(q, "s3cre"));
        let h = b"GET / HTTP/1.1\r\nhost: x\r\nAUTHORIZATION: bearer s3cret\r\n\r\n";
        assert!(head_has_token(h, "s3cret"));
        let none = b"GET / HTTP/1.1\r\nHost: x\r\n\r\n";
        assert!(!head_has_token(none, "s3cret"));
    }

    #[test]
    fn a_published_point_becomes_a_goal_body_in_the_world_frame_only() {
        let ps = br#"{"header": {"frame_id": "world", "stamp": {"sec": 1, "nsec": 0}},
                      "point": {"x": 0.1, "y": -0.2, "z": 0}}"#;
        let v: Value = serde_json::from_slice(&goal_body(ps).unwrap()).unwrap();
        assert_eq!(v, serde_json::json!({"x_m": 0.1, "y_m": -0.2}));
        assert!(goal_body(br#"{"x": 0.3, "y": 0.0}"#).is_ok());
        let e = goal_body(br#"{"header": {"frame_id": "camera"}, "point": {"x": 1, "y": 2}}"#)
            .unwrap_err();
        assert!(e.contains("camera"), "{e}");
        assert!(goal_body(b"{\"point\": {}}").is_err());
        assert!(goal_body(b"not json").is_err());
    }
}
