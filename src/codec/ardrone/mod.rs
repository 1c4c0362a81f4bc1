//! The Parrot AR.Drone 2.0 wire protocol (SDK 2.0), pure: AT commands
//! (UDP 5556, ASCII) and navdata (UDP 5554, little-endian binary), plus the
//! mapping of the paper's command `u` to `AT*PCMD`.
//!
//! Shared by the emulator (`sitl::ardrone`) and the client
//! (`backend::ardrone`); checked against node-ar-drone 0.3 by
//! `tests/suite/ardrone_interop.rs`.

pub mod at;
pub mod navdata;

pub use at::{
    encode_datagram, float_arg, paper_from_pcmd, parse_datagram, pcmd_from_paper, AtCommand, AtError, AtKind, Pcmd, AT_PORT, MAX_DATAGRAM,
    REF_CONSTANT_BITS, REF_EMERGENCY, REF_TAKEOFF,
};
pub use navdata::{
    ctrl_state, encode_navdata, parse_navdata, state_bits, DemoOption, Navdata, NavdataError, PaperDemo, RawOption, NAVDATA_HEADER,
    NAVDATA_PORT,
};
