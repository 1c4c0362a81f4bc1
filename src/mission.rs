//! Mission files: the trajectory a flight follows.
