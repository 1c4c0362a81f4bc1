//! Whether the vehicle sends the simulator's ground truth (PX4 SIH's
//! HIL_STATE_QUATERNION, ArduPilot SITL's SIM_STATE): with it, `fly`'s
//! summary has `truth` (the error against it, the estimate's drift from
//! it). A real vehicle has none, so its absence is a warning, never a
//! failure. Pure.

use super::probe::Observation;
use super::Check;
use crate::config::companion::CompanionConfig;

/// Share of the requested rate above which the truth is called available:
/// the summary then has it for nearly every step.
pub const TRUTH_PASS_SHARE: f64 = 0.5;

pub fn truth_check(obs: &Observation, cfg: &CompanionConfig) -> Check {
    let kind = obs.kind.unwrap_or(cfg.autopilot);
    let id = format!("{}.truth", kind.name());
    let Some(s) = &obs.truth else {
        return Check::warn(
            id,
            "ground truth not asked for",
            "run the doctor against the vehicle (the probe asks for the truth stream)",
        );
    };
    let ack = s.ack.as_deref().map(|a| a.trim_start_matches("MAV_RESULT_")).unwrap_or("no ACK");
    let detail = format!(
        "{} (the simulator's ground truth) at {:.0} Hz: {ack}; measured {:.1} Hz",
        s.name, s.requested_hz, s.measured_hz
    );
    if s.measured_hz >= TRUTH_PASS_SHARE * s.requested_hz && s.measured_hz > 0.0 {
        Check::pass(id, format!("{detail}: summary.json will have `truth` beside the estimate's error"))
    } else if s.measured_hz > 0.0 {
        Check::warn(
            id,
            format!("{detail}: below half the rate asked for, so some steps will have no truth"),
            "lower [streams] local_position_hz or raise the link's capacity",
        )
    } else {
        Check::warn(
            id,
            format!("{detail}: no truth (a real vehicle, or a simulator that does not send it)"),
            "nothing to fix on a real vehicle: summary.json then has no `truth`; on PX4 SIH `mavlink stream -s HIL_STATE_QUATERNION -u 14580 -r 30` in its shell streams it",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::companion::{embedded, AutopilotKind};
    use crate::doctor::probe::StreamResult;
    use crate::doctor::Verdict;

    fn obs(measured_hz: f64, ack: Option<&str>) -> Observation {
        Observation {
            kind: Some(AutopilotKind::Px4),
            truth: Some(StreamResult {
                message_id: 115,
                name: "HIL_STATE_QUATERNION",
                requested_hz: 30.0,
                ack: ack.map(str::to_string),
                measured_hz,
            }),
            ..Default::default()
        }
    }

    #[test]
    fn truth_passes_when_it_streams_and_warns_otherwise() {
        let cfg = CompanionConfig::parse(embedded::PX4_SITL, std::path::Path::new("px4-sitl.toml")).unwrap();
        let c = truth_check(&obs(29.5, Some("MAV_RESULT_ACCEPTED")), &cfg);
        assert_eq!(c.verdict, Verdict::Pass, "{c:?}");
        assert!(c.detail.contains("ACCEPTED") && c.detail.contains("29.5 Hz"), "{}", c.detail);
        // PX4 on real hardware accepts the interval and sends nothing.
        let c = truth_check(&obs(0.0, Some("MAV_RESULT_ACCEPTED")), &cfg);
        assert_eq!(c.verdict, Verdict::Warn, "{c:?}");
        assert!(c.fix.as_deref().unwrap().contains("HIL_STATE_QUATERNION"));
        assert_eq!(truth_check(&obs(8.0, None), &cfg).verdict, Verdict::Warn);
        let none = Observation::default();
        assert_eq!(truth_check(&none, &cfg).verdict, Verdict::Warn);
    }
}
