//! Vehicle backends: one async trait, one implementation per autopilot.
