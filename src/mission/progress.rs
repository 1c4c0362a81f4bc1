//! Where a flight is along its mission, as the displays and the ground
//! stations' telemetry show it: published by the bridge's tick, read by the
//! progress line, the web view and the ground station.

/// A progress sample for displays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Mission time (s); negative before the mission starts.
    pub t: f64,
    pub duration_s: f64,
    pub e: f64,
    pub xi_hat: [f64; 8],
    pub pose: [f64; 4],
    /// The reference pose at `t` (the pose itself before the mission).
    pub reference: [f64; 4],
}
