//! The MAVLink front-end of the SITL: PX4 and ArduPilot as their wire
//! protocol shows them (messages, commands and ACKs, parameters, streams),
//! over the protocol-free simulated vehicle.
//!
//! - [`vehicle`]: message decode and dispatch, COMMAND_LONG/ACK, telemetry
//!   messages built from the vehicle's state;
//! - [`mission_server`]: the mission protocol (upload, download, clear of
//!   stored plans);
//! - [`telemetry`]: per-link stream scheduler (SET_MESSAGE_INTERVAL);
//! - [`server`]: the only part with sockets and a clock (tokio UDP).

pub mod mission_server;
pub mod params;
pub mod server;
pub mod telemetry;
pub mod vehicle;
