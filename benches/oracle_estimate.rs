//! How close the bench's oracle comes to the true mean effects, and what it
//! costs: on six robots (healthy, a weak limb, a dead spring; two seeds each), a
//! reference of 16 noisy samples per sequence context against the default
//! estimate (the clone with its noise at its mean, one run per context) and the
//! baseline of 2 noisy samples per context (the oracle of session 6), plus 4.
//!
//! `cargo bench --bench oracle_estimate` prints, per robot and overall, the RMS
//! error of the displacement (mm) and rotation (deg) over all 30 effects, and
//! the seconds each estimate took. The reference is itself off by about
//! 0.45 cm / sqrt(16) ~ 1.1 mm per effect.

use std::path::Path;

use brittlestar::config::Config;
use brittlestar::primitives::PrimitiveLibrary;
use brittlestar::sim_bench::{oracle_estimate_error, Fault, OracleEstimate};

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = match Config::load(&root.join("config/sim.toml")) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    let lib = match PrimitiveLibrary::load(&root.join("config/primitives.toml")) {
        Ok(l) => l,
        Err(e) => panic!("{e}"),
    };
    let estimates = [
        OracleEstimate::Expected,
        OracleEstimate::Sampled { repeats: 2 },
        OracleEstimate::Sampled { repeats: 4 },
    ];
    let cases = [
        (31, Fault::None),
        (32, Fault::WeakLimb { limb: 1 }),
        (33, Fault::DeadSma { index: 5 }),
        (34, Fault::None),
        (35, Fault::WeakLimb { limb: 4 }),
        (36, Fault::DeadSma { index: 7 }),
    ];
    let mut total = vec![(0.0, 0.0, 0.0); estimates.len()];
    for (seed, fault) in cases {
        let errs = match oracle_estimate_error(&cfg, &lib, seed, fault, 16, &estimates) {
            Ok(e) => e,
            Err(e) => panic!("{e}"),
        };
        let mut line = format!("seed {seed} {fault:?}:");
        for (t, e) in total.iter_mut().zip(&errs) {
            t.0 += e.displacement_rms_m.powi(2);
            t.1 += e.rotation_rms_rad.powi(2);
            t.2 += e.cost_s;
            line.push_str(&format!(
                "  {:?} {:.2} mm {:.2} deg {:.3} s;",
                e.estimate,
                1000.0 * e.displacement_rms_m,
                e.rotation_rms_rad.to_degrees(),
                e.cost_s
            ));
        }
        println!("{line}");
    }
    let k = cases.len() as f64;
    for (est, (d2, r2, cost)) in estimates.iter().zip(total) {
        println!(
            "overall {est:?}: RMS {:.2} mm, {:.2} deg, {:.3} s per robot{}",
            1000.0 * (d2 / k).sqrt(),
            (r2 / k).sqrt().to_degrees(),
            cost / k,
            if matches!(est, OracleEstimate::Sampled { repeats: 2 }) {
                "  (baseline: session 6's oracle)"
            } else {
                ""
            }
        );
    }
}
