//! The fault matrix: the bridge flying the figure-eight against the PX4 SITL
//! under one fault per cell, on the simulated clock (see [`super::flight`]).
//!
//! Timed faults (blackout, payload step) are placed at the middle of the
//! mission in SITL time, from the clean cell's mission start; the reboot
//! is placed by mission time directly.

use super::flight::{fly, BenchError, ClockKind, Event, FlightResult, FlightSpec};
use crate::sitl::faults::FaultConfig;
use std::path::Path;

/// One cell: a name and the fault file text (with `{mid}` for the SITL time
/// of the mission's middle) or an event.
#[derive(Debug, Clone)]
pub struct Cell {
    pub name: &'static str,
    pub what: &'static str,
    pub faults_toml: &'static str,
    pub event: CellEvent,
}

/// A fault placed by mission time, at the mission's middle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellEvent {
    None,
    /// The autopilot restarts (1 s down).
    Reboot,
    /// The estimate steps 3 m east and 1 m north, and back 5 s later.
    EstimateJump,
    /// The GNSS fix is lost for 5 s.
    GnssLoss,
}

const fn cell(name: &'static str, what: &'static str, faults_toml: &'static str) -> Cell {
    Cell {
        name,
        what,
        faults_toml,
        event: CellEvent::None,
    }
}

const fn event_cell(name: &'static str, what: &'static str, event: CellEvent) -> Cell {
    Cell {
        name,
        what,
        faults_toml: "",
        event,
    }
}

/// Every cell of the full matrix, the clean one first.
pub fn full_matrix() -> Vec<Cell> {
    vec![
        cell("clean", "no fault", ""),
        cell(
            "loss10",
            "10 % loss each way",
            "[uplink]\nloss_pct = 10.0\n[downlink]\nloss_pct = 10.0\n",
        ),
        cell(
            "loss30",
            "30 % loss each way",
            "[uplink]\nloss_pct = 30.0\n[downlink]\nloss_pct = 30.0\n",
        ),
        cell(
            "delay50",
            "50 ms + 0-20 ms jitter each way",
            "[uplink]\ndelay_ms = 50.0\njitter_ms = 20.0\n[downlink]\ndelay_ms = 50.0\njitter_ms = 20.0\n",
        ),
        cell(
            "delay150",
            "150 ms + 0-50 ms jitter each way",
            "[uplink]\ndelay_ms = 150.0\njitter_ms = 50.0\n[downlink]\ndelay_ms = 150.0\njitter_ms = 50.0\n",
        ),
        cell(
            "blackout2s",
            "2 s of silence both ways mid-mission",
            "[[blackout]]\nstart_s = {mid}\nduration_s = 2.0\ndirection = \"both\"\n",
        ),
        cell(
            "duplicate",
            "10 % of datagrams twice, each way",
            "[uplink]\nduplicate_pct = 10.0\n[downlink]\nduplicate_pct = 10.0\n",
        ),
        cell(
            "reorder",
            "10 % held 40 ms, each way",
            "[uplink]\nreorder_pct = 10.0\nreorder_hold_ms = 40.0\n[downlink]\nreorder_pct = 10.0\nreorder_hold_ms = 40.0\n",
        ),
        cell(
            "corrupt",
            "5 % with a flipped byte, each way",
            "[uplink]\ncorrupt_pct = 5.0\n[downlink]\ncorrupt_pct = 5.0\n",
        ),
        cell(
            "gusts",
            "wind 1.1 m/s mean, 0.8 m/s gusts (tau 1 s)",
            "[plant.wind]\nmean_mps = [1.0, 0.5, 0.0]\ngust_std_mps = 0.8\ngust_tau_s = 1.0\n",
        ),
        cell(
            "payload",
            "payload step mid-mission (Ku, Kv of harsh.toml)",
            "[plant.param_step]\nt_s = {mid}\nku = [5.5, 5.5, 4.0, 6.0]\nkv = [2.2, 2.2, 3.3, 4.0]\n",
        ),
        event_cell("reboot", "autopilot restarts mid-mission (1 s down)", CellEvent::Reboot),
        event_cell(
            "jump3m",
            "the estimate steps 3.2 m mid-mission, and back 5 s later",
            CellEvent::EstimateJump,
        ),
        event_cell("gnss_loss", "the GNSS fix lost mid-mission for 5 s", CellEvent::GnssLoss),
    ]
}

/// The cells `.ci/run` flies (short missions): the clean reference, the
/// worst loss and delay, the blackout, the reboot, and corruption.
pub fn short_matrix() -> Vec<Cell> {
    let keep = [
        "clean",
        "loss30",
        "delay150",
        "blackout2s",
        "corrupt",
        "reboot",
        "jump3m",
        "gnss_loss",
    ];
    full_matrix().into_iter().filter(|c| keep.contains(&c.name)).collect()
}

/// The fault file of `cell` with its timed faults at SITL time `mid_s`.
pub fn cell_faults(cell: &Cell, seed: u64, mid_s: f64) -> Result<FaultConfig, BenchError> {
    let text = format!("seed = {seed}\n{}", cell.faults_toml.replace("{mid}", &format!("{mid_s:.3}")));
    FaultConfig::parse(&text, Path::new(cell.name)).map_err(|e| BenchError::Setup(format!("cell {}: {e}", cell.name)))
}

/// The spec of `cell` for a mission of `mission_s` starting at SITL time
/// `mission_start_sitl_s`.
pub fn cell_spec(cell: &Cell, mission_s: f64, seed: u64, mission_start_sitl_s: f64) -> Result<FlightSpec, BenchError> {
    let mut spec = FlightSpec::new(cell.name, mission_s);
    spec.faults = cell_faults(cell, seed, mission_start_sitl_s + mission_s / 2.0)?;
    let mid = mission_s / 2.0;
    match cell.event {
        CellEvent::None => {}
        CellEvent::Reboot => spec.events.push(Event::Reboot {
            at_mission_s: mid,
            down_s: 1.0,
        }),
        CellEvent::EstimateJump => {
            let delta_m = [3.0, 1.0, 0.0];
            spec.events.push(Event::EstimateJump {
                at_mission_s: mid,
                delta_m,
            });
            spec.events.push(Event::EstimateJump {
                at_mission_s: mid + 5.0,
                delta_m: delta_m.map(|d| -d),
            });
        }
        CellEvent::GnssLoss => {
            spec.events.push(Event::Gnss {
                at_mission_s: mid,
                lost: true,
            });
            spec.events.push(Event::Gnss {
                at_mission_s: mid + 5.0,
                lost: false,
            });
        }
    }
    Ok(spec)
}

/// Fly `cells` (the first must be the clean one: it places the timed
/// faults of the others) and return one result per cell.
pub fn run_matrix(
    cells: &[Cell],
    mission_s: f64,
    seed: u64,
    clock: ClockKind,
    out: &Path,
    mut each: impl FnMut(&FlightResult),
) -> Result<Vec<FlightResult>, BenchError> {
    let mut results = Vec::new();
    // Until the clean cell has flown: the usual start (about 8 s of SITL
    // time: heartbeat, 1.2 s of zero setpoints, arm, a 1 m climb, settle).
    let mut start = 8.0;
    for c in cells {
        let spec = cell_spec(c, mission_s, seed, start)?;
        let r = fly(&spec, clock, &out.join(c.name))?;
        if c.name == "clean" {
            if let Some(s) = r.mission_start_sitl_s {
                start = s;
            }
        }
        each(&r);
        results.push(r);
    }
    Ok(results)
}

/// What every cell must show, whatever its fault: no NaN/Inf setpoint, the
/// estimates inside their bounds, and a reaction to every stale spell.
/// Returns the violations (empty = held).
pub fn violations(r: &FlightResult, stale_ms: f64, rate_hz: f64) -> Vec<String> {
    let mut v = Vec::new();
    if r.non_finite_setpoints > 0 {
        v.push(format!("{}: {} non-finite setpoints", r.name, r.non_finite_setpoints));
    }
    if !r.xi_in_bounds {
        v.push(format!("{}: xi_hat left its bounds", r.name));
    }
    if let Some(ms) = r.stale_reaction_ms_max {
        // The tick runs at least once per period: the reaction is within one
        // period of the threshold (plus the 1 ms clock granularity).
        let limit = 1e3 / rate_hz + 2.0;
        if ms > limit {
            v.push(format!(
                "{}: zero setpoint {ms:.1} ms after the state went stale (> {limit:.1} ms; stale_ms {stale_ms})",
                r.name
            ));
        }
    }
    v
}

/// A table of results, one line per cell.
pub fn table(results: &[FlightResult]) -> String {
    let mut s = String::from(
        "| cell | clock | ended | final mode | setpoints | NaN/Inf | xi_hat in bounds | on bound | stale spells | reaction max (ms) | rms (m) | rms last half (m) | up dropped/dup/reord/corrupt | sim s | wall s |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for r in results {
        let u = r.uplink;
        s.push_str(&format!(
            "| {} | {} | {} | {}{} | {} | {} | {} | {:.1} % | {} | {} | {:.3} | {:.3} | {}/{}/{}/{} | {:.0} | {:.1} |\n",
            r.name,
            r.clock.name(),
            r.ended,
            r.final_mode,
            if r.armed_at_end { " (armed)" } else { "" },
            r.setpoints_sent,
            r.non_finite_setpoints,
            if r.xi_in_bounds { "yes" } else { "NO" },
            r.xi_on_bound_frac * 100.0,
            r.stale_events,
            r.stale_reaction_ms_max.map_or("-".to_string(), |x| format!("{x:.1}")),
            r.rms,
            r.rms_last_half,
            u.dropped + u.blacked_out,
            u.duplicated,
            u.reordered,
            u.corrupted,
            r.sim_time_s,
            r.wall_s
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_cell_has_a_valid_fault_file() {
        for c in full_matrix() {
            let f = cell_faults(&c, 1, 20.0).unwrap_or_else(|e| panic!("{e}"));
            match c.name {
                "clean" | "reboot" | "jump3m" | "gnss_loss" => assert_eq!(
                    f,
                    FaultConfig {
                        seed: 1,
                        ..Default::default()
                    }
                ),
                "blackout2s" => assert_eq!(f.blackout[0].start_s, 20.0),
                "payload" => assert_eq!(f.plant.param_step.map(|s| s.t_s), Some(20.0)),
                _ => assert_ne!(
                    f,
                    FaultConfig {
                        seed: 1,
                        ..Default::default()
                    },
                    "{}",
                    c.name
                ),
            }
        }
        assert_eq!(short_matrix()[0].name, "clean");
    }
}
