//! Offline closed loop: plant + controller + reference, no sockets, no
//! clock, as fast as the CPU allows. Runs of a sweep are independent and run
//! in parallel across cores.

use crate::config::Profile;
use crate::core::control::{Controller, ControllerCase, StepFlags};
use crate::core::frames::wrap_pi;
use crate::core::plant::Plant;
use crate::core::trajectory::Trajectory;
use crate::log::truth::{TruthMetrics, TruthRow};
use crate::log::{LogRow, Metrics, RunSummary};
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

/// Where the rows of a run go, one per control step, as they are made: a
/// run holds no rows itself, so its memory does not grow with its duration.
pub trait RowSink {
    fn push(&mut self, row: &LogRow);
}

/// Drops every row (summary only).
pub struct NoRows;

impl RowSink for NoRows {
    #[inline]
    fn push(&mut self, _: &LogRow) {}
}

/// Keeps every row (short runs, tests).
impl RowSink for Vec<LogRow> {
    #[inline]
    fn push(&mut self, row: &LogRow) {
        Vec::push(self, *row);
    }
}

/// Fly one run; `rows` holds every row when `record` is set. Memory grows
/// with the duration when recording: stream long runs with [`run_with`].
pub fn run(profile: &Profile, spec: RunSpec, record: bool) -> RunOutcome {
    if !record {
        return run_with(profile, spec, &mut NoRows);
    }
    let mut rows = Vec::new();
    let outcome = run_with(profile, spec, &mut rows);
    RunOutcome { rows, ..outcome }
}

/// Fly one run, handing each row to `sink` (the outcome's `rows` stay
/// empty). The metric `e` uses the autopilot's estimate without its white
/// noise (not the noisy measurement the controller sees), sampled at the
/// control ticks: the true pose, unless the profile has an
/// `[plant.estimate_error]`. With one, `e` is measured on the estimate as a
/// flight's is, and each row and the summary carry the truth beside it
/// (`e_true`, the estimate's drift), as a flight with a simulator's truth does.
pub fn run_with<S: RowSink>(profile: &Profile, spec: RunSpec, sink: &mut S) -> RunOutcome {
    let dt = 1.0 / profile.rate_hz;
    let ticks = (spec.duration_s * profile.rate_hz).round() as usize;
    let traj = reference_at(profile, spec.omega);
    let mut plant_cfg = profile.plant.clone();
    if profile.start_on_reference {
        plant_cfg.initial_pose = traj.sample(0.0).pose.into();
    }
    let mut plant = Plant::new(plant_cfg);
    let mut ctl = Controller::new(profile.controller_config(spec.case));
    let scale = profile.command.per_axis();
    let mut metrics = Metrics::with_capacity(ticks);
    let mut truth_metrics = TruthMetrics::new();
    for k in 0..ticks {
        let t = k as f64 * dt;
        let measured = plant.measure();
        let reference = traj.sample(t);
        let flags = StepFlags::default();
        let ahead = ctl.reference_ahead(&flags, |h| traj.sample(t + h));
        let out = ctl.step_ahead(dt, &measured, &reference, ahead.as_ref(), flags);
        let estimate = plant.estimate();
        let mut err = reference.pose - estimate.pose;
        err[3] = wrap_pi(err[3]);
        let e = err.norm();
        metrics.push(t, e);
        let truth = plant
            .has_estimate_error()
            .then(|| TruthRow::new(plant.true_state().pose, &reference.pose));
        truth_metrics.push(t, &estimate.pose, e, truth.as_ref());
        sink.push(&LogRow {
            t,
            pose: estimate.pose,
            reference: reference.pose,
            vel_body: estimate.vel_body,
            u: out.u,
            xi: *ctl.xi_hat(),
            e,
            truth,
        });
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
    summary.truth = truth_metrics.finish(dt);
    RunOutcome {
        spec,
        summary,
        rows: Vec::new(),
    }
}

/// Run every spec, in parallel over `threads` workers (0 = all cores).
/// `on_done(count)` is called after each run finishes (for progress).
pub fn sweep(profile: &Profile, specs: &[RunSpec], record: bool, threads: usize, on_done: &(dyn Fn(usize) + Sync)) -> Vec<RunOutcome> {
    let fly = |spec: RunSpec| run(profile, spec, record);
    sweep_runs(specs, threads, &fly, on_done)
}

/// [`sweep`] with each run streaming its rows into its own sink, made by
/// `make_sink(index)` in the worker that flies the run; returns each
/// outcome with its sink, in the order of `specs`.
pub fn sweep_with<S: RowSink + Send>(
    profile: &Profile,
    specs: &[RunSpec],
    threads: usize,
    make_sink: &(dyn Fn(usize) -> S + Sync),
    on_done: &(dyn Fn(usize) + Sync),
) -> Vec<(RunOutcome, S)> {
    let indexed: Vec<(usize, RunSpec)> = specs.iter().copied().enumerate().collect();
    let fly = |(i, spec): (usize, RunSpec)| {
        let mut sink = make_sink(i);
        let outcome = run_with(profile, spec, &mut sink);
        (outcome, sink)
    };
    sweep_runs(&indexed, threads, &fly, on_done)
}

/// `fly` every item over `threads` workers (0 = all cores), results in the
/// items' order (rayon's indexed collect keeps it whatever ran first).
fn sweep_runs<I, R>(items: &[I], threads: usize, fly: &(dyn Fn(I) -> R + Sync), on_done: &(dyn Fn(usize) + Sync)) -> Vec<R>
where
    I: Copy + Sync,
    R: Send,
{
    use rayon::prelude::*;
    let done = AtomicUsize::new(0);
    crate::pool::in_pool(threads, || {
        items
            .par_iter()
            // One run is milliseconds to minutes: hand them out one at a
            // time so a long run does not hold back a batch behind it.
            .with_max_len(1)
            .map(|item| {
                let r = fly(*item);
                on_done(done.fetch_add(1, Ordering::Relaxed) + 1);
                r
            })
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::embedded;
    use crate::core::frames::Vec4;
    use std::path::Path;

    fn paper() -> Profile {
        Profile::parse(embedded::PAPER_SIM, Path::new("paper-sim.toml")).unwrap()
    }

    #[test]
    fn a_run_can_start_hovering_on_the_reference_as_fly_does() {
        let mut p = Profile::parse(embedded::PX4_X500, Path::new("px4-x500.toml")).unwrap();
        let spec = RunSpec {
            case: ControllerCase::Feedforward,
            omega: 1.0,
            duration_s: 1.0,
        };
        let start = p.reference.with_omega(1.0).sample(0.0).pose;
        p.start_on_reference = true;
        let first = run(&p, spec, true).rows[0];
        assert!((first.pose - start).norm() < 1e-9, "{} vs {start}", first.pose);
        assert_eq!(first.vel_body, Vec4::zeros());
        p.start_on_reference = false;
        let first = run(&p, spec, true).rows[0];
        assert_eq!(first.pose, Vec4::from(p.plant.initial_pose));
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

    /// Counts rows and keeps the last one: what a streaming writer sees.
    struct Tally {
        index: usize,
        rows: usize,
        last: Option<LogRow>,
    }

    impl RowSink for Tally {
        fn push(&mut self, row: &LogRow) {
            self.rows += 1;
            self.last = Some(*row);
        }
    }

    #[test]
    fn streamed_rows_are_the_recorded_rows() {
        let p = paper();
        let specs: Vec<RunSpec> = [0.5, 1.0]
            .iter()
            .map(|&omega| RunSpec {
                case: ControllerCase::Adaptive,
                omega,
                duration_s: 20.0,
            })
            .collect();
        let streamed = sweep_with(
            &p,
            &specs,
            2,
            &|index| Tally {
                index,
                rows: 0,
                last: None,
            },
            &|_| {},
        );
        assert_eq!(streamed.len(), 2);
        for (i, ((outcome, tally), spec)) in streamed.iter().zip(&specs).enumerate() {
            let recorded = run(&p, *spec, true);
            assert_eq!(tally.index, i);
            assert!(outcome.rows.is_empty(), "a streamed run holds no rows");
            assert_eq!(outcome.summary, recorded.summary);
            assert_eq!(tally.rows, recorded.rows.len());
            assert_eq!(tally.last, recorded.rows.last().copied());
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
