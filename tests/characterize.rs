//! `characterize` on the default simulator meets the paper's numbers (issue 3,
//! item 4). Seed 1 runs in the normal suite; the five-seed sweep of the done
//! criterion is a soak: `cargo test --test characterize -- --ignored`.

use std::path::Path;

use brittlestar::characterize::{checks, run, Options, SimTruth};
use brittlestar::config::Config;

fn config() -> Config {
    Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml"))
        .expect("config/sim.toml loads")
}

fn assert_meets_the_paper(seed: u64) {
    let report = run(&config(), Options { repeats: 20, seed }, &mut SimTruth).expect("runs");
    assert_eq!(report.source, "sim-truth");
    assert_eq!(report.primitives.len(), 5);
    for (what, ok) in checks(&report) {
        assert!(ok, "seed {seed}: {what}");
    }
    let json = serde_json::to_value(&report).expect("json");
    for key in [
        "mean_cm",
        "std_cm",
        "direction_error_deg",
        "rotation_deg",
        "duration_s",
    ] {
        assert!(json["primitives"][0][key].is_number(), "{key}");
    }
    assert!(json["overall"]["mean_cm"].is_number());
    assert!(json["overall"]["mean_duration_s"].is_number());
}

#[test]
fn seed_one_meets_the_paper() {
    assert_meets_the_paper(1);
}

#[test]
#[ignore = "soak: five seeds x 100 primitives"]
fn seeds_one_to_five_meet_the_paper() {
    for seed in 1..=5 {
        assert_meets_the_paper(seed);
    }
}

#[test]
fn zero_repeats_is_an_error() {
    assert!(run(
        &config(),
        Options {
            repeats: 0,
            seed: 1
        },
        &mut SimTruth
    )
    .is_err());
}
