//! Wire codecs: bytes <-> typed messages, no I/O.

pub mod mavlink;
