//! The daemon's Prometheus metrics: lock-free histograms and counters that the
//! actors update, rendered as the text exposition format for `GET /metrics`.
//!
//! The link, the pilot, the vision thread and HTTP all count into one [`Metrics`];
//! it sits below them and imports none of them. It only counts; it must not decide
//! anything from what it counts.
//!
//! Why the exposition is written here and not by `prometheus-client`: that crate
//! writes OpenMetrics (a `# EOF` line, unit and `_created` series, another content
//! type) where this serves Prometheus' plain text format that docs/web.md lists
//! series by series; its histograms cannot be read back, while `/status`, the
//! `*_quantile_seconds` gauges and the bench commands take their quantiles from
//! these same lock-free buckets ([`Histogram::quantile`]); and what is left to
//! write by hand is the few `writeln!`s of [`Metrics::render`], checked against
//! the text format by the tests below.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// A fixed-bucket histogram of durations (seconds), safe to observe from any thread.
#[derive(Debug)]
pub struct Histogram {
    bounds_s: &'static [f64],
    buckets: Vec<AtomicU64>,
    count: AtomicU64,
    sum_ns: AtomicU64,
}

/// Buckets for the frame-to-mask latency and its parts: 0.5 ms .. 1 s (1 ms
/// steps up to the 5 ms target).
pub const LATENCY_BUCKETS_S: &[f64] = &[
    0.0005, 0.001, 0.002, 0.003, 0.004, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.03, 0.05, 0.075, 0.1,
    0.15, 0.2, 0.3, 0.5, 1.0,
];

/// Buckets for the link round-trip time: 0.1 ms .. 1 s.
pub const RTT_BUCKETS_S: &[f64] = &[
    0.0001, 0.00025, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0,
];

impl Histogram {
    pub fn new(bounds_s: &'static [f64]) -> Self {
        Self {
            bounds_s,
            buckets: bounds_s.iter().map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
        }
    }

    pub fn observe(&self, d: Duration) {
        let s = d.as_secs_f64();
        if let Some(i) = self.bounds_s.iter().position(|&b| s <= b) {
            self.buckets[i].fetch_add(1, Ordering::Relaxed);
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
    }

    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    /// The `q` quantile, interpolated within buckets like PromQL's
    /// `histogram_quantile` (`None` without observations).
    pub fn quantile(&self, q: f64) -> Option<f64> {
        let total = self.count();
        if total == 0 {
            return None;
        }
        let rank = q.clamp(0.0, 1.0) * total as f64;
        let mut cum = 0u64;
        let mut lower = 0.0;
        for (i, b) in self.buckets.iter().enumerate() {
            let n = b.load(Ordering::Relaxed);
            let upper = self.bounds_s[i];
            if (cum + n) as f64 >= rank && n > 0 {
                let frac = (rank - cum as f64) / n as f64;
                return Some(lower + (upper - lower) * frac.clamp(0.0, 1.0));
            }
            cum += n;
            lower = upper;
        }
        Some(*self.bounds_s.last().unwrap_or(&0.0))
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}");
        let _ = writeln!(out, "# TYPE {name} histogram");
        let mut cum = 0u64;
        for (i, b) in self.buckets.iter().enumerate() {
            cum += b.load(Ordering::Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{}\"}} {cum}", self.bounds_s[i]);
        }
        let count = self.count();
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let sum = self.sum_ns.load(Ordering::Relaxed) as f64 / 1e9;
        let _ = writeln!(out, "{name}_sum {sum}");
        let _ = writeln!(out, "{name}_count {count}");
    }
}

/// A monotonically increasing counter.
#[derive(Debug, Default)]
pub struct Counter(AtomicU64);

impl Counter {
    pub fn inc(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
    pub fn add(&self, n: u64) {
        self.0.fetch_add(n, Ordering::Relaxed);
    }
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// Every metric the daemon keeps itself (link counters are read from the link's
/// status at scrape time and passed to [`Metrics::render`]).
#[derive(Debug)]
pub struct Metrics {
    /// From the capture of the camera frame whose pose a decision used to the
    /// first mask of that decision written to the port (observed by the link;
    /// the executor's deliberate wait between decision and send left out).
    pub frame_to_mask: Histogram,
    /// Its parts: capture to the decision, and the mask handed to the link to its
    /// bytes written (observed with it; the two sum to `frame_to_mask`).
    pub frame_to_decision: Histogram,
    pub handed_to_written: Histogram,
    /// Time the vision pipeline took per frame (tracker, calibration, pose).
    pub vision_processing: Histogram,
    /// Capture of a frame to its sample published to the mission.
    pub capture_to_sample: Histogram,
    /// Link round-trip time (command sent to its ack received).
    pub link_rtt: Histogram,
    pub frames: Counter,
    pub frames_without_pose: Counter,
    pub primitives_run: Counter,
    pub primitives_aborted: Counter,
    pub masks_sent: Counter,
    pub safety_trips: Counter,
    pub estops: Counter,
    pub http_client_errors: Counter,
    pub recorder_bytes: Counter,
    /// Primitive-library reloads (SIGHUP): applied, refused (a primitive was
    /// running), invalid (the new file failed validation; the old one stays).
    pub reloads_applied: Counter,
    pub reloads_refused: Counter,
    pub reloads_invalid: Counter,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

/// Values read from other actors' state at scrape time.
#[derive(Debug, Clone, Default)]
pub struct Gauges {
    pub link_up: bool,
    pub link_frames_tx: u64,
    pub link_frames_rx: u64,
    /// `(kind, count)` of decoder drops: crc, cobs, truncated, oversized, unknown, malformed.
    pub link_decode_errors: Vec<(&'static str, u64)>,
    pub link_retries: u64,
    pub link_timeouts: u64,
    pub link_reconnects: u64,
    pub estop: bool,
    pub sma_on: u32,
    pub pose_age_s: Option<f64>,
    pub state: &'static str,
}

impl Metrics {
    pub fn new() -> Self {
        Self {
            frame_to_mask: Histogram::new(LATENCY_BUCKETS_S),
            frame_to_decision: Histogram::new(LATENCY_BUCKETS_S),
            handed_to_written: Histogram::new(LATENCY_BUCKETS_S),
            vision_processing: Histogram::new(LATENCY_BUCKETS_S),
            capture_to_sample: Histogram::new(LATENCY_BUCKETS_S),
            link_rtt: Histogram::new(RTT_BUCKETS_S),
            frames: Counter::default(),
            frames_without_pose: Counter::default(),
            primitives_run: Counter::default(),
            primitives_aborted: Counter::default(),
            masks_sent: Counter::default(),
            safety_trips: Counter::default(),
            estops: Counter::default(),
            http_client_errors: Counter::default(),
            recorder_bytes: Counter::default(),
            reloads_applied: Counter::default(),
            reloads_refused: Counter::default(),
            reloads_invalid: Counter::default(),
        }
    }

    /// The histograms that break the frame-to-mask latency down: (histogram,
    /// metric name, help).
    fn latency_parts(&self) -> [(&Histogram, &'static str, &'static str); 4] {
        [
            (
                &self.frame_to_decision,
                "brittlestar_frame_to_decision_seconds",
                "Capture of the frame a decision used to the decision (the first part of the frame-to-mask latency).",
            ),
            (
                &self.handed_to_written,
                "brittlestar_mask_handed_to_written_seconds",
                "A decision's first mask handed to the link to its bytes written (the second part).",
            ),
            (
                &self.vision_processing,
                "brittlestar_vision_processing_seconds",
                "Time the vision pipeline took per frame (tracker, calibration, pose).",
            ),
            (
                &self.capture_to_sample,
                "brittlestar_capture_to_sample_seconds",
                "Capture of a camera frame to its sample published to the mission.",
            ),
        ]
    }

    /// The Prometheus text exposition (version 0.0.4).
    pub fn render(&self, g: &Gauges) -> String {
        let mut out = String::with_capacity(4096);
        self.frame_to_mask.render(
            &mut out,
            "brittlestar_frame_to_mask_latency_seconds",
            "Capture of the frame a decision used to its first mask's bytes written to the port (deliberate waits excluded).",
        );
        for (h, name, help) in self.latency_parts() {
            h.render(&mut out, name, help);
        }
        self.link_rtt.render(
            &mut out,
            "brittlestar_link_rtt_seconds",
            "Round-trip time of link commands (sent to acknowledged).",
        );
        let counters: [(&str, &str, u64); 10] = [
            (
                "brittlestar_camera_frames_total",
                "Camera frames processed.",
                self.frames.get(),
            ),
            (
                "brittlestar_frames_without_pose_total",
                "Frames in which the robot was not found.",
                self.frames_without_pose.get(),
            ),
            (
                "brittlestar_primitives_run_total",
                "Primitives executed.",
                self.primitives_run.get(),
            ),
            (
                "brittlestar_primitives_aborted_total",
                "Primitives cut short (stop, hold, link loss).",
                self.primitives_aborted.get(),
            ),
            (
                "brittlestar_masks_sent_total",
                "SMA masks sent to the link.",
                self.masks_sent.get(),
            ),
            (
                "brittlestar_safety_trips_total",
                "Safety trips, host and robot side.",
                self.safety_trips.get(),
            ),
            (
                "brittlestar_estops_total",
                "E-stops requested.",
                self.estops.get(),
            ),
            (
                "brittlestar_http_client_errors_total",
                "Requests answered with a 4xx.",
                self.http_client_errors.get(),
            ),
            (
                "brittlestar_recorder_bytes_total",
                "Bytes written by the recorder.",
                self.recorder_bytes.get(),
            ),
            (
                "brittlestar_link_frames_tx_total",
                "Frames sent on the link.",
                g.link_frames_tx,
            ),
        ];
        for (name, help, v) in counters {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}"
            );
        }
        let link_counters: [(&str, &str, u64); 4] = [
            (
                "brittlestar_link_frames_rx_total",
                "Valid frames received on the link.",
                g.link_frames_rx,
            ),
            (
                "brittlestar_link_retries_total",
                "Commands re-sent for lack of an ack.",
                g.link_retries,
            ),
            (
                "brittlestar_link_timeouts_total",
                "Commands never acknowledged.",
                g.link_timeouts,
            ),
            (
                "brittlestar_link_reconnects_total",
                "Link sessions re-opened.",
                g.link_reconnects,
            ),
        ];
        for (name, help, v) in link_counters {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}"
            );
        }
        let name = "brittlestar_primitive_reloads_total";
        let _ = writeln!(
            out,
            "# HELP {name} Primitive-library reloads (SIGHUP), by result.\n# TYPE {name} counter"
        );
        for (result, c) in [
            ("applied", &self.reloads_applied),
            ("refused", &self.reloads_refused),
            ("invalid", &self.reloads_invalid),
        ] {
            let _ = writeln!(out, "{name}{{result=\"{result}\"}} {}", c.get());
        }
        let name = "brittlestar_link_decode_errors_total";
        let _ = writeln!(
            out,
            "# HELP {name} Link frames dropped by the decoder, by kind."
        );
        let _ = writeln!(out, "# TYPE {name} counter");
        for (kind, v) in &g.link_decode_errors {
            let _ = writeln!(out, "{name}{{kind=\"{kind}\"}} {v}");
        }
        let gauges: [(&str, &str, f64); 3] = [
            (
                "brittlestar_link_up",
                "1 while a link session is open.",
                f64::from(u8::from(g.link_up)),
            ),
            (
                "brittlestar_estop",
                "1 while the e-stop is latched.",
                f64::from(u8::from(g.estop)),
            ),
            (
                "brittlestar_smas_on",
                "SMAs the robot reports on.",
                f64::from(g.sma_on.count_ones()),
            ),
        ];
        for (name, help, v) in gauges {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}");
        }
        // The frame-to-mask p50 and p99 as the daemon computes them from its
        // buckets (what PromQL's `histogram_quantile` would say), for a reader
        // without Prometheus.
        let name = "brittlestar_frame_to_mask_latency_quantile_seconds";
        let _ = writeln!(
            out,
            "# HELP {name} Frame-to-mask latency quantiles, interpolated within the histogram's buckets.\n# TYPE {name} gauge"
        );
        for (q, label) in [(0.5, "0.5"), (0.99, "0.99")] {
            if let Some(v) = self.frame_to_mask.quantile(q) {
                let _ = writeln!(out, "{name}{{quantile=\"{label}\"}} {v}");
            }
        }
        for (h, name, _) in self.latency_parts() {
            let Some(base) = name.strip_suffix("_seconds") else {
                continue;
            };
            if h.count() == 0 {
                continue;
            }
            let _ = writeln!(
                out,
                "# HELP {base}_quantile_seconds p50 and p99 of {name}.\n# TYPE {base}_quantile_seconds gauge"
            );
            for (q, label) in [(0.5, "0.5"), (0.99, "0.99")] {
                if let Some(v) = h.quantile(q) {
                    let _ = writeln!(out, "{base}_quantile_seconds{{quantile=\"{label}\"}} {v}");
                }
            }
        }
        if let Some(age) = g.pose_age_s {
            let name = "brittlestar_pose_age_seconds";
            let _ = writeln!(
                out,
                "# HELP {name} Age of the latest robot pose.\n# TYPE {name} gauge\n{name} {age}"
            );
        }
        let name = "brittlestar_state";
        let _ = writeln!(
            out,
            "# HELP {name} The mission state (1 for the current one).\n# TYPE {name} gauge"
        );
        for s in ["idle", "seeking", "reached", "paused", "estop", "fault"] {
            let _ = writeln!(out, "{name}{{state=\"{s}\"}} {}", u8::from(s == g.state));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_counts_sums_and_quantiles() {
        let h = Histogram::new(LATENCY_BUCKETS_S);
        assert_eq!(h.quantile(0.5), None);
        for _ in 0..90 {
            h.observe(Duration::from_micros(1500)); // (0.001, 0.002]
        }
        for _ in 0..10 {
            h.observe(Duration::from_millis(40)); // (0.03, 0.05]
        }
        assert_eq!(h.count(), 100);
        let p50 = h.quantile(0.5).unwrap();
        assert!(p50 > 0.001 && p50 <= 0.002, "{p50}");
        let p99 = h.quantile(0.99).unwrap();
        assert!(p99 > 0.03 && p99 <= 0.05, "{p99}");
        let mut s = String::new();
        h.render(&mut s, "x", "h");
        assert!(s.contains("x_bucket{le=\"0.002\"} 90"), "{s}");
        assert!(s.contains("x_bucket{le=\"+Inf\"} 100"), "{s}");
        assert!(s.contains("x_count 100"), "{s}");
    }

    #[test]
    fn render_is_valid_exposition_text() {
        let m = Metrics::new();
        m.frames.add(3);
        let idle = m.render(&Gauges::default());
        assert!(
            !idle.contains("quantile=\""),
            "no quantile before an observation"
        );
        m.frame_to_mask.observe(Duration::from_micros(2500)); // (0.002, 0.003]
        let text = m.render(&Gauges {
            link_decode_errors: vec![("crc", 2)],
            state: "idle",
            ..Gauges::default()
        });
        for line in text.lines() {
            assert!(
                line.starts_with('#') || line.split_whitespace().count() == 2,
                "bad line {line:?}"
            );
        }
        assert!(text.contains("brittlestar_camera_frames_total 3"));
        assert!(text.contains("brittlestar_link_decode_errors_total{kind=\"crc\"} 2"));
        assert!(text.contains("brittlestar_state{state=\"idle\"} 1"));
        let p50 = text
            .lines()
            .find_map(|l| {
                l.strip_prefix(
                    "brittlestar_frame_to_mask_latency_quantile_seconds{quantile=\"0.5\"} ",
                )
            })
            .and_then(|v| v.parse::<f64>().ok());
        assert!(p50.is_some_and(|v| v > 0.002 && v <= 0.003), "{text}");
        assert!(
            !text.contains("brittlestar_vision_processing_quantile_seconds"),
            "no quantile of an empty part"
        );
        m.vision_processing.observe(Duration::from_micros(3500)); // (0.003, 0.004]
        let text = m.render(&Gauges::default());
        assert!(text.contains("brittlestar_vision_processing_seconds_count 1"));
        let q = text.lines().find_map(|l| {
            l.strip_prefix("brittlestar_vision_processing_quantile_seconds{quantile=\"0.99\"} ")
        });
        assert!(
            q.and_then(|v| v.parse::<f64>().ok())
                .is_some_and(|v| v > 0.003 && v <= 0.004),
            "{text}"
        );
    }
}
