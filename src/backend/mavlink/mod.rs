//! The MAVLink vehicle (PX4, ArduPilot): what differs between autopilots is a small pure trait
//! ([`Backend`]: mode numbers, mode names, who takes off); what they share is
//! the MAVLink client ([`MavClient`]): identity (HEARTBEAT as an onboard
//! controller), discovery of the autopilot, telemetry decoding into the
//! paper's frame, COMMAND_LONG with ACK matching and retries, and the
//! non-blocking setpoint path. [`MavVehicle`] is the async glue of the two
//! and the MAVLink side of the seam ([`crate::backend::Vehicle`]).
//!
//! The receive side runs inside the link's reader (no queue in between):
//! each LOCAL_POSITION_NED becomes a [`Telemetry`] published on a
//! `tokio::sync::watch`, with the instant its datagram was read, so the
//! control loop always sees the newest state and can measure its latency;
//! then it is handed to the state hook ([`MavClient::set_state_hook`]),
//! where the control loop steps and sends the setpoint in the same thread.
//!
//! One concept a file: `autopilot.rs` (the [`Backend`] trait and the
//! modes), `status.rs`, `client.rs` ([`MavClient`]), `shared.rs` (what its
//! senders and receive path share), `receiver.rs` (the telemetry receiver),
//! `health.rs` (the position's footing and the autopilot's restarts),
//! `commands.rs` (COMMAND_LONG retries and refusals), `type_mask.rs`
//! (setpoint type masks), `heartbeat.rs`, `vehicle.rs` ([`MavVehicle`]: the
//! flight's steps), `seam.rs` (both as the vehicle seam's traits), `setpoint.rs` (the body command as setpoint fields),
//! `px4.rs`, `ardupilot.rs` and `offline.rs`.

pub mod ardupilot;
mod autopilot;
mod client;
mod commands;
mod health;
mod heartbeat;
pub mod offline;
pub mod px4;
mod receiver;
mod seam;
pub mod setpoint;
mod shared;
mod status;
pub mod truth;
mod type_mask;
mod vehicle;

pub use autopilot::{backend_for, Backend, Mode};
pub use client::MavClient;
pub use commands::{is_prearm_text, REFUSAL_LOOKBACK, REFUSAL_TEXT_WAIT};
pub use shared::FrameObserver;
pub use status::{AutopilotStatus, MavStatusWatch};
pub use type_mask::{ACCELERATION_IGNORE, POSITION_IGNORE, VELOCITY_YAW_RATE_MASK, YAW_IGNORE, YAW_RATE_IGNORE};
pub use vehicle::MavVehicle;
// offline.rs drives the receive path without a link.
use receiver::Receiver;
use shared::Shared;

/// Identity and command timing of the client (part of the bridge config).
pub use crate::config::companion::ClientConfig;
