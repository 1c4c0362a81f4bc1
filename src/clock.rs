//! The runtime's one clock: the bridge, its links and the SITL read time
//! here (the SITL through `tokio::time` directly), so that a tokio runtime
//! started with a paused clock (`quadapt bench faults`, the soak) runs every
//! side on the same simulated time. Outside such a runtime this is
//! `std::time::Instant::now()`.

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
}
