//! Safety validation of a primitive library at load time, and the library store that
//! swaps in a reloaded library (SIGHUP) only when it is valid and nothing runs.
//!
//! The loader in [`crate::primitives`] already refuses structural mistakes (unknown
//! actuator, zero/negative or overlapping steps). This module refuses every step
//! that would break a host safety limit ([`SafetyConfig`]) when played:
//! - a spring on continuously longer than `max_on_ms`;
//! - a spring switched on again within `min_off_ms` of its previous on period in the
//!   same primitive;
//! - more than `max_simultaneous` springs on at once;
//! - a spring whose rolling duty cycle could exceed `max_duty_percent` in some
//!   `duty_window_ms` window when primitives are played back to back in any order
//!   (exact worst case over all sequences, with no gap between primitives; each on
//!   period counted with its lease margin, as the supervisor books it);
//! - a schedule whose leases (`renew_every_ms + lease_margin_ms`) exceed
//!   `max_lease_ms`, or whose renewals would not overlap.
//!
//! Cooling across the boundary between two primitives (a spring on at the end of
//! one and at the start of the next) is not a load error: the executor waits until
//! the springs the next primitive needs have cooled (see
//! [`crate::primitives::executor`]).
//!
//! Every error is a [`ConfigError`] naming the file, line, primitive and step. The
//! checks that need the whole configuration (which library, which limits) run from
//! [`crate::config`] ([`crate::config::load_checked`]); this module sees only the
//! library and the [`SafetyConfig`], never `Config`. It must not talk to the link.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, RwLock};

use brittlestar_protocol::SMA_COUNT;

use super::{Actuator, Primitive, PrimitiveLibrary};
use crate::safety::SafetyConfig;
use crate::toml_source::{find_key_line, ConfigError};

fn step_error(p: &Primitive, step: usize, message: String) -> ConfigError {
    match p.steps.get(step) {
        Some(s) => s.source.error(format!(
            "primitive `{}`, step `{}`: {message}",
            p.name, s.id
        )),
        None => p.source.error(format!("primitive `{}`: {message}", p.name)),
    }
}

/// Every safety problem of the library, in file order (empty: valid).
pub fn check_library(lib: &PrimitiveLibrary, limits: &SafetyConfig) -> Vec<ConfigError> {
    let mut errors = Vec::new();
    check_timing(lib, limits, &mut errors);
    for p in &lib.primitives {
        check_on_time_and_cooling(p, limits, &mut errors);
        check_simultaneous(p, limits, &mut errors);
    }
    check_duty(lib, limits, &mut errors);
    errors.sort_by_key(|e| e.line.unwrap_or(0));
    errors
}

/// The first safety problem of the library, if any.
pub fn validate_library(lib: &PrimitiveLibrary, limits: &SafetyConfig) -> Result<(), ConfigError> {
    match check_library(lib, limits).into_iter().next() {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

fn check_timing(lib: &PrimitiveLibrary, limits: &SafetyConfig, errors: &mut Vec<ConfigError>) {
    let t = lib.timing;
    let text = std::fs::read_to_string(&lib.file).unwrap_or_default();
    let at = |key: &str, msg: String| {
        let mut e = ConfigError::new(&lib.file, msg).with_key(format!("timing.{key}"));
        if let Some(line) = find_key_line(&text, Some("timing"), key) {
            e = e.at_line(line);
        }
        e
    };
    let longest = t.renew_every_ms as u64 + t.lease_margin_ms as u64;
    if longest > limits.max_lease_ms as u64 {
        errors.push(at(
            "renew_every_ms",
            format!(
                "renew_every_ms + lease_margin_ms = {longest} ms is a longer lease than \
                 safety.max_lease_ms = {} ms allows; renew more often",
                limits.max_lease_ms
            ),
        ));
    }
    if t.lease_margin_ms < limits.min_lease_ms {
        errors.push(at(
            "lease_margin_ms",
            format!(
                "lease_margin_ms = {} ms: leases must outlast the next command by at least \
                 safety.min_lease_ms = {} ms, or springs flicker off between renewals",
                t.lease_margin_ms, limits.min_lease_ms
            ),
        ));
    }
}

fn check_on_time_and_cooling(p: &Primitive, limits: &SafetyConfig, errors: &mut Vec<ConfigError>) {
    let runs = p.on_runs();
    for (k, run) in runs.iter().enumerate() {
        let len = run.end_ms - run.start_ms;
        if len > limits.max_on_ms {
            // Name the step during which the limit is crossed.
            let limit_at = run.start_ms + limits.max_on_ms;
            let step = run
                .steps
                .iter()
                .copied()
                .find(|&i| {
                    p.steps
                        .get(i)
                        .is_some_and(|s| s.start_ms <= limit_at && limit_at < s.end_ms())
                })
                .or_else(|| run.steps.last().copied())
                .unwrap_or(0);
            errors.push(step_error(
                p,
                step,
                format!(
                    "{} would be on for {len} ms continuously ({}..{} ms), above \
                     safety.max_on_ms = {} ms",
                    run.actuator, run.start_ms, run.end_ms, limits.max_on_ms
                ),
            ));
        }
        if let Some(prev) = runs[..k].iter().rev().find(|r| r.actuator == run.actuator) {
            let off = run.start_ms - prev.end_ms;
            if off < limits.min_off_ms {
                errors.push(step_error(
                    p,
                    run.steps.first().copied().unwrap_or(0),
                    format!(
                        "{} turns on again at {} ms after only {off} ms off (it was on until \
                         {} ms), below safety.min_off_ms = {} ms",
                        run.actuator, run.start_ms, prev.end_ms, limits.min_off_ms
                    ),
                ));
            }
        }
    }
}

fn check_simultaneous(p: &Primitive, limits: &SafetyConfig, errors: &mut Vec<ConfigError>) {
    for (i, s) in p.steps.iter().enumerate() {
        let on = p.mask_at(s.start_ms);
        if on.count() > limits.max_simultaneous as u32 {
            errors.push(step_error(
                p,
                i,
                format!(
                    "{} springs would be on at once at {} ms ({}), above \
                     safety.max_simultaneous = {}",
                    on.count(),
                    s.start_ms,
                    on.iter()
                        .filter_map(Actuator::from_index)
                        .map(|a| a.to_string())
                        .collect::<Vec<_>>()
                        .join(", "),
                    limits.max_simultaneous
                ),
            ));
            // One error per primitive is enough to act on.
            return;
        }
    }
}

/// On intervals of one spring in one primitive, `[start, end)` in ms, and the
/// primitive's period (duration including the settle tail).
struct BitProfile {
    runs: Vec<(u64, u64, usize)>,
    period: u64,
}

impl BitProfile {
    /// On-time within `[a, b)` of one execution.
    fn on_between(&self, a: u64, b: u64) -> u64 {
        self.runs
            .iter()
            .map(|&(s, e, _)| e.min(b).saturating_sub(s.max(a)))
            .sum()
    }
}

/// The exact worst-case on-time of one spring in any window of `window` ms over any
/// back-to-back sequence of primitives, and where that window starts (primitive,
/// step).
fn worst_window(profiles: &[BitProfile], window: u64) -> (u64, usize, usize) {
    // best[t]: most on-time in the first t ms of a sequence starting at a primitive
    // boundary.
    let mut best = vec![0u64; window as usize + 1];
    for t in 1..=window {
        let mut m = 0;
        for p in profiles {
            let period = p.period.max(1);
            let v = if t > period {
                p.on_between(0, period) + best[(t - period) as usize]
            } else {
                p.on_between(0, t)
            };
            m = m.max(v);
        }
        best[t as usize] = m;
    }
    // A worst window starts where the spring turns on.
    let mut worst = (0, 0, 0);
    for (pi, p) in profiles.iter().enumerate() {
        let period = p.period.max(1);
        for &(s, _, step) in &p.runs {
            let end = s + window;
            let v = if end > period {
                p.on_between(s, period) + best[(end - period) as usize]
            } else {
                p.on_between(s, end)
            };
            if v > worst.0 {
                worst = (v, pi, step);
            }
        }
    }
    worst
}

fn check_duty(lib: &PrimitiveLibrary, limits: &SafetyConfig, errors: &mut Vec<ConfigError>) {
    let window = limits.duty_window_ms as u64;
    let budget = limits.duty_budget().as_millis() as u64;
    for bit in 0..SMA_COUNT {
        let Some(actuator) = Actuator::from_index(bit) else {
            continue;
        };
        let profiles: Vec<BitProfile> = lib
            .primitives
            .iter()
            .map(|p| BitProfile {
                runs: p
                    .on_runs()
                    .into_iter()
                    .filter(|r| r.actuator == actuator)
                    .map(|r| {
                        // The supervisor books each lease in full before it is
                        // granted: a run costs its duty plus the lease margin.
                        (
                            r.start_ms as u64,
                            r.end_ms as u64 + lib.timing.lease_margin_ms as u64,
                            r.steps.first().copied().unwrap_or(0),
                        )
                    })
                    .collect(),
                period: p.duration_ms() as u64,
            })
            .collect();
        if profiles.iter().all(|p| p.runs.is_empty()) {
            continue;
        }
        let (on, pi, step) = worst_window(&profiles, window);
        if on > budget {
            if let Some(p) = lib.primitives.get(pi) {
                errors.push(step_error(
                    p,
                    step,
                    format!(
                        "{actuator} could be on for {on} ms within {window} ms ({:.0} %) when \
                         primitives follow each other, above safety.max_duty_percent = {} %",
                        100.0 * on as f64 / window as f64,
                        limits.max_duty_percent
                    ),
                ));
            }
        }
    }
}

/// Why a reload did not happen.
#[derive(Debug, thiserror::Error)]
pub enum ReloadError {
    #[error("a primitive is running; reload refused (the library in use is unchanged)")]
    Busy,
    #[error("the new library is invalid, the previous one stays in use: {0}")]
    Invalid(#[from] ConfigError),
}

/// The library in use, shared by the executor and the reload path. A reload
/// (SIGHUP) validates the new file first and swaps only when valid and when no
/// primitive is running; otherwise the old library stays.
#[derive(Debug, Clone)]
pub struct PrimitiveStore {
    inner: Arc<StoreInner>,
}

#[derive(Debug)]
struct StoreInner {
    library: RwLock<Arc<PrimitiveLibrary>>,
    limits: RwLock<SafetyConfig>,
    path: PathBuf,
    busy: AtomicBool,
}

/// Held while a primitive runs; reloads are refused until it is dropped.
#[derive(Debug)]
pub struct RunGuard {
    inner: Arc<StoreInner>,
}

impl Drop for RunGuard {
    fn drop(&mut self) {
        self.inner.busy.store(false, Ordering::SeqCst);
    }
}

impl PrimitiveStore {
    /// A store over an already validated library, reloadable from `path`.
    pub fn new(library: PrimitiveLibrary, limits: SafetyConfig, path: PathBuf) -> Self {
        Self {
            inner: Arc::new(StoreInner {
                library: RwLock::new(Arc::new(library)),
                limits: RwLock::new(limits),
                path,
                busy: AtomicBool::new(false),
            }),
        }
    }

    /// The library in use (a snapshot: a reload does not change it under you).
    pub fn library(&self) -> Arc<PrimitiveLibrary> {
        self.inner
            .library
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The file reloads read by default.
    pub fn path(&self) -> &Path {
        &self.inner.path
    }

    /// Marks a primitive as running; `None` if one already is.
    pub fn begin_run(&self) -> Option<RunGuard> {
        self.inner
            .busy
            .compare_exchange(false, true, Ordering::SeqCst, Ordering::SeqCst)
            .ok()
            .map(|_| RunGuard {
                inner: self.inner.clone(),
            })
    }

    pub fn is_busy(&self) -> bool {
        self.inner.busy.load(Ordering::SeqCst)
    }

    /// Reloads from `path`, validated against the current safety limits. Refused
    /// while a primitive runs; on any error the old library stays in use.
    pub fn reload(&self, path: &Path) -> Result<Arc<PrimitiveLibrary>, ReloadError> {
        // Refuse while running, and hold the busy flag during the swap so a run
        // cannot start half-way.
        let Some(_guard) = self.begin_run() else {
            return Err(ReloadError::Busy);
        };
        let lib = PrimitiveLibrary::load(path)?;
        let limits = self
            .inner
            .limits
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        validate_library(&lib, &limits)?;
        let lib = Arc::new(lib);
        *self
            .inner
            .library
            .write()
            .unwrap_or_else(|e| e.into_inner()) = lib.clone();
        tracing::info!(file = %path.display(), primitives = lib.primitives.len(), "primitive library reloaded");
        Ok(lib)
    }

    /// Reloads from the file the store was loaded from.
    pub fn reload_default(&self) -> Result<Arc<PrimitiveLibrary>, ReloadError> {
        let path = self.inner.path.clone();
        self.reload(&path)
    }
}
