//! brittlestar: the daemon, simulator and tools for PATRICK, the soft brittle-star
//! robot of Patterson et al. (IROS 2020), and its closed-loop testbed.
//!
//! Map of the crate (see ARCHITECTURE.md for the actors and their channels):
//! - [`config`]: the TOML schema, defaults and validation, with file/line/key errors.
//! - [`toml_source`]: TOML parsing and file/line/key errors, below every section.
//! - [`control`]: the mission's contract: commands, handle, goal, state, refusals.
//! - [`pilot`]: the pilot core (Algorithm 1's loop, sans-IO) and its headless driver.
//! - [`optim`]: black-box minimisation (CMA-ES, random search as its baseline) shared by
//!   the primitive learner and the simulator fit.
//! - [`metrics`]: the Prometheus counters and histograms, and their rendering.
//! - [`status`]: the status document the daemon publishes and HTTP serves.
//! - [`tank`]: the `[tank]` section (the floor rectangle).
//! - [`geometry`]: points and poses, frames named in identifiers.
//! - [`vision`]: capture sources, the HSV marker tracker, floor homography, pose.
//! - [`primitives`]: the motion-primitive library and the executor that plays it.
//! - [`planner`]: planners (the paper's greedy one and better ones).
//! - [`safety`]: the host-side safety supervisor in front of the link.
//! - [`link`]: the serial link to the central board (or the simulator's pty).
//! - [`sim`]: the simulated robot, tank and camera.
//! - [`web`]: the live page's assets and its status event stream.
//! - [`replay`]: the vision pipeline re-run on a recording's raw frames.
//! - [`report`]: a recorded run turned into the paper's plots and a summary.
//! - [`characterize`]: the paper's Fig. 4B measurement of each primitive.
//! - [`soak`]: `brittlestar soak`, the long mixed-fault run checked on the robot's record.
//! - [`progress`]: the tools' stderr progress (a bar on a terminal, counted lines with an
//!   ETA off one) and whether stderr gets colour.
//! - [`zenoh`]: several rigs on one Zenoh network (pose, status, goals; ROS 2 via its bridge).
//! - [`fleet`]: the rigs one daemon hears over Zenoh, and `brittlestar fleet`'s table.
//!
//! This crate must not talk to hardware except through `link` (serial) and
//! `vision` (camera capture).

pub mod api_client;
pub mod auth;
pub mod calibrate_camera;
pub mod characterize;
pub mod config;
pub mod control;
pub mod daemon;
pub mod experiment;
pub mod fit;
pub mod fleet;
pub mod foxglove_live;
pub mod geometry;
pub mod http;
pub mod learn;
pub mod link;
pub mod metrics;
pub mod optim;
pub mod pilot;
pub mod planner;
pub mod primitives;
pub mod progress;
pub mod recorder;
pub mod replay;
pub mod report;
pub mod safety;
pub mod sim;
pub mod sim_bench;
pub mod soak;
pub mod stats;
pub mod status;
pub mod tank;
pub mod toml_source;
pub mod track;
pub mod trial;
pub mod tune_colors;
pub mod vision;
pub mod web;
pub mod zenoh;
