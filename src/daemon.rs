//! The daemon: wires the actors of DESIGN.md together (camera, vision, mission and
//! planner loop, executor, safety, link, recorder, HTTP) under one shutdown signal.
//!
//! It owns start-up order and shutdown; it must not contain the logic of any actor.

pub mod mission;
