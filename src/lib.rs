//! quadapt: the adaptive dynamic trajectory-tracking controller of Santos et
//! al. (2018) for quadrotors, run as an offboard velocity-setpoint generator
//! beside a PX4 or ArduPilot autopilot, with a built-in SITL vehicle.
//!
//! The pure core (`frames`, `model`, `control`, `trajectory`, `plant`,
//! `codec`) does no I/O and reads no clock; `link`, `backend`, `sitl` and
//! `runtime` do.

pub mod autopilot;
pub mod backend;
pub mod cli;
pub mod codec;
pub mod companion_config;
pub mod config;
pub mod control;
pub mod feasibility;
pub mod frames;
pub mod identify;
pub mod link;
pub mod log;
pub mod mission;
pub mod model;
pub mod plant;
pub mod plot;
pub mod runtime;
pub mod sim;
pub mod sitl;
pub mod trajectory;
