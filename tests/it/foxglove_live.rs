//! The live Foxglove server (`[foxglove] listen`) against the real daemon on the
//! simulator: a WebSocket client (tokio-tungstenite, subprotocol `foxglove.sdk.v1`)
//! passes the token gate, subscribes to the pose channels and decodes
//! `foxglove.PoseInFrame` from the binary frames, and publishes a clicked point that
//! sets the goal (refused outside the tank, as `PUT /goal` refuses it). Without a
//! token, a client offering only `foxglove.websocket.v1` (older Foxglove,
//! Lichtblick) is served under that name, and one offering no Foxglove
//! subprotocol gets a 400 that names them.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use foxglove::messages::PoseInFrame;
use foxglove::Decode;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

use crate::daemon_common::*;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(url: &str) -> Result<Ws, tokio_tungstenite::tungstenite::Error> {
    connect_as(url, "foxglove.sdk.v1").await
}

/// A handshake offering `protocol`; the server must answer with that name.
async fn connect_as(
    url: &str,
    protocol: &str,
) -> Result<Ws, tokio_tungstenite::tungstenite::Error> {
    let mut req = url.into_client_request()?;
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", protocol.parse().unwrap());
    let (ws, reply) = tokio_tungstenite::connect_async(req).await?;
    assert_eq!(
        reply
            .headers()
            .get("sec-websocket-protocol")
            .and_then(|v| v.to_str().ok()),
        Some(protocol)
    );
    Ok(ws)
}

/// The next message within 10 s.
async fn next(ws: &mut Ws) -> Message {
    match tokio::time::timeout(Duration::from_secs(10), ws.next()).await {
        Ok(Some(Ok(m))) => m,
        other => panic!("no WebSocket message: {other:?}"),
    }
}

/// A binary `MessageData` frame: opcode 1, subscription id, log time, payload.
fn message_data(b: &[u8]) -> Option<(u32, &[u8])> {
    if b.len() < 13 || b[0] != 1 {
        return None;
    }
    let sub = u32::from_le_bytes(b[1..5].try_into().ok()?);
    Some((sub, &b[13..]))
}

/// The next `status` message (what the server says of a published point).
async fn status_reply(ws: &mut Ws) -> Value {
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < Duration::from_secs(10), "no status message");
        if let Message::Text(t) = next(ws).await {
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            if v["op"] == "status" {
                return v;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_poses_decode_and_a_published_point_sets_the_goal() {
    let rec = temp_dir("foxglove-live");
    let mut cfg = test_config(&rec);
    cfg.http.token = Some("s3cret".into());
    cfg.foxglove.listen = Some("127.0.0.1:0".parse().unwrap());
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .expect("daemon starts");
    let addr = daemon.addr();
    let fox = daemon.foxglove_addr().expect("the live server is on");
    wait_ready(addr).await;

    // The gate: no token, no handshake (401); the token in the URL lets it through.
    let refused = connect(&format!("ws://{fox}/")).await;
    match refused {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 401),
        other => panic!("connected without the token: {:?}", other.map(|_| ())),
    }
    let mut ws = connect(&format!("ws://{fox}/?token=s3cret"))
        .await
        .expect("connects with the token");

    // serverInfo, then the advertised channels.
    let mut channels: HashMap<String, (u64, String)> = HashMap::new();
    let mut server_info = None;
    let t0 = Instant::now();
    while channels.len() < 7 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "advertised {channels:?}"
        );
        if let Message::Text(t) = next(&mut ws).await {
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            match v["op"].as_str() {
                Some("serverInfo") => server_info = Some(v),
                Some("advertise") => {
                    for c in v["channels"].as_array().unwrap() {
                        channels.insert(
                            c["topic"].as_str().unwrap().to_string(),
                            (
                                c["id"].as_u64().unwrap(),
                                c["schemaName"].as_str().unwrap().to_string(),
                            ),
                        );
                    }
                }
                _ => {}
            }
        }
    }
    let info = server_info.expect("serverInfo first");
    assert!(
        info["capabilities"]
            .as_array()
            .unwrap()
            .contains(&json!("clientPublish")),
        "{info}"
    );
    assert_eq!(channels["/robot/pose_in_frame"].1, "foxglove.PoseInFrame");
    assert_eq!(channels["/tf"].1, "foxglove.FrameTransform");
    assert_eq!(channels["/scene"].1, "foxglove.SceneUpdate");
    assert_eq!(channels["/robot/pose"].1, "brittlestar.Pose");
    assert_eq!(channels["/goal"].1, "brittlestar.Goal");
    assert_eq!(channels["/robot/limbs"].1, "foxglove.SceneUpdate");
    assert_eq!(channels["/robot/smas"].1, "brittlestar.SmaStates");

    let subs = [
        ("/robot/pose_in_frame", 1),
        ("/robot/pose", 2),
        ("/goal", 3),
        ("/robot/smas", 4),
    ];
    let subscriptions: Vec<Value> = subs
        .iter()
        .map(|(topic, id)| json!({"id": id, "channelId": channels[*topic].0}))
        .collect();
    ws.send(Message::Text(
        json!({"op": "subscribe", "subscriptions": subscriptions})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();

    // Decode poses until 5 PoseInFrame and 5 JSON poses arrived; each PoseInFrame
    // has a JSON twin with the very same position (one encoder for both).
    let (mut pif, mut js, mut smas) = (Vec::new(), Vec::new(), Vec::new());
    let t0 = Instant::now();
    while pif.len() < 5 || js.len() < 5 || smas.is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{} PoseInFrame, {} JSON poses, {} SMA states",
            pif.len(),
            js.len(),
            smas.len()
        );
        let Message::Binary(b) = next(&mut ws).await else {
            continue;
        };
        let (sub, payload) = message_data(&b).expect("a MessageData frame");
        match sub {
            1 => {
                let p = PoseInFrame::decode(payload).expect("PoseInFrame decodes");
                assert_eq!(p.frame_id, "world");
                let pos = p.pose.and_then(|p| p.position).expect("position");
                pif.push((pos.x, pos.y));
            }
            2 => {
                let v: Value = serde_json::from_slice(payload).unwrap();
                js.push((v["x_m"].as_f64().unwrap(), v["y_m"].as_f64().unwrap()));
            }
            4 => {
                // A number per spring; the robot is idle, so all 0.
                let v: Value = serde_json::from_slice(payload).unwrap();
                assert_eq!(v["on_count"], 0, "{v}");
                assert_eq!(v["sma_19"], 0, "{v}");
                smas.push(v);
            }
            _ => {}
        }
    }
    assert!(
        pif.iter().any(|p| js.contains(p)),
        "PoseInFrame {pif:?} vs JSON {js:?}"
    );
    // The live pose is the daemon's pose (the robot is idle, so it barely moves).
    let s = status(addr).await;
    let (sx, sy) = (
        s["pose"]["x_m"].as_f64().unwrap(),
        s["pose"]["y_m"].as_f64().unwrap(),
    );
    let (lx, ly) = *pif.last().unwrap();
    assert!(
        (lx - sx).hypot(ly - sy) < 0.01,
        "live ({lx}, {ly}) vs status ({sx}, {sy})"
    );

    // Publish a clicked point: outside the tank it is refused with a status message;
    // inside it becomes the goal.
    ws.send(Message::Text(
        json!({"op": "advertise", "channels": [{"id": 7, "topic": "/clicked_point",
               "encoding": "json", "schemaName": "geometry_msgs/msg/PointStamped"}]})
        .to_string()
        .into(),
    ))
    .await
    .unwrap();
    let publish = |x: f64, y: f64| {
        let mut b = vec![1u8];
        b.extend_from_slice(&7u32.to_le_bytes());
        b.extend_from_slice(
            json!({"header": {"frame_id": "world", "stamp": {"sec": 0, "nsec": 0}},
                   "point": {"x": x, "y": y, "z": 0.0}})
            .to_string()
            .as_bytes(),
        );
        Message::Binary(b.into())
    };
    ws.send(publish(5.0, 0.0)).await.unwrap();
    let st = status_reply(&mut ws).await;
    assert_eq!(st["level"], 2, "{st}");
    assert!(
        st["message"].as_str().unwrap().contains("goal refused"),
        "{st}"
    );
    assert!(status(addr).await["goal"].is_null());

    let (gx, gy) = (0.05, 0.02);
    ws.send(publish(gx, gy)).await.unwrap();
    let st = status_reply(&mut ws).await;
    assert_eq!(st["level"], 0, "{st}");
    assert!(st["message"].as_str().unwrap().contains("goal set"), "{st}");
    let s = status(addr).await;
    assert_eq!(
        (s["goal"]["x_m"].as_f64(), s["goal"]["y_m"].as_f64()),
        (Some(gx), Some(gy)),
        "{s}"
    );
    // ... and the live /goal channel says so.
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < Duration::from_secs(10), "no /goal message");
        if let Message::Binary(b) = next(&mut ws).await {
            if let Some((3, payload)) = message_data(&b) {
                let v: Value = serde_json::from_slice(payload).unwrap();
                assert_eq!(v, json!({"x_m": gx, "y_m": gy, "follow": false}));
                break;
            }
        }
    }
    drop(ws);
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    let _ = std::fs::remove_dir_all(&rec);
}

#[tokio::test]
async fn off_loopback_without_a_token_is_refused_at_start() {
    let rec = temp_dir("foxglove-notoken");
    let mut cfg = test_config(&rec);
    cfg.http.token = None;
    cfg.foxglove.listen = Some("0.0.0.0:0".parse().unwrap());
    let e = match brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap()).await {
        Err(e) => e.to_string(),
        Ok(_) => panic!("started off loopback without a token"),
    };
    assert!(
        e.contains("[foxglove] listen") && e.contains("token") && e.contains("sim.toml"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&rec);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_older_subprotocol_name_is_served_and_an_unknown_one_is_named() {
    let rec = temp_dir("foxglove-legacy");
    let mut cfg = test_config(&rec);
    cfg.foxglove.listen = Some("127.0.0.1:0".parse().unwrap());
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .expect("daemon starts");
    let fox = daemon.foxglove_addr().expect("the live server is on");
    let mut ws = connect_as(&format!("ws://{fox}/"), "foxglove.websocket.v1")
        .await
        .expect("a foxglove.websocket.v1 client connects");
    let mut seen = (false, false);
    let t0 = Instant::now();
    while !(seen.0 && seen.1) {
        assert!(t0.elapsed() < Duration::from_secs(10), "got {seen:?}");
        if let Message::Text(t) = next(&mut ws).await {
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            match v["op"].as_str() {
                Some("serverInfo") => seen.0 = true,
                // v1 advertisements carry the schema inline.
                Some("advertise") => {
                    seen.1 = v["channels"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|c| c["topic"] == "/robot/pose" && c["schema"].is_string());
                }
                _ => {}
            }
        }
    }
    drop(ws);
    match connect_as(&format!("ws://{fox}/"), "ros2").await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            assert_eq!(r.status(), 400);
            let body =
                String::from_utf8_lossy(r.body().as_deref().unwrap_or_default()).into_owned();
            assert!(
                body.contains("foxglove.sdk.v1")
                    && body.contains("foxglove.websocket.v1")
                    && body.contains("ros2"),
                "{body}"
            );
        }
        other => panic!("an unknown subprotocol connected: {:?}", other.map(|_| ())),
    }
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    let _ = std::fs::remove_dir_all(&rec);
}
