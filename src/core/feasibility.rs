//! Feasibility before flight: what a mission demands against what the
//! command scale lets the bridge ask for and what the autopilot will do with
//! it. Pure: numbers in, findings out.

use crate::core::autopilot::{AutopilotKind, AutopilotParams};
use crate::core::trajectory::PeakKinematics;

/// How serious a finding is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    /// The flight would still run, with less margin or more error.
    Warn,
    /// The command would clip for the whole of the peak: refuse.
    Refuse,
}

/// One finding: what is wrong and which parameter to change.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    pub severity: Severity,
    pub what: String,
    pub fix: String,
}

impl std::fmt::Display for Finding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}; {}", self.what, self.fix)
    }
}

/// Share of the full scale the reference may take, leaving the rest for
/// the feedback's corrections.
pub const SCALE_MARGIN: f64 = 0.8;

/// Check `peak` (the mission's) against the full-scale setpoints `scale`
/// `[vx, vy, vz, yaw rate]` and, when known, the autopilot's limits.
pub fn check(peak: &PeakKinematics, scale: &[f64; 4], autopilot: Option<&AutopilotParams>) -> Vec<Finding> {
    let mut out = Vec::new();
    let axes = [
        ("horizontal speed", peak.speed_xy, scale[0], "m/s", "command.v_max_mps"),
        ("vertical speed", peak.speed_z, scale[2], "m/s", "command.vz_max_mps"),
        ("yaw rate", peak.yaw_rate, scale[3], "rad/s", "command.yaw_rate_max_radps"),
    ];
    for (name, need, full, unit, key) in axes {
        if !(need.is_finite() && full.is_finite()) {
            continue;
        }
        if need > full {
            out.push(Finding {
                severity: Severity::Refuse,
                what: format!(
                    "the mission's peak {name} {need:.2} {unit} exceeds {key} = {full:.2}: every command near the peak would clip"
                ),
                fix: format!(
                    "raise {key} to at least {:.2} (within the autopilot's own limit) or slow the mission (a smaller omega)",
                    need / SCALE_MARGIN
                ),
            });
        } else if need > SCALE_MARGIN * full {
            out.push(Finding {
                severity: Severity::Warn,
                what: format!(
                    "the mission's peak {name} {need:.2} {unit} takes {:.0} % of {key} = {full:.2}, leaving little for corrections",
                    100.0 * need / full
                ),
                fix: format!("raise {key} to {:.2} or slow the mission", need / SCALE_MARGIN),
            });
        }
    }
    if let Some(ap) = autopilot {
        let (limit, param, value) = match ap.kind {
            // ArduPilot shapes every setpoint to WPNAV_ACCEL before its PID.
            AutopilotKind::ArduPilot => (ap.acc_max_xy, "WPNAV_ACCEL", ap.acc_max_xy * 100.0),
            AutopilotKind::Px4 => (ap.horizontal_accel_limit(), "MPC_ACC_HOR_MAX (or MPC_TILTMAX_AIR)", ap.acc_max_xy),
        };
        if peak.accel.is_finite() && peak.accel > limit {
            out.push(Finding {
                severity: Severity::Warn,
                what: format!(
                    "the mission's peak acceleration {:.2} m/s^2 exceeds the autopilot's {limit:.2} m/s^2",
                    peak.accel
                ),
                fix: format!("raise {param} (now {value:.0}) or slow the mission"),
            });
        }
        if peak.speed_xy.is_finite() && peak.speed_xy > ap.vel_max_xy {
            let param = match ap.kind {
                AutopilotKind::ArduPilot => "WPNAV_SPEED",
                AutopilotKind::Px4 => "MPC_XY_VEL_MAX",
            };
            out.push(Finding {
                severity: Severity::Refuse,
                what: format!(
                    "the mission's peak horizontal speed {:.2} m/s exceeds the autopilot's {:.2} m/s",
                    peak.speed_xy, ap.vel_max_xy
                ),
                fix: format!("raise {param} or slow the mission"),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::trajectory::Trajectory;

    const X500: [f64; 4] = [3.0, 3.0, 1.5, 1.75];

    #[test]
    fn the_papers_figure_eight_fits_the_x500() {
        let peak = Trajectory::paper_figure8(1.0).peak_kinematics();
        assert!(check(&peak, &X500, Some(&AutopilotParams::PX4)).is_empty());
    }

    #[test]
    fn a_fast_figure_eight_is_refused_naming_the_key() {
        let peak = Trajectory::paper_figure8(2.0).peak_kinematics();
        let f = check(&peak, &X500, Some(&AutopilotParams::ARDUPILOT));
        let refused: Vec<_> = f.iter().filter(|f| f.severity == Severity::Refuse).collect();
        assert!(refused.iter().any(|f| f.what.contains("command.v_max_mps")), "{f:?}");
        // 2 rad/s: 7 m/s^2 against WPNAV_ACCEL's 2.5.
        assert!(f.iter().any(|f| f.fix.contains("WPNAV_ACCEL")), "{f:?}");
    }

    #[test]
    fn little_margin_is_a_warning_and_nan_is_no_finding() {
        let peak = PeakKinematics {
            speed_xy: 2.7,
            ..PeakKinematics::default()
        };
        let f = check(&peak, &X500, None);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].severity, Severity::Warn);
        let nan = PeakKinematics {
            speed_xy: f64::NAN,
            accel: f64::NAN,
            ..PeakKinematics::default()
        };
        assert!(check(&nan, &X500, Some(&AutopilotParams::PX4)).is_empty());
    }
}
