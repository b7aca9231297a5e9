//! The motion-primitive library: actuator names, the gait template written once
//! relative to a leading limb, its rotation into one primitive per leader, the
//! per-primitive overrides, each primitive's nominal transition model, and the
//! schedule of leased SMA masks that plays it ([`Primitive::schedule`], the single
//! source of truth for the daemon's executor and the headless simulator).
//!
//! This module owns the data model, the TOML loader and the *structural* checks
//! (unknown actuator, bad limb offset, zero or negative step, overlapping steps on
//! one actuator). It must not enforce the robot's safety limits (maximum on-time,
//! minimum off-time, duty cycle, simultaneous SMAs): the planning/safety code does
//! that on top of [`Primitive::on_runs`] and [`Primitive::schedule`], using the
//! [`SourceLoc`] every step carries to name file, line, primitive and step. It must
//! not talk to the link either.
//!
//! # Actuators
//!
//! Each limb carries four SMA springs (after the Walters-McGoran limb the paper
//! cites): one on the dorsal side, one on the ventral side and one on each flank of
//! the elliptical silicone cross-section. Their protocol index is
//! `limb * 4 + role` ([`Role`]), and their config name is `"limb{L}.{role}"`, e.g.
//! `"limb2.press"` = index 9.
//!
//! | role | index | spring   | effect of contracting it                              |
//! |------|-------|----------|-------------------------------------------------------|
//! | lift | 0     | dorsal   | bends the limb up: the tip leaves the floor (swing)   |
//! | press| 1     | ventral  | bends the limb down: the tip presses on the floor     |
//! | ccw  | 2     | left     | bends the limb in-plane, tip sweeps counter-clockwise |
//! | cw   | 3     | right    | bends the limb in-plane, tip sweeps clockwise         |
//!
//! Limb numbering follows the paper's nominal model: limb `k` points along
//! `theta + 90 deg - 72 deg * k` (limb 0 along +Y at `theta = 0`, limb 1 at
//! 18 deg, ..., limb 4 at 162 deg), i.e. limbs are numbered clockwise seen from
//! above, so primitive `k` (leader `k`) moves along `theta + phi_k` with
//! `phi = [90, 18, 306, 234, 162]`.
//!
//! # The TOML format (`config/primitives.toml`)
//!
//! ```toml
//! [timing]
//! lease_margin_ms = 200   # every ON lease = time to the next command + this
//! renew_every_ms  = 1000  # longest gap between two commands (re-sends the mask)
//!
//! [template]               # written once, relative to the leading limb
//! settle_ms = 420          # all-off tail: the limbs relax before the pose is read
//! [[template.steps]]
//! id = "swing-lift"
//! limbs = [1, -1, 2, -2]   # offsets from the leader (+ = clockwise neighbour)
//! role = "lift"            # lift | press | ccw | cw | fore | back
//! start_ms = 0
//! duration_ms = 900
//!
//! [[primitives]]
//! name = "lead0"
//! leader = 0
//! r_m = 0.05               # nominal model: displacement r along theta + phi
//! phi_deg = 90.0
//! timing_scale = 1.0       # optional: stretches every time of this primitive
//! remove = ["swing-fore"]  # optional: template steps (by id) left out
//! [[primitives.edit]]      # optional: change a template step of this primitive
//! id = "stance-press"
//! duration_ms = 1300       # any of start_ms, duration_ms, limbs, role
//! [[primitives.add]]       # optional: an extra step, relative or absolute
//! id = "extra"
//! actuators = ["limb3.press"]
//! start_ms = 100
//! duration_ms = 200
//! ```
//!
//! `fore` and `back` are the in-plane sweeps toward and away from the leader:
//! on a limb clockwise of the leader (offset +1, +2) `back` is `cw` and `fore` is
//! `ccw`; on the other side the reverse. They are meaningless on the leader itself.
//!
//! Order of resolution for each primitive: template steps, rotated to its leader;
//! `edit`s; `remove`s; `add`s; then `timing_scale` on every time (steps and
//! settle). The file's serde shapes and the resolution of a step are in [`raw`].

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use brittlestar_protocol::{Mask, LIMB_COUNT, SMA_COUNT, SPRINGS_PER_LIMB};
use serde::{Deserialize, Serialize};
use toml::Spanned;

use crate::toml_source::{line_of_offset, parse_toml, ConfigError};

pub mod executor;
mod raw;
pub mod validate;

use raw::{check_overlaps, resolve_step, RawLibrary};

/// The function of one of a limb's four springs; its value is the spring's index
/// within the limb in the protocol (`index = limb * 4 + role`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Dorsal spring: lifts the tip off the floor.
    Lift = 0,
    /// Ventral spring: presses the tip onto the floor.
    Press = 1,
    /// Left flank: sweeps the tip counter-clockwise about the hub.
    Ccw = 2,
    /// Right flank: sweeps the tip clockwise about the hub.
    Cw = 3,
}

impl Role {
    pub const ALL: [Role; SPRINGS_PER_LIMB] = [Role::Lift, Role::Press, Role::Ccw, Role::Cw];

    pub fn name(self) -> &'static str {
        match self {
            Role::Lift => "lift",
            Role::Press => "press",
            Role::Ccw => "ccw",
            Role::Cw => "cw",
        }
    }

    pub fn from_name(s: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == s)
    }

    pub fn from_index(i: usize) -> Option<Role> {
        Role::ALL.get(i).copied()
    }
}

/// A role as written in the template: absolute, or relative to the leader.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RelRole {
    Abs(Role),
    /// In-plane sweep toward the leader.
    Fore,
    /// In-plane sweep away from the leader (the power stroke of a stance limb).
    Back,
}

impl RelRole {
    pub fn parse(s: &str) -> Option<RelRole> {
        match s {
            "fore" => Some(RelRole::Fore),
            "back" => Some(RelRole::Back),
            _ => Role::from_name(s).map(RelRole::Abs),
        }
    }

    /// The absolute role on a limb at `offset` (mod 5, `1..=4`) from the leader;
    /// `None` for a sweep on the leader itself.
    pub fn resolve(self, offset: usize) -> Option<Role> {
        let offset = offset % LIMB_COUNT;
        match self {
            RelRole::Abs(r) => Some(r),
            _ if offset == 0 => None,
            // Offsets 1 and 2 are clockwise of the leader: away from it is cw.
            RelRole::Back if offset <= 2 => Some(Role::Cw),
            RelRole::Back => Some(Role::Ccw),
            RelRole::Fore if offset <= 2 => Some(Role::Ccw),
            RelRole::Fore => Some(Role::Cw),
        }
    }
}

/// One SMA spring: a limb and a role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Actuator {
    pub limb: u8,
    pub role: Role,
}

impl Actuator {
    pub fn new(limb: usize, role: Role) -> Option<Actuator> {
        (limb < LIMB_COUNT).then_some(Actuator {
            limb: limb as u8,
            role,
        })
    }

    /// The protocol index, `limb * 4 + role`.
    pub fn index(self) -> usize {
        self.limb as usize * SPRINGS_PER_LIMB + self.role as usize
    }

    pub fn from_index(index: usize) -> Option<Actuator> {
        if index >= SMA_COUNT {
            return None;
        }
        Actuator::new(
            index / SPRINGS_PER_LIMB,
            Role::from_index(index % SPRINGS_PER_LIMB)?,
        )
    }

    /// Parses `"limb2.press"`.
    pub fn parse(name: &str) -> Option<Actuator> {
        let (limb, role) = name.split_once('.')?;
        let limb: usize = limb.strip_prefix("limb")?.parse().ok()?;
        Actuator::new(limb, Role::from_name(role)?)
    }

    pub fn name(self) -> String {
        self.to_string()
    }
}

impl fmt::Display for Actuator {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "limb{}.{}", self.limb, self.role.name())
    }
}

/// Where something was written: file and 1-based line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceLoc {
    pub file: Arc<PathBuf>,
    pub line: usize,
}

impl SourceLoc {
    /// A [`ConfigError`] at this place.
    pub fn error(&self, message: impl Into<String>) -> ConfigError {
        ConfigError::new(self.file.as_path(), message).at_line(self.line)
    }
}

impl fmt::Display for SourceLoc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.file.display(), self.line)
    }
}

/// One resolved step of a primitive: these actuators on from `start_ms` for
/// `duration_ms` (times from the primitive's start).
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The step's id (the template's, or the added step's).
    pub id: String,
    pub actuators: Vec<Actuator>,
    pub start_ms: u32,
    pub duration_ms: u32,
    /// Where the step (or the edit that last changed it) was written.
    pub source: SourceLoc,
}

impl Step {
    pub fn end_ms(&self) -> u32 {
        self.start_ms + self.duration_ms
    }

    pub fn mask(&self) -> Mask {
        self.actuators
            .iter()
            .fold(Mask::EMPTY, |m, a| m.with(a.index()))
    }
}

/// The nominal displacement a primitive declares in the library (`r_m`,
/// `phi_deg`): `r_m` metres in direction `theta + phi_deg` (the paper's
/// `[r^i, phi^i]`), no rotation. The planners use it as a
/// [`crate::planner::NominalModel`] (radians, with its body-frame effect): the one
/// conversion is the `From` below ([`PrimitiveLibrary::nominal_models`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NominalDisplacement {
    pub r_m: f64,
    pub phi_deg: f64,
}

impl From<NominalDisplacement> for crate::planner::NominalModel {
    fn from(n: NominalDisplacement) -> Self {
        crate::planner::NominalModel::from_deg(n.r_m, n.phi_deg)
    }
}

/// Timing rules of the schedule shared by every primitive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingConfig {
    /// Every ON lease is the time until the next command plus this margin, which
    /// covers link latency and jitter (an SMA stays on at most this long past its
    /// planned end if the host dies).
    #[serde(default = "default_lease_margin_ms")]
    pub lease_margin_ms: u32,
    /// Longest gap between two commands; longer segments re-send the same mask
    /// (so leases stay short and below the robot's `max_lease_ms`).
    #[serde(default = "default_renew_every_ms")]
    pub renew_every_ms: u32,
}

fn default_lease_margin_ms() -> u32 {
    200
}
fn default_renew_every_ms() -> u32 {
    1000
}

impl Default for TimingConfig {
    fn default() -> Self {
        Self {
            lease_margin_ms: default_lease_margin_ms(),
            renew_every_ms: default_renew_every_ms(),
        }
    }
}

/// One command of a schedule: at `t_ms` from the primitive's start, exactly the
/// SMAs in `mask` on (all others off), each ON bit with lease `lease_ms`; on the
/// wire, `HostMsg::Actuate { mask, lease_ms }`. A command with an empty mask has
/// `lease_ms = 0` and is the primitive's planned end (sent as an empty `Actuate`;
/// `AllOff` is reserved for stops, which the robot reports as a trip).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Command {
    pub t_ms: u32,
    pub mask: Mask,
    pub lease_ms: u32,
}

/// One resolved motion primitive.
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    pub name: String,
    /// The leading limb (0..5); the template was rotated to it.
    pub leader: usize,
    pub nominal: NominalDisplacement,
    /// Steps sorted by start time.
    pub steps: Vec<Step>,
    /// All-off tail after the last step, in ms (already scaled).
    pub settle_ms: u32,
    pub timing: TimingConfig,
    /// Where the `[[primitives]]` entry was written.
    pub source: SourceLoc,
}

/// A maximal interval during which one actuator is on, with the steps that make it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OnRun {
    pub actuator: Actuator,
    pub start_ms: u32,
    pub end_ms: u32,
    /// Indices into [`Primitive::steps`].
    pub steps: Vec<usize>,
}

impl Primitive {
    /// Time from the first command to the end of the settle tail: how long the
    /// primitive takes to execute.
    pub fn duration_ms(&self) -> u32 {
        self.active_ms() + self.settle_ms
    }

    /// End of the last step (the time of the final all-off command).
    pub fn active_ms(&self) -> u32 {
        self.steps.iter().map(Step::end_ms).max().unwrap_or(0)
    }

    /// The mask on at `t_ms` (steps are half-open, `[start, end)`).
    pub fn mask_at(&self, t_ms: u32) -> Mask {
        self.steps
            .iter()
            .filter(|s| s.start_ms <= t_ms && t_ms < s.end_ms())
            .fold(Mask::EMPTY, |m, s| m.union(s.mask()))
    }

    /// Per spring the primitive uses, when it first turns on (from the primitive's
    /// start): what a cooling wait before the primitive must cover.
    pub fn first_on(&self) -> Vec<(usize, std::time::Duration)> {
        let mut first: Vec<Option<u32>> = vec![None; SMA_COUNT];
        for run in self.on_runs() {
            let i = run.actuator.index();
            if first[i].is_none_or(|t| run.start_ms < t) {
                first[i] = Some(run.start_ms);
            }
        }
        first
            .iter()
            .enumerate()
            .filter_map(|(i, t)| t.map(|t| (i, std::time::Duration::from_millis(u64::from(t)))))
            .collect()
    }

    /// Per actuator, the merged intervals it is on (touching steps merge): what
    /// on-time, off-time and duty-cycle checks need. Sorted by actuator, then time.
    pub fn on_runs(&self) -> Vec<OnRun> {
        let mut runs = Vec::new();
        for index in 0..SMA_COUNT {
            let Some(actuator) = Actuator::from_index(index) else {
                continue;
            };
            let mut iv: Vec<(u32, u32, usize)> = self
                .steps
                .iter()
                .enumerate()
                .filter(|(_, s)| s.actuators.contains(&actuator))
                .map(|(i, s)| (s.start_ms, s.end_ms(), i))
                .collect();
            iv.sort();
            let mut cur: Option<OnRun> = None;
            for (s, e, i) in iv {
                match cur.as_mut() {
                    Some(run) if s <= run.end_ms => {
                        run.end_ms = run.end_ms.max(e);
                        run.steps.push(i);
                    }
                    _ => {
                        if let Some(run) = cur.take() {
                            runs.push(run);
                        }
                        cur = Some(OnRun {
                            actuator,
                            start_ms: s,
                            end_ms: e,
                            steps: vec![i],
                        });
                    }
                }
            }
            runs.extend(cur);
        }
        runs
    }

    /// The commands that play this primitive: one at every time the mask changes,
    /// re-sent at least every `renew_every_ms`, each ON bit leased until the next
    /// command plus `lease_margin_ms`, ending with an all-off command at
    /// [`Primitive::active_ms`]. The first command is at `t_ms = 0`.
    pub fn schedule(&self) -> Vec<Command> {
        let mut edges: BTreeSet<u32> = BTreeSet::new();
        edges.insert(0);
        for s in &self.steps {
            edges.insert(s.start_ms);
            edges.insert(s.end_ms());
        }
        let end = self.active_ms();
        let renew = self.timing.renew_every_ms.max(1);
        let mut times: Vec<u32> = Vec::new();
        let edges: Vec<u32> = edges.into_iter().filter(|&t| t <= end).collect();
        for w in edges.windows(2) {
            let (a, b) = (w[0], w[1]);
            let mut t = a;
            while t < b {
                times.push(t);
                t = t.saturating_add(renew);
            }
        }
        let mut out = Vec::with_capacity(times.len() + 1);
        for (i, &t) in times.iter().enumerate() {
            let next = times.get(i + 1).copied().unwrap_or(end);
            let mask = self.mask_at(t);
            let lease_ms = if mask.is_empty() {
                0
            } else {
                next - t + self.timing.lease_margin_ms
            };
            out.push(Command {
                t_ms: t,
                mask,
                lease_ms,
            });
        }
        out.push(Command {
            t_ms: end,
            mask: Mask::EMPTY,
            lease_ms: 0,
        });
        // Drop repeated all-off commands (e.g. a gap with nothing on) except the last.
        let mut dedup: Vec<Command> = Vec::with_capacity(out.len());
        for c in out {
            if let Some(prev) = dedup.last() {
                if prev.mask.is_empty() && c.mask.is_empty() && c.t_ms != end {
                    continue;
                }
            }
            dedup.push(c);
        }
        dedup
    }
}

/// The whole library: the resolved primitives and the file they came from.
#[derive(Debug, Clone, PartialEq)]
pub struct PrimitiveLibrary {
    pub primitives: Vec<Primitive>,
    pub timing: TimingConfig,
    pub file: PathBuf,
}

/// The main config's `[primitives]` section: where the library is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrimitivesSection {
    /// Path of the primitive library, relative to the including config file.
    #[serde(default = "default_include")]
    pub include: PathBuf,
}

fn default_include() -> PathBuf {
    PathBuf::from("primitives.toml")
}

impl Default for PrimitivesSection {
    fn default() -> Self {
        Self {
            include: default_include(),
        }
    }
}

impl PrimitiveLibrary {
    pub fn load(file: &Path) -> Result<PrimitiveLibrary, ConfigError> {
        let text = std::fs::read_to_string(file)
            .map_err(|e| ConfigError::new(file, format!("cannot read the file: {e}")))?;
        Self::parse(file, &text)
    }

    /// Parses and structurally checks library text as if read from `file`.
    pub fn parse(file: &Path, text: &str) -> Result<PrimitiveLibrary, ConfigError> {
        let raw: RawLibrary = parse_toml(file, text)?;
        let file_arc = Arc::new(file.to_path_buf());
        let loc = |span: std::ops::Range<usize>| SourceLoc {
            file: file_arc.clone(),
            line: line_of_offset(text, span.start),
        };
        let timing = raw.timing.unwrap_or_default();
        if timing.renew_every_ms == 0 {
            return Err(
                ConfigError::new(file, "timing.renew_every_ms must be at least 1")
                    .with_key("timing.renew_every_ms"),
            );
        }
        if raw.primitives.is_empty() {
            return Err(ConfigError::new(
                file,
                "the library defines no [[primitives]]",
            ));
        }
        let template = raw.template.unwrap_or_default();
        let mut ids = BTreeSet::new();
        for s in &template.steps {
            if !ids.insert(s.get_ref().id.clone()) {
                return Err(loc(s.span())
                    .error(format!(
                        "template step id `{}` is used twice",
                        s.get_ref().id
                    ))
                    .with_key("template.steps.id"));
            }
        }
        let mut names = BTreeSet::new();
        let mut primitives = Vec::new();
        for (pi, rp) in raw.primitives.iter().enumerate() {
            let ploc = loc(rp.span());
            let rp = rp.get_ref();
            let key = format!("primitives[{pi}]");
            let perr = |msg: String| {
                ploc.error(format!("primitive `{}`: {msg}", rp.name))
                    .with_key(key.clone())
            };
            if !names.insert(rp.name.clone()) {
                return Err(perr("this name is used twice".into()));
            }
            if rp.leader >= LIMB_COUNT as i64 || rp.leader < 0 {
                return Err(perr(format!(
                    "leader {} is not a limb (0..={})",
                    rp.leader,
                    LIMB_COUNT - 1
                )));
            }
            let leader = rp.leader as usize;
            if !(rp.r_m.is_finite() && rp.r_m >= 0.0) {
                return Err(perr(format!("r_m = {} must be finite and >= 0", rp.r_m)));
            }
            if !rp.phi_deg.is_finite() {
                return Err(perr("phi_deg must be finite".into()));
            }
            let scale = rp.timing_scale.unwrap_or(1.0);
            if !(scale.is_finite() && scale > 0.0 && scale <= 10.0) {
                return Err(perr(format!("timing_scale = {scale} must be in (0, 10]")));
            }
            // Template steps, rotated.
            let mut steps: Vec<Step> = Vec::new();
            for s in &template.steps {
                let sl = loc(s.span());
                let s = s.get_ref();
                steps.push(resolve_step(text, &rp.name, leader, s, &sl)?);
            }
            for e in &rp.edit {
                let el = loc(e.span());
                let e = e.get_ref();
                let Some(pos) = steps.iter().position(|s| s.id == e.id) else {
                    return Err(el.error(format!(
                        "primitive `{}`: edit of unknown template step `{}`",
                        rp.name, e.id
                    )));
                };
                let t = template
                    .steps
                    .iter()
                    .find(|s| s.get_ref().id == e.id)
                    .map(|s| s.get_ref().clone());
                let Some(mut merged) = t else {
                    return Err(el.error(format!("unknown template step `{}`", e.id)));
                };
                if let Some(v) = e.start_ms {
                    merged.start_ms = v;
                }
                if let Some(v) = e.duration_ms {
                    merged.duration_ms = v;
                }
                if let Some(v) = &e.limbs {
                    merged.limbs = Some(v.clone());
                }
                if let Some(v) = &e.role {
                    merged.role = Some(v.clone());
                }
                if let Some(v) = &e.actuators {
                    merged.actuators = Some(v.clone());
                }
                steps[pos] = resolve_step(text, &rp.name, leader, &merged, &el)?;
            }
            for r in &rp.remove {
                let before = steps.len();
                steps.retain(|s| &s.id != r);
                if steps.len() == before {
                    return Err(perr(format!("remove names unknown step `{r}`")));
                }
            }
            for a in &rp.add {
                let al = loc(a.span());
                let a = a.get_ref();
                if steps.iter().any(|s| s.id == a.id) {
                    return Err(al.error(format!(
                        "primitive `{}`: added step id `{}` is already used",
                        rp.name, a.id
                    )));
                }
                steps.push(resolve_step(text, &rp.name, leader, a, &al)?);
            }
            for s in &mut steps {
                s.start_ms = scale_ms(s.start_ms, scale);
                s.duration_ms = scale_ms(s.duration_ms, scale).max(1);
            }
            steps.sort_by_key(|s| (s.start_ms, s.end_ms()));
            if steps.is_empty() {
                return Err(perr("it has no steps".into()));
            }
            let prim = Primitive {
                name: rp.name.clone(),
                leader,
                nominal: NominalDisplacement {
                    r_m: rp.r_m,
                    phi_deg: rp.phi_deg,
                },
                steps,
                settle_ms: scale_ms(template.settle_ms, scale),
                timing,
                source: ploc.clone(),
            };
            check_overlaps(&prim)?;
            primitives.push(prim);
        }
        Ok(PrimitiveLibrary {
            primitives,
            timing,
            file: file.to_path_buf(),
        })
    }

    pub fn get(&self, name: &str) -> Option<&Primitive> {
        self.primitives.iter().find(|p| p.name == name)
    }

    /// Every primitive's nominal model for the planners, in library order.
    pub fn nominal_models(&self) -> Vec<crate::planner::NominalModel> {
        self.primitives.iter().map(|p| p.nominal.into()).collect()
    }
}

fn scale_ms(ms: u32, scale: f64) -> u32 {
    (ms as f64 * scale).round().clamp(0.0, u32::MAX as f64) as u32
}

// ---- raw TOML shapes -------------------------------------------------------

/// `text` (a library) with `timing_scale = scale` on every primitive.
pub fn scaled_text(text: &str, scale: f64) -> String {
    let mut out = String::with_capacity(text.len() + 128);
    for line in text.lines() {
        if line.trim_start().starts_with("timing_scale") {
            continue;
        }
        out.push_str(line);
        out.push('\n');
        if line.starts_with("[[primitives]]") {
            out.push_str(&format!("timing_scale = {scale}\n"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIB: &str = r#"
[timing]
lease_margin_ms = 200
renew_every_ms = 1000

[template]
settle_ms = 400

[[template.steps]]
id = "swing-lift"
limbs = [1, -1, 2, -2]
role = "lift"
start_ms = 0
duration_ms = 900

[[template.steps]]
id = "stance-back"
limbs = [1, -1, 2, -2]
role = "back"
start_ms = 900
duration_ms = 1200

[[primitives]]
name = "lead0"
leader = 0
r_m = 0.05
phi_deg = 90.0

[[primitives]]
name = "lead2"
leader = 2
r_m = 0.05
phi_deg = 306.0
timing_scale = 0.5
"#;

    fn parse(text: &str) -> Result<PrimitiveLibrary, ConfigError> {
        PrimitiveLibrary::parse(Path::new("prims.toml"), text)
    }

    #[test]
    fn names_map_to_protocol_indices() {
        assert_eq!(Actuator::parse("limb2.press").map(Actuator::index), Some(9));
        assert_eq!(Actuator::parse("limb0.lift").map(Actuator::index), Some(0));
        assert_eq!(Actuator::parse("limb4.cw").map(Actuator::index), Some(19));
        assert_eq!(Actuator::parse("limb5.cw"), None);
        assert_eq!(Actuator::parse("limb1.twist"), None);
        for i in 0..SMA_COUNT {
            let a = Actuator::from_index(i).unwrap();
            assert_eq!(Actuator::parse(&a.name()), Some(a));
            assert_eq!(a.index(), i);
        }
    }

    #[test]
    fn template_rotates_with_sides_resolved() {
        let lib = parse(LIB).unwrap();
        let p0 = lib.get("lead0").unwrap();
        let lift = &p0.steps[0];
        let names: Vec<String> = lift.actuators.iter().map(|a| a.name()).collect();
        assert_eq!(
            names,
            ["limb1.lift", "limb4.lift", "limb2.lift", "limb3.lift"]
        );
        let back: Vec<String> = p0.steps[1].actuators.iter().map(|a| a.name()).collect();
        assert_eq!(back, ["limb1.cw", "limb4.ccw", "limb2.cw", "limb3.ccw"]);
        let p2 = lib.get("lead2").unwrap();
        let back: Vec<String> = p2.steps[1].actuators.iter().map(|a| a.name()).collect();
        assert_eq!(back, ["limb3.cw", "limb1.ccw", "limb4.cw", "limb0.ccw"]);
        // timing_scale halves every time, settle included.
        assert_eq!(p2.steps[1].start_ms, 450);
        assert_eq!(p2.duration_ms(), (2100 + 400) / 2);
        assert_eq!(p0.duration_ms(), 2500);
    }

    #[test]
    fn schedule_leases_cover_each_segment_and_ends_all_off() {
        let lib = parse(LIB).unwrap();
        let p = lib.get("lead0").unwrap();
        let sched = p.schedule();
        let times: Vec<u32> = sched.iter().map(|c| c.t_ms).collect();
        assert_eq!(times, [0, 900, 1900, 2100]);
        assert_eq!(sched[0].mask, p.steps[0].mask());
        assert_eq!(sched[0].lease_ms, 900 + 200);
        assert_eq!(sched[1].mask, p.steps[1].mask());
        assert_eq!(sched[2].mask, p.steps[1].mask(), "renewal");
        assert_eq!(sched[2].lease_ms, 200 + 200);
        let last = sched.last().unwrap();
        assert!(last.mask.is_empty() && last.t_ms == 2100);
        for w in sched.windows(2) {
            assert!(w[0].t_ms < w[1].t_ms);
            if !w[0].mask.is_empty() {
                assert!(w[0].lease_ms >= w[1].t_ms - w[0].t_ms);
            }
        }
    }

    #[test]
    fn overrides_edit_remove_add() {
        let text = format!(
            "{LIB}\n[[primitives]]\nname = \"custom\"\nleader = 1\nr_m = 0.04\nphi_deg = 18.0\n\
             remove = [\"swing-lift\"]\n\
             [[primitives.edit]]\nid = \"stance-back\"\nduration_ms = 500\n\
             [[primitives.add]]\nid = \"poke\"\nactuators = [\"limb1.press\"]\nstart_ms = 0\nduration_ms = 100\n"
        );
        let lib = parse(&text).unwrap();
        let p = lib.get("custom").unwrap();
        assert_eq!(p.steps.len(), 2);
        assert_eq!(p.steps[0].id, "poke");
        assert_eq!(p.steps[1].id, "stance-back");
        assert_eq!(p.steps[1].duration_ms, 500);
        assert_eq!(p.steps[0].source.line, text.lines().count() - 4);
    }

    #[test]
    fn errors_name_file_line_primitive_and_step() {
        let bad = LIB.replace("role = \"lift\"", "role = \"lift\"\nactuators = [\"x\"]");
        let e = parse(&bad).unwrap_err();
        assert!(e.to_string().contains("swing-lift"), "{e}");

        let unknown = format!(
            "{LIB}\n[[primitives]]\nname = \"u\"\nleader = 1\nr_m = 0.04\nphi_deg = 18.0\n\
             [[primitives.add]]\nid = \"x\"\nactuators = [\"limb9.press\"]\nstart_ms = 0\nduration_ms = 100\n"
        );
        let e = parse(&unknown).unwrap_err();
        let line = unknown
            .lines()
            .position(|l| l.contains("limb9.press"))
            .unwrap()
            + 1;
        assert_eq!(e.line, Some(line), "{e}");
        assert!(
            e.to_string().contains("limb9.press") && e.to_string().contains("`u`"),
            "{e}"
        );

        let neg = LIB.replace("duration_ms = 900", "duration_ms = -5");
        let e = parse(&neg).unwrap_err();
        assert!(e.to_string().contains("must be positive"), "{e}");
        let line = neg.lines().position(|l| l.contains("= -5")).unwrap() + 1;
        assert_eq!(e.line, Some(line), "{e}");

        let zero = LIB.replace("duration_ms = 900", "duration_ms = 0");
        assert!(parse(&zero).is_err());

        let negstart = LIB.replace("start_ms = 900", "start_ms = -1");
        assert!(parse(&negstart)
            .unwrap_err()
            .to_string()
            .contains("negative"));

        let overlap = format!(
            "{LIB}\n[[primitives]]\nname = \"o\"\nleader = 0\nr_m = 0.04\nphi_deg = 90.0\n\
             [[primitives.add]]\nid = \"again\"\nactuators = [\"limb1.lift\"]\nstart_ms = 800\nduration_ms = 300\n"
        );
        let e = parse(&overlap).unwrap_err();
        assert!(
            e.to_string().contains("limb1.lift") && e.to_string().contains("again"),
            "{e}"
        );

        let leader_sweep = LIB.replace(
            "limbs = [1, -1, 2, -2]\nrole = \"back\"",
            "limbs = [0]\nrole = \"back\"",
        );
        assert!(parse(&leader_sweep)
            .unwrap_err()
            .to_string()
            .contains("leader itself"));

        let typo = LIB.replace("settle_ms = 400", "setle_ms = 400");
        let e = parse(&typo).unwrap_err();
        let line = typo.lines().position(|l| l.contains("setle_ms")).unwrap() + 1;
        assert_eq!(e.line, Some(line), "{e}");
    }

    #[test]
    fn the_shipped_library_loads() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/primitives.toml");
        let lib = PrimitiveLibrary::load(&path).unwrap();
        let phis: Vec<f64> = lib.primitives.iter().map(|p| p.nominal.phi_deg).collect();
        assert_eq!(phis, [90.0, 18.0, 306.0, 234.0, 162.0]);
        for (k, p) in lib.primitives.iter().enumerate() {
            assert_eq!(p.leader, k);
            assert!((p.nominal.r_m - 0.05).abs() < 1e-12);
            // The leader itself is never actuated by the default gait.
            assert!(p
                .steps
                .iter()
                .all(|s| s.actuators.iter().all(|a| a.limb as usize != k)));
        }
    }

    #[test]
    fn nominal_models_convert_degrees_to_the_planners_radians() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/primitives.toml");
        let lib = PrimitiveLibrary::load(&path).unwrap();
        let models = lib.nominal_models();
        let paper = crate::planner::NominalModel::paper();
        assert_eq!(models.len(), paper.len());
        for (m, p) in models.iter().zip(&paper) {
            assert!((m.r_m - p.r_m).abs() < 1e-12, "{m:?} vs {p:?}");
            assert!((m.phi_rad - p.phi_rad).abs() < 1e-12, "{m:?} vs {p:?}");
        }
        let lead1 = crate::planner::NominalModel::from(NominalDisplacement {
            r_m: 0.02,
            phi_deg: 180.0,
        });
        assert!((lead1.phi_rad - std::f64::consts::PI).abs() < 1e-12);
        assert_eq!(lead1.r_m, 0.02);
    }
}
