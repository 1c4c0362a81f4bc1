//! The runtime's one clock: the bridge, its links and the SITL read time
//! here (the SITL through `tokio::time` directly), so that a tokio runtime
//! started with a paused clock (`quadapt bench faults`, the soak) runs every
//! side on the same simulated time. Outside such a runtime this is
//! `std::time::Instant::now()`.

use std::future::Future;
use std::time::{Duration, Instant};

/// Now, on the current runtime's clock (simulated when it is paused).
pub fn now() -> Instant {
    tokio::time::Instant::now().into_std()
}

/// Time since `earlier` on the same clock.
pub fn since(earlier: Instant) -> Duration {
    now().saturating_duration_since(earlier)
}

thread_local! {
    static SIMULATED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether this thread runs a paused (simulated-clock) runtime, as marked
/// by [`SimulatedScope`]. Links read it to keep every receive on the
/// runtime (a thread of their own would read the socket in wall time, out
/// of step with the simulated clock). Tokio tells no one whether a runtime
/// is paused, so the code that builds one says so.
pub fn simulated() -> bool {
    SIMULATED.with(|s| s.get())
}

/// Marks this thread as running a simulated clock until dropped.
pub struct SimulatedScope {
    was: bool,
}

impl SimulatedScope {
    pub fn enter() -> SimulatedScope {
        SimulatedScope {
            was: SIMULATED.with(|s| s.replace(true)),
        }
    }
}

impl Drop for SimulatedScope {
    fn drop(&mut self) {
        SIMULATED.with(|s| s.set(self.was));
    }
}

/// Which clock a run keeps.
///
/// The simulated clock is a current-thread tokio runtime started paused:
/// every side reads time through `tokio::time` (the bridge through this
/// module), and when every task is idle tokio moves the clock to the next
/// timer, so a flight runs as fast as the CPU allows and repeats exactly.
/// The sockets stay real.
///
/// One caveat of paused time with sockets: tokio polls the sockets once
/// (zero timeout) before it advances the clock, but a datagram that becomes
/// readable in that poll is handled at the advanced time, so a datagram in
/// flight while every task is idle is seen up to one timer period late. A
/// 1 kHz metronome task keeps that under 1 ms of simulated time (the link
/// fault layer's own delays are 10-150 ms). Loopback UDP is delivered inside
/// `sendto` on Linux, so the order of events, and with it the run, repeats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ClockKind {
    /// A paused current-thread runtime: time moves only when all tasks wait.
    Simulated,
    /// The machine's clock (a two-worker runtime, as `quadapt demo`).
    RealTime,
}

impl ClockKind {
    pub fn name(self) -> &'static str {
        match self {
            ClockKind::Simulated => "simulated",
            ClockKind::RealTime => "real-time",
        }
    }

    /// A runtime of this kind.
    pub fn runtime(self) -> std::io::Result<tokio::runtime::Runtime> {
        match self {
            ClockKind::Simulated => tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .start_paused(true)
                .build(),
            ClockKind::RealTime => tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build(),
        }
    }

    /// Runs `fut` to its end on a fresh runtime of this kind. On the
    /// simulated clock this thread is marked ([`SimulatedScope`], so links
    /// keep their receives on the runtime) and the metronome runs beside
    /// `fut` for as long as it does.
    pub fn block_on<F: Future>(self, fut: F) -> std::io::Result<F::Output> {
        let rt = self.runtime()?;
        if self == ClockKind::RealTime {
            return Ok(rt.block_on(fut));
        }
        let _scope = SimulatedScope::enter();
        Ok(rt.block_on(async {
            let metronome = tokio::spawn(async {
                let mut tick = tokio::time::interval(Duration::from_millis(1));
                loop {
                    tick.tick().await;
                }
            });
            let out = fut.await;
            metronome.abort();
            out
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_paused_runtime_moves_this_clock_and_only_it() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .start_paused(true)
            .build()
            .unwrap();
        let (simulated, wall) = rt.block_on(async {
            let (t0, w0) = (now(), Instant::now());
            tokio::time::sleep(Duration::from_secs(3600)).await;
            (since(t0), w0.elapsed())
        });
        assert!(simulated >= Duration::from_secs(3600), "{simulated:?}");
        assert!(wall < Duration::from_secs(60), "an hour of simulated time is not waited for");
        // Outside a runtime: the system clock.
        let t = now();
        std::thread::sleep(Duration::from_millis(5));
        assert!(since(t) >= Duration::from_millis(5));
    }

    #[test]
    fn block_on_marks_the_simulated_thread_and_only_while_it_runs() {
        let (marked, waited) = ClockKind::Simulated
            .block_on(async {
                let t0 = now();
                tokio::time::sleep(Duration::from_secs(600)).await;
                (simulated(), since(t0))
            })
            .unwrap();
        assert!(marked && waited >= Duration::from_secs(600));
        assert!(!simulated(), "the mark ends with the run");
        assert!(!ClockKind::RealTime.block_on(async { simulated() }).unwrap());
    }
}
