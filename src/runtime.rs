//! The bridge's control loop: fixed-rate tick, newest state, step, send, failsafes, logs.
