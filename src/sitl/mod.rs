//! SITL vehicles: the plant behind the autopilots' wire protocols.
