//! The library file as written: its serde shapes (`[template]`, `[[primitives]]`
//! and their step edits), each step resolved against its leader into a [`Step`]
//! with its file and line, and the rule that two steps never hold one actuator at
//! once. It reads text; it must not check the safety limits (`validate` does).

use super::*;

pub(super) fn check_overlaps(p: &Primitive) -> Result<(), ConfigError> {
    for (i, a) in p.steps.iter().enumerate() {
        for b in &p.steps[i + 1..] {
            let overlap = a.start_ms < b.end_ms() && b.start_ms < a.end_ms();
            if !overlap {
                continue;
            }
            if let Some(act) = a.actuators.iter().find(|x| b.actuators.contains(x)) {
                return Err(b.source.error(format!(
                    "primitive `{}`, step `{}`: {act} is already on in step `{}` ({}..{} ms) \
                     during {}..{} ms; overlapping steps on one actuator are not allowed",
                    p.name,
                    b.id,
                    a.id,
                    a.start_ms,
                    a.end_ms(),
                    b.start_ms,
                    b.end_ms()
                )));
            }
        }
    }
    Ok(())
}

/// 1-based line of `key = ...` inside the table that starts at `header_line`
/// (before the next table header), if written there.
pub(super) fn key_line_in_table(text: &str, header_line: usize, key: &str) -> Option<usize> {
    for (i, raw) in text.lines().enumerate().skip(header_line) {
        let line = raw.trim();
        if line.starts_with('[') {
            return None;
        }
        if let Some((k, _)) = line.split_once('=') {
            if k.trim() == key {
                return Some(i + 1);
            }
        }
    }
    None
}

pub(super) fn resolve_step(
    text: &str,
    prim: &str,
    leader: usize,
    s: &RawStep,
    loc: &SourceLoc,
) -> Result<Step, ConfigError> {
    let err = |msg: String| loc.error(format!("primitive `{prim}`, step `{}`: {msg}", s.id));
    let err_at = |key: &str, msg: String| {
        let mut e = err(msg);
        if let Some(line) = key_line_in_table(text, loc.line, key) {
            e = e.at_line(line);
        }
        e.with_key(key.to_string())
    };
    if s.start_ms < 0 {
        return Err(err_at(
            "start_ms",
            format!("start_ms = {} is negative", s.start_ms),
        ));
    }
    if s.duration_ms <= 0 {
        return Err(err_at(
            "duration_ms",
            format!("duration_ms = {} must be positive", s.duration_ms),
        ));
    }
    if s.start_ms + s.duration_ms > u32::MAX as i64 / 2 {
        return Err(err("the step ends implausibly late".into()));
    }
    let mut actuators: Vec<Actuator> = Vec::new();
    match (&s.limbs, &s.role, &s.actuators) {
        (Some(limbs), Some(role), None) => {
            let rel = RelRole::parse(role).ok_or_else(|| {
                err(format!(
                    "unknown role `{role}` (lift, press, ccw, cw, fore or back)"
                ))
            })?;
            for &off in limbs {
                if !(-(LIMB_COUNT as i64 - 1)..=(LIMB_COUNT as i64 - 1)).contains(&off) {
                    return Err(err_at(
                        "limbs",
                        format!("limb offset {off} is not in -4..=4"),
                    ));
                }
                let off_mod = off.rem_euclid(LIMB_COUNT as i64) as usize;
                let limb = (leader + off_mod) % LIMB_COUNT;
                let role = rel.resolve(off_mod).ok_or_else(|| {
                    err(format!(
                        "role `{role}` is a sweep relative to the leader and \
                         has no meaning on the leader itself (offset {off})"
                    ))
                })?;
                let a = Actuator::new(limb, role)
                    .ok_or_else(|| err(format!("limb {limb} does not exist")))?;
                if actuators.contains(&a) {
                    return Err(err(format!("{a} is listed twice")));
                }
                actuators.push(a);
            }
        }
        (None, None, Some(names)) => {
            for n in names {
                let a = Actuator::parse(n).ok_or_else(|| {
                    err_at(
                        "actuators",
                        format!(
                            "unknown actuator `{n}` (expected limb0..limb4 and a role: \
                         `limb2.press`; roles lift, press, ccw, cw)"
                        ),
                    )
                })?;
                if actuators.contains(&a) {
                    return Err(err(format!("{a} is listed twice")));
                }
                actuators.push(a);
            }
        }
        _ => {
            return Err(err(
                "give either `limbs` and `role` (relative to the leader) or `actuators` \
                 (absolute names such as \"limb2.press\")"
                    .into(),
            ))
        }
    }
    if actuators.is_empty() {
        return Err(err("it turns nothing on".into()));
    }
    Ok(Step {
        id: s.id.clone(),
        actuators,
        start_ms: s.start_ms as u32,
        duration_ms: s.duration_ms as u32,
        source: loc.clone(),
    })
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLibrary {
    pub(super) timing: Option<TimingConfig>,
    pub(super) template: Option<RawTemplate>,
    #[serde(default)]
    pub(super) primitives: Vec<Spanned<RawPrimitive>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTemplate {
    #[serde(default)]
    pub(super) settle_ms: u32,
    #[serde(default)]
    pub(super) steps: Vec<Spanned<RawStep>>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawStep {
    pub(super) id: String,
    pub(super) limbs: Option<Vec<i64>>,
    pub(super) role: Option<String>,
    pub(super) actuators: Option<Vec<String>>,
    pub(super) start_ms: i64,
    pub(super) duration_ms: i64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawEdit {
    pub(super) id: String,
    pub(super) limbs: Option<Vec<i64>>,
    pub(super) role: Option<String>,
    pub(super) actuators: Option<Vec<String>>,
    pub(super) start_ms: Option<i64>,
    pub(super) duration_ms: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPrimitive {
    pub(super) name: String,
    pub(super) leader: i64,
    pub(super) r_m: f64,
    pub(super) phi_deg: f64,
    pub(super) timing_scale: Option<f64>,
    #[serde(default)]
    pub(super) remove: Vec<String>,
    #[serde(default)]
    pub(super) edit: Vec<Spanned<RawEdit>>,
    #[serde(default)]
    pub(super) add: Vec<Spanned<RawStep>>,
}
