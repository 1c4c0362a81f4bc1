//! The live feed of a flight for displays: a small sample published at
//! [`PUBLISH_HZ`] by the logging thread (never by the control tick), the
//! flight phase, and the event timeline.
//!
//! The feed keeps the samples of the last [`HISTORY_CAP`] publications, so a
//! page opened mid-flight draws the path flown so far; readers are woken
//! through a `watch` of a generation counter and take what is new under a
//! short lock. Publishing never waits on a reader.

use crate::bridge::display::FlightDisplay;
use crate::log::LogRow;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// Publications per second.
pub const PUBLISH_HZ: f64 = 10.0;
/// Samples kept for a page that opens late: 2 h at 10 Hz (the longest
/// mission is 1 h); past it the oldest go.
pub const HISTORY_CAP: usize = 72_000;
/// Events kept (status lines, phase changes).
pub const EVENTS_CAP: usize = 2_000;

/// One snapshot of the flight. A field a source does not know is `None`
/// (the SITL's truth has no reference, error or estimate).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LiveSample {
    /// Mission time (s), or the vehicle's simulated time for the SITL's truth.
    pub t: f64,
    /// x, y, z (m), psi (rad) in the paper frame.
    pub pose: [f64; 4],
    pub reference: Option<[f64; 4]>,
    /// |e| (m).
    pub e: Option<f64>,
    pub xi_hat: Option<[f64; 8]>,
    /// The plant's true xi at this instant, when the source knows it.
    pub xi_true: Option<[f64; 8]>,
    /// The simulator's ground truth beside an estimated pose (`log::truth`),
    /// and |e| against it; absent without one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth: Option<[f64; 4]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub e_true: Option<f64>,
}

impl LiveSample {
    /// The sample of one logged control step.
    pub fn from_row(r: &LogRow) -> LiveSample {
        LiveSample {
            t: r.t,
            pose: r.pose.into(),
            reference: Some(r.reference.into()),
            e: Some(r.e),
            xi_hat: Some(r.xi.into()),
            xi_true: None,
            truth: r.truth.map(|t| t.pose.into()),
            e_true: r.truth.map(|t| t.e),
        }
    }
}

/// One entry of the event timeline.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveEvent {
    /// Seconds since the feed started (wall clock).
    pub t_s: f64,
    /// `phase`, `status`, or whatever a producer names (an events log can
    /// push its own kinds here).
    pub kind: String,
    pub text: String,
}

#[derive(Debug, Default)]
struct FeedState {
    phase: String,
    /// Absolute index of `samples[0]`.
    base: u64,
    samples: Vec<LiveSample>,
    events: Vec<LiveEvent>,
    events_base: u64,
    closed: bool,
}

struct Inner {
    /// A dormant feed records nothing (a flight nobody watches keeps no history).
    awake: AtomicBool,
    started: Instant,
    state: Mutex<FeedState>,
    generation: watch::Sender<u64>,
}

/// A cheap handle on the feed; clones share it.
#[derive(Clone)]
pub struct LiveFeed {
    inner: Arc<Inner>,
}

/// What a reader has not seen yet (see [`LiveFeed::read_since`]).
#[derive(Debug, Clone, Serialize)]
pub struct LiveDelta {
    pub phase: String,
    /// Absolute index of the first of `samples`.
    pub from: u64,
    pub samples: Vec<LiveSample>,
    /// Absolute index of the first of `events`.
    pub events_from: u64,
    pub events: Vec<LiveEvent>,
    /// The source has finished: nothing more will come.
    pub closed: bool,
    #[serde(skip)]
    pub next_sample: u64,
    #[serde(skip)]
    pub next_event: u64,
}

impl Default for LiveFeed {
    fn default() -> Self {
        LiveFeed::new()
    }
}

impl LiveFeed {
    /// A feed that records from now on.
    pub fn new() -> LiveFeed {
        let feed = LiveFeed::dormant();
        feed.wake();
        feed
    }

    /// A feed that records nothing until [`LiveFeed::wake`].
    pub fn dormant() -> LiveFeed {
        let (generation, _) = watch::channel(0);
        LiveFeed {
            inner: Arc::new(Inner {
                awake: AtomicBool::new(false),
                started: Instant::now(),
                state: Mutex::new(FeedState {
                    phase: "starting".into(),
                    ..FeedState::default()
                }),
                generation,
            }),
        }
    }

    /// Start recording (a display attached).
    pub fn wake(&self) {
        self.inner.awake.store(true, Ordering::Relaxed);
    }

    fn awake(&self) -> bool {
        self.inner.awake.load(Ordering::Relaxed)
    }

    fn state(&self) -> MutexGuard<'_, FeedState> {
        // A panicked writer leaves whole values behind: the data stays usable.
        self.inner.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn bump(&self) {
        self.inner.generation.send_modify(|g| *g += 1);
    }

    /// Add one sample (the publisher's side; see [`RowPublisher`]).
    pub fn publish(&self, s: LiveSample) {
        if !self.awake() {
            return;
        }
        {
            let mut st = self.state();
            if st.samples.len() >= HISTORY_CAP {
                let drop = HISTORY_CAP / 10;
                st.samples.drain(..drop);
                st.base += drop as u64;
            }
            st.samples.push(s);
        }
        self.bump();
    }

    /// The flight phase shown on the page; a change is also an event.
    pub fn set_phase(&self, phase: &str) {
        if !self.awake() {
            return;
        }
        let changed = {
            let mut st = self.state();
            let changed = st.phase != phase;
            st.phase = phase.to_string();
            changed
        };
        if changed {
            self.push_event("phase", phase);
        }
    }

    /// Add an entry to the event timeline.
    pub fn push_event(&self, kind: &str, text: &str) {
        if !self.awake() {
            return;
        }
        let t_s = self.inner.started.elapsed().as_secs_f64();
        {
            let mut st = self.state();
            if st.events.len() >= EVENTS_CAP {
                st.events.remove(0);
                st.events_base += 1;
            }
            st.events.push(LiveEvent {
                t_s,
                kind: kind.to_string(),
                text: text.to_string(),
            });
        }
        self.bump();
    }

    /// The source is done; readers see `closed` and stop waiting.
    pub fn close(&self) {
        self.state().closed = true;
        self.bump();
    }

    /// A receiver woken at every change.
    pub fn subscribe(&self) -> watch::Receiver<u64> {
        self.inner.generation.subscribe()
    }

    /// Everything after the reader's `next_sample` and `next_event`
    /// (absolute indices; 0, 0 for all that is kept).
    pub fn read_since(&self, next_sample: u64, next_event: u64) -> LiveDelta {
        let st = self.state();
        let from = next_sample.max(st.base);
        let skip = (from - st.base) as usize;
        let samples: Vec<LiveSample> = st.samples.get(skip..).unwrap_or(&[]).to_vec();
        let ev_from = next_event.max(st.events_base);
        let ev_skip = (ev_from - st.events_base) as usize;
        let events: Vec<LiveEvent> = st.events.get(ev_skip..).unwrap_or(&[]).to_vec();
        LiveDelta {
            phase: st.phase.clone(),
            from,
            next_sample: from + samples.len() as u64,
            next_event: ev_from + events.len() as u64,
            events_from: ev_from,
            samples,
            events,
            closed: st.closed,
        }
    }
}

/// The logging thread's side: offered every logged row, publishes the
/// newest at most [`PUBLISH_HZ`] times a second.
pub struct RowPublisher {
    feed: LiveFeed,
    newest: Option<LiveSample>,
    last: Option<Instant>,
    period: Duration,
}

impl RowPublisher {
    pub fn new(feed: LiveFeed) -> RowPublisher {
        RowPublisher {
            feed,
            newest: None,
            last: None,
            period: Duration::from_secs_f64(1.0 / PUBLISH_HZ),
        }
    }

    pub fn offer(&mut self, r: &LogRow) {
        self.newest = Some(LiveSample::from_row(r));
    }

    /// Publish the newest row if a period has passed since the last publication.
    pub fn poll(&mut self, now: Instant) {
        if self.newest.is_none() || self.last.is_some_and(|l| now.saturating_duration_since(l) < self.period) {
            return;
        }
        self.last = Some(now);
        if let Some(s) = self.newest.take() {
            self.feed.publish(s);
        }
    }
}

/// A live feed as the display of a bridge's flight
/// ([`crate::bridge::Bridge::show_on`]): rows reach the feed through a
/// [`RowPublisher`], status lines become `status` events.
pub struct FeedDisplay {
    feed: LiveFeed,
    // Only the bridge's logging thread offers and polls: never contended.
    rows: Mutex<RowPublisher>,
}

impl FeedDisplay {
    pub fn new(feed: LiveFeed) -> FeedDisplay {
        FeedDisplay {
            rows: Mutex::new(RowPublisher::new(feed.clone())),
            feed,
        }
    }

    fn rows(&self) -> MutexGuard<'_, RowPublisher> {
        // A panicked holder leaves a whole publisher behind.
        self.rows.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl FlightDisplay for FeedDisplay {
    fn offer_row(&self, row: &LogRow) {
        self.rows().offer(row);
    }
    fn poll(&self, now: Instant) {
        self.rows().poll(now);
    }
    fn set_phase(&self, phase: &str) {
        self.feed.set_phase(phase);
    }
    fn status(&self, line: &str) {
        self.feed.push_event("status", line);
    }
    fn close(&self) {
        self.feed.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::frames::Vec4;

    fn row(t: f64) -> LogRow {
        LogRow {
            t,
            pose: Vec4::new(t, 0.0, 1.0, 0.0),
            reference: Vec4::new(t, 0.1, 1.0, 0.0),
            vel_body: Vec4::zeros(),
            u: Vec4::zeros(),
            xi: crate::core::model::Xi::zeros(),
            e: 0.1,
            truth: None,
        }
    }

    #[test]
    fn publisher_keeps_to_the_rate_and_sends_the_newest_row() {
        let feed = LiveFeed::new();
        let mut p = RowPublisher::new(feed.clone());
        let t0 = Instant::now();
        // 30 Hz rows for 1 s, polled every 20 ms as the logging thread does.
        for k in 0..50u32 {
            let now = t0 + Duration::from_millis(20 * u64::from(k));
            if k % 2 == 0 {
                p.offer(&row(f64::from(k) * 0.02));
            }
            p.poll(now);
        }
        let d = feed.read_since(0, 0);
        assert_eq!(d.samples.len(), 10, "one publication per 100 ms");
        // Each is the newest offered before its poll: the poll at 100 ms
        // publishes the row of 80 ms (rows come every 40 ms here).
        assert_eq!(d.samples[0].t, 0.0);
        assert!((d.samples[1].t - 0.08).abs() < 1e-9, "{:?}", d.samples[1]);
        assert_eq!(d.next_sample, 10);
        assert!(feed.read_since(10, d.next_event).samples.is_empty());
    }

    #[test]
    fn readers_get_only_what_is_new_and_history_is_bounded() {
        let feed = LiveFeed::new();
        let mut rx = feed.subscribe();
        feed.set_phase("mission");
        feed.set_phase("mission");
        assert!(rx.has_changed().unwrap());
        rx.borrow_and_update();
        for k in 0..(HISTORY_CAP + 5) {
            feed.publish(LiveSample::from_row(&row(k as f64)));
        }
        let d = feed.read_since(0, 0);
        assert!(d.samples.len() <= HISTORY_CAP);
        assert_eq!(d.from + d.samples.len() as u64, (HISTORY_CAP + 5) as u64);
        assert_eq!(d.samples.last().unwrap().t, (HISTORY_CAP + 4) as f64);
        assert_eq!(d.events.len(), 1, "an unchanged phase is not a new event");
        assert_eq!(d.phase, "mission");
        let again = feed.read_since(d.next_sample, d.next_event);
        assert!(again.samples.is_empty() && again.events.is_empty());
        feed.close();
        assert!(feed.read_since(d.next_sample, d.next_event).closed);
    }

    #[test]
    fn a_feed_display_publishes_rows_at_the_rate_and_status_lines_as_events() {
        let feed = LiveFeed::new();
        let display = FeedDisplay::new(feed.clone());
        let t0 = Instant::now();
        display.offer_row(&row(0.0));
        display.poll(t0);
        display.offer_row(&row(0.02));
        // Within the period: held back, and replaced by a newer row.
        display.poll(t0 + Duration::from_millis(20));
        display.offer_row(&row(0.04));
        // A period (100 ms) after the first publication.
        display.poll(t0 + Duration::from_millis(120));
        display.status("taking off");
        display.set_phase("mission");
        display.close();
        let d = feed.read_since(0, 0);
        assert_eq!(d.samples.iter().map(|s| s.t).collect::<Vec<_>>(), [0.0, 0.04]);
        let events: Vec<(&str, &str)> = d.events.iter().map(|e| (e.kind.as_str(), e.text.as_str())).collect();
        assert_eq!(events, [("status", "taking off"), ("phase", "mission")]);
        assert!(d.closed);
    }

    #[test]
    fn a_dormant_feed_keeps_nothing_until_woken() {
        let feed = LiveFeed::dormant();
        feed.publish(LiveSample::from_row(&row(1.0)));
        feed.push_event("status", "x");
        assert!(feed.read_since(0, 0).samples.is_empty() && feed.read_since(0, 0).events.is_empty());
        feed.wake();
        feed.publish(LiveSample::from_row(&row(2.0)));
        assert_eq!(feed.read_since(0, 0).samples.len(), 1);
    }

    #[test]
    fn non_finite_values_serialize_as_null() {
        let mut r = row(1.0);
        r.e = f64::NAN;
        let json = serde_json::to_string(&LiveSample::from_row(&r)).unwrap();
        assert!(json.contains("\"e\":null"), "{json}");
    }
}

#[cfg(test)]
mod truth_tests {
    use super::*;
    use crate::core::frames::Vec4;

    #[test]
    fn a_row_with_the_simulators_truth_carries_it_to_the_page() {
        let mut r = LogRow {
            t: 1.0,
            pose: Vec4::new(1.0, 2.0, 3.0, 0.0),
            reference: Vec4::zeros(),
            vel_body: Vec4::zeros(),
            u: Vec4::zeros(),
            xi: crate::core::model::Xi::zeros(),
            e: 0.1,
            truth: None,
        };
        let without = serde_json::to_string(&LiveSample::from_row(&r)).unwrap();
        assert!(!without.contains("truth"), "{without}");
        r.truth = Some(crate::log::truth::TruthRow {
            pose: Vec4::new(1.5, 2.0, 3.0, 0.0),
            e: 0.25,
        });
        let with = serde_json::to_string(&LiveSample::from_row(&r)).unwrap();
        assert!(
            with.contains(r#""truth":[1.5,2.0,3.0,0.0]"#) && with.contains(r#""e_true":0.25"#),
            "{with}"
        );
    }
}
