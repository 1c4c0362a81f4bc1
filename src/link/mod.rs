//! Links to the autopilot chosen by URL (UDP, TCP, serial).
