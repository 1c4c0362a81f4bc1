//! The ground-station side of the bridge: routing between `[[gcs]]`
//! endpoints and the autopilot (`link::router`), commands to the bridge's
//! own component by COMMAND_LONG, STATUSTEXT, and live telemetry.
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
//! (`link::router::observer_may_send`); its other frames are held back and
//! answered (COMMAND_ACK or MISSION_ACK DENIED).
//!
//! One concept a file: `station.rs` (the running side: endpoints opened,
//! the shared state, our own frames out), `endpoints.rs` (UDP and TCP
//! endpoints and their receive loops), `router.rs` (the routing decision
//! and acting on it), `gate.rs` (refusals at the signing gate and for
//! system ids), `counters.rs`, `commands.rs` (the bridge's own commands),
//! `catalogue.rs` (the missions offered), `telemetry.rs` (heartbeat and
//! live telemetry), `signing.rs` (MAVLink 2 signing) and `control.rs` (what
//! a ground station and the mission's timeline may change in a flight).

mod catalogue;
mod commands;
pub mod control;
mod counters;
mod endpoints;
mod gate;
mod router;
pub mod signing;
mod station;
mod telemetry;

pub use catalogue::{mission_catalogue, CatalogueEntry};
pub use commands::{StartRequest, CMD_ABORT, CMD_ADAPTATION, CMD_SAVE_XI, CMD_START, CMD_STATUS};
pub use counters::{CommandCounters, CommandCounts, EndpointRefusals};
pub use router::{refusal_answer, GcsDecision, GcsRouter, AUTOPILOT};
pub use station::{GroundStation, TapSlot};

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
