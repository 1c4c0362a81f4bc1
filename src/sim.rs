//! Offline closed loop: plant + controller + reference, no sockets, no clock.
