//! One bridge flight against one in-process SITL vehicle over loopback UDP,
//! on a simulated clock or in real time, with what the fault matrix, the
//! soak and the scale bench read from it.
//!
//! The simulated clock is [`ClockKind::Simulated`]: the same link, codec,
//! backend and SITL handlers run as in `quadapt demo`, over real sockets.

use crate::bridge::mission::Mission;
use crate::bridge::{Bridge, FlightOptions, Outcome, Progress};
use crate::config::companion::{embedded, CompanionConfig};
use crate::config::Profile;
use crate::link::LinkUrl;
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
    let mut file = profile.controller.clone();
    if let Some(hz) = rate_hz {
        file.rate_hz = hz;
    }
    let cfg = CompanionConfig::parse(embedded::PX4_SITL, Path::new("px4-sitl.toml"))
        .map_err(setup("config"))?
        .with_url(LinkUrl::LOOPBACK_ANY)
        .with_controller(file)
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
    let mut handle = sitl::spawn(opts.clone()).await?;
    let xi_true: [f64; 8] = handle.true_xi().into();
    let mut progress = bridge.progress();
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
    tokio::pin!(flight);
    let mut events = spec.events.clone();
    let mut accepted_at_event: Option<u64> = None;
    let mut mission_start_sitl_s = None;
    let mut retired_stats = Vec::new();
    let wall0 = Instant::now();
    let mut samples = Vec::new();
    let mut last_progress: Option<Progress> = None;
    let sample_every = Duration::from_secs_f64(spec.sample_every_s.unwrap_or(3600.0).max(0.1));
    let mut sampler = tokio::time::interval(sample_every);
    sampler.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let report = loop {
        tokio::select! {
            r = &mut flight => break r,
            _ = sampler.tick(), if spec.sample_every_s.is_some() => {
                let st = handle.stats();
                // The watch holds the newest progress even while its branch
                // is disabled (no events left): read it, not the last one seen.
                let p = (*progress.borrow()).or(last_progress);
                samples.push(Sample {
                    sim_s: st.sim_time_s,
                    mission_s: p.map_or(-1.0, |p| p.t),
                    rss_kb: super::rss_kb().unwrap_or(0),
                    setpoints_accepted: st.vehicle.setpoints_accepted,
                    wall_s: wall0.elapsed().as_secs_f64(),
                    e: p.map_or(0.0, |p| p.e),
                    xi_hat: p.map_or([0.0; 8], |p| p.xi_hat),
                });
            }
            c = progress.changed(), if !(events.is_empty() && mission_start_sitl_s.is_some()) => {
                if c.is_err() {
                    break (&mut flight).await;
                }
                let Some(p) = *progress.borrow_and_update() else { continue };
                last_progress = Some(p);
                if p.t >= 0.0 && mission_start_sitl_s.is_none() {
                    mission_start_sitl_s = Some(handle.stats().sim_time_s);
                }
                if let Some(ev) = events.first().copied().filter(|e| p.t >= e.at_mission_s()) {
                    if !matches!(ev, Event::Reboot { .. }) {
                        events.remove(0);
                        tracing::info!(t = p.t, ?ev, "estimator fault");
                        accepted_at_event = Some(handle.stats().vehicle.setpoints_accepted);
                        match ev {
                            Event::EstimateJump { delta_m, .. } => handle.shift_estimate(delta_m).await,
                            Event::Gnss { lost, .. } => handle.set_gnss_lost(lost).await,
                            Event::Reboot { .. } => {}
                        }
                    }
                }
                if let Some(Event::Reboot { at_mission_s, down_s }) = events.first().copied() {
                    if p.t >= at_mission_s {
                        events.remove(0);
                        tracing::info!(t = p.t, "autopilot reboot");
                        let api = handle.api_local_addr();
                        retired_stats.push(handle.stats());
                        handle.shutdown().await;
                        // The flight goes on meanwhile: it must notice the silence.
                        let (r, slept) = {
                            let sleep = tokio::time::sleep(Duration::from_secs_f64(down_s));
                            tokio::pin!(sleep);
                            tokio::select! {
                                r = &mut flight => (Some(r), false),
                                _ = &mut sleep => (None, true),
                            }
                        };
                        let mut again = opts.clone();
                        again.api_bind = api;
                        handle = sitl::spawn(again).await?;
                        if let Some(r) = r {
                            break r;
                        }
                        debug_assert!(slept);
                    }
                }
            }
        }
    };
    let stats_end = handle.stats();
    let final_mode = handle.flight_mode();
    let armed_at_end = handle.armed();
    handle.shutdown().await;
    // A flight step that failed (a command unanswered under loss) is a
    // result too: the bridge wrote its summary before returning the error.
    let (ended, summary, stale_reactions) = match report {
        Ok(r) => (
            match &r.outcome {
                Outcome::Completed => "completed".to_string(),
                Outcome::Aborted(why) => format!("aborted: {why}"),
            },
            r.summary,
            r.stale_reactions_ms,
        ),
        Err(crate::bridge::RuntimeError::Backend(e)) => {
            let summary = crate::log::Summary::read(&out.join("summary.json"))
                .ok()
                .and_then(|s| s.runs.into_iter().next())
                .ok_or_else(|| BenchError::Setup(format!("{e} (and no summary.json)")))?;
            // The reactions are in the failsafe list only as text; none here.
            (format!("error: {e}"), summary, Vec::new())
        }
        Err(e) => return Err(e.into()),
    };
    let mut all_stats = retired_stats;
    all_stats.push(stats_end);
    let mut uplink = LinkFaultStats::default();
    let mut downlink = LinkFaultStats::default();
    let mut rejected = 0;
    let mut invalid = 0;
    for s in &all_stats {
        add(&mut uplink, s.uplink_faults);
        add(&mut downlink, s.downlink_faults);
        rejected += s.rejected_input();
        invalid += s.vehicle.setpoints_invalid;
    }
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
    let half = summary.duration_s / 2.0;
    let tail: Vec<f64> = rows.iter().filter(|r| r.t >= half).map(|r| r.e).collect();
    let rms_last_half = if tail.is_empty() {
        f64::NAN
    } else {
        (tail.iter().map(|e| e * e).sum::<f64>() / tail.len() as f64).sqrt()
    };
    let period = 1.0 / rate_hz;
    let missed_ticks = rows.windows(2).filter(|w| w[1].t - w[0].t > 1.9 * period).count() as u64;
    let non_finite_sent = count_non_finite_setpoints(&out.join("flight.tlog"));
    let s = &summary;
    Ok(FlightResult {
        name: spec.name.clone(),
        clock,
        ended,
        final_mode,
        armed_at_end,
        setpoints_sent: s.setpoints_sent,
        non_finite_setpoints: non_finite_sent,
        vehicle_refused_setpoints: invalid,
        xi_in_bounds: in_bounds,
        xi_on_bound_frac: if rows.is_empty() {
            0.0
        } else {
            on_bound as f64 / rows.len() as f64
        },
        xi_final: s.xi_final,
        stale_events: stale_reactions.len(),
        stale_reaction_ms_max: stale_reactions.iter().copied().reduce(f64::max),
        failsafes: s.failsafes.clone(),
        mission_time_s: s.duration_s,
        rows: rows.len() as u64,
        rms: s.rms,
        rms_last_half,
        states_received: s.states_received,
        latency_us: [s.loop_latency_us.p50, s.loop_latency_us.p99, s.loop_latency_us.max],
        uplink,
        downlink,
        vehicle_rejected_input: rejected,
        mission_start_sitl_s,
        sim_time_s: all_stats.iter().map(|s| s.sim_time_s).sum(),
        missed_ticks,
        sitl_late_ticks: all_stats.iter().map(|s| s.late_ticks).sum(),
        max_e: s.max,
        estimator_resets: s.estimator_resets,
        setpoints_after_event: accepted_at_event.map(|n| stats_end.vehicle.setpoints_accepted.saturating_sub(n)),
        samples,
        wall_s: 0.0,
    })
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
