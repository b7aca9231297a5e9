//! One run's files as they are written: the MCAP file that is a complete file at
//! every flush (a provisional end the next flush overwrites), the trajectory CSV, and
//! [`RunWriter`], which turns each [`RecordEvent`] into its channels' messages and
//! rows. It writes what it is handed; it must not decide when a run starts or ends,
//! when to flush or what to rotate: that is the recorder thread's, in the parent.

use super::*;

/// The MCAP file behind the writer: records are held in memory between flushes;
/// each flush writes them in one call at the end of the committed data, followed
/// by a provisional end (`DataEnd` + a `Footer` without summary + the magic), which
/// the next flush overwrites. So the file on disk is at every moment a complete
/// MCAP file a reader opens (linearly, as it has no index) holding everything up
/// to the last flush; only [`McapFile::finish`] ends it with the real summary.
struct McapFile {
    file: File,
    path: PathBuf,
    committed: u64,
    pending: Vec<u8>,
    finished: bool,
}

/// DataEnd (crc 0: not computed), Footer (no summary), magic.
fn provisional_end() -> Vec<u8> {
    let mut v = Vec::with_capacity(9 + 4 + 9 + 20 + 8);
    v.push(0x0F);
    v.extend_from_slice(&4u64.to_le_bytes());
    v.extend_from_slice(&0u32.to_le_bytes());
    v.push(0x02);
    v.extend_from_slice(&20u64.to_le_bytes());
    v.extend_from_slice(&0u64.to_le_bytes()); // summary_start: none
    v.extend_from_slice(&0u64.to_le_bytes()); // summary_offset_start: none
    v.extend_from_slice(&0u32.to_le_bytes()); // summary_crc
    v.extend_from_slice(b"\x89MCAP0\r\n");
    v
}

impl McapFile {
    pub(super) fn commit(&mut self, with_tail: bool) -> io::Result<()> {
        use std::io::{Seek, SeekFrom};
        let mut out = std::mem::take(&mut self.pending);
        let body = out.len() as u64;
        if with_tail {
            out.extend_from_slice(&provisional_end());
        }
        self.file.seek(SeekFrom::Start(self.committed))?;
        self.file.write_all(&out)?;
        self.file.set_len(self.committed + out.len() as u64)?;
        self.committed += body;
        Ok(())
    }

    /// Writes what is pending with no provisional end (after `Writer::finish`).
    pub(super) fn finish(&mut self) -> io::Result<()> {
        self.finished = true;
        self.commit(false)
    }
}

impl Write for McapFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.pending.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        if self.finished {
            return self.commit(false);
        }
        self.commit(true)
    }
}

/// A writer that counts the bytes passing through it.
struct Counting<W> {
    inner: W,
    bytes: u64,
}

impl<W: Write> Write for Counting<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// One run's open files.
pub(super) struct RunWriter {
    pub(super) dir: PathBuf,
    mcap: Option<mcap::Writer<NoSeek<McapFile>>>,
    csv: Counting<BufWriter<File>>,
    channels: BTreeMap<Topic, u16>,
    seq: u32,
    /// Wall clock at `t0`, ns since the UNIX epoch; log times are `wall0 + (at - t0)`.
    wall0_ns: u64,
    t0: Instant,
    image_format: ImageFormat,
    intrinsics: Option<IntrinsicsConfig>,
    goal_m: Option<[f64; 2]>,
    last_pose: Option<[f64; 2]>,
    /// The springs on by the last ack and trips (`/robot/smas`, `/robot/limbs`).
    sma_state: u32,
}

impl RunWriter {
    pub(super) fn create(
        config: &RecorderConfig,
        scene: &RunScene,
        label: &str,
    ) -> Result<RunWriter, RecorderError> {
        let root = config.dir.as_path();
        let now = SystemTime::now();
        let wall0_ns = now
            .duration_since(UNIX_EPOCH)
            .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
            .unwrap_or(0);
        let safe: String = label
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .take(40)
            .collect();
        let base = format!("run-{}-{safe}", utc_stamp(wall0_ns / 1_000_000_000));
        let mut dir = root.join(&base);
        let mut n = 1;
        while dir.exists() {
            n += 1;
            dir = root.join(format!("{base}-{n}"));
        }
        Self::open(dir, config.image_format, scene, wall0_ns, Instant::now())
    }

    /// A run's files in `dir` (created), its log times `wall0_ns` at `t0`.
    pub(super) fn open(
        dir: PathBuf,
        image_format: ImageFormat,
        scene: &RunScene,
        wall0_ns: u64,
        t0: Instant,
    ) -> Result<RunWriter, RecorderError> {
        fs::create_dir_all(&dir).map_err(|source| RecorderError::Io {
            path: dir.clone(),
            source,
        })?;
        let open = |name: &str| -> Result<Counting<BufWriter<File>>, RecorderError> {
            let path = dir.join(name);
            let f = File::create(&path).map_err(|source| RecorderError::Io { path, source })?;
            Ok(Counting {
                inner: BufWriter::with_capacity(256 * 1024, f),
                bytes: 0,
            })
        };
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(format!("brittlestar {}", env!("CARGO_PKG_VERSION")))
            .disable_seeking(true)
            .chunk_size(Some(512 * 1024));
        let mcap_path = dir.join("run.mcap");
        let file = File::create(&mcap_path).map_err(|source| RecorderError::Io {
            path: mcap_path.clone(),
            source,
        })?;
        let mut mcap = opts.create(NoSeek::new(McapFile {
            file,
            path: mcap_path,
            committed: 0,
            pending: Vec::new(),
            finished: false,
        }))?;
        let mut channels = BTreeMap::new();
        for t in Topic::ALL {
            let spec = t.spec();
            let sid = mcap.add_schema(&spec.schema_name, &spec.schema_encoding, &spec.schema)?;
            let cid =
                mcap.add_channel(sid, spec.topic, &spec.message_encoding, &BTreeMap::new())?;
            channels.insert(t, cid);
        }
        if let Some(v) = &scene.vision_config {
            let mut m = BTreeMap::new();
            m.insert("vision".to_string(), v.to_string());
            m.insert("image_format".to_string(), image_format.name().to_string());
            mcap.write_metadata(&mcap::records::Metadata {
                name: "brittlestar".into(),
                metadata: m,
            })?;
        }
        let mut csv = open("trajectory.csv")?;
        writeln!(
            csv,
            "t_s,unix_time_s,x_m,y_m,theta_deg,quality,goal_x_m,goal_y_m,distance_m,state"
        )
        .map_err(|source| RecorderError::Io {
            path: dir.join("trajectory.csv"),
            source,
        })?;
        // Headers on disk at once: even a run killed in its first second opens.
        mcap.flush()?;
        csv.flush().map_err(|source| RecorderError::Io {
            path: dir.join("trajectory.csv"),
            source,
        })?;
        Ok(RunWriter {
            dir,
            mcap: Some(mcap),
            csv,
            channels,
            seq: 0,
            wall0_ns,
            t0,
            image_format,
            intrinsics: scene.intrinsics,
            goal_m: None,
            last_pose: None,
            sma_state: 0,
        })
    }

    pub(super) fn log_time(&self, at: Instant) -> u64 {
        let d = at.saturating_duration_since(self.t0);
        self.wall0_ns
            .saturating_add(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
    }

    /// The springs' state, on `/robot/smas` (a number per spring) and
    /// `/robot/limbs` (the limbs coloured by it), written when it changes.
    pub(super) fn write_sma_state(&mut self, at: Instant, state: u32, stats: &RecorderStats) {
        if state == self.sma_state {
            return;
        }
        self.sma_state = state;
        self.write_bytes(Topic::Smas, at, &channels::sma_states_json(state), stats);
        let t = self.log_time(at);
        self.write_bytes(Topic::Limbs, at, &channels::limbs_scene(t, state), stats);
    }

    pub(super) fn write_json(
        &mut self,
        topic: Topic,
        at: Instant,
        value: &serde_json::Value,
        stats: &RecorderStats,
    ) {
        self.write_bytes(topic, at, &channels::json_bytes(value), stats);
    }

    pub(super) fn write_bytes(
        &mut self,
        topic: Topic,
        at: Instant,
        data: &[u8],
        stats: &RecorderStats,
    ) {
        let Some(&channel_id) = self.channels.get(&topic) else {
            return;
        };
        self.seq = self.seq.wrapping_add(1);
        let t = self.log_time(at);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.seq,
            log_time: t,
            publish_time: t,
        };
        let Some(mcap) = self.mcap.as_mut() else {
            return;
        };
        if let Err(e) = mcap.write_to_known_channel(&header, data) {
            stats.write_errors.fetch_add(1, Ordering::Relaxed);
            warn!("recorder: mcap write failed: {e}");
        }
    }

    /// The run's `/run` start (its label, its goal, and the tank, so that a
    /// reader can tell a recording from another rig without the scene's
    /// protobuf), then the scene.
    pub(super) fn write_start(
        &mut self,
        at: Instant,
        label: &str,
        goal: serde_json::Value,
        scene: &RunScene,
        stats: &RecorderStats,
    ) {
        let mut start = json!({"label": label, "goal": goal, "event": "start"});
        if let Some(t) = scene.tank {
            start["tank"] = json!({"min_m": [t.min.x, t.min.y], "max_m": [t.max.x, t.max.y]});
        }
        self.write_json(Topic::Run, at, &start, stats);
        self.write_scene(at, scene, stats);
    }

    /// The tank and the floor markers, once at the start of the run.
    pub(super) fn write_scene(&mut self, at: Instant, scene: &RunScene, stats: &RecorderStats) {
        if let Some(tank) = scene.tank {
            let msg = channels::scene_fixed(self.log_time(at), tank, &scene.markers);
            self.write_bytes(Topic::Scene, at, &msg, stats);
        }
    }

    pub(super) fn write_goal_scene(
        &mut self,
        at: Instant,
        predicted_end: Option<[f64; 2]>,
        stats: &RecorderStats,
    ) {
        if let Some(goal) = self.goal_m {
            let msg = channels::scene_goal(self.log_time(at), goal, self.last_pose, predicted_end);
            self.write_bytes(Topic::Scene, at, &msg, stats);
        }
    }

    pub(super) fn write_event(&mut self, ev: RecordEvent, at: Instant, stats: &RecorderStats) {
        match ev {
            RecordEvent::RunStart { .. } | RecordEvent::RunEnd { .. } => {}
            RecordEvent::Pose {
                x_m,
                y_m,
                theta_deg,
                quality,
                goal_m,
                state,
            } => {
                if goal_m.is_some() {
                    self.goal_m = goal_m;
                }
                let first = self.last_pose.is_none();
                self.last_pose = Some([x_m, y_m]);
                let msg = channels::pose_json(x_m, y_m, theta_deg, quality, state);
                self.write_bytes(Topic::Pose, at, &msg, stats);
                let (pose, tf) = channels::robot_pose(self.log_time(at), x_m, y_m, theta_deg);
                self.write_bytes(Topic::PoseInFrame, at, &pose, stats);
                self.write_bytes(Topic::Tf, at, &tf, stats);
                if first {
                    self.write_goal_scene(at, None, stats);
                }
                let t = at.saturating_duration_since(self.t0).as_secs_f64();
                let unix = self.log_time(at) as f64 / 1e9;
                let (gx, gy, dist) = match self.goal_m {
                    Some([gx, gy]) => {
                        let d = ((gx - x_m).powi(2) + (gy - y_m).powi(2)).sqrt();
                        (format!("{gx:.5}"), format!("{gy:.5}"), format!("{d:.5}"))
                    }
                    None => (String::new(), String::new(), String::new()),
                };
                if let Err(e) = writeln!(
                    self.csv,
                    "{t:.4},{unix:.4},{x_m:.5},{y_m:.5},{theta_deg:.3},{quality:.3},{gx},{gy},{dist},{state}"
                ) {
                    stats.write_errors.fetch_add(1, Ordering::Relaxed);
                    warn!("recorder: csv write failed: {e}");
                }
            }
            RecordEvent::Goal { x_m, y_m, follow } => {
                self.goal_m = Some([x_m, y_m]);
                let msg = channels::goal_json(x_m, y_m, follow);
                self.write_bytes(Topic::Goal, at, &msg, stats);
                self.write_goal_scene(at, None, stats);
            }
            RecordEvent::PrimitiveStart {
                name,
                start,
                predicted_end,
            } => {
                let predicted_m = [predicted_end[0] - start[0], predicted_end[1] - start[1]];
                self.write_json(
                    Topic::PrimitiveStart,
                    at,
                    &json!({"name": name, "start": start, "predicted_m": predicted_m,
                            "predicted_end": predicted_end}),
                    stats,
                );
                self.last_pose = Some([start[0], start[1]]);
                self.write_goal_scene(at, Some([predicted_end[0], predicted_end[1]]), stats);
            }
            RecordEvent::Primitive {
                name,
                predicted_m,
                measured_m,
                start,
                end,
                duration_s,
                outcome,
            } => {
                let norm = |v: [f64; 2]| (v[0] * v[0] + v[1] * v[1]).sqrt();
                let t_end = at.saturating_duration_since(self.t0).as_secs_f64();
                self.write_json(
                    Topic::Primitive,
                    at,
                    &json!({"name": name, "predicted_m": predicted_m, "measured_m": measured_m,
                            "predicted_norm_m": norm(predicted_m),
                            "measured_norm_m": measured_m.map(norm),
                            "t_start_s": (t_end - duration_s).max(0.0),
                            "start": start, "end": end, "duration_s": duration_s,
                            "outcome": outcome}),
                    stats,
                );
                if let Some(e) = end {
                    self.last_pose = Some([e[0], e[1]]);
                }
                self.write_goal_scene(at, None, stats);
            }
            RecordEvent::Mask {
                seq,
                mask,
                lease_ms,
                applied,
                refused,
                result,
            } => {
                let on = channels::smas_on(mask);
                if let Some(r) = refused.filter(|&r| r != 0) {
                    self.write_json(
                        Topic::Safety,
                        at,
                        &json!({"kind": "mask_refused",
                                "detail": {"seq": seq, "mask": mask, "refused": r,
                                           "smas_refused": channels::smas_on(r),
                                           "result": result}}),
                        stats,
                    );
                }
                self.write_json(
                    Topic::Mask,
                    at,
                    &json!({"seq": seq, "mask": mask, "lease_ms": lease_ms, "smas_on": on,
                            "applied": applied, "refused": refused, "result": result}),
                    stats,
                );
                // What the springs do: the robot's answer when it gave one, else
                // the command less what it refused.
                self.write_sma_state(at, applied.unwrap_or(mask & !refused.unwrap_or(0)), stats);
            }
            RecordEvent::Link(ev) => {
                match &ev {
                    channels::LinkRecord::RobotTrip { mask, .. }
                    | channels::LinkRecord::CommandedOff { mask, .. } => {
                        self.write_sma_state(at, self.sma_state & !mask, stats);
                    }
                    // The central switched the robot off.
                    channels::LinkRecord::HostSilent { .. } => self.write_sma_state(at, 0, stats),
                    _ => {}
                }
                let msg = serde_json::to_value(&ev).unwrap_or_default();
                if let Some(k) = ev.safety_kind() {
                    self.write_json(
                        Topic::Safety,
                        at,
                        &json!({"kind": k, "detail": msg["detail"]}),
                        stats,
                    );
                }
                self.write_json(Topic::Link, at, &msg, stats);
            }
            RecordEvent::Lifecycle {
                goal_id,
                event,
                detail,
            } => self.write_json(
                Topic::Run,
                at,
                &json!({"event": event, "goal_id": goal_id, "detail": detail}),
                stats,
            ),
            // Frames reach the recorder thread encoded, as `Cmd::Frame`.
            RecordEvent::Frame(_) => {}
        }
    }

    /// The raw image (compressed here, off the camera's thread), its calibration,
    /// the world→camera transform, the detections and the per-frame vision result.
    pub(super) fn write_frame(
        &mut self,
        f: FrameRecord,
        encoded: Result<Vec<u8>, String>,
        at: Instant,
        stats: &RecorderStats,
    ) {
        let t = self.log_time(at);
        match encoded {
            Ok(data) => {
                let msg = channels::image(t, data, self.image_format.name());
                self.write_bytes(Topic::Image, at, &msg, stats);
            }
            Err(e) => {
                stats.write_errors.fetch_add(1, Ordering::Relaxed);
                warn!("recorder: cannot encode frame {}: {e}", f.seq);
            }
        }
        if let Some(k) = self.intrinsics {
            let msg = channels::calibration(t, &k, f.image.width, f.image.height);
            self.write_bytes(Topic::Calibration, at, &msg, stats);
        }
        let v = &f.vision;
        if let Some((r, tr)) = &v.camera_from_world {
            let msg = channels::camera_transform(t, r, tr);
            self.write_bytes(Topic::Tf, at, &msg, stats);
        }
        let msg = channels::annotations(t, &v.blobs);
        self.write_bytes(Topic::Annotations, at, &msg, stats);
        let msg = channels::vision_frame_json(f.seq, f.timestamp_s, v);
        self.write_bytes(Topic::VisionFrame, at, &msg, stats);
    }

    pub(super) fn flush(&mut self) -> Result<(), RecorderError> {
        if let Some(m) = self.mcap.as_mut() {
            m.flush()?;
        }
        self.csv.flush().map_err(|source| RecorderError::Io {
            path: self.dir.join("trajectory.csv"),
            source,
        })
    }

    pub(super) fn bytes_total(&self) -> u64 {
        self.csv.bytes
    }

    pub(super) fn finish(mut self) -> Result<u64, RecorderError> {
        if let Some(mut m) = self.mcap.take() {
            m.finish()?;
            let mut file = m.into_inner().into_inner();
            file.finish().map_err(|source| RecorderError::Io {
                path: file.path.clone(),
                source,
            })?;
        }
        self.csv.flush().map_err(|source| RecorderError::Io {
            path: self.dir.join("trajectory.csv"),
            source,
        })?;
        Ok(dir_size(&self.dir))
    }
}
