//! The flight a ground station started, as the ground side sees it: its
//! name, who started it (to answer at the end), its controls, and the last
//! xi_hat (for the save command).

use crate::mission::control::FlightControlHandle;
use std::sync::Mutex;

struct Flying {
    name: String,
    handle: Option<FlightControlHandle>,
    starter: (u8, u8),
}

#[derive(Default)]
struct State {
    flying: Option<Flying>,
    last_xi: Option<[f64; 8]>,
}

/// What a controlled flight may be told, and whether it listened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Delivery {
    Sent,
    /// Asked for, not running yet: its controls are not connected.
    Starting,
    NotFlying,
}

/// The flight of the moment, shared by the commands and the telemetry.
#[derive(Default)]
pub(super) struct FlightSlot(Mutex<State>);

impl FlightSlot {
    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The name of the mission flying (or asked for), if any.
    pub(super) fn flying(&self) -> Option<String> {
        self.state().flying.as_ref().map(|f| f.name.clone())
    }

    pub(super) fn is_flying(&self) -> bool {
        self.state().flying.is_some()
    }

    /// A start was accepted: refuse a second one from now on. Its controls
    /// join when it runs ([`FlightSlot::started`]).
    pub(super) fn requested(&self, name: &str, starter: (u8, u8)) {
        self.state().flying = Some(Flying {
            name: name.to_string(),
            handle: None,
            starter,
        });
    }

    /// A flight of `name` runs, with its controls.
    pub(super) fn started(&self, name: &str, starter: (u8, u8), handle: FlightControlHandle) {
        self.state().flying = Some(Flying {
            name: name.to_string(),
            handle: Some(handle),
            starter,
        });
    }

    /// The flight ended: who started it (to answer), keeping its xi_hat.
    pub(super) fn ended(&self, xi: Option<[f64; 8]>) -> Option<(u8, u8)> {
        let mut s = self.state();
        if xi.is_some() {
            s.last_xi = xi;
        }
        s.flying.take().map(|f| f.starter)
    }

    pub(super) fn set_last_xi(&self, xi: [f64; 8]) {
        self.state().last_xi = Some(xi);
    }

    pub(super) fn last_xi(&self) -> Option<[f64; 8]> {
        self.state().last_xi
    }

    /// Tell the flight to abort.
    pub(super) fn abort(&self) -> Delivery {
        self.deliver(|h| h.abort.send(true).is_ok())
    }

    /// Switch the flight's adaptation.
    pub(super) fn adaptation(&self, on: bool) -> Delivery {
        self.deliver(|h| h.adaptation.send(Some(on)).is_ok())
    }

    fn deliver(&self, send: impl FnOnce(&FlightControlHandle) -> bool) -> Delivery {
        match &self.state().flying {
            None => Delivery::NotFlying,
            Some(Flying { handle: Some(h), .. }) if send(h) => Delivery::Sent,
            Some(_) => Delivery::Starting,
        }
    }
}
