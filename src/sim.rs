//! Offline closed loop: plant + controller + reference, no sockets, no
//! clock, as fast as the CPU allows. Runs of a sweep are independent and run
//! in parallel across cores.

use crate::config::Profile;
use crate::control::{Controller, ControllerCase, StepFlags};
use crate::frames::wrap_pi;
use crate::log::{LogRow, Metrics, RunSummary};
use crate::plant::Plant;
use crate::trajectory::Trajectory;
use std::sync::atomic::{AtomicUsize, Ordering};

/// One run of a sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunSpec {
    pub case: ControllerCase,
    pub omega: f64,
    pub duration_s: f64,
}

impl RunSpec {
    /// `adaptive_w1`, `fixed_w0.25`, ...
    pub fn name(&self) -> String {
        format!("{}_w{}", self.case, self.omega)
    }
}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    pub spec: RunSpec,
    pub summary: RunSummary,
    /// One row per control step, when recording was asked for.
    pub rows: Vec<LogRow>,
}

/// The profile's reference at angular rate `omega` (see [`Trajectory::with_omega`]).
pub fn reference_at(profile: &Profile, omega: f64) -> Trajectory {
    profile.reference.with_omega(omega)
}

/// Fly one run. The metric `e` uses the true pose (not the noisy measurement
/// the controller sees), sampled at the control ticks.
pub fn run(profile: &Profile, spec: RunSpec, record: bool) -> RunOutcome {
    let dt = 1.0 / profile.rate_hz;
    let ticks = (spec.duration_s * profile.rate_hz).round() as usize;
    let traj = reference_at(profile, spec.omega);
    let mut plant = Plant::new(profile.plant.clone());
    let mut ctl = Controller::new(profile.controller_config(spec.case));
    let scale = profile.command.per_axis();
    let mut metrics = Metrics::with_capacity(ticks);
    let mut rows = if record { Vec::with_capacity(ticks) } else { Vec::new() };
    for k in 0..ticks {
        let t = k as f64 * dt;
        let measured = plant.measure();
        let reference = traj.sample(t);
        let out = ctl.step(dt, &measured, &reference, StepFlags::default());
        let truth = plant.true_state();
        let mut err = reference.pose - truth.pose;
        err[3] = wrap_pi(err[3]);
        let e = err.norm();
        metrics.push(t, e);
        if record {
            rows.push(LogRow {
                t,
                pose: truth.pose,
                reference: reference.pose,
                vel_body: truth.vel_body,
                u: out.u,
                xi: *ctl.xi_hat(),
                e,
            });
        }
        if profile.plant.autopilot.is_some() {
            plant.step_setpoint(&out.setpoint(&scale, measured.pose[3]), dt);
        } else {
            plant.step(&out.u, dt);
        }
    }
    let m = metrics.finish(dt);
    let mut summary = RunSummary::new(
        spec.name(),
        spec.case.name(),
        spec.omega,
        spec.duration_s,
        profile.rate_hz,
        m,
        (*ctl.xi_hat()).into(),
    );
    summary.xi_true = Some(plant.gains().to_xi().into());
    RunOutcome { spec, summary, rows }
}

/// Run every spec, in parallel over `threads` workers (0 = all cores).
/// `on_done(count)` is called after each run finishes (for progress).
pub fn sweep(profile: &Profile, specs: &[RunSpec], record: bool, threads: usize, on_done: &(dyn Fn(usize) + Sync)) -> Vec<RunOutcome> {
    let workers = if threads == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        threads
    }
    .clamp(1, specs.len().max(1));
    if workers == 1 {
        return specs
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let r = run(profile, *s, record);
                on_done(i + 1);
                r
            })
            .collect();
    }
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let mut results: Vec<Option<RunOutcome>> = vec![None; specs.len()];
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= specs.len() {
                            break;
                        }
                        mine.push((i, run(profile, specs[i], record)));
                        on_done(done.fetch_add(1, Ordering::Relaxed) + 1);
                    }
                    mine
                })
            })
            .collect();
        for h in handles {
            // A worker only panics on a bug; re-raise it rather than hide it.
            for (i, r) in h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)) {
                results[i] = Some(r);
            }
        }
    });
    results.into_iter().flatten().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::embedded;
    use std::path::Path;

    fn paper() -> Profile {
        Profile::parse(embedded::PAPER_SIM, Path::new("paper-sim.toml")).unwrap()
    }

    #[test]
    fn sweep_matches_single_runs_and_is_deterministic() {
        let p = paper();
        let specs: Vec<RunSpec> = ControllerCase::ALL
            .iter()
            .map(|&case| RunSpec {
                case,
                omega: 1.0,
                duration_s: 30.0,
            })
            .collect();
        let par = sweep(&p, &specs, false, 2, &|_| {});
        for (r, s) in par.iter().zip(&specs) {
            let single = run(&p, *s, true);
            assert_eq!(r.summary, single.summary);
            assert_eq!(single.rows.len(), 900);
        }
    }

    #[test]
    fn paper_claims_hold_at_omega_1() {
        let p = paper();
        let get = |case| {
            run(
                &p,
                RunSpec {
                    case,
                    omega: 1.0,
                    duration_s: 420.0,
                },
                false,
            )
            .summary
        };
        let (fixed, adaptive, identified) = (
            get(ControllerCase::Fixed),
            get(ControllerCase::Adaptive),
            get(ControllerCase::Identified),
        );
        assert!(adaptive.iae < fixed.iae, "adaptive {} vs fixed {}", adaptive.iae, fixed.iae);
        assert!(
            adaptive.rms_last60 < identified.rms_last60,
            "adaptive {} vs identified {}",
            adaptive.rms_last60,
            identified.rms_last60
        );
        assert!(adaptive.xi_final.iter().all(|v| v.is_finite()));
    }
}
