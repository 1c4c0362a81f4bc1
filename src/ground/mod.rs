//! The ground-station router: routing between `[[gcs]]` endpoints and the
//! autopilot, commands to the bridge's own component by COMMAND_LONG,
//! STATUSTEXT, and live telemetry. It reaches the autopilot only through
//! the vehicle's raw frames ([`crate::backend::RawFramePort`]) and knows
//! nothing of the flight runtime: the CLI wires it to the bridge.
//!
//! Command mapping (COMMAND_LONG to the vehicle's system id, component 191;
//! each answered with COMMAND_ACK to the sender):
//!
//! | command | id | params | answer |
//! | --- | --- | --- | --- |
//! | MAV_CMD_USER_1 start mission | 31010 | param1 = index in the mission list | IN_PROGRESS (progress 0), then ACCEPTED when it completes or FAILED when it is aborted; DENIED while one flies |
//! | MAV_CMD_USER_2 abort | 31011 | - | ACCEPTED (zero velocity, then hold); DENIED when idle |
//! | MAV_CMD_USER_3 adaptation | 31012 | param1 = 1 on, 0 off | ACCEPTED; DENIED when idle |
//! | MAV_CMD_USER_4 save xi_hat | 31013 | - | ACCEPTED, STATUSTEXT with the file; DENIED before any flight |
//! | MAV_CMD_USER_5 status | 31014 | param1 = 0 status, 1 list missions, 2 refusals per endpoint | ACCEPTED, STATUSTEXT lines |
//!
//! Refusals (DENIED) carry a STATUSTEXT saying why. A command from a
//! system id not in `ground.allowed_system_ids` (default 245..=255), or
//! (with signing on) one unsigned, badly signed or replayed, is refused,
//! counted and logged once per source, and never acted on; the count is in
//! every status answer.
//!
//! Routing is by header: a frame our dialect does not decode (an
//! ardupilotmega-only id, a known id with a value outside the dialect) goes
//! where its target bytes say (`codec::targets`), a broadcast only when it
//! has none. Frames from the ground in the autopilot's system id are
//! dropped. With signing on, every frame from a ground-station endpoint
//! passes [`signing::Guard`] first: unsigned, badly signed or replayed ones
//! are dropped before routing (unsigned ones routed with
//! `ground.allow_unsigned`), counted per endpoint ([`EndpointRefusals`],
//! status param1 = 2) and logged once per source; a peer is served only
//! once it has sent a validly signed frame; the autopilot's frames go out
//! signed by us, from a task of their own (a bounded queue off the
//! autopilot link's reader). A system id not in `ground.allowed_system_ids`
//! may send the autopilot only what an observer needs
//! ([`allowlist::observer_may_send`]); its other frames are held back and
//! answered (COMMAND_ACK or MISSION_ACK DENIED).
//!
//! One concept a file:
//! - `endpoints.rs` (the `[[gcs]]` endpoints, opened), `udp.rs` and
//!   `tcp.rs` (the two kinds of endpoint);
//! - `frame.rs` (a frame as the router takes it), `table.rs` (which
//!   endpoint hears whom), `allowlist.rs` (what an observer may send),
//!   `signing.rs` (MAVLink 2 signing and the gate), `router.rs` (the pure
//!   routing decision), `forward.rs` (acting on it, both ways);
//! - `outbox.rs` (our own frames out), `refusals.rs` (counted, logged once,
//!   answered), `counters.rs`, `commands.rs` (the bridge's own commands),
//!   `flight.rs` (the flight a ground station started), `telemetry.rs`
//!   (heartbeat and live telemetry), `station.rs` (the parts wired and
//!   started).

pub mod allowlist;
mod commands;
mod counters;
mod endpoints;
mod flight;
mod forward;
pub mod frame;
mod outbox;
mod refusals;
mod router;
pub mod signing;
mod station;
pub mod table;
pub mod tcp;
mod telemetry;
pub mod udp;

pub use allowlist::{observer_may_send, OBSERVER_COMMANDS, OBSERVER_MESSAGES};
pub use commands::{StartRequest, CMD_ABORT, CMD_ADAPTATION, CMD_SAVE_XI, CMD_START, CMD_STATUS};
pub use counters::{CommandCounters, CommandCounts, EndpointRefusals, EndpointStats};
pub use frame::AnyFrame;
pub use refusals::refusal_answer;
pub use router::{GcsDecision, GcsRouter, AUTOPILOT};
pub use station::{GroundStation, StationSetup, TapSlot};

/// Why the ground-station side cannot start.
#[derive(Debug, thiserror::Error)]
pub enum GcsError {
    #[error("ground-station endpoint {url}: {source}")]
    Bind {
        url: String,
        #[source]
        source: std::io::Error,
    },
    #[error("ground-station routing needs a MAVLink autopilot link")]
    NotMavlink,
    #[error(transparent)]
    Signing(#[from] signing::SigningError),
}
