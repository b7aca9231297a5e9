//! The one integration-test binary: every area's tests as a module, so the large
//! binary (the library with OpenCV, tokio and axum) is linked once rather than once
//! per file.
//!
//! This file owns only the module list; the tests live in the modules and the
//! helpers they share in `daemon_common` and `vision_common`. Tests here share one
//! process: none may set process-global state (environment variables, the current
//! directory, a global tracing subscriber, signal handlers) and each scratch
//! directory has its own name. Run one area with a filter, e.g.
//! `cargo test --test it daemon_run::` or `cargo test --test it characterize:: -- --ignored`.

mod daemon_common;
mod vision_common;

mod browser_page;
mod characterize;
mod cli_output;
mod daemon_faults;
mod daemon_goals;
mod daemon_http_limits;
mod daemon_link;
mod daemon_process;
mod daemon_run;
mod deploy_unit;
mod experiment;
mod foxglove_live;
mod fuzz_corpus;
mod learn;
mod planning_bench;
mod planning_safety;
mod planning_validate;
mod replay;
mod report_recorder;
mod report_run;
mod report_sim_run;
mod rig_trial;
mod sim_device;
mod soak;
mod tuning;
mod vision_accuracy;
mod vision_calibrate_camera;
mod vision_capture;
mod vision_floor_error;
mod vision_lens;
mod vision_light;
mod vision_tags;
mod vision_track_cli;
#[cfg(feature = "zenoh")]
mod zenoh_fleet;
