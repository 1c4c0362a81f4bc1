//! Wire codecs: bytes <-> typed messages, no I/O.

pub mod ardrone;
pub mod mavlink;
pub mod px4_events;
pub mod targets;
pub mod truth;
pub mod words;
