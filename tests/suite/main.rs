//! The integration tests, in one binary: one link of the crate instead of
//! one per file, and one harness that spreads every test over the cores
//! (cargo runs test binaries one after another). Each module is one
//! concern, named as its file. Two tests keep binaries of their own:
//! `real_firmware` (the autopilots' real-time flights must not share the
//! machine with other tests) and `sim_memory` (a child's peak RSS starts
//! from this process's high-water mark).

#[path = "../common/mod.rs"]
mod common;
#[path = "../common/bridge.rs"]
mod support;

mod ardrone_cli;
mod ardrone_client;
mod ardrone_fly;
mod ardrone_interop;
mod ardupilot_laws;
mod autopilot_calibration;
mod bench_faults;
mod bench_mission;
mod bridge_cli;
mod bridge_events;
mod bridge_failsafe;
mod bridge_harsh;
mod bridge_link;
mod bridge_sitl;
mod cli_sim;
mod console_tty;
mod demo_cli;
mod doctor_cli;
mod estimate_model;
mod function_length;
mod gcs_mission;
mod gcs_raw_routing;
mod gcs_replay;
mod gcs_signing_guard;
mod hardening;
mod hot_path;
mod identify_cli;
mod layering;
mod mission_lines;
mod sitl_faults;
mod sitl_interop;
mod source_text;
mod sweep_cli;
mod sweep_firmware;
mod tracking;
mod web_view;
