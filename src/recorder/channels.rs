//! The recording's channels: each topic's name, schema and encoding, and the
//! builders of its messages. Foxglove's well-known schemas (`foxglove.*`, protobuf)
//! come from Foxglove's SDK (the `foxglove` crate: its prost messages and their file
//! descriptor sets); brittlestar's own channels are JSON with a JSON schema that
//! names every field (no `Debug` strings). `docs/recording.md` lists them.
//!
//! It only builds bytes; it must not write files or decide anything.

use brittlestar_protocol::{AckResult, TripReason};
use foxglove::messages::{
    CameraCalibration, CircleAnnotation, Color, CompressedImage, CubePrimitive, CylinderPrimitive,
    FrameTransform, ImageAnnotations, LinePrimitive, Point2, Point3, Pose, PoseInFrame, Quaternion,
    SceneEntity, SceneUpdate, SpherePrimitive, TextAnnotation, Timestamp, Vector3,
};
use foxglove::Encode;
use serde::Serialize;
use serde_json::{json, Value};

use crate::geometry::Rect;
use crate::vision::config::IntrinsicsConfig;

/// The one frame of the camera's images, calibration and annotations.
pub const CAMERA_FRAME: &str = "camera";
/// The world frame (the tank's floor, origin at its centre, metres, Z up).
pub const WORLD_FRAME: &str = "world";
/// The robot's body frame (origin at its centre dot, X along its heading).
pub const ROBOT_FRAME: &str = "robot";

/// Every channel of a recording.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
pub enum Topic {
    Run,
    Pose,
    Goal,
    Primitive,
    PrimitiveStart,
    Mask,
    Link,
    Safety,
    VisionFrame,
    Image,
    Calibration,
    Annotations,
    Tf,
    PoseInFrame,
    Scene,
    /// Every spring's state, one number each (plot-ready).
    Smas,
    /// The limbs and their springs as a scene, coloured by state.
    Limbs,
}

/// How a channel's messages are encoded, with its schema.
pub struct ChannelSpec {
    pub topic: &'static str,
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema: Vec<u8>,
    pub message_encoding: String,
}

fn foxglove_spec<T: Encode>(topic: &'static str) -> ChannelSpec {
    let s = T::get_schema();
    ChannelSpec {
        topic,
        schema_name: s.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
        schema_encoding: s.as_ref().map(|s| s.encoding.clone()).unwrap_or_default(),
        schema: s.map(|s| s.data.into_owned()).unwrap_or_default(),
        message_encoding: T::get_message_encoding(),
    }
}

fn json_spec(topic: &'static str, name: &str, schema: Value) -> ChannelSpec {
    ChannelSpec {
        topic,
        schema_name: name.into(),
        schema_encoding: "jsonschema".into(),
        schema: serde_json::to_vec(&schema).unwrap_or_default(),
        message_encoding: "json".into(),
    }
}

fn obj(props: Value, required: &[&str]) -> Value {
    json!({"type": "object", "properties": props, "required": required})
}

impl Topic {
    pub const ALL: [Topic; 17] = [
        Topic::Run,
        Topic::Pose,
        Topic::Goal,
        Topic::Primitive,
        Topic::PrimitiveStart,
        Topic::Mask,
        Topic::Link,
        Topic::Safety,
        Topic::VisionFrame,
        Topic::Image,
        Topic::Calibration,
        Topic::Annotations,
        Topic::Tf,
        Topic::PoseInFrame,
        Topic::Scene,
        Topic::Smas,
        Topic::Limbs,
    ];

    pub fn topic(self) -> &'static str {
        self.spec_topic()
    }

    fn spec_topic(self) -> &'static str {
        match self {
            Topic::Run => "/run",
            Topic::Pose => "/robot/pose",
            Topic::Goal => "/goal",
            Topic::Primitive => "/primitives",
            Topic::PrimitiveStart => "/primitives/start",
            Topic::Mask => "/link/masks",
            Topic::Link => "/link/events",
            Topic::Safety => "/safety",
            Topic::VisionFrame => "/vision/frame",
            Topic::Image => "/camera/image",
            Topic::Calibration => "/camera/calibration",
            Topic::Annotations => "/camera/annotations",
            Topic::Tf => "/tf",
            Topic::PoseInFrame => "/robot/pose_in_frame",
            Topic::Scene => "/scene",
            Topic::Smas => "/robot/smas",
            Topic::Limbs => "/robot/limbs",
        }
    }

    /// The channel's schema and encodings.
    pub fn spec(self) -> ChannelSpec {
        let num = json!({"type": "number"});
        let int = json!({"type": "integer"});
        let s = json!({"type": "string"});
        // `[dx, dy]` displacements and `[x_m, y_m, theta_deg]` poses.
        let pair = json!({"type": "array", "items": num, "minItems": 2, "maxItems": 2});
        let pose = json!({"type": "array", "items": num, "minItems": 3, "maxItems": 3});
        let t = self.spec_topic();
        match self {
            Topic::Image => foxglove_spec::<CompressedImage>(t),
            Topic::Calibration => foxglove_spec::<CameraCalibration>(t),
            Topic::Annotations => foxglove_spec::<ImageAnnotations>(t),
            Topic::Tf => foxglove_spec::<FrameTransform>(t),
            Topic::PoseInFrame => foxglove_spec::<PoseInFrame>(t),
            Topic::Scene | Topic::Limbs => foxglove_spec::<SceneUpdate>(t),
            Topic::Smas => {
                let mut props = serde_json::Map::new();
                let mut required = vec!["mask".to_string(), "on_count".to_string()];
                props.insert("mask".into(), int.clone());
                props.insert("on_count".into(), int.clone());
                for i in 0..SMAS {
                    props.insert(
                        format!("sma_{i}"),
                        json!({"type": "integer", "enum": [0, 1]}),
                    );
                    required.push(format!("sma_{i}"));
                }
                json_spec(
                    t,
                    "brittlestar.SmaStates",
                    json!({"type": "object", "properties": props, "required": required,
                           "additionalProperties": false}),
                )
            }
            Topic::Run => json_spec(
                t,
                "brittlestar.RunEvent",
                obj(
                    json!({"event": {"type": "string", "enum":
                              ["start", "end", "started", "waypoint_reached", "leg", "ended"]},
                           "label": s, "goal": {}, "reason": s,
                           "tank": obj(json!({"min_m": pair, "max_m": pair}), &["min_m", "max_m"]),
                           "goal_id": int, "detail": {}}),
                    &["event"],
                ),
            ),
            Topic::Pose => json_spec(
                t,
                "brittlestar.Pose",
                obj(
                    json!({"x_m": num, "y_m": num, "theta_deg": num, "quality": num,
                           "state": s}),
                    &["x_m", "y_m", "theta_deg", "quality", "state"],
                ),
            ),
            Topic::Goal => json_spec(
                t,
                "brittlestar.Goal",
                obj(
                    json!({"x_m": num, "y_m": num, "follow": {"type": "boolean"}}),
                    &["x_m", "y_m", "follow"],
                ),
            ),
            Topic::Primitive => json_spec(
                t,
                "brittlestar.Primitive",
                obj(
                    json!({"name": s,
                           "t_start_s": num,
                           "predicted_m": pair,
                           "measured_m": {"anyOf": [pair, {"type": "null"}]},
                           "predicted_norm_m": num,
                           "measured_norm_m": {"type": ["number", "null"]},
                           "start": pose,
                           "end": {"anyOf": [pose, {"type": "null"}]},
                           "duration_s": num, "outcome": s}),
                    &[
                        "name",
                        "predicted_m",
                        "measured_m",
                        "start",
                        "end",
                        "duration_s",
                        "outcome",
                    ],
                ),
            ),
            Topic::Mask => json_spec(
                t,
                "brittlestar.Mask",
                obj(
                    json!({"seq": int, "mask": int, "lease_ms": int,
                           "smas_on": {"type": "array", "items": int},
                           "applied": {"type": ["integer", "null"]},
                           "refused": {"type": ["integer", "null"]},
                           "result": {"type": "string", "enum": ack_results()}}),
                    &["seq", "mask", "lease_ms", "smas_on", "result"],
                ),
            ),
            Topic::Link => json_spec(t, "brittlestar.LinkEvent", link_schema()),
            Topic::PrimitiveStart => json_spec(
                t,
                "brittlestar.PrimitiveStart",
                obj(
                    json!({"name": s, "start": pose, "predicted_m": pair,
                               "predicted_end": pose}),
                    &["name", "start", "predicted_m", "predicted_end"],
                ),
            ),
            Topic::Safety => json_spec(
                t,
                "brittlestar.SafetyEvent",
                obj(
                    json!({"kind": {"type": "string", "enum":
                              ["robot_trip", "link_lost", "host_silent", "mask_refused"]},
                           "detail": {"type": "object"}}),
                    &["kind", "detail"],
                ),
            ),
            Topic::VisionFrame => {
                let xy = |extra: Value| {
                    let mut p = json!({"x_m": num, "y_m": num});
                    if let (Some(m), Some(e)) = (p.as_object_mut(), extra.as_object()) {
                        m.extend(e.clone());
                    }
                    json!({"anyOf": [{"type": "object", "properties": p,
                                      "required": ["x_m", "y_m"]}, {"type": "null"}]})
                };
                json_spec(
                    t,
                    "brittlestar.VisionFrame",
                    obj(
                        json!({
                            "seq": int, "timestamp_s": num,
                            "robot": xy(json!({"theta_deg": num, "quality": num,
                                               "detected": {"type": "boolean"}})),
                            "goal": xy(json!({})),
                            "calibration_error_mm": {"type": ["number", "null"]},
                            "calibration_unverified": {"type": ["string", "null"]},
                            "markers_seen": int,
                            "detections": {"type": "array", "items": obj(
                                json!({"class": s, "x_px": num, "y_px": num, "area_px": num}),
                                &["class", "x_px", "y_px", "area_px"])},
                        }),
                        &["seq", "timestamp_s", "robot", "goal", "detections"],
                    ),
                )
            }
        }
    }
}

/// A protobuf message's bytes.
pub fn encode<T: Encode>(m: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(256));
    // A Vec grows as needed: encoding into it cannot run out of room.
    let _ = m.encode(&mut buf);
    buf
}

/// The names of the robot's ack results (`/link/masks` `result`), as serialised.
fn ack_results() -> Vec<Value> {
    (0..=u8::MAX)
        .filter_map(AckResult::from_code)
        .filter_map(|r| serde_json::to_value(r).ok())
        .collect()
}

/// The names of the robot's trip reasons, as serialised.
fn trip_reasons() -> Vec<Value> {
    (0..=u8::MAX)
        .filter_map(TripReason::from_code)
        .filter_map(|r| serde_json::to_value(r).ok())
        .collect()
}

/// A link event (`/link/events`): its `kind` and a typed `detail` object.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", content = "detail", rename_all = "snake_case")]
pub enum LinkRecord {
    /// A session opened.
    Up { robot_version: u16 },
    /// The link was lost (a safety cut-off).
    Lost { reason: String },
    /// The robot turned SMAs off or refused them by a rule.
    RobotTrip {
        reason: TripReason,
        mask: u32,
        smas: Vec<u32>,
        uptime_ms: u32,
    },
    /// The robot switched these SMAs off because the host asked (an `AllOff`,
    /// as at the end of every primitive): reported by the robot as a trip with
    /// reason `AllOff`, but no rule tripped, so it is not a `/safety` event.
    CommandedOff {
        mask: u32,
        smas: Vec<u32>,
        uptime_ms: u32,
    },
    /// The central's BLE link to the robot.
    CentralLink { up: bool },
    /// The central turned the robot off because the host went quiet.
    HostSilent { silent_ms: u32 },
}

impl LinkRecord {
    /// A trip, from the robot's message; the host's own all-off is
    /// [`LinkRecord::CommandedOff`], not a trip.
    pub fn trip(t: &brittlestar_protocol::Trip) -> Self {
        if t.reason == TripReason::AllOff {
            return LinkRecord::CommandedOff {
                mask: t.mask.bits(),
                smas: smas_on(t.mask.bits()),
                uptime_ms: t.uptime_ms,
            };
        }
        LinkRecord::RobotTrip {
            reason: t.reason,
            mask: t.mask.bits(),
            smas: smas_on(t.mask.bits()),
            uptime_ms: t.uptime_ms,
        }
    }

    /// The `/safety` kind this event also is, if any.
    pub fn safety_kind(&self) -> Option<&'static str> {
        match self {
            LinkRecord::RobotTrip { .. } => Some("robot_trip"),
            LinkRecord::Lost { .. } => Some("link_lost"),
            LinkRecord::HostSilent { .. } => Some("host_silent"),
            LinkRecord::Up { .. }
            | LinkRecord::CentralLink { .. }
            | LinkRecord::CommandedOff { .. } => None,
        }
    }
}

/// The SMAs on in a mask (bit numbers).
pub fn smas_on(mask: u32) -> Vec<u32> {
    (0..32).filter(|i| mask & (1 << i) != 0).collect()
}

fn link_schema() -> Value {
    let int = json!({"type": "integer"});
    let kind = |k: &str, props: Value, req: &[&str]| {
        json!({"type": "object",
               "properties": {"kind": {"const": k},
                              "detail": {"type": "object", "properties": props, "required": req}},
               "required": ["kind", "detail"]})
    };
    json!({"oneOf": [
        kind("up", json!({"robot_version": int}), &["robot_version"]),
        kind("lost", json!({"reason": {"type": "string"}}), &["reason"]),
        kind("robot_trip",
             json!({"reason": {"type": "string", "enum": trip_reasons()}, "mask": int,
                    "smas": {"type": "array", "items": int}, "uptime_ms": int}),
             &["reason", "mask", "smas", "uptime_ms"]),
        kind("commanded_off",
             json!({"mask": int, "smas": {"type": "array", "items": int}, "uptime_ms": int}),
             &["mask", "smas", "uptime_ms"]),
        kind("central_link", json!({"up": {"type": "boolean"}}), &["up"]),
        kind("host_silent", json!({"silent_ms": int}), &["silent_ms"]),
    ], "type": "object"})
}

/// The detections of a frame as the recording's blobs (class, centroid, area).
pub fn blobs_of(d: &crate::vision::tracker::Detections) -> Vec<Blob> {
    d.classes
        .iter()
        .flat_map(|c| {
            c.blobs.iter().map(|b| Blob {
                class: c.name.clone(),
                x_px: b.x_px,
                y_px: b.y_px,
                area_px: f64::from(b.area_px),
            })
        })
        .collect()
}

/// A `/vision/frame` message: what vision made of frame `seq` (the recorder and
/// `replay --out` both write these bytes).
pub fn vision_frame_json(seq: u64, timestamp_s: f64, v: &super::FrameVision) -> Vec<u8> {
    let robot = v.robot.map(|(p, q)| {
        json!({"x_m": p[0], "y_m": p[1], "theta_deg": p[2], "quality": q,
               "detected": v.robot_detected})
    });
    let goal = v.goal.map(|g| json!({"x_m": g[0], "y_m": g[1]}));
    let dets: Vec<Value> = v
        .blobs
        .iter()
        .map(|b| json!({"class": b.class, "x_px": b.x_px, "y_px": b.y_px, "area_px": b.area_px}))
        .collect();
    json_bytes(
        &json!({"seq": seq, "timestamp_s": timestamp_s, "robot": robot, "goal": goal,
                       "calibration_error_mm": v.calibration_error_mm,
                       "calibration_unverified": v.calibration_unverified,
                       "markers_seen": v.markers_seen, "detections": dets}),
    )
}

/// A `/robot/pose` message (the recorder and the live Foxglove server both send
/// these bytes).
pub fn pose_json(x_m: f64, y_m: f64, theta_deg: f64, quality: f64, state: &str) -> Vec<u8> {
    json_bytes(&json!({"x_m": x_m, "y_m": y_m, "theta_deg": theta_deg,
                       "quality": quality, "state": state}))
}

/// A `/goal` message (recorder and live server).
pub fn goal_json(x_m: f64, y_m: f64, follow: bool) -> Vec<u8> {
    json_bytes(&json!({"x_m": x_m, "y_m": y_m, "follow": follow}))
}

/// A JSON channel's message bytes (a `Value` always serialises).
pub fn json_bytes(v: &Value) -> Vec<u8> {
    serde_json::to_vec(v).unwrap_or_default()
}

/// A Foxglove timestamp from Unix nanoseconds.
pub fn timestamp(unix_ns: u64) -> Timestamp {
    let sec = u32::try_from(unix_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (unix_ns % 1_000_000_000) as u32)
}

fn v3(x: f64, y: f64, z: f64) -> Option<Vector3> {
    Some(Vector3 { x, y, z })
}

fn yaw(theta_rad: f64) -> Option<Quaternion> {
    let h = theta_rad / 2.0;
    Some(Quaternion {
        x: 0.0,
        y: 0.0,
        z: h.sin(),
        w: h.cos(),
    })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// Quaternion of a row-major rotation matrix (nalgebra's, from the matrix taken
/// as a rotation).
fn quat_of(m: &[[f64; 3]; 3]) -> Quaternion {
    let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_fn(|i, j| m[i][j]));
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&r);
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// SMAs on the robot (5 limbs of 4 springs; bit `i` is limb `i / 4`, role `i % 4`).
pub const SMAS: usize = 20;

/// Every spring's state as a number a plot panel draws as it is (`/robot/smas.sma_7`):
/// 1 on, 0 off, with the mask and the count.
pub fn sma_states_json(mask: u32) -> Vec<u8> {
    let mut m = serde_json::Map::new();
    m.insert("mask".into(), json!(mask));
    m.insert(
        "on_count".into(),
        json!((mask & ((1 << SMAS) - 1)).count_ones()),
    );
    for i in 0..SMAS {
        m.insert(format!("sma_{i}"), json!((mask >> i) & 1));
    }
    json_bytes(&Value::Object(m))
}

/// A spring's colour by role (lift, press, ccw, cw) when on; dark grey when off.
fn spring_color(role: usize, on: bool) -> Option<Color> {
    if !on {
        return color(0.25, 0.25, 0.25, 1.0);
    }
    match role {
        0 => color(0.2, 0.5, 1.0, 1.0),
        1 => color(1.0, 0.55, 0.0, 1.0),
        2 => color(0.1, 0.85, 0.3, 1.0),
        _ => color(0.95, 0.15, 0.2, 1.0),
    }
}

/// The limbs in the robot's frame (limb `k` at 90 - 72 k degrees, from the hub's
/// 2.5 cm to its 12.5 cm tip), each with its four springs as spheres along it,
/// coloured by role when on and grey when off, and the limb's line lit while any
/// of its springs is on. A 3D panel following the `robot` frame shows the gait.
pub fn limbs_scene(unix_ns: u64, mask: u32) -> Vec<u8> {
    let (hub_m, tip_m) = (0.025, 0.125);
    let mut e = entity(unix_ns, "limbs");
    e.frame_id = ROBOT_FRAME.into();
    for k in 0..SMAS / 4 {
        let a = (90.0 - 72.0 * k as f64).to_radians();
        let (c, s) = (a.cos(), a.sin());
        let any = (mask >> (4 * k)) & 0xF != 0;
        e.lines.push(line(
            vec![point(hub_m * c, hub_m * s), point(tip_m * c, tip_m * s)],
            false,
            if any {
                color(1.0, 1.0, 1.0, 1.0)
            } else {
                color(0.5, 0.5, 0.5, 1.0)
            },
        ));
        for role in 0..4 {
            let on = mask & (1 << (4 * k + role)) != 0;
            let r = hub_m + (tip_m - hub_m) * (0.2 + 0.2 * role as f64);
            e.spheres.push(SpherePrimitive {
                pose: Some(Pose {
                    position: v3(r * c, r * s, 0.01),
                    orientation: yaw(0.0),
                }),
                size: v3(0.012, 0.012, 0.012),
                color: spring_color(role, on),
            });
        }
    }
    encode(&SceneUpdate {
        deletions: Vec::new(),
        entities: vec![e],
    })
}

/// The robot in the world: `foxglove.PoseInFrame` and the world→robot transform.
pub fn robot_pose(unix_ns: u64, x_m: f64, y_m: f64, theta_deg: f64) -> (Vec<u8>, Vec<u8>) {
    let th = theta_deg.to_radians();
    let pose = PoseInFrame {
        timestamp: Some(timestamp(unix_ns)),
        frame_id: WORLD_FRAME.into(),
        pose: Some(Pose {
            position: v3(x_m, y_m, 0.0),
            orientation: yaw(th),
        }),
    };
    let tf = FrameTransform {
        timestamp: Some(timestamp(unix_ns)),
        parent_frame_id: WORLD_FRAME.into(),
        child_frame_id: ROBOT_FRAME.into(),
        translation: v3(x_m, y_m, 0.0),
        rotation: yaw(th),
    };
    (encode(&pose), encode(&tf))
}

/// world→camera from the extrinsics `p_cam = r p_world + t`: the camera's pose in
/// the world is `(rᵀ, -rᵀ t)`.
pub fn camera_transform(unix_ns: u64, r: &[[f64; 3]; 3], t: &[f64; 3]) -> Vec<u8> {
    let rt = [0, 1, 2].map(|i| [r[0][i], r[1][i], r[2][i]]);
    let pos = [0, 1, 2].map(|i| -(rt[i][0] * t[0] + rt[i][1] * t[1] + rt[i][2] * t[2]));
    encode(&FrameTransform {
        timestamp: Some(timestamp(unix_ns)),
        parent_frame_id: WORLD_FRAME.into(),
        child_frame_id: CAMERA_FRAME.into(),
        translation: v3(pos[0], pos[1], pos[2]),
        rotation: Some(quat_of(&rt)),
    })
}

/// The raw camera image.
pub fn image(unix_ns: u64, data: Vec<u8>, format: &str) -> Vec<u8> {
    encode(&CompressedImage {
        timestamp: Some(timestamp(unix_ns)),
        frame_id: CAMERA_FRAME.into(),
        data: data.into(),
        format: format.into(),
    })
}

/// The camera's intrinsics (OpenCV's plumb-bob model), for an image of this size.
pub fn calibration(unix_ns: u64, k: &IntrinsicsConfig, width: u32, height: u32) -> Vec<u8> {
    encode(&CameraCalibration {
        timestamp: Some(timestamp(unix_ns)),
        frame_id: CAMERA_FRAME.into(),
        width,
        height,
        distortion_model: "plumb_bob".into(),
        d: vec![k.k1, k.k2, k.p1, k.p2, k.k3],
        k: vec![k.fx_px, 0.0, k.cx_px, 0.0, k.fy_px, k.cy_px, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            k.fx_px, 0.0, k.cx_px, 0.0, 0.0, k.fy_px, k.cy_px, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    })
}

/// One detected blob, in image pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Blob {
    pub class: String,
    pub x_px: f64,
    pub y_px: f64,
    pub area_px: f64,
}

/// The detections drawn on the image: a circle of the blob's area and its class.
pub fn annotations(unix_ns: u64, blobs: &[Blob]) -> Vec<u8> {
    let ts = Some(timestamp(unix_ns));
    let circles = blobs
        .iter()
        .map(|b| CircleAnnotation {
            timestamp: ts,
            position: Some(Point2 {
                x: b.x_px + 0.5,
                y: b.y_px + 0.5,
            }),
            diameter: 2.0 * (b.area_px.max(1.0) / std::f64::consts::PI).sqrt() + 4.0,
            thickness: 2.0,
            fill_color: color(0.0, 0.0, 0.0, 0.0),
            outline_color: color(1.0, 1.0, 1.0, 1.0),
            metadata: Vec::new(),
        })
        .collect();
    let texts = blobs
        .iter()
        .map(|b| TextAnnotation {
            timestamp: ts,
            position: Some(Point2 {
                x: b.x_px + 8.0,
                y: b.y_px - 8.0,
            }),
            text: b.class.clone(),
            font_size: 12.0,
            text_color: color(1.0, 1.0, 1.0, 1.0),
            background_color: color(0.0, 0.0, 0.0, 0.5),
            metadata: Vec::new(),
        })
        .collect();
    encode(&ImageAnnotations {
        timestamp: ts,
        circles,
        points: Vec::new(),
        texts,
        metadata: Vec::new(),
    })
}

/// A floor marker, for the 3D scene.
#[derive(Debug, Clone, PartialEq)]
pub struct FloorMarker {
    pub name: String,
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
}

fn entity(unix_ns: u64, id: &str) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(unix_ns)),
        frame_id: WORLD_FRAME.into(),
        id: id.into(),
        ..SceneEntity::default()
    }
}

fn point(x: f64, y: f64) -> Point3 {
    Point3 { x, y, z: 0.001 }
}

fn line(points: Vec<Point3>, loop_back: bool, c: Option<Color>) -> LinePrimitive {
    LinePrimitive {
        r#type: if loop_back { 1 } else { 0 }, // LINE_LOOP / LINE_STRIP
        pose: Some(Pose {
            position: v3(0.0, 0.0, 0.0),
            orientation: yaw(0.0),
        }),
        thickness: 0.004,
        scale_invariant: false,
        points,
        color: c,
        ..LinePrimitive::default()
    }
}

/// The fixed scene: the tank's floor and walls' outline, and the floor markers.
pub fn scene_fixed(unix_ns: u64, tank: Rect, markers: &[FloorMarker]) -> Vec<u8> {
    let (lo, hi) = (tank.min, tank.max);
    let mut t = entity(unix_ns, "tank");
    t.lines.push(line(
        vec![
            point(lo.x, lo.y),
            point(hi.x, lo.y),
            point(hi.x, hi.y),
            point(lo.x, hi.y),
        ],
        true,
        color(0.2, 0.4, 0.9, 1.0),
    ));
    t.cubes.push(CubePrimitive {
        pose: Some(Pose {
            position: v3((lo.x + hi.x) / 2.0, (lo.y + hi.y) / 2.0, -0.0025),
            orientation: yaw(0.0),
        }),
        size: v3(hi.x - lo.x, hi.y - lo.y, 0.005),
        color: color(0.6, 0.75, 0.9, 0.4),
    });
    let mut m = entity(unix_ns, "floor_markers");
    for fm in markers {
        m.cylinders.push(CylinderPrimitive {
            pose: Some(Pose {
                position: v3(fm.x_m, fm.y_m, 0.001),
                orientation: yaw(0.0),
            }),
            size: v3(2.0 * fm.radius_m, 2.0 * fm.radius_m, 0.002),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: color(0.9, 0.9, 0.2, 1.0),
        });
    }
    encode(&SceneUpdate {
        deletions: Vec::new(),
        entities: vec![t, m],
    })
}

/// The goal (a sphere) and the planned path (from the robot to the goal, the
/// straight line the navigator closes primitive by primitive; with the last
/// primitive's predicted end as its first vertex after the robot when known).
pub fn scene_goal(
    unix_ns: u64,
    goal: [f64; 2],
    robot: Option<[f64; 2]>,
    predicted_end: Option<[f64; 2]>,
) -> Vec<u8> {
    let mut g = entity(unix_ns, "goal");
    g.spheres.push(SpherePrimitive {
        pose: Some(Pose {
            position: v3(goal[0], goal[1], 0.01),
            orientation: yaw(0.0),
        }),
        size: v3(0.02, 0.02, 0.02),
        color: color(1.0, 0.8, 0.0, 1.0),
    });
    let mut entities = vec![g];
    if let Some(r) = robot {
        let mut p = entity(unix_ns, "planned_path");
        let mut pts = vec![point(r[0], r[1])];
        if let Some(e) = predicted_end {
            pts.push(point(e[0], e[1]));
        }
        pts.push(point(goal[0], goal[1]));
        p.lines.push(line(pts, false, color(0.1, 0.8, 0.3, 1.0)));
        entities.push(p);
    }
    encode(&SceneUpdate {
        deletions: Vec::new(),
        entities,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Decode;

    /// Issue 31, finding 1: the springs' states on well-known and plot-ready
    /// channels, not only as a JSON bitmask.
    #[test]
    fn spring_states_are_a_number_each_and_a_scene_of_the_limbs() {
        // Limb 1's press (SMA 5) and limb 4's cw (SMA 19).
        let mask = (1 << 5) | (1 << 19);
        let v: Value = serde_json::from_slice(&sma_states_json(mask)).expect("json");
        assert_eq!(
            (v["mask"].as_u64(), v["on_count"].as_u64()),
            (Some(mask as u64), Some(2))
        );
        for i in 0..SMAS {
            let want = u64::from(i == 5 || i == 19);
            assert_eq!(v[format!("sma_{i}")].as_u64(), Some(want), "sma_{i}");
        }
        let spec = Topic::Smas.spec();
        let schema: Value = serde_json::from_slice(&spec.schema).expect("schema");
        let validator = schema["required"].as_array().expect("required").len();
        assert_eq!(validator, SMAS + 2);

        let scene = SceneUpdate::decode(&limbs_scene(7, mask)[..]).expect("decodes");
        let e = &scene.entities[0];
        assert_eq!((e.id.as_str(), e.frame_id.as_str()), ("limbs", ROBOT_FRAME));
        assert_eq!((e.lines.len(), e.spheres.len()), (5, 20));
        let off = color(0.25, 0.25, 0.25, 1.0);
        for (i, sphere) in e.spheres.iter().enumerate() {
            assert_eq!(sphere.color != off, i == 5 || i == 19, "spring {i}");
        }
        // Limb 0 points along +y in the robot's frame; limb 1 is lit, limb 0 not.
        let tip = &e.lines[0].points[1];
        assert!(tip.x.abs() < 1e-12 && (tip.y - 0.125).abs() < 1e-12);
        assert_ne!(e.lines[1].color, e.lines[0].color);
        assert_eq!(Topic::Limbs.spec().schema_name, "foxglove.SceneUpdate");
    }

    /// Issue 31: every primitive's closing all-off was recorded as a `/safety`
    /// robot trip while `/status` and `/metrics` counted none.
    #[test]
    fn the_hosts_own_all_off_is_recorded_but_is_no_safety_event() {
        let trip = |reason| brittlestar_protocol::Trip {
            reason,
            mask: brittlestar_protocol::Mask::EMPTY.with(3).with(7),
            uptime_ms: 1234,
        };
        let off = LinkRecord::trip(&trip(TripReason::AllOff));
        assert_eq!(
            off,
            LinkRecord::CommandedOff {
                mask: (1 << 3) | (1 << 7),
                smas: vec![3, 7],
                uptime_ms: 1234
            }
        );
        assert_eq!(off.safety_kind(), None);
        let v = serde_json::to_value(&off).unwrap();
        assert_eq!(v["kind"], "commanded_off");
        let real = LinkRecord::trip(&trip(TripReason::MaxOnTime));
        assert_eq!(real.safety_kind(), Some("robot_trip"));
    }

    #[test]
    fn every_channel_has_a_schema_and_foxglove_ones_are_protobuf() {
        for t in Topic::ALL {
            let s = t.spec();
            assert!(!s.schema.is_empty(), "{:?}", t);
            if s.schema_name.starts_with("foxglove.") {
                assert_eq!(
                    (s.schema_encoding.as_str(), s.message_encoding.as_str()),
                    ("protobuf", "protobuf")
                );
            } else {
                assert_eq!(s.schema_encoding, "jsonschema");
                let v: Value = serde_json::from_slice(&s.schema).expect("json schema");
                assert_eq!(v["type"], "object");
            }
        }
    }

    #[test]
    fn the_camera_transform_inverts_the_extrinsics() {
        // Camera 1 m above the origin looking down: x_cam = x, y_cam = -y, z_cam = -z + 1.
        let r = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
        let t = [0.0, 0.0, 1.0];
        let tf = FrameTransform::decode(&camera_transform(0, &r, &t)[..]).expect("decodes");
        let p = tf.translation.expect("translation");
        assert!((p.x).abs() < 1e-12 && (p.y).abs() < 1e-12 && (p.z - 1.0).abs() < 1e-12);
        let q = tf.rotation.expect("rotation");
        // 180 degrees about X.
        assert!(
            (q.x.abs() - 1.0).abs() < 1e-12 && q.w.abs() < 1e-12,
            "{q:?}"
        );
    }

    #[test]
    fn robot_pose_is_a_yaw_in_the_world_frame() {
        let (p, tf) = robot_pose(1_500_000_000, 0.1, -0.2, 90.0);
        let p = PoseInFrame::decode(&p[..]).expect("decodes");
        assert_eq!(p.frame_id, WORLD_FRAME);
        let q = p.pose.and_then(|p| p.orientation).expect("orientation");
        assert!((q.z - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        let tf = FrameTransform::decode(&tf[..]).expect("decodes");
        assert_eq!(
            (tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
            ("world", "robot")
        );
        assert_eq!(p.timestamp.map(|t| t.sec()), Some(1));
    }
}
