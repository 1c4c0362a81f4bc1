//! Measurements users can regenerate: the fault matrix and the soak
//! (`quadapt bench faults`, `quadapt bench soak`), speed and resources
//! (`quadapt bench`), and how many vehicles one machine serves
//! (`quadapt bench scale`). Each flies the real bridge against the real
//! SITL over loopback UDP ([`flight`]).

pub mod faults;
pub mod flight;
