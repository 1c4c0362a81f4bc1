//! What the bridge tells a live display of its flight (the web view): the
//! logged rows, the phase, the status lines, the end. The bridge knows no
//! display: a display implements [`FlightDisplay`] (`web::FeedDisplay` is
//! the web view's) and is attached with [`super::Bridge::show_on`], so the
//! bridge stays below the modules that show it.

use crate::log::LogRow;
use std::sync::{Arc, OnceLock};
use std::time::Instant;

/// A display of one flight. Every call comes from the bridge's own threads
/// and must return at once: a display never slows the flight.
pub trait FlightDisplay: Send + Sync {
    /// A logged control step, offered by the logging thread as it writes the
    /// row (never by the control tick); the display keeps what it shows.
    fn offer_row(&self, row: &LogRow);
    /// The logging thread's poll (every 20 ms): publish what is due.
    fn poll(&self, now: Instant);
    /// The flight's phase (`climb`, `mission`, ..., `completed`, `aborted: WHY`).
    fn set_phase(&self, phase: &str);
    /// A status line, as printed to the operator.
    fn status(&self, line: &str);
    /// The flight is over: nothing more comes.
    fn close(&self);
}

/// Where a display attaches, before or during a flight. Until one does,
/// every call is dropped (a flight nobody watches keeps no history for a
/// display). Clones share the slot; a display attaches once per flight.
#[derive(Clone, Default)]
pub struct DisplaySlot(Arc<OnceLock<Arc<dyn FlightDisplay>>>);

impl DisplaySlot {
    /// Attach `display`; `false` (and `display` is not attached) when one
    /// already is.
    pub fn attach(&self, display: Arc<dyn FlightDisplay>) -> bool {
        self.0.set(display).is_ok()
    }

    fn with(&self, f: impl FnOnce(&dyn FlightDisplay)) {
        if let Some(d) = self.0.get() {
            f(d.as_ref());
        }
    }
}

impl FlightDisplay for DisplaySlot {
    fn offer_row(&self, row: &LogRow) {
        self.with(|d| d.offer_row(row));
    }
    fn poll(&self, now: Instant) {
        self.with(|d| d.poll(now));
    }
    fn set_phase(&self, phase: &str) {
        self.with(|d| d.set_phase(phase));
    }
    fn status(&self, line: &str) {
        self.with(|d| d.status(line));
    }
    fn close(&self) {
        self.with(|d| d.close());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[derive(Default)]
    struct Record(Mutex<Vec<String>>);

    impl FlightDisplay for Record {
        fn offer_row(&self, row: &LogRow) {
            self.0.lock().unwrap().push(format!("row {}", row.t));
        }
        fn poll(&self, _now: Instant) {}
        fn set_phase(&self, phase: &str) {
            self.0.lock().unwrap().push(format!("phase {phase}"));
        }
        fn status(&self, line: &str) {
            self.0.lock().unwrap().push(format!("status {line}"));
        }
        fn close(&self) {
            self.0.lock().unwrap().push("close".into());
        }
    }

    #[test]
    fn a_slot_forwards_only_after_a_display_attaches_and_takes_one() {
        let slot = DisplaySlot::default();
        slot.set_phase("climb");
        let shown = Arc::new(Record::default());
        assert!(slot.attach(shown.clone()));
        assert!(!slot.attach(Arc::new(Record::default())), "one display per flight");
        // A clone (the logging thread's) reaches the same display.
        slot.clone().status("taking off");
        slot.set_phase("mission");
        slot.close();
        assert_eq!(*shown.0.lock().unwrap(), ["status taking off", "phase mission", "close"]);
    }
}
