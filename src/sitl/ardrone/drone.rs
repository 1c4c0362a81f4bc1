//! The emulated AR.Drone's flight logic, protocol-free and clock-free: the
//! firmware's take-off / hover / fly / land / emergency state machine and
//! its 2 s command watchdog over the first-order plant, stepped with
//! explicit time. The AT front-end ([`super::frontend`]) feeds it typed
//! inputs; nothing here knows a byte of the wire.

use crate::config::Profile;
use crate::core::frames::Vec4;
use crate::core::model::VehicleState;
use crate::core::plant::Plant;

/// Flight phase; maps one to one onto the navdata control states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Phase {
    Landed,
    TakingOff,
    Hovering,
    Flying,
    Landing,
    /// Motors cut: falls to the ground and stays there until reset.
    Emergency,
}

/// Firmware behaviour the model does not carry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneConfig {
    /// Height at which take-off ends in hover (m).
    pub takeoff_altitude_m: f64,
    /// Vertical command while climbing after take-off.
    pub climb_u: f64,
    /// Vertical command while landing (negative).
    pub land_u: f64,
    /// Without an AT command for this long the drone hovers (s).
    pub watchdog_s: f64,
    /// Time constant of the firmware's hover hold on velocity (s).
    pub hover_tau_s: f64,
    /// Roll / pitch at full command, `control:euler_angle_max` (rad).
    pub euler_angle_max_rad: f64,
    /// Battery drain while the motors run (percent per second).
    pub battery_drain_pct_per_s: f64,
    /// Below this the low-battery bit is set; at 0 the drone lands.
    pub low_battery_pct: f64,
}

impl Default for DroneConfig {
    fn default() -> DroneConfig {
        DroneConfig {
            takeoff_altitude_m: 0.75,
            climb_u: 0.5,
            land_u: -0.4,
            watchdog_s: 2.0,
            hover_tau_s: 0.5,
            euler_angle_max_rad: 0.21,
            // About 12 minutes of flight on a full battery.
            battery_drain_pct_per_s: 100.0 / 720.0,
            low_battery_pct: 20.0,
        }
    }
}

/// The emulated drone.
#[derive(Debug, Clone)]
pub struct Drone {
    config: DroneConfig,
    plant: Plant,
    phase: Phase,
    t: f64,
    last_command_t: Option<f64>,
    emergency_bit: bool,
    /// Last PCMD in the paper's frame; `None` = hover.
    motion: Option<[f64; 4]>,
    /// Command the plant received at the last step.
    applied: [f64; 4],
    /// Roll and pitch the firmware would hold for `applied` (rad), lagged.
    attitude: [f64; 2],
    battery_pct: f64,
    flat_trims: u32,
}

impl Drone {
    pub fn new(profile: &Profile, config: DroneConfig) -> Drone {
        Drone {
            config,
            plant: Plant::new(profile.plant.clone()),
            phase: Phase::Landed,
            t: 0.0,
            last_command_t: None,
            emergency_bit: false,
            motion: None,
            applied: [0.0; 4],
            attitude: [0.0; 2],
            battery_pct: 100.0,
            flat_trims: 0,
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The motors spin and the drone is off the ground or about to be.
    pub fn flying(&self) -> bool {
        matches!(self.phase, Phase::TakingOff | Phase::Hovering | Phase::Flying | Phase::Landing)
    }

    pub fn emergency(&self) -> bool {
        self.phase == Phase::Emergency
    }

    /// No AT command for `watchdog_s` (or none ever).
    pub fn watchdog(&self) -> bool {
        match self.last_command_t {
            Some(t0) => self.t - t0 > self.config.watchdog_s,
            None => true,
        }
    }

    pub fn battery_pct(&self) -> f64 {
        self.battery_pct
    }

    pub fn low_battery(&self) -> bool {
        self.battery_pct < self.config.low_battery_pct
    }

    pub fn flat_trims(&self) -> u32 {
        self.flat_trims
    }

    pub fn true_state(&self) -> VehicleState {
        self.plant.true_state()
    }

    /// The state as the drone's sensors report it (seeded noise).
    pub fn measure(&mut self) -> VehicleState {
        self.plant.measure()
    }

    /// Roll (phi, right wing down) and pitch (theta, nose up), rad.
    pub fn attitude(&self) -> [f64; 2] {
        self.attitude
    }

    /// Command the plant received at the last step (paper frame).
    pub fn applied_command(&self) -> [f64; 4] {
        self.applied
    }

    /// Any valid command resets the watchdog.
    pub fn command_received(&mut self) {
        self.last_command_t = Some(self.t);
    }

    /// `AT*REF`: `takeoff` is the level of bit 9, `emergency` of bit 8. A
    /// rising edge of the emergency bit cuts the motors, or clears an
    /// emergency already latched (the drone is then landed).
    pub fn reference(&mut self, takeoff: bool, emergency: bool) {
        let rising = emergency && !self.emergency_bit;
        self.emergency_bit = emergency;
        if rising {
            if self.phase == Phase::Emergency {
                if self.plant.on_ground() {
                    self.phase = Phase::Landed;
                }
            } else {
                self.phase = Phase::Emergency;
            }
            return;
        }
        match (self.phase, takeoff) {
            (Phase::Landed, true) if self.battery_pct > 0.0 => self.phase = Phase::TakingOff,
            (Phase::TakingOff | Phase::Hovering | Phase::Flying, false) => self.phase = Phase::Landing,
            _ => {}
        }
    }

    /// `AT*PCMD`: `Some(u)` in the paper's frame, `None` = hover.
    pub fn motion(&mut self, u: Option<[f64; 4]>) {
        self.motion = u.map(|u| u.map(|v| if v.is_finite() { v.clamp(-1.0, 1.0) } else { 0.0 }));
    }

    /// `AT*FTRIM`: accepted on the ground only.
    pub fn flat_trim(&mut self) -> bool {
        if self.phase == Phase::Landed {
            self.flat_trims += 1;
            true
        } else {
            false
        }
    }

    /// The firmware's hover: a velocity hold that brings the body velocity
    /// to zero with time constant `hover_tau_s`.
    fn hold(&self, axes: std::ops::Range<usize>) -> [f64; 4] {
        let g = self.plant.gains();
        let v = self.plant.true_state().vel_body;
        let mut u = [0.0; 4];
        for i in axes {
            let gain = ((1.0 / self.config.hover_tau_s - g.kv[i]) / g.ku[i]).max(0.0);
            u[i] = (-gain * v[i]).clamp(-1.0, 1.0);
        }
        u
    }

    /// Advances by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        self.t += dt;
        if self.flying() {
            self.battery_pct = (self.battery_pct - self.config.battery_drain_pct_per_s * dt).max(0.0);
            if self.battery_pct <= 0.0 && self.phase != Phase::Landing {
                self.phase = Phase::Landing;
            }
        }
        let z = self.plant.true_state().pose[2];
        let u = match self.phase {
            Phase::Landed => [0.0; 4],
            Phase::TakingOff => {
                let to_go = self.config.takeoff_altitude_m - z;
                if to_go <= 0.02 {
                    self.phase = Phase::Hovering;
                    self.hold(0..4)
                } else {
                    // Climb at up to climb_u's speed, slowing over the last
                    // metre so that the hover starts without overshoot.
                    let g = self.plant.gains();
                    let vz_max = self.config.climb_u * g.ku[2] / g.kv[2];
                    let vz_wanted = (1.5 * to_go).clamp(0.05, vz_max);
                    let vz = self.plant.true_state().vel_body[2];
                    let gain = ((1.0 / self.config.hover_tau_s - g.kv[2]) / g.ku[2]).max(0.0);
                    let mut u = self.hold(0..2);
                    u[2] = (vz_wanted * g.kv[2] / g.ku[2] + gain * (vz_wanted - vz)).clamp(-1.0, 1.0);
                    u[3] = self.hold(3..4)[3];
                    u
                }
            }
            Phase::Hovering | Phase::Flying => match self.motion {
                Some(m) if !self.watchdog() => {
                    self.phase = Phase::Flying;
                    m
                }
                _ => {
                    self.phase = Phase::Hovering;
                    self.hold(0..4)
                }
            },
            Phase::Landing => {
                if self.plant.on_ground() || z <= 0.0 {
                    self.phase = Phase::Landed;
                    [0.0; 4]
                } else {
                    let mut u = self.hold(0..2);
                    u[2] = self.config.land_u;
                    u[3] = self.hold(3..4)[3];
                    u
                }
            }
            // Motors off: no thrust; the first-order model falls at full down.
            Phase::Emergency => {
                if self.plant.on_ground() || z <= 0.0 {
                    [0.0; 4]
                } else {
                    [0.0, 0.0, -1.0, 0.0]
                }
            }
        };
        self.applied = u;
        self.plant.step(&Vec4::from(u), dt);
        if matches!(self.phase, Phase::Landed | Phase::Emergency) && self.plant.on_ground() {
            // Resting on the ground: no drift from the model's residual speed.
            let mut pose = self.plant.true_state().pose;
            pose[2] = 0.0;
            self.plant.set_pose(pose);
        }
        // Pitch command is -u_x (nose down to go forward), roll is -u_y.
        let max = self.config.euler_angle_max_rad;
        let target = [-u[1] * max, -u[0] * max];
        let a = (dt / 0.1).min(1.0);
        for (att, tgt) in self.attitude.iter_mut().zip(target) {
            *att += a * (tgt - *att);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drone() -> Drone {
        let profile = crate::config::load_profile(std::path::Path::new("sitl/ardrone2.toml")).unwrap();
        Drone::new(&profile, DroneConfig::default())
    }

    /// Steps `seconds` at 250 Hz, feeding the watchdog like a client at 30 ms would.
    fn run(d: &mut Drone, seconds: f64, feed: bool) {
        let n = (seconds * 250.0).round() as usize;
        for i in 0..n {
            if feed && i % 8 == 0 {
                d.command_received();
            }
            d.step(1.0 / 250.0);
        }
    }

    #[test]
    fn take_off_hover_fly_land() {
        let mut d = drone();
        assert_eq!(d.phase(), Phase::Landed);
        assert!(d.watchdog());
        d.command_received();
        d.reference(true, false);
        assert_eq!(d.phase(), Phase::TakingOff);
        run(&mut d, 4.0, true);
        assert_eq!(d.phase(), Phase::Hovering);
        let z = d.true_state().pose[2];
        assert!((0.7..0.9).contains(&z), "z {z}");
        d.motion(Some([0.3, 0.0, 0.0, 0.0]));
        run(&mut d, 2.0, true);
        assert_eq!(d.phase(), Phase::Flying);
        let s = d.true_state();
        assert!(s.vel_body[0] > 0.5, "forward speed {}", s.vel_body[0]);
        // Forward means nose down: theta < 0.
        assert!(d.attitude()[1] < -0.05);
        d.motion(None);
        run(&mut d, 3.0, true);
        assert_eq!(d.phase(), Phase::Hovering);
        assert!(d.true_state().vel_body[0].abs() < 0.05);
        d.reference(false, false);
        assert_eq!(d.phase(), Phase::Landing);
        run(&mut d, 5.0, true);
        assert_eq!(d.phase(), Phase::Landed);
        assert_eq!(d.true_state().pose[2], 0.0);
        assert!(d.battery_pct() < 100.0);
    }

    #[test]
    fn watchdog_hovers_after_two_seconds_without_commands() {
        let mut d = drone();
        d.command_received();
        d.reference(true, false);
        run(&mut d, 4.0, true);
        d.motion(Some([0.5, 0.0, 0.0, 0.0]));
        run(&mut d, 1.0, true);
        assert_eq!(d.phase(), Phase::Flying);
        run(&mut d, 1.9, false);
        assert!(!d.watchdog());
        assert_eq!(d.phase(), Phase::Flying);
        run(&mut d, 0.2, false);
        assert!(d.watchdog());
        d.step(0.004);
        assert_eq!(d.phase(), Phase::Hovering);
        // Commands again: the stored motion counts again.
        d.command_received();
        d.step(0.004);
        assert!(!d.watchdog());
        assert_eq!(d.phase(), Phase::Flying);
    }

    #[test]
    fn emergency_cuts_and_reset_needs_a_new_edge() {
        let mut d = drone();
        d.command_received();
        d.reference(true, false);
        run(&mut d, 4.0, true);
        d.reference(true, true);
        assert_eq!(d.phase(), Phase::Emergency);
        assert!(!d.flying());
        // Holding the bit does nothing more; take-off is refused while latched.
        d.reference(true, true);
        run(&mut d, 3.0, true);
        assert_eq!(d.phase(), Phase::Emergency);
        assert_eq!(d.true_state().pose[2], 0.0);
        d.reference(false, false);
        d.reference(false, true);
        assert_eq!(d.phase(), Phase::Landed);
    }

    #[test]
    fn an_empty_battery_lands_and_refuses_take_off() {
        let profile = crate::config::load_profile(std::path::Path::new("sitl/ardrone2.toml")).unwrap();
        let config = DroneConfig {
            battery_drain_pct_per_s: 20.0,
            ..DroneConfig::default()
        };
        let mut d = Drone::new(&profile, config);
        d.command_received();
        d.reference(true, false);
        run(&mut d, 4.1, true);
        assert!(d.low_battery());
        assert!(d.battery_pct() > 0.0);
        run(&mut d, 1.0, true);
        assert_eq!(d.battery_pct(), 0.0);
        assert_eq!(d.phase(), Phase::Landing);
        run(&mut d, 5.0, true);
        assert_eq!(d.phase(), Phase::Landed);
        d.reference(false, false);
        d.reference(true, false);
        assert_eq!(d.phase(), Phase::Landed);
    }

    #[test]
    fn flat_trim_on_the_ground_only_and_bad_input_is_safe() {
        let mut d = drone();
        assert!(d.flat_trim());
        d.command_received();
        d.reference(true, false);
        d.step(0.01);
        assert!(!d.flat_trim());
        assert_eq!(d.flat_trims(), 1);
        d.motion(Some([f64::NAN, 5.0, f64::INFINITY, -7.0]));
        d.step(f64::NAN);
        d.step(-1.0);
        run(&mut d, 4.0, true);
        assert!(d.true_state().is_finite());
        assert!(d.applied_command().iter().all(|u| u.is_finite() && u.abs() <= 1.0));
    }
}
