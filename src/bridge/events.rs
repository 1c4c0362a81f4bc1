//! The flight's timeline: what happened and why, for the operator (printed),
//! for the record (`events.jsonl` in the run directory, one JSON object a
//! line) and for live displays ([`EventLog::subscribe`], a tokio broadcast).
//!
//! Emitting never blocks and never touches a file on the caller's thread:
//! a writer thread owns `events.jsonl`; a slow subscriber only lags.
//! The flight's timing telemetry is [`crate::log::timing`].

use super::RunDir;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::sync::broadcast;

/// What happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum EventKind {
    /// The vehicle is heard and its first state arrived.
    LinkUp {
        detail: String,
    },
    /// Setpoints stream (proof of life before the control mode).
    StreamStarted {
        rate_hz: f64,
    },
    /// The vehicle's HEARTBEAT shows the mode.
    ModeConfirmed {
        mode: String,
    },
    Armed {
        by: String,
    },
    TakeOff {
        height_m: f64,
    },
    /// A phase of the flight began: `climb`, `mission`, `mission_complete`.
    Phase {
        phase: String,
        detail: String,
    },
    /// A failsafe: its cause, what the bridge did, and how long that took
    /// from the cause (ms), when it is measurable.
    Failsafe {
        cause: String,
        reaction: String,
        #[serde(skip_serializing_if = "Option::is_none", default)]
        reaction_ms: Option<f64>,
    },
    /// The autopilot's position estimate stepped without the vehicle
    /// moving (an estimator reset, a GNSS jump): the reference, the
    /// geofence and the drift observer were shifted by `delta_m` (ENU, m).
    /// `t` is the mission time (s; negative before the mission).
    EstimatorReset {
        t: f64,
        delta_m: [f64; 3],
        /// `reset_counter` (the autopilot counted it) or `jump_gate`.
        source: String,
    },
    /// Telemetry is fresh again after a stale period.
    TelemetryBack {
        stale_ms: f64,
    },
    /// The pilot or a ground station took the vehicle.
    PilotTakeover {
        why: String,
    },
    /// A command the vehicle refused: the ACK's result in words and the
    /// STATUSTEXT it sent with it.
    Refused {
        command: String,
        result: String,
        meaning: String,
        statustext: Vec<String>,
    },
    /// Arming refused for now (the vehicle is not ready yet); the bridge
    /// asks again until `flight.arm_timeout_s`. One event per new reason.
    ArmWaiting {
        command: String,
        reason: String,
        waited_s: f64,
    },
    /// The stop mode (HOLD / LAND) confirmed.
    Stopping {
        mode: String,
    },
    Landed,
    Disarmed {
        by: String,
    },
    /// Live timing over the last window.
    Timing {
        setpoint_hz: f64,
        setpoint_jitter_ms: f64,
        state_age_ms_p50: f64,
        state_age_ms_max: f64,
        #[serde(skip_serializing_if = "Option::is_none", default)]
        rtt_ms: Option<f64>,
    },
    /// The flight ended.
    Ended {
        outcome: String,
    },
}

impl From<crate::log::timing::TimingWindow> for EventKind {
    fn from(w: crate::log::timing::TimingWindow) -> EventKind {
        EventKind::Timing {
            setpoint_hz: w.setpoint_hz,
            setpoint_jitter_ms: w.setpoint_jitter_ms,
            state_age_ms_p50: w.state_age_ms_p50,
            state_age_ms_max: w.state_age_ms_max,
            rtt_ms: w.rtt_ms,
        }
    }
}

impl EventKind {
    /// Whether a quiet console shows it: what went wrong or changed hands
    /// (failsafes, refusals, telemetry back, a pilot's takeover). The flight's
    /// steps are already status lines, and the live timing every 5 s is for
    /// `events.jsonl`, the web view and `--verbose`.
    pub fn on_console(&self) -> bool {
        matches!(
            self,
            EventKind::Failsafe { .. }
                | EventKind::TelemetryBack { .. }
                | EventKind::PilotTakeover { .. }
                | EventKind::Refused { .. }
                | EventKind::EstimatorReset { .. }
        )
    }

    /// One line for a human.
    pub fn describe(&self) -> String {
        match self {
            EventKind::LinkUp { detail } => format!("link up: {detail}"),
            EventKind::StreamStarted { rate_hz } => format!("setpoint stream started at {rate_hz:.0} Hz"),
            EventKind::ModeConfirmed { mode } => format!("mode {mode} confirmed by HEARTBEAT"),
            EventKind::Armed { by } => format!("armed ({by})"),
            EventKind::TakeOff { height_m } => format!("take-off to {height_m:.2} m"),
            EventKind::Phase { phase, detail } => format!("{phase}: {detail}"),
            EventKind::Failsafe {
                cause,
                reaction,
                reaction_ms,
            } => match reaction_ms {
                Some(ms) => format!("failsafe: {cause} -> {reaction} ({ms:.0} ms)"),
                None => format!("failsafe: {cause} -> {reaction}"),
            },
            EventKind::EstimatorReset { t, delta_m, source } => format!(
                "the position estimate stepped by ({:.2}, {:.2}, {:.2}) m at {t:.1} s ({source}): reference shifted, not flown",
                delta_m[0], delta_m[1], delta_m[2]
            ),
            EventKind::TelemetryBack { stale_ms } => format!("telemetry back after {stale_ms:.0} ms"),
            EventKind::PilotTakeover { why } => format!("pilot takeover: {why}"),
            EventKind::Refused {
                command,
                result,
                meaning,
                statustext,
            } => {
                let said = if statustext.is_empty() {
                    "no message from the vehicle".to_string()
                } else {
                    format!("the vehicle said \"{}\"", statustext.join("\"; \""))
                };
                format!("{command} refused: {result}, {meaning}; {said}")
            }
            EventKind::ArmWaiting { command, reason, waited_s } => {
                format!("{command} refused for now after {waited_s:.1} s: {reason}; asking again")
            }
            EventKind::Stopping { mode } => format!("mode {mode}"),
            EventKind::Landed => "landed".into(),
            EventKind::Disarmed { by } => format!("disarmed ({by})"),
            EventKind::Timing {
                setpoint_hz,
                setpoint_jitter_ms,
                state_age_ms_p50,
                state_age_ms_max,
                rtt_ms,
            } => format!(
                "timing: setpoints {setpoint_hz:.1} Hz (jitter {setpoint_jitter_ms:.1} ms), state age p50 {state_age_ms_p50:.1} ms max {state_age_ms_max:.1} ms{}",
                rtt_ms.map_or(String::new(), |r| format!(", link RTT {r:.1} ms"))
            ),
            EventKind::Ended { outcome } => format!("flight ended: {outcome}"),
        }
    }
}

/// One entry of the timeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Seconds since the bridge connected.
    pub t_s: f64,
    /// Wall clock (ms since the Unix epoch), to line up with other logs.
    pub unix_ms: u64,
    #[serde(flatten)]
    pub kind: EventKind,
}

type Say = Arc<dyn Fn(&str) + Send + Sync>;

struct Inner {
    t0: Instant,
    tx: broadcast::Sender<Event>,
    file: std::sync::mpsc::Sender<Option<Event>>,
    writer: Mutex<Option<std::thread::JoinHandle<std::io::Result<()>>>>,
    /// The printer, and whether it takes every event (`--verbose`) or
    /// only those the status lines do not already say.
    say: Mutex<Option<(Say, bool)>>,
    history: Mutex<Vec<Event>>,
}

/// The timeline of one flight: cheap to clone, shared by the sequencer,
/// the tick and any display.
#[derive(Clone)]
pub struct EventLog {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for EventLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EventLog").finish_non_exhaustive()
    }
}

/// Events a slow subscriber may fall behind by before it lags.
pub const SUBSCRIBER_BACKLOG: usize = 256;

impl EventLog {
    /// A timeline whose writer thread creates `events.jsonl` in `dir` with
    /// the first event.
    pub fn start(dir: Arc<RunDir>) -> std::io::Result<EventLog> {
        let (file, rx) = std::sync::mpsc::channel::<Option<Event>>();
        let writer = std::thread::Builder::new().name("events-log".into()).spawn(move || {
            let mut out: Option<std::io::BufWriter<std::fs::File>> = None;
            while let Ok(Some(ev)) = rx.recv() {
                if out.is_none() {
                    let path = dir.file("events.jsonl")?;
                    out = Some(std::io::BufWriter::new(std::fs::File::create(path)?));
                }
                let w = out.as_mut().expect("just opened");
                serde_json::to_writer(&mut *w, &ev).map_err(std::io::Error::other)?;
                w.write_all(b"\n")?;
                // Events are rare and each matters after a crash.
                w.flush()?;
            }
            Ok(())
        })?;
        let (tx, _) = broadcast::channel(SUBSCRIBER_BACKLOG);
        Ok(EventLog {
            inner: Arc::new(Inner {
                t0: crate::clock::now(),
                tx,
                file,
                writer: Mutex::new(Some(writer)),
                say: Mutex::new(None),
                history: Mutex::new(Vec::new()),
            }),
        })
    }

    /// Print events through `say` from now on: with `verbose` every one
    /// (timing included), else those a person needs beside the status lines
    /// ([`EventKind::on_console`]). `events.jsonl` and the web view get all.
    pub fn print_with(&self, say: Say, verbose: bool) {
        *self.inner.say.lock().unwrap_or_else(|p| p.into_inner()) = Some((say, verbose));
    }

    /// Every event from now on (a lagging receiver skips the oldest).
    pub fn subscribe(&self) -> broadcast::Receiver<Event> {
        self.inner.tx.subscribe()
    }

    /// The events so far.
    pub fn history(&self) -> Vec<Event> {
        self.inner.history.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    pub fn emit(&self, kind: EventKind) {
        let unix_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis() as u64)
            .unwrap_or(0);
        let ev = Event {
            t_s: crate::clock::since(self.inner.t0).as_secs_f64(),
            unix_ms,
            kind,
        };
        if let Some((say, verbose)) = self.inner.say.lock().unwrap_or_else(|p| p.into_inner()).as_ref() {
            if *verbose || ev.kind.on_console() {
                say(&ev.kind.describe());
            }
        } else {
            tracing::info!("{}", ev.kind.describe());
        }
        self.inner.history.lock().unwrap_or_else(|p| p.into_inner()).push(ev.clone());
        // No subscriber is not an error; a closed writer is reported at close.
        let _ = self.inner.tx.send(ev.clone());
        let _ = self.inner.file.send(Some(ev));
    }

    /// Flush and close `events.jsonl`; the first write error, if any.
    pub fn close(&self) -> std::io::Result<()> {
        let _ = self.inner.file.send(None);
        let handle = self.inner.writer.lock().unwrap_or_else(|p| p.into_inner()).take();
        match handle {
            Some(h) => h.join().map_err(|_| std::io::Error::other("events writer panicked"))?,
            None => Ok(()),
        }
    }
}

/// The timeline entry of a refused command, from the backend's words
/// (`CODE: meaning; the autopilot said "text"; "text"`).
pub fn refusal(command: &str, result: &str) -> EventKind {
    let (code, rest) = result.split_once(": ").unwrap_or((result, ""));
    let (meaning, said) = rest.split_once("; the autopilot said ").unwrap_or((rest, ""));
    let statustext = if said.is_empty() {
        Vec::new()
    } else {
        said.trim_matches('"').split("\"; \"").map(str::to_string).collect()
    };
    EventKind::Refused {
        command: command.to_string(),
        result: code.to_string(),
        meaning: meaning.to_string(),
        statustext,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_timing_window_is_the_timing_event() {
        let w = crate::log::timing::TimingWindow {
            setpoint_hz: 50.0,
            setpoint_jitter_ms: 1.5,
            state_age_ms_p50: 4.0,
            state_age_ms_max: 9.0,
            rtt_ms: None,
        };
        let json = serde_json::to_value(super::EventKind::from(w)).unwrap();
        assert_eq!(
            json,
            serde_json::json!({"event": "timing", "setpoint_hz": 50.0, "setpoint_jitter_ms": 1.5,
                "state_age_ms_p50": 4.0, "state_age_ms_max": 9.0})
        );
        let with_rtt = super::EventKind::from(crate::log::timing::TimingWindow { rtt_ms: Some(3.0), ..w });
        assert_eq!(serde_json::to_value(with_rtt).unwrap()["rtt_ms"], 3.0);
    }

    #[test]
    fn a_refusal_is_split_into_result_meaning_and_the_vehicles_words() {
        let e = refusal(
            "MAV_CMD_DO_SET_MODE",
            "TEMPORARILY_REJECTED: refused for now; the autopilot said \"no offboard signal\"; \"second\"",
        );
        assert_eq!(
            e,
            EventKind::Refused {
                command: "MAV_CMD_DO_SET_MODE".into(),
                result: "TEMPORARILY_REJECTED".into(),
                meaning: "refused for now".into(),
                statustext: vec!["no offboard signal".into(), "second".into()],
            }
        );
        assert!(matches!(refusal("X", "DENIED: denied"), EventKind::Refused { statustext, .. } if statustext.is_empty()));
        assert!(e.describe().contains("the vehicle said \"no offboard signal\""), "{}", e.describe());
    }

    use super::*;

    #[test]
    fn events_are_written_one_json_object_a_line_and_broadcast() {
        let dir = tempfile::tempdir().unwrap();
        let run = Arc::new(RunDir::new(dir.path(), false).unwrap());
        let log = EventLog::start(run).unwrap();
        let mut rx = log.subscribe();
        log.emit(EventKind::Failsafe {
            cause: "telemetry stale".into(),
            reaction: "zero velocity".into(),
            reaction_ms: Some(12.5),
        });
        log.emit(EventKind::Landed);
        log.close().unwrap();
        let got = rx.try_recv().unwrap();
        assert!(matches!(got.kind, EventKind::Failsafe { reaction_ms: Some(r), .. } if r == 12.5));
        let text = std::fs::read_to_string(dir.path().join("events.jsonl")).unwrap();
        let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["event"], "failsafe");
        assert_eq!(lines[0]["reaction_ms"], 12.5);
        assert_eq!(lines[1]["event"], "landed");
        let back: Event = serde_json::from_str(text.lines().next().unwrap()).unwrap();
        assert_eq!(back.kind, got.kind);
        assert_eq!(log.history().len(), 2);
    }
}
