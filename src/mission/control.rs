//! What may change a flight while it runs: the mission's own timeline
//! (segments that switch the controller case, hold or allow adaptation,
//! bound the speed) and a ground station (abort, adaptation on/off).
//! The tick consults [`TimelineCursor`] once per mission step.

use crate::core::control::{Controller, ControllerCase};
use crate::mission::segments::Timeline;
use std::sync::Arc;
use tokio::sync::watch;

/// A ground station's hold on a running flight.
#[derive(Debug, Clone)]
pub struct FlightControl {
    /// `true`: zero velocity, then hold.
    pub abort: watch::Receiver<bool>,
    /// `Some(on)`: adaptation switched by command (it holds until a later
    /// mission segment sets adaptation itself).
    pub adaptation: watch::Receiver<Option<bool>>,
}

/// The ground station's side of [`FlightControl`].
#[derive(Debug)]
pub struct FlightControlHandle {
    pub abort: watch::Sender<bool>,
    pub adaptation: watch::Sender<Option<bool>>,
}

impl FlightControl {
    pub fn new() -> (FlightControlHandle, FlightControl) {
        let (abort_tx, abort) = watch::channel(false);
        let (adapt_tx, adaptation) = watch::channel(None);
        (
            FlightControlHandle {
                abort: abort_tx,
                adaptation: adapt_tx,
            },
            FlightControl { abort, adaptation },
        )
    }
}

/// Where in the timeline the flight is, and what it has applied.
#[derive(Debug, Default)]
pub struct TimelineCursor {
    current: Option<usize>,
    command_seen: Option<bool>,
    max_speed_mps: Option<f64>,
}

/// Announcements for the operator (status lines, STATUSTEXT).
pub type Announce = Arc<dyn Fn(&str) + Send + Sync>;

impl TimelineCursor {
    /// Apply what is in force at mission time `t` to `controller`; returns
    /// the horizontal speed limit of the segment, if any.
    pub fn apply(
        &mut self,
        t: f64,
        timeline: Option<&Timeline>,
        base_case: ControllerCase,
        controller: &mut Controller,
        control: Option<&FlightControl>,
        announce: Option<&Announce>,
    ) -> Option<f64> {
        if let Some(tl) = timeline {
            if let Some((i, e)) = tl.at(t) {
                if self.current != Some(i) {
                    let first = self.current.is_none();
                    self.current = Some(i);
                    if let Some(case) = e.case {
                        if case != controller.config().case {
                            controller.set_case(case);
                        }
                    } else if first && controller.config().case != base_case {
                        controller.set_case(base_case);
                    }
                    if let Some(on) = e.adaptation {
                        controller.set_adaptation(on);
                    }
                    self.max_speed_mps = e.max_speed_mps;
                    if let Some(say) = announce {
                        let mut what = format!("segment {} {} at {:.1} s", e.kind, e.label, t);
                        if let Some(on) = e.adaptation {
                            what.push_str(if on { ", adaptation on" } else { ", adaptation off" });
                        }
                        if let Some(c) = e.case {
                            what.push_str(&format!(", case {}", c.name()));
                        }
                        say(&what);
                    }
                }
            }
        }
        if let Some(c) = control {
            let cmd = *c.adaptation.borrow();
            if cmd.is_some() && cmd != self.command_seen {
                self.command_seen = cmd;
                let on = cmd.unwrap_or(true);
                controller.set_adaptation(on);
                if on && controller.config().case != ControllerCase::Adaptive && controller.config().case.compensated() {
                    controller.set_case(ControllerCase::Adaptive);
                }
                if let Some(say) = announce {
                    say(&format!("adaptation {} by command at {:.1} s", if on { "on" } else { "off" }, t));
                }
            }
        }
        self.max_speed_mps
    }
}

/// Scale the horizontal part of `v` (x, y) down to `max` m/s; returns whether it changed.
pub fn limit_horizontal_speed(v: &mut [f64; 2], max: f64) -> bool {
    let s = v[0].hypot(v[1]);
    if s > max && s.is_finite() && max > 0.0 {
        v[0] *= max / s;
        v[1] *= max / s;
        true
    } else {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::control::ControllerConfig;

    #[test]
    fn the_timeline_switches_adaptation_and_a_command_overrides_it() {
        let text = "[[segment]]\nkind = \"figure8\"\nduration_s = 10.0\nadaptation = false\n\
                    [[segment]]\nkind = \"figure8\"\ncontinue = true\nduration_s = 10.0\nadaptation = true\nmax_speed_mps = 3.0\n";
        let m = crate::mission::Mission::parse(text, std::path::Path::new("m.toml")).unwrap();
        let tl = m.timeline.as_ref();
        let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::Adaptive));
        let (handle, control) = FlightControl::new();
        let mut cur = TimelineCursor::default();
        let said = Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
        let s2 = said.clone();
        let announce: Announce = Arc::new(move |s: &str| s2.lock().unwrap().push(s.to_string()));
        assert_eq!(
            cur.apply(1.0, tl, ControllerCase::Adaptive, &mut ctl, Some(&control), Some(&announce)),
            None
        );
        assert!(!ctl.adaptation_on());
        assert_eq!(
            cur.apply(10.5, tl, ControllerCase::Adaptive, &mut ctl, Some(&control), Some(&announce)),
            Some(3.0)
        );
        assert!(ctl.adaptation_on());
        handle.adaptation.send(Some(false)).unwrap();
        cur.apply(11.0, tl, ControllerCase::Adaptive, &mut ctl, Some(&control), Some(&announce));
        assert!(!ctl.adaptation_on(), "the command holds it");
        let said = said.lock().unwrap();
        assert_eq!(said.len(), 3, "{said:?}");
        assert!(said[1].contains("adaptation on") && said[2].contains("by command"), "{said:?}");
        let mut v = [3.0, 4.0];
        assert!(limit_horizontal_speed(&mut v, 1.0));
        assert!((v[0].hypot(v[1]) - 1.0).abs() < 1e-12);
    }
}
