//! The console a person reads: status lines, warnings and one live
//! progress line, all on stderr (stdout carries only tables and JSON).
//!
//! On a terminal the progress line is redrawn in place (carriage return,
//! clear line); every other line clears it first and draws it again below
//! itself, so no half-overwritten line is ever left on screen. Not on a
//! terminal (a log file, CI, a test) progress comes as occasional plain
//! lines and no control character is written.

use crate::mission::Progress as FlightState;
use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// Back to the start of the line and erase it (ANSI EL2).
pub const CLEAR_LINE: &str = "\r\x1b[2K";

/// The live line currently on the terminal, if any. One lock for every
/// write to stderr through this module, so lines from several threads
/// (the flight's status, a warning, the progress printer) never interleave.
static LIVE: Mutex<Option<String>> = Mutex::new(None);

fn live() -> std::sync::MutexGuard<'static, Option<String>> {
    LIVE.lock().unwrap_or_else(|p| p.into_inner())
}

/// Whether stderr is a terminal (asked once: it does not change).
pub fn stderr_is_terminal() -> bool {
    static TERMINAL: OnceLock<bool> = OnceLock::new();
    *TERMINAL.get_or_init(|| std::io::stderr().is_terminal())
}

/// Write `bytes` (whole lines) to stderr below the live line: clear it,
/// write, draw it again. A closed stderr only costs the display.
fn write_lines(bytes: &[u8]) {
    let shown = live();
    let mut err = std::io::stderr().lock();
    let _ = (|| -> std::io::Result<()> {
        if shown.is_some() {
            err.write_all(CLEAR_LINE.as_bytes())?;
        }
        err.write_all(bytes)?;
        if !bytes.ends_with(b"\n") {
            err.write_all(b"\n")?;
        }
        if let Some(l) = shown.as_ref() {
            err.write_all(l.as_bytes())?;
        }
        err.flush()
    })();
}

/// One line of its own on stderr (a status line, a warning).
pub fn line(text: &str) {
    write_lines(text.as_bytes());
}

/// Erase the live line, if one is shown, and forget it: what follows
/// (a table on stdout, the shell's prompt) starts on a clean line.
pub fn clear() {
    let mut shown = live();
    if shown.take().is_some() {
        let mut err = std::io::stderr().lock();
        let _ = err.write_all(CLEAR_LINE.as_bytes()).and_then(|_| err.flush());
    }
}

/// Draw `text` as the live line (terminal only).
fn draw(text: &str) {
    let mut shown = live();
    let mut err = std::io::stderr().lock();
    let _ = write!(err, "{CLEAR_LINE}{text}").and_then(|_| err.flush());
    *shown = Some(text.to_string());
}

/// `tracing`'s writer: each event (a warning) is a line through [`line`],
/// so it never lands in the middle of the live line.
#[derive(Default)]
pub struct ConsoleWriter {
    buf: Vec<u8>,
}

impl Write for ConsoleWriter {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(b);
        Ok(b.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for ConsoleWriter {
    fn drop(&mut self) {
        if !self.buf.is_empty() {
            write_lines(&self.buf);
        }
    }
}

/// When a progress display shows a new state.
#[derive(Debug, Clone, Copy)]
pub struct Pace {
    /// On a terminal: redraws at most this often.
    pub redraw: Duration,
    /// Not on a terminal: a plain line at least this long after the last.
    pub plain_every: Duration,
    /// Not on a terminal: also a plain line at each further tenth of the
    /// work done (counted work only), if `plain_min` has passed since the last.
    pub tenths: bool,
    pub plain_min: Duration,
}

/// A progress display: a live line on a terminal, occasional plain lines
/// otherwise ([`Pace`]).
pub struct ProgressLine {
    terminal: bool,
    pace: Pace,
    started: Instant,
    last_shown: Option<Instant>,
    last_tenth: u64,
}

impl ProgressLine {
    pub fn new(pace: Pace) -> ProgressLine {
        ProgressLine::with_terminal(stderr_is_terminal(), pace)
    }

    pub fn with_terminal(terminal: bool, pace: Pace) -> ProgressLine {
        ProgressLine {
            terminal,
            pace,
            started: Instant::now(),
            last_shown: None,
            last_tenth: 0,
        }
    }

    pub fn is_terminal(&self) -> bool {
        self.terminal
    }

    pub fn elapsed(&self) -> Duration {
        self.started.elapsed()
    }

    /// Whether a state `fraction` of the way (None: unknown) is shown now.
    fn due(&mut self, fraction: Option<f64>) -> bool {
        let since = self.last_shown.unwrap_or(self.started).elapsed();
        if self.terminal {
            return self.last_shown.is_none() || since >= self.pace.redraw;
        }
        let tenth = fraction.map_or(0, |f| (f.clamp(0.0, 1.0) * 10.0).floor() as u64);
        let new_tenth = self.pace.tenths && tenth > self.last_tenth && since >= self.pace.plain_min;
        if since >= self.pace.plain_every || new_tenth {
            self.last_tenth = self.last_tenth.max(tenth);
            return true;
        }
        false
    }

    /// Show `text` (made only when it is shown) if it is time to.
    pub fn update(&mut self, fraction: Option<f64>, text: impl FnOnce() -> String) {
        if !self.due(fraction) {
            return;
        }
        self.last_shown = Some(Instant::now());
        if self.terminal {
            draw(&text());
        } else {
            line(&text());
        }
    }

    /// The live line erased (terminal); what follows is a normal line.
    pub fn finish(&self) {
        if self.terminal {
            clear();
        }
    }
}

/// `12 s`, `3 min 05 s`, `1 h 02 min`: a duration for an ETA.
pub fn human(d: Duration) -> String {
    let s = d.as_secs();
    if s < 60 {
        format!("{s} s")
    } else if s < 3600 {
        format!("{} min {:02} s", s / 60, s % 60)
    } else {
        format!("{} h {:02} min", s / 3600, s / 60 % 60)
    }
}

/// Progress of a count of runs (sim, sweep) with the time left, safe to
/// call from every worker.
pub struct RunCounter {
    total: u64,
    what: &'static str,
    line: Mutex<ProgressLine>,
}

/// Runs counted by [`RunCounter`]: redraw at 10 Hz on a terminal; plain
/// lines every 10 % or 5 s, none in the first 2 s (a short run says only
/// its closing line).
pub const RUN_PACE: Pace = Pace {
    redraw: Duration::from_millis(100),
    plain_every: Duration::from_secs(5),
    tenths: true,
    plain_min: Duration::from_secs(2),
};

impl RunCounter {
    pub fn new(total: u64, what: &'static str) -> RunCounter {
        RunCounter::with_line(total, what, ProgressLine::new(RUN_PACE))
    }

    pub fn with_line(total: u64, what: &'static str, line: ProgressLine) -> RunCounter {
        RunCounter {
            total,
            what,
            line: Mutex::new(line),
        }
    }

    /// `done` of the runs have finished.
    pub fn done(&self, done: u64) {
        let mut line = self.line.lock().unwrap_or_else(|p| p.into_inner());
        let fraction = done as f64 / self.total.max(1) as f64;
        let elapsed = line.elapsed();
        let (total, what) = (self.total, self.what);
        line.update(Some(fraction), || counter_text(done, total, what, elapsed));
    }

    /// The live line erased; the time since the start.
    pub fn finish(&self) -> Duration {
        let line = self.line.lock().unwrap_or_else(|p| p.into_inner());
        line.finish();
        line.elapsed()
    }
}

/// `  120/1000 runs (12 %), 4 s, about 29 s left`.
pub fn counter_text(done: u64, total: u64, what: &str, elapsed: Duration) -> String {
    let pct = 100 * done / total.max(1);
    let left = if done == 0 {
        String::new()
    } else {
        let rest = elapsed.as_secs_f64() * (total.saturating_sub(done)) as f64 / done as f64;
        format!(", about {} left", human(Duration::from_secs_f64(rest.round())))
    };
    format!("  {done}/{total} {what} ({pct} %), {}{left}", human(elapsed))
}

/// The flight's live line: mission time, tracking error, the estimate.
pub fn flight_text(p: &FlightState) -> String {
    if p.t < 0.0 {
        return format!("climbing to the start pose   |e| = {:.3} m", p.e);
    }
    let xi: Vec<String> = p.xi_hat.iter().map(|x| format!("{x:.3}")).collect();
    format!(
        "t = {:5.1} / {:.0} s   |e| = {:.3} m   xi_hat = [{}]",
        p.t,
        p.duration_s,
        p.e,
        xi.join(", ")
    )
}

/// A flight's progress: live on a terminal, a plain line every 10 s
/// otherwise. It runs on a thread of its own, so a terminal that blocks
/// its writes never holds back the control loop's thread.
pub struct FlightProgress {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Flights: 10 Hz on a terminal, every 10 s otherwise.
pub const FLIGHT_PACE: Pace = Pace {
    redraw: Duration::from_millis(100),
    plain_every: Duration::from_secs(10),
    tenths: false,
    plain_min: Duration::from_secs(10),
};

impl FlightProgress {
    pub fn start(progress: tokio::sync::watch::Receiver<Option<FlightState>>) -> FlightProgress {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("progress".into())
            .spawn(move || {
                let mut progress = progress;
                let mut line = ProgressLine::new(FLIGHT_PACE);
                while !flag.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(100));
                    // The bridge gone: the flight is over.
                    if progress.has_changed().is_err() {
                        break;
                    }
                    let Some(p) = *progress.borrow_and_update() else { continue };
                    line.update(None, || flight_text(&p));
                }
                line.finish();
            })
            // No thread for the display: the flight flies without it.
            .ok();
        FlightProgress { stop, thread }
    }

    /// Stop the display and erase its live line.
    pub fn stop(mut self) {
        self.stop_now();
    }

    fn stop_now(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FlightProgress {
    fn drop(&mut self) {
        self.stop_now();
    }
}

/// Fly with a progress line ([`FlightProgress`]: live on
/// a terminal, a plain line every 10 s otherwise).
pub(super) async fn fly_with_progress(
    bridge: crate::bridge::Bridge,
    mission: crate::mission::Mission,
    xi_true: Option<[f64; 8]>,
    say: crate::bridge::SayFn,
    verbose: bool,
) -> Result<crate::bridge::FlightReport, crate::bridge::RuntimeError> {
    let progress = FlightProgress::start(bridge.progress());
    let report = bridge
        .fly(
            mission,
            crate::bridge::FlightOptions {
                control: None,
                xi_true,
                handle_signals: true,
                say: Some(say),
                verbose_events: verbose,
            },
        )
        .await;
    progress.stop();
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_time_left_is_the_pace_so_far() {
        assert_eq!(
            counter_text(250, 1000, "runs", Duration::from_secs(10)),
            "  250/1000 runs (25 %), 10 s, about 30 s left"
        );
        assert_eq!(counter_text(0, 10, "runs", Duration::ZERO), "  0/10 runs (0 %), 0 s");
        assert_eq!(human(Duration::from_secs(185)), "3 min 05 s");
        assert_eq!(human(Duration::from_secs(3720)), "1 h 02 min");
    }

    #[test]
    fn plain_lines_come_at_tenths_and_at_the_period_not_at_every_update() {
        let pace = Pace {
            redraw: Duration::ZERO,
            plain_every: Duration::from_secs(3600),
            tenths: true,
            plain_min: Duration::ZERO,
        };
        let mut p = ProgressLine::with_terminal(false, pace);
        let shown: Vec<u64> = (1..=100).filter(|k| p.due(Some(*k as f64 / 100.0))).collect();
        assert_eq!(shown, vec![10, 20, 30, 40, 50, 60, 70, 80, 90, 100]);
        // Not before `plain_min`, whatever the fraction.
        let mut p = ProgressLine::with_terminal(false, RUN_PACE);
        assert!(!p.due(Some(0.5)));
        // A terminal redraws at its own pace.
        let mut t = ProgressLine::with_terminal(true, RUN_PACE);
        assert!(t.due(Some(0.0)));
        t.last_shown = Some(Instant::now());
        assert!(!t.due(Some(0.9)));
    }
}
