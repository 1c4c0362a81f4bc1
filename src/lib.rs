//! quadapt: the adaptive dynamic trajectory-tracking controller of Santos et
//! al. (2018) for quadrotors, run as an offboard velocity-setpoint generator
//! beside a PX4 or ArduPilot autopilot, with a built-in SITL vehicle.
//!
//! `core` (frames, model, control laws and estimators, trajectories, plant,
//! autopilot models) and `codec` do no I/O and read no clock; `link`,
//! `backend`, `ground`, `bridge`, `sitl` and the CLI do. `mission` holds
//! mission files and what may change a flight. `bridge` knows no wire type:
//! it drives the vehicle traits of `backend`. `ground` is the
//! ground-station router, beside the bridge, reaching the autopilot through
//! the vehicle's raw frames. `web` serves the read-only live and replay page.
//! `tests/suite/layering.rs` holds the order of the layers.

pub mod backend;
pub mod bench;
pub mod bridge;
pub mod cli;
pub mod clock;
pub mod codec;
pub mod config;
pub mod core;
pub mod doctor;
pub mod firmware;
pub mod ground;
pub mod link;
pub mod log;
pub mod mission;
pub mod plot;
pub mod pool;
pub mod sim;
pub mod sitl;
pub mod sweep;
pub mod web;
