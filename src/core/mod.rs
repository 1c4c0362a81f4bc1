//! The pure core: frames, the paper's model, the control laws and their
//! estimators, trajectories, the simulated plant and the autopilot models.
//! Nothing here reaches tokio, a socket, a file or a clock, so every module is
//! tested alone and `sim` runs it as fast as the CPU allows.

pub mod autopilot;
pub mod blend;
pub mod control;
pub mod estimate_error;
pub mod feasibility;
pub mod frames;
pub mod identify;
pub mod jump;
pub mod model;
pub mod plant;
pub mod trajectory;
