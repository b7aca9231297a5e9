//! The oracle planner's knowledge, measured: the library's nominal models, a
//! sequence that follows every primitive by every other ([`transition_cover`]), the
//! robot's true effects in each context measured on the simulator, and how far each
//! of the oracle's estimates of them is from a reference ([`oracle_estimate_error`],
//! `benches/oracle_estimate.rs`). It measures through the parent's rig; it must not
//! run an episode.

use super::*;

/// The library's nominal models for the planners.
pub fn nominal_models(library: &PrimitiveLibrary) -> Vec<NominalModel> {
    library.nominal_models()
}

/// A sequence of primitive indices `0..n` in which every ordered pair `(j, i)`
/// (repeats `(i, i)` included) follows `repeats` times: an Eulerian circuit of the
/// complete directed graph with loops, edges taken in a shuffled order.
pub fn transition_cover(n: usize, repeats: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    // Outgoing edges per node, shuffled.
    let mut out: Vec<Vec<usize>> = (0..n)
        .map(|_| {
            let mut v: Vec<usize> = (0..repeats.max(1)).flat_map(|_| 0..n).collect();
            for k in (1..v.len()).rev() {
                let j = (rng.random::<u64>() % (k as u64 + 1)) as usize;
                v.swap(k, j);
            }
            v
        })
        .collect();
    // Hierholzer.
    let start = (rng.random::<u64>() % n as u64) as usize;
    let mut stack = vec![start];
    let mut circuit = Vec::with_capacity(n * n * repeats.max(1) + 1);
    while let Some(&v) = stack.last() {
        if let Some(w) = out[v].pop() {
            stack.push(w);
        } else {
            circuit.push(v);
            stack.pop();
        }
    }
    circuit.reverse();
    circuit
}

/// The true mean effect of each primitive on the robot of `seed` (with `fault`)
/// in every sequence context, as it acts in operation: a clone of the robot plays
/// a sequence in which every primitive follows every primitive
/// ([`transition_cover`]), back to back with the executor's cooling wait, from
/// the tank centre (re-placed there whenever it nears a wall); and, for "from
/// rest", every primitive from the robot at rest (springs at water temperature,
/// limbs straight, as an episode starts). Measured with true poses. Nothing but
/// the simulator's truth on a clone goes in.
///
/// [`OracleEstimate::Expected`]: the clone's noise at its mean, each context
/// once (the clone is deterministic; 31 primitives for the five of the
/// library). [`OracleEstimate::Sampled`]: the noisy clone, each context
/// `repeats` times, the mean.
pub fn measure_true_effects(
    config: &Config,
    library: &PrimitiveLibrary,
    seed: u64,
    fault: Fault,
    estimate: OracleEstimate,
) -> Result<SequenceEffects, BenchError> {
    let mut rig = Rig::new(config, seed, fault)?.playing(config, library)?;
    let repeats = match estimate {
        OracleEstimate::Expected => {
            rig.runner
                .sim()
                .core_mut()
                .robot_mut()
                .set_noise_at_mean(true);
            1
        }
        OracleEstimate::Sampled { repeats } => repeats.max(1),
    };
    let floor = config.tank.floor();
    let centre = floor.min + (floor.max - floor.min) * 0.5;
    let n = library.primitives.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x000a_11ce);
    // sums[context][primitive]: context 0 from rest, 1 + j after j.
    let mut sums = vec![vec![(Vec2::ZERO, 0.0, 0usize); n]; n + 1];
    let recentre = |rig: &mut Rig| {
        if !floor.contains_with_margin(rig.true_pose().position, config.planner.tank_margin_m) {
            rig.set_pose(Pose2 {
                position: centre,
                theta_rad: rig.true_pose().theta_rad,
            });
        }
    };
    let mut add = |ctx: usize, i: usize, o: &crate::sim::headless::PrimitiveOutcome| {
        let e = Effect::between(&o.start, &o.end);
        let s = &mut sums[ctx][i];
        s.0 = s.0 + e.displacement_in_body;
        s.1 += e.rotation_rad;
        s.2 += 1;
    };
    for _ in 0..repeats {
        for i in 0..n {
            rig.runner.sim().core_mut().robot_mut().place_at_rest(
                Pose2 {
                    position: centre,
                    theta_rad: 0.0,
                },
                None,
            );
            let o = rig.run(i)?;
            add(0, i, &o);
        }
    }
    let order = transition_cover(n, repeats, &mut rng);
    let mut prev: Option<usize> = None;
    for &i in &order {
        recentre(&mut rig);
        let o = rig.run(i)?;
        if let Some(j) = prev {
            add(1 + j, i, &o);
        }
        prev = Some(i);
    }
    let rows = sums
        .into_iter()
        .map(|row| {
            row.into_iter()
                .map(|(d, r, k)| {
                    let k = k.max(1) as f64;
                    Effect {
                        displacement_in_body: d * (1.0 / k),
                        rotation_rad: r / k,
                    }
                })
                .collect()
        })
        .collect();
    SequenceEffects::new(rows).map_err(BenchError::Setup)
}

/// How far one oracle estimate is from the reference (RMS over every context's
/// every primitive) and what it cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EstimateError {
    pub estimate: OracleEstimate,
    /// RMS of the displacement's error (m).
    pub displacement_rms_m: f64,
    /// RMS of the rotation's error (rad).
    pub rotation_rms_rad: f64,
    /// CPU (wall of this thread) the estimate took (s).
    pub cost_s: f64,
}

/// Each of `estimates` of the oracle's effects on the robot of `seed` with
/// `fault`, against a reference of `reference_repeats` noisy samples per context
/// (itself off by ~0.45 cm / sqrt(reference_repeats)): `benches/oracle_estimate.rs`.
pub fn oracle_estimate_error(
    config: &Config,
    library: &PrimitiveLibrary,
    seed: u64,
    fault: Fault,
    reference_repeats: usize,
    estimates: &[OracleEstimate],
) -> Result<Vec<EstimateError>, BenchError> {
    let reference = measure_true_effects(
        config,
        library,
        seed,
        fault,
        OracleEstimate::Sampled {
            repeats: reference_repeats,
        },
    )?;
    let mut out = Vec::with_capacity(estimates.len());
    for &estimate in estimates {
        let t0 = std::time::Instant::now();
        let e = measure_true_effects(config, library, seed, fault, estimate)?;
        let cost_s = t0.elapsed().as_secs_f64();
        let (mut d2, mut r2, mut m) = (0.0, 0.0, 0usize);
        for (a, b) in e.rows().iter().zip(reference.rows()) {
            for (x, y) in a.iter().zip(b) {
                d2 += (x.displacement_in_body - y.displacement_in_body)
                    .norm()
                    .powi(2);
                r2 += (x.rotation_rad - y.rotation_rad).powi(2);
                m += 1;
            }
        }
        let m = m.max(1) as f64;
        out.push(EstimateError {
            estimate,
            displacement_rms_m: (d2 / m).sqrt(),
            rotation_rms_rad: (r2 / m).sqrt(),
            cost_s,
        });
    }
    Ok(out)
}
