//! The AR.Drone 2.0 emulator: what `quadapt sitl --vehicle ardrone` serves.
//!
//! - [`drone`]: the firmware's flight logic over the plant (take-off, hover,
//!   fly, land, emergency, 2 s command watchdog, battery), protocol-free,
//!   stepped with explicit time;
//! - [`frontend`]: AT commands in, navdata out (sequence rules, config ack,
//!   multiconfig, bootstrap / demo / full navdata), pure;
//! - [`server`]: the sockets and the clock: AT on UDP (5556), navdata on UDP
//!   (5554) to whoever last wrote to that port, and optionally the true pose
//!   as MAVLink ATT_POS_MOCAP at 30 Hz, the way a motion-capture bridge
//!   forwards it to a lab's ground computer.
//!
//! The plant sees the paper's `u` recovered from `AT*PCMD` (u_x = -pitch,
//! u_y = -roll, u_z = gaz, u_psi = -yaw); the profile's model stands for the
//! firmware's attitude and vertical-speed loops, so `control:euler_angle_max`
//! and friends are stored but do not rescale the model. Reported roll and
//! pitch are the commanded tilt (fraction x 0.21 rad), lagged 0.1 s: the model
//! has no attitude state.

pub mod drone;
pub mod frontend;
pub mod server;

pub use drone::{Drone, DroneConfig, Phase};
pub use frontend::{FrontEnd, FrontEndStats, NavdataMode};
pub use server::{spawn, ArDroneHandle, ArDroneOptions, ArDroneStats, MocapStream};
