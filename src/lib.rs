//! quadapt: the adaptive dynamic trajectory-tracking controller of Santos et
//! al. (2018) for quadrotors, run as an offboard velocity-setpoint generator
//! beside a PX4 or ArduPilot autopilot, with a built-in SITL vehicle.
//!
//! The pure core (`frames`, `model`, `control`, `trajectory`, `plant`) does
//! no I/O and reads no clock; backends, the SITL servers and the runtime do.

pub mod cli;
pub mod codec;
pub mod config;
pub mod control;
pub mod frames;
pub mod model;
pub mod plant;
pub mod trajectory;
