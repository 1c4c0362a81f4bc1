//! One bridge flight against one in-process SITL vehicle over loopback UDP,
//! on a simulated clock or in real time, with what the fault matrix, the
//! soak and the scale bench read from it.
//!
//! The simulated clock is [`ClockKind::Simulated`]: the same link, codec,
//! backend and SITL handlers run as in `quadapt demo`, over real sockets.

use crate::bridge::{Bridge, FlightOptions, Outcome, Progress};
use crate::config::companion::{embedded, CompanionConfig};
use crate::config::Profile;
use crate::link::LinkUrl;
use crate::mission::Mission;
use crate::sitl::faults::{FaultConfig, LinkFaultStats};
use crate::sitl::{self, AutopilotKind, SitlOptions};
use mavlink::dialects::common::MavMessage;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub use crate::clock::ClockKind;

/// Something done to the vehicle at a mission time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Event {
    /// The autopilot restarts: its process stops, a fresh one (on the
    /// ground, disarmed) binds the same port after `down_s`.
    Reboot { at_mission_s: f64, down_s: f64 },
    /// The vehicle's estimate steps by `delta_m` (ENU) without it moving.
    EstimateJump { at_mission_s: f64, delta_m: [f64; 3] },
    /// The GNSS fix is lost (`true`) or back.
    Gnss { at_mission_s: f64, lost: bool },
}

impl Event {
    fn at_mission_s(&self) -> f64 {
        match *self {
            Event::Reboot { at_mission_s, .. } | Event::EstimateJump { at_mission_s, .. } | Event::Gnss { at_mission_s, .. } => {
                at_mission_s
            }
        }
    }
}

/// What to fly.
#[derive(Debug, Clone)]
pub struct FlightSpec {
    pub name: String,
    pub faults: FaultConfig,
    pub events: Vec<Event>,
    pub mission_s: f64,
    pub omega: f64,
    /// A mission to fly instead of the figure-eight of `omega` and `mission_s`.
    pub mission: Option<Mission>,
    /// Control rate (Hz); `None` keeps the config's 30 Hz.
    pub rate_hz: Option<f64>,
    pub physics_hz: f64,
    /// Sample memory, rate and estimates every this many seconds (soak).
    pub sample_every_s: Option<f64>,
}

impl FlightSpec {
    pub fn new(name: &str, mission_s: f64) -> FlightSpec {
        FlightSpec {
            name: name.to_string(),
            faults: FaultConfig::default(),
            events: Vec::new(),
            mission_s,
            omega: 1.0,
            mission: None,
            rate_hz: None,
            physics_hz: 250.0,
            sample_every_s: None,
        }
    }
}

/// What a flight showed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlightResult {
    pub name: String,
    pub clock: ClockKind,
    /// `completed`, or `aborted: <why>`.
    pub ended: String,
    /// The vehicle's mode and arming at the end.
    pub final_mode: String,
    pub armed_at_end: bool,
    pub setpoints_sent: u64,
    /// Setpoints with a NaN or Inf field among those the bridge wrote (its
    /// own flight.tlog, before any fault).
    pub non_finite_setpoints: u64,
    /// Setpoints the vehicle refused as unusable (non-finite or nothing
    /// usable) after the link: corrupted datagrams fail the CRC check first.
    pub vehicle_refused_setpoints: u64,
    /// Every logged xi_hat finite and inside the projection bounds.
    pub xi_in_bounds: bool,
    /// Fraction of logged rows with some xi_hat_j on a bound.
    pub xi_on_bound_frac: f64,
    pub xi_final: [f64; 8],
    /// Times the state went stale, and the worst delay from the stale
    /// threshold to the zero setpoint (ms).
    pub stale_events: usize,
    pub stale_reaction_ms_max: Option<f64>,
    pub failsafes: Vec<String>,
    pub mission_time_s: f64,
    pub rows: u64,
    pub rms: f64,
    /// RMS over the last half of the flown mission.
    pub rms_last_half: f64,
    pub states_received: u64,
    pub latency_us: [f64; 3],
    pub uplink: LinkFaultStats,
    pub downlink: LinkFaultStats,
    /// Input the vehicle refused (bad CRC, garbage, wrong target, bad setpoints).
    pub vehicle_rejected_input: u64,
    /// SITL time at the mission's start (s), for placing timed faults.
    pub mission_start_sitl_s: Option<f64>,
    pub sim_time_s: f64,
    /// Gaps between logged mission steps of two control periods or more (a
    /// step lost; a late state alone is stepped by the timer half a period on).
    pub missed_ticks: u64,
    /// SITL physics ticks that had to catch up (the process ran late).
    pub sitl_late_ticks: u64,
    /// Largest |e| of the mission (m).
    pub max_e: f64,
    /// Steps of the estimate the bridge shifted out (summary.json).
    pub estimator_resets: u64,
    /// Setpoints the vehicle took after the last timed event (a GNSS loss:
    /// the bridge must have gone silent), when the flight had one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub setpoints_after_event: Option<u64>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub samples: Vec<Sample>,
    /// Not part of the outcome (differs between repeats).
    #[serde(skip)]
    pub wall_s: f64,
}

impl FlightResult {
    /// The result without what legitimately differs between two repeats
    /// of the same flight (wall time).
    pub fn outcome_eq(&self, other: &FlightResult) -> bool {
        let mut a = self.clone();
        a.wall_s = 0.0;
        a.samples.iter_mut().for_each(|s| s.wall_s = 0.0);
        let mut b = other.clone();
        b.wall_s = 0.0;
        b.samples.iter_mut().for_each(|s| s.wall_s = 0.0);
        a == b
    }
}

/// A periodic look at a long flight.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sample {
    /// SITL time (s).
    pub sim_s: f64,
    /// Mission time (s; negative before the mission).
    pub mission_s: f64,
    /// Resident memory of the whole process (kB).
    pub rss_kb: u64,
    /// Setpoints the vehicle accepted so far.
    pub setpoints_accepted: u64,
    /// Wall time since the flight began (s).
    pub wall_s: f64,
    pub e: f64,
    pub xi_hat: [f64; 8],
}

/// Failure to set a flight up (a flight that goes wrong is a result).
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("bench setup: {0}")]
    Setup(String),
    #[error(transparent)]
    Runtime(#[from] crate::bridge::RuntimeError),
    #[error(transparent)]
    Sitl(#[from] crate::sitl::SitlError),
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
}

fn setup<E: std::fmt::Display>(what: &str) -> impl FnOnce(E) -> BenchError + '_ {
    move |e| BenchError::Setup(format!("{what}: {e}"))
}

/// The shipped PX4 profile and bridge config the benches fly.
pub fn px4_setup(rate_hz: Option<f64>) -> Result<(Profile, CompanionConfig), BenchError> {
    let profile = Profile::parse(crate::config::embedded::PX4_X500, Path::new("sitl/px4-x500.toml")).map_err(setup("profile"))?;
    let mut flown = profile.clone();
    if let Some(hz) = rate_hz {
        flown.controller.rate_hz = hz;
    }
    let cfg = CompanionConfig::parse(embedded::PX4_SITL, Path::new("px4-sitl.toml"))
        .map_err(setup("config"))?
        .with_url(LinkUrl::LOOPBACK_ANY)
        .with_profile(&flown)
        .map_err(|e| BenchError::Setup(format!("{} = {}: {}", e.key, e.value, e.reason)))?;
    let mut cfg = cfg;
    if let Some(hz) = rate_hz {
        // The state stream at the control rate, as the shipped config does at 30 Hz.
        cfg.local_position_hz = hz;
    }
    Ok((profile, cfg))
}

/// Fly `spec` on a fresh runtime of `clock`, logs into `out`.
pub fn fly(spec: &FlightSpec, clock: ClockKind, out: &Path) -> Result<FlightResult, BenchError> {
    let wall = Instant::now();
    let mut r = clock.block_on(fly_async(spec, clock, out)).map_err(|source| BenchError::Io {
        what: "start the tokio runtime".into(),
        source,
    })??;
    r.wall_s = wall.elapsed().as_secs_f64();
    Ok(r)
}

/// Fly `spec` inside the current runtime (the scale bench runs many). On
/// the simulated clock, run it through [`ClockKind::block_on`], which adds
/// the metronome the sockets need there.
pub async fn fly_async(spec: &FlightSpec, clock: ClockKind, out: &Path) -> Result<FlightResult, BenchError> {
    let (profile, cfg) = px4_setup(spec.rate_hz)?;
    let (xi_min, xi_max) = (cfg.controller.adaptation.xi_min, cfg.controller.adaptation.xi_max);
    let rate_hz = cfg.rate_hz;
    let mission = spec.mission.clone().unwrap_or_else(|| Mission::figure8(spec.omega, spec.mission_s));
    let bridge = Bridge::connect(cfg, out, true).await?;
    let addr = bridge
        .local_addr()
        .ok_or_else(|| BenchError::Setup("the bridge has no local address".into()))?;
    let mut opts = SitlOptions::new(AutopilotKind::Px4, profile.clone(), addr);
    opts.faults = spec.faults.clone();
    opts.physics_hz = spec.physics_hz;
    let handle = sitl::spawn(opts.clone()).await?;
    let xi_true: [f64; 8] = handle.true_xi().into();
    let progress = bridge.progress();
    let flight = bridge.fly(
        mission,
        FlightOptions {
            xi_true: Some(xi_true),
            handle_signals: false,
            say: Some(std::sync::Arc::new(|s: &str| tracing::debug!("{s}"))),
            control: None,
            ..Default::default()
        },
    );
    let watch = Watch {
        events: spec.events.clone(),
        accepted_at_event: None,
        mission_start_sitl_s: None,
        retired_stats: Vec::new(),
        wall0: Instant::now(),
        samples: Vec::new(),
        last_progress: None,
        handle,
        opts,
    };
    let (watch, report) = watch.run(spec.sample_every_s, progress, flight).await?;
    let Watch {
        handle,
        retired_stats,
        accepted_at_event,
        mission_start_sitl_s,
        samples,
        ..
    } = watch;
    let stats_end = handle.stats();
    let final_mode = handle.flight_mode();
    let armed_at_end = handle.armed();
    handle.shutdown().await;
    let (ended, summary, stale_reactions) = flight_outcome(report, out)?;
    let mut all_stats = retired_stats;
    all_stats.push(stats_end);
    let totals = SitlTotals::of(&all_stats);
    let log = LogFacts::read(out, (&xi_min, &xi_max), summary.duration_s, rate_hz);
    let s = &summary;
    Ok(FlightResult {
        name: spec.name.clone(),
        clock,
        ended,
        final_mode,
        armed_at_end,
        setpoints_sent: s.setpoints_sent,
        non_finite_setpoints: count_non_finite_setpoints(&out.join("flight.tlog")),
        vehicle_refused_setpoints: totals.invalid,
        xi_in_bounds: log.xi_in_bounds,
        xi_on_bound_frac: log.xi_on_bound_frac,
        xi_final: s.xi_final,
        stale_events: stale_reactions.len(),
        stale_reaction_ms_max: stale_reactions.iter().copied().reduce(f64::max),
        failsafes: s.failsafes.clone(),
        mission_time_s: s.duration_s,
        rows: log.rows,
        rms: s.rms,
        rms_last_half: log.rms_last_half,
        states_received: s.states_received,
        latency_us: [s.loop_latency_us.p50, s.loop_latency_us.p99, s.loop_latency_us.max],
        uplink: totals.uplink,
        downlink: totals.downlink,
        vehicle_rejected_input: totals.rejected,
        mission_start_sitl_s,
        sim_time_s: totals.sim_time_s,
        missed_ticks: log.missed_ticks,
        sitl_late_ticks: totals.late_ticks,
        max_e: s.max,
        estimator_resets: s.estimator_resets,
        setpoints_after_event: accepted_at_event.map(|n| stats_end.vehicle.setpoints_accepted.saturating_sub(n)),
        samples,
        wall_s: 0.0,
    })
}

/// What the bench watches while a flight runs: the events still to come,
/// the samples taken, the SITL (and those retired by a reboot).
struct Watch {
    events: Vec<Event>,
    /// Setpoints the vehicle had accepted when the last estimator event struck.
    accepted_at_event: Option<u64>,
    mission_start_sitl_s: Option<f64>,
    retired_stats: Vec<sitl::SitlStats>,
    wall0: Instant,
    samples: Vec<Sample>,
    last_progress: Option<Progress>,
    handle: sitl::SitlHandle,
    opts: SitlOptions,
}

impl Watch {
    /// Drive `flight` to its end, sampling every `sample_every_s` and
    /// striking the events at their mission times.
    async fn run<F: std::future::Future>(
        mut self,
        sample_every_s: Option<f64>,
        mut progress: tokio::sync::watch::Receiver<Option<Progress>>,
        flight: F,
    ) -> Result<(Watch, F::Output), BenchError> {
        tokio::pin!(flight);
        let sample_every = Duration::from_secs_f64(sample_every_s.unwrap_or(3600.0).max(0.1));
        let mut sampler = tokio::time::interval(sample_every);
        sampler.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                r = &mut flight => return Ok((self, r)),
                _ = sampler.tick(), if sample_every_s.is_some() => {
                    // The watch holds the newest progress even while its branch
                    // is disabled (no events left): read it, not the last one seen.
                    let p = (*progress.borrow()).or(self.last_progress);
                    self.sample(p);
                }
                c = progress.changed(), if !(self.events.is_empty() && self.mission_start_sitl_s.is_some()) => {
                    if c.is_err() {
                        let r = (&mut flight).await;
                        return Ok((self, r));
                    }
                    let Some(p) = *progress.borrow_and_update() else { continue };
                    self.last_progress = Some(p);
                    if p.t >= 0.0 && self.mission_start_sitl_s.is_none() {
                        self.mission_start_sitl_s = Some(self.handle.stats().sim_time_s);
                    }
                    self.strike_estimator_event(p.t).await;
                    if let Some(Event::Reboot { at_mission_s, down_s }) = self.events.first().copied() {
                        if p.t >= at_mission_s {
                            self.events.remove(0);
                            tracing::info!(t = p.t, "autopilot reboot");
                            self.retired_stats.push(self.handle.stats());
                            let (handle, ended) = reboot(self.handle, &self.opts, down_s, &mut flight).await?;
                            self.handle = handle;
                            if let Some(r) = ended {
                                return Ok((self, r));
                            }
                        }
                    }
                }
            }
        }
    }

    fn sample(&mut self, p: Option<Progress>) {
        let st = self.handle.stats();
        self.samples.push(Sample {
            sim_s: st.sim_time_s,
            mission_s: p.map_or(-1.0, |p| p.t),
            rss_kb: super::rss_kb().unwrap_or(0),
            setpoints_accepted: st.vehicle.setpoints_accepted,
            wall_s: self.wall0.elapsed().as_secs_f64(),
            e: p.map_or(0.0, |p| p.e),
            xi_hat: p.map_or([0.0; 8], |p| p.xi_hat),
        });
    }

    /// The next event when it is due at mission time `t` and touches the
    /// estimate (a jump, the GNSS fix); a reboot is the caller's.
    async fn strike_estimator_event(&mut self, t: f64) {
        let Some(ev) = self.events.first().copied().filter(|e| t >= e.at_mission_s()) else {
            return;
        };
        if matches!(ev, Event::Reboot { .. }) {
            return;
        }
        self.events.remove(0);
        tracing::info!(t, ?ev, "estimator fault");
        self.accepted_at_event = Some(self.handle.stats().vehicle.setpoints_accepted);
        match ev {
            Event::EstimateJump { delta_m, .. } => self.handle.shift_estimate(delta_m).await,
            Event::Gnss { lost, .. } => self.handle.set_gnss_lost(lost).await,
            Event::Reboot { .. } => {}
        }
    }
}

/// The autopilot `handle` goes down for `down_s` and a fresh one binds its
/// port. The flight goes on meanwhile (it must notice the silence): its
/// result when it ended during the wait.
async fn reboot<F: std::future::Future + Unpin>(
    handle: sitl::SitlHandle,
    opts: &SitlOptions,
    down_s: f64,
    flight: &mut F,
) -> Result<(sitl::SitlHandle, Option<F::Output>), BenchError> {
    let api = handle.api_local_addr();
    handle.shutdown().await;
    let ended = {
        let sleep = tokio::time::sleep(Duration::from_secs_f64(down_s));
        tokio::pin!(sleep);
        tokio::select! {
            r = &mut *flight => Some(r),
            _ = &mut sleep => None,
        }
    };
    let mut again = opts.clone();
    again.api_bind = api;
    Ok((sitl::spawn(again).await?, ended))
}

/// How the flight ended, its summary and its stale reactions. A flight
/// step that failed (a command unanswered under loss) is a result too: the
/// bridge wrote its summary before returning the error.
fn flight_outcome(
    report: Result<crate::bridge::FlightReport, crate::bridge::RuntimeError>,
    out: &Path,
) -> Result<(String, crate::log::RunSummary, Vec<f64>), BenchError> {
    match report {
        Ok(r) => Ok((
            match &r.outcome {
                Outcome::Completed => "completed".to_string(),
                Outcome::Aborted(why) => format!("aborted: {why}"),
            },
            r.summary,
            r.stale_reactions_ms,
        )),
        Err(crate::bridge::RuntimeError::Backend(e)) => {
            let summary = crate::log::Summary::read(&out.join("summary.json"))
                .ok()
                .and_then(|s| s.runs.into_iter().next())
                .ok_or_else(|| BenchError::Setup(format!("{e} (and no summary.json)")))?;
            // The reactions are in the failsafe list only as text; none here.
            Ok((format!("error: {e}"), summary, Vec::new()))
        }
        Err(e) => Err(e.into()),
    }
}

/// The SITL's counters summed over every process of the flight (one per reboot).
struct SitlTotals {
    uplink: LinkFaultStats,
    downlink: LinkFaultStats,
    rejected: u64,
    invalid: u64,
    sim_time_s: f64,
    late_ticks: u64,
}

impl SitlTotals {
    fn of(all: &[sitl::SitlStats]) -> SitlTotals {
        let mut t = SitlTotals {
            uplink: LinkFaultStats::default(),
            downlink: LinkFaultStats::default(),
            rejected: 0,
            invalid: 0,
            sim_time_s: all.iter().map(|s| s.sim_time_s).sum(),
            late_ticks: all.iter().map(|s| s.late_ticks).sum(),
        };
        for s in all {
            add(&mut t.uplink, s.uplink_faults);
            add(&mut t.downlink, s.downlink_faults);
            t.rejected += s.rejected_input();
            t.invalid += s.vehicle.setpoints_invalid;
        }
        t
    }
}

/// What the flight's log.csv shows: the estimate against its bounds, the
/// second half's error, the control steps missed.
struct LogFacts {
    rows: u64,
    xi_in_bounds: bool,
    xi_on_bound_frac: f64,
    rms_last_half: f64,
    missed_ticks: u64,
}

impl LogFacts {
    fn read(out: &Path, (xi_min, xi_max): (&[f64; 8], &[f64; 8]), duration_s: f64, rate_hz: f64) -> LogFacts {
        let rows = crate::log::read_csv(&out.join("log.csv")).unwrap_or_default();
        let mut in_bounds = true;
        let mut on_bound = 0u64;
        for r in &rows {
            let mut any = false;
            for j in 0..8 {
                let x = r.xi[j];
                // log.csv keeps 6 decimals: a bound is met within rounding.
                if !(x.is_finite() && x >= xi_min[j] - 5e-7 && x <= xi_max[j] + 5e-7) {
                    in_bounds = false;
                }
                if x <= xi_min[j] + 1e-6 || x >= xi_max[j] - 1e-6 {
                    any = true;
                }
            }
            on_bound += any as u64;
        }
        let half = duration_s / 2.0;
        let tail: Vec<f64> = rows.iter().filter(|r| r.t >= half).map(|r| r.e).collect();
        let rms_last_half = if tail.is_empty() {
            f64::NAN
        } else {
            (tail.iter().map(|e| e * e).sum::<f64>() / tail.len() as f64).sqrt()
        };
        let period = 1.0 / rate_hz;
        LogFacts {
            rows: rows.len() as u64,
            xi_in_bounds: in_bounds,
            xi_on_bound_frac: if rows.is_empty() {
                0.0
            } else {
                on_bound as f64 / rows.len() as f64
            },
            rms_last_half,
            missed_ticks: rows.windows(2).filter(|w| w[1].t - w[0].t > 1.9 * period).count() as u64,
        }
    }
}

fn add(a: &mut LinkFaultStats, b: LinkFaultStats) {
    a.passed += b.passed;
    a.dropped += b.dropped;
    a.blacked_out += b.blacked_out;
    a.duplicated += b.duplicated;
    a.reordered += b.reordered;
    a.corrupted += b.corrupted;
}

/// Setpoints in a tlog (ours: component 191) with a non-finite field.
pub fn count_non_finite_setpoints(tlog: &Path) -> u64 {
    let Ok(frames) = crate::log::tlog::read_tlog(tlog) else {
        return 0;
    };
    frames
        .iter()
        .filter(|(_, f)| f.header.component_id == 191)
        .filter(|(_, f)| match &f.message {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => {
                let v = [d.x, d.y, d.z, d.vx, d.vy, d.vz, d.afx, d.afy, d.afz, d.yaw, d.yaw_rate];
                // Ignored fields may carry anything; a used one must be finite.
                !v.iter().all(|x| x.is_finite())
            }
            _ => false,
        })
        .count() as u64
}

/// A fresh directory for one flight under `root`.
pub fn flight_dir(root: &Path, name: &str) -> PathBuf {
    root.join(name)
}

/// Progress samples are ignored by the benches; kept for callers that print.
pub type ProgressSample = Progress;
