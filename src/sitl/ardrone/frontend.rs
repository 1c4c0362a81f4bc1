//! The AR.Drone wire front-end over [`Drone`]: AT datagrams in, navdata
//! out. Pure (no socket, no clock): the server hands it bytes and reads
//! back packets.
//!
//! Rules kept from the firmware:
//! - sequence numbers strictly increase; a lower or equal one is dropped;
//!   1 always resets the counter (a new client); the first one is taken
//!   whatever it is (node-ar-drone starts at 0);
//! - `AT*REF` is read by its bits 8 and 9 alone, so `AT*REF=seq,512`
//!   without the constant bits takes off as well;
//! - `AT*CONFIG` sets state bit 6 (ack) until `AT*CTRL=seq,5,0`;
//! - multiconfig: once `custom:session_id` is set (to other than
//!   "00000000"), an `AT*CONFIG` counts only right after an
//!   `AT*CONFIG_IDS` naming the active session, profile and application;
//!   setting an id needs the `AT*CONFIG_IDS` just before it to carry the new
//!   value;
//! - `AT*PCMD_MAG` counts as `AT*PCMD` (the model has no magnetometer, so
//!   its heading arguments are read and not used); `AT*CTRL` modes other
//!   than 5 (the configuration file on TCP 5559) are accepted and ignored;
//! - navdata: bootstrap (bit 11, no option) until `general:navdata_demo` is
//!   configured; then the demo option alone (bit 10) or, with FALSE, the
//!   full set this emulator has: demo and time.

use super::drone::{Drone, Phase};
use crate::codec::ardrone::at::{CTRL_ACK_CONTROL_MODE, REF_EMERGENCY, REF_TAKEOFF};
use crate::codec::ardrone::{
    ctrl_state, encode_navdata, paper_from_pcmd, parse_datagram, state_bits, AtCommand, AtKind, DemoOption, Navdata, PaperDemo, RawOption,
};
use std::collections::BTreeMap;

/// The id every multiconfig slot holds until set.
pub const DEFAULT_ID: &str = "00000000";

/// What the front-end did with its input, for `--json` and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FrontEndStats {
    pub at_datagrams: u64,
    pub commands: u64,
    /// Parse errors (unknown command, bad arguments, over 1024 bytes, ...).
    pub rejected: u64,
    /// Dropped for a sequence number not above the last.
    pub out_of_sequence: u64,
    pub configs_applied: u64,
    /// `AT*CONFIG` refused by the multiconfig rule.
    pub configs_refused: u64,
    pub navdata_sent: u64,
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct Ids {
    session: String,
    profile: String,
    application: String,
}

/// Which navdata the client asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NavdataMode {
    Bootstrap,
    Demo,
    Full,
}

#[derive(Debug, Clone)]
pub struct FrontEnd {
    last_seq: Option<u32>,
    ack: bool,
    config: BTreeMap<String, String>,
    active: Ids,
    /// The ids of an `AT*CONFIG_IDS` that the next command may use.
    pending: Option<Ids>,
    navdata_seq: u32,
    /// COM_LOST latched: commands stopped for the watchdog time after a
    /// link that had them.
    com_lost: bool,
    stats: FrontEndStats,
}

impl Default for FrontEnd {
    fn default() -> Self {
        Self::new()
    }
}

impl FrontEnd {
    pub fn new() -> FrontEnd {
        FrontEnd {
            last_seq: None,
            ack: false,
            config: BTreeMap::new(),
            active: Ids {
                session: DEFAULT_ID.into(),
                profile: DEFAULT_ID.into(),
                application: DEFAULT_ID.into(),
            },
            pending: None,
            navdata_seq: 0,
            com_lost: false,
            stats: FrontEndStats::default(),
        }
    }

    pub fn stats(&self) -> FrontEndStats {
        self.stats
    }

    /// Configuration value the client set.
    pub fn config(&self, key: &str) -> Option<&str> {
        self.config.get(key).map(String::as_str)
    }

    pub fn ack(&self) -> bool {
        self.ack
    }

    pub fn navdata_mode(&self) -> NavdataMode {
        match self.config("general:navdata_demo") {
            None => NavdataMode::Bootstrap,
            Some(v) if v.eq_ignore_ascii_case("FALSE") => NavdataMode::Full,
            Some(_) => NavdataMode::Demo,
        }
    }

    /// One datagram received on the AT port.
    pub fn handle_at(&mut self, bytes: &[u8], drone: &mut Drone) {
        self.stats.at_datagrams += 1;
        for parsed in parse_datagram(bytes) {
            match parsed {
                Ok(cmd) => self.handle_command(cmd, drone),
                Err(e) => {
                    self.stats.rejected += 1;
                    tracing::debug!("AT command refused: {e}");
                }
            }
        }
    }

    fn sequence_ok(&mut self, seq: u32) -> bool {
        let ok = match self.last_seq {
            None => true,
            Some(last) => seq == 1 || seq > last,
        };
        if ok {
            self.last_seq = Some(seq);
        }
        ok
    }

    fn handle_command(&mut self, cmd: AtCommand, drone: &mut Drone) {
        if !self.sequence_ok(cmd.seq) {
            self.stats.out_of_sequence += 1;
            return;
        }
        self.stats.commands += 1;
        drone.command_received();
        let pending = self.pending.take();
        match cmd.kind {
            AtKind::Ref { bits } => drone.reference(bits & REF_TAKEOFF != 0, bits & REF_EMERGENCY != 0),
            AtKind::Pcmd(p) | AtKind::PcmdMag { pcmd: p, .. } => drone.motion(paper_from_pcmd(&p)),
            AtKind::Ftrim => {
                drone.flat_trim();
            }
            AtKind::Config { key, value } => self.configure(key, value, pending),
            AtKind::ConfigIds {
                session,
                profile,
                application,
            } => {
                self.pending = Some(Ids {
                    session,
                    profile,
                    application,
                })
            }
            AtKind::Ctrl { mode, .. } => {
                if mode == CTRL_ACK_CONTROL_MODE {
                    self.ack = false;
                }
            }
            AtKind::Comwdg => {}
        }
    }

    fn configure(&mut self, key: String, value: String, pending: Option<Ids>) {
        let multiconfig = self.active.session != DEFAULT_ID;
        let allowed = match key.as_str() {
            "custom:session_id" => pending.as_ref().is_some_and(|p| p.session == value),
            "custom:profile_id" => pending
                .as_ref()
                .is_some_and(|p| p.profile == value && p.session == self.active.session),
            "custom:application_id" => pending
                .as_ref()
                .is_some_and(|p| p.application == value && p.session == self.active.session),
            _ => !multiconfig || pending.as_ref() == Some(&self.active),
        };
        if !allowed {
            self.stats.configs_refused += 1;
            tracing::debug!("AT*CONFIG {key}={value} refused: CONFIG_IDS missing or not the active ids");
            return;
        }
        match key.as_str() {
            "custom:session_id" => {
                self.active.session = value.clone();
                // A new session starts from the default profile and application.
                self.active.profile = DEFAULT_ID.into();
                self.active.application = DEFAULT_ID.into();
            }
            "custom:profile_id" => self.active.profile = value.clone(),
            "custom:application_id" => self.active.application = value.clone(),
            _ => {}
        }
        self.stats.configs_applied += 1;
        self.ack = true;
        self.config.insert(key, value);
    }

    /// COM_LOST (bit 13) as the drone reports it now.
    pub fn com_lost(&self) -> bool {
        self.com_lost
    }

    /// A datagram arrived on the navdata port (the client's request for
    /// navdata). The SDK's clients answer COM_LOST by asking again, so a
    /// request while commands flow again clears it.
    pub fn navdata_requested(&mut self, drone: &Drone) {
        if !drone.watchdog() {
            self.com_lost = false;
        }
    }

    /// The state word the drone reports now.
    pub fn state_word(&self, drone: &Drone) -> u32 {
        let mut s = state_bits::ALTITUDE_CONTROL
            | state_bits::CAMERA_READY
            | state_bits::PIC_VERSION_OK
            | state_bits::ATCODEC_THREAD_ON
            | state_bits::NAVDATA_THREAD_ON
            | state_bits::VIDEO_THREAD_ON
            | state_bits::ACQ_THREAD_ON;
        let mut set = |bit: u32, on: bool| {
            if on {
                s |= bit;
            }
        };
        set(state_bits::FLYING, drone.flying());
        set(state_bits::COMMAND_ACK, self.ack);
        let mode = self.navdata_mode();
        set(state_bits::NAVDATA_DEMO, mode == NavdataMode::Demo);
        set(state_bits::NAVDATA_BOOTSTRAP, mode == NavdataMode::Bootstrap);
        set(state_bits::LOW_BATTERY, drone.low_battery());
        set(state_bits::COM_LOST, self.com_lost);
        set(state_bits::COM_WATCHDOG, drone.watchdog());
        set(state_bits::EMERGENCY, drone.emergency());
        s
    }

    /// The next navdata datagram for the client's mode.
    pub fn navdata(&mut self, drone: &mut Drone) -> Vec<u8> {
        // Bit 30 (the com watchdog) follows the commands: up after
        // `watchdog_s` without one (the drone hovers), down at the next
        // (AT*COMWDG, which the SDK sends when it sees the bit, or any
        // other). Bit 13 (com lost) latches with it once a link had
        // commands, and stays up until the client asks for navdata again
        // with commands flowing (what the SDK's clients do on seeing it).
        if drone.watchdog() && self.stats.commands > 0 {
            self.com_lost = true;
        }
        self.navdata_seq = self.navdata_seq.wrapping_add(1).max(1);
        let mut nav = Navdata {
            state: self.state_word(drone),
            sequence: self.navdata_seq,
            vision_flag: 1,
            demo: None,
            options: Vec::new(),
        };
        let mode = self.navdata_mode();
        if mode != NavdataMode::Bootstrap {
            nav.demo = Some(demo_option(drone));
        }
        if mode == NavdataMode::Full {
            nav.options.push(RawOption::time(drone.time()));
            let d = nav.demo.as_ref().map_or((0.0, 0.0), |d| (d.theta_mdeg, d.phi_mdeg));
            nav.options.push(RawOption::euler_angles(d.0, d.1));
        }
        self.stats.navdata_sent += 1;
        // Only an option over 64 KiB can fail; these never are.
        encode_navdata(&nav).unwrap_or_default()
    }
}

/// The demo option of the drone's measured state.
pub fn demo_option(drone: &mut Drone) -> DemoOption {
    let control = match drone.phase() {
        Phase::Landed | Phase::Emergency => ctrl_state::LANDED,
        Phase::TakingOff => ctrl_state::TAKEOFF,
        Phase::Hovering => ctrl_state::HOVERING,
        Phase::Flying => ctrl_state::FLYING,
        Phase::Landing => ctrl_state::LANDING,
    };
    let on_ground = drone.true_state().pose[2] <= 0.0;
    let s = drone.measure();
    let [phi, theta] = drone.attitude();
    let mut d = DemoOption {
        ctrl_state: ctrl_state::word(control),
        battery_percent: drone.battery_pct().ceil() as u32,
        ..DemoOption::default()
    };
    d.set_paper(&PaperDemo {
        // The ultrasound reads 0 on the ground, whatever the noise model says.
        altitude_m: if on_ground { 0.0 } else { s.pose[2].max(0.0) },
        psi_rad: s.pose[3],
        vel_body_mps: [s.vel_body[0], s.vel_body[1], s.vel_body[2]],
        phi_rad: phi,
        theta_rad: theta,
    });
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::ardrone::{encode_datagram, parse_navdata, pcmd_from_paper, Pcmd, REF_CONSTANT_BITS};
    use crate::sitl::ardrone::drone::DroneConfig;

    fn setup() -> (FrontEnd, Drone) {
        let profile = crate::config::load_profile(std::path::Path::new("sitl/ardrone2.toml")).unwrap();
        (FrontEnd::new(), Drone::new(&profile, DroneConfig::default()))
    }

    fn send(fe: &mut FrontEnd, d: &mut Drone, cmds: &[(u32, AtKind)]) {
        let cmds: Vec<AtCommand> = cmds.iter().map(|(s, k)| AtCommand::new(*s, k.clone())).collect();
        fe.handle_at(&encode_datagram(&cmds).unwrap(), d);
    }

    fn config(key: &str, value: &str) -> AtKind {
        AtKind::Config {
            key: key.into(),
            value: value.into(),
        }
    }

    fn ids(s: &str, p: &str, a: &str) -> AtKind {
        AtKind::ConfigIds {
            session: s.into(),
            profile: p.into(),
            application: a.into(),
        }
    }

    #[test]
    fn sequence_rules() {
        let (mut fe, mut d) = setup();
        let take_off = AtKind::Ref {
            bits: REF_CONSTANT_BITS | REF_TAKEOFF,
        };
        let land = AtKind::Ref { bits: REF_CONSTANT_BITS };
        send(&mut fe, &mut d, &[(0, AtKind::Comwdg), (10, AtKind::Comwdg)]);
        // Lower and equal are dropped: no take-off.
        send(&mut fe, &mut d, &[(9, take_off.clone()), (10, take_off.clone())]);
        assert_eq!(fe.stats().out_of_sequence, 2);
        assert_eq!(d.phase(), Phase::Landed);
        send(&mut fe, &mut d, &[(11, take_off.clone())]);
        assert_eq!(d.phase(), Phase::TakingOff);
        send(&mut fe, &mut d, &[(500, AtKind::Comwdg)]);
        // 1 resets even below the last.
        send(&mut fe, &mut d, &[(1, land), (2, AtKind::Comwdg)]);
        assert_eq!(d.phase(), Phase::Landing);
        assert_eq!(fe.stats().out_of_sequence, 2);
        assert_eq!(fe.stats().commands, 6);
    }

    #[test]
    fn node_style_take_off_without_the_constant_bits() {
        let (mut fe, mut d) = setup();
        fe.handle_at(b"AT*REF=0,0\rAT*PCMD=1,0,0,0,0,0\r", &mut d);
        fe.handle_at(b"AT*REF=2,512\rAT*PCMD=3,0,0,0,0,0\r", &mut d);
        assert_eq!(d.phase(), Phase::TakingOff);
        assert_eq!(fe.stats().rejected, 0);
    }

    #[test]
    fn pcmd_maps_back_to_the_paper_frame() {
        let (mut fe, mut d) = setup();
        send(
            &mut fe,
            &mut d,
            &[(
                1,
                AtKind::Ref {
                    bits: REF_CONSTANT_BITS | REF_TAKEOFF,
                },
            )],
        );
        for i in 0..1000 {
            if i % 8 == 0 {
                send(&mut fe, &mut d, &[(2 + i, AtKind::Pcmd(Pcmd::HOVER))]);
            }
            d.step(0.004);
        }
        assert_eq!(d.phase(), Phase::Hovering);
        send(&mut fe, &mut d, &[(5000, AtKind::Pcmd(pcmd_from_paper([0.0, 0.0, 0.0, 0.4])))]);
        for _ in 0..100 {
            d.step(0.004);
        }
        assert_eq!(d.phase(), Phase::Flying);
        // u_psi > 0 is counter-clockwise: psi grows in the paper's frame...
        assert!(d.true_state().vel_body[3] > 0.2);
        // ...and the wire's heading (clockwise positive) falls.
        let demo = demo_option(&mut d);
        assert!(demo.psi_mdeg < 0.0);
    }

    #[test]
    fn config_ack_and_navdata_modes() {
        let (mut fe, mut d) = setup();
        let nav = parse_navdata(&fe.navdata(&mut d)).unwrap();
        assert!(nav.has(state_bits::NAVDATA_BOOTSTRAP));
        assert!(nav.has(state_bits::COM_WATCHDOG));
        assert!(nav.demo.is_none());
        assert_eq!(nav.sequence, 1);
        send(&mut fe, &mut d, &[(1, config("general:navdata_demo", "TRUE"))]);
        let nav = parse_navdata(&fe.navdata(&mut d)).unwrap();
        assert!(nav.has(state_bits::COMMAND_ACK) && nav.has(state_bits::NAVDATA_DEMO));
        assert!(!nav.has(state_bits::NAVDATA_BOOTSTRAP) && !nav.has(state_bits::COM_WATCHDOG));
        assert_eq!(ctrl_state::major(nav.demo.unwrap().ctrl_state), ctrl_state::LANDED);
        assert!(nav.options.is_empty());
        assert_eq!(nav.sequence, 2);
        send(&mut fe, &mut d, &[(2, AtKind::Ctrl { mode: 5, arg: 0 })]);
        assert!(!fe.ack());
        send(&mut fe, &mut d, &[(3, config("general:navdata_demo", "FALSE"))]);
        let nav = parse_navdata(&fe.navdata(&mut d)).unwrap();
        assert!(!nav.has(state_bits::NAVDATA_DEMO));
        assert!(nav.demo.is_some());
        assert_eq!(nav.options[0].tag, 1);
    }

    #[test]
    fn com_watchdog_and_com_lost() {
        let (mut fe, mut d) = setup();
        // No command yet: the watchdog bit is up, but no link was lost.
        let nav = parse_navdata(&fe.navdata(&mut d)).unwrap();
        assert!(nav.has(state_bits::COM_WATCHDOG) && !nav.has(state_bits::COM_LOST));
        send(&mut fe, &mut d, &[(1, config("general:navdata_demo", "FALSE"))]);
        let nav = parse_navdata(&fe.navdata(&mut d)).unwrap();
        assert!(!nav.has(state_bits::COM_WATCHDOG) && !nav.has(state_bits::COM_LOST));
        // The full set carries the attitude again as Euler angles.
        let demo = nav.demo.unwrap();
        assert_eq!(nav.options[1].euler_angles_mdeg(), Some((demo.theta_mdeg, demo.phi_mdeg)));
        // 2 s without a command: both bits.
        for _ in 0..505 {
            d.step(0.004);
        }
        let nav = parse_navdata(&fe.navdata(&mut d)).unwrap();
        assert!(nav.has(state_bits::COM_WATCHDOG) && nav.has(state_bits::COM_LOST));
        // A navdata request while still silent changes nothing.
        fe.navdata_requested(&d);
        assert!(fe.com_lost());
        // AT*COMWDG clears the watchdog; com lost stays until navdata is asked for.
        send(&mut fe, &mut d, &[(2, AtKind::Comwdg)]);
        let nav = parse_navdata(&fe.navdata(&mut d)).unwrap();
        assert!(!nav.has(state_bits::COM_WATCHDOG) && nav.has(state_bits::COM_LOST));
        fe.navdata_requested(&d);
        let nav = parse_navdata(&fe.navdata(&mut d)).unwrap();
        assert!(!nav.has(state_bits::COM_WATCHDOG) && !nav.has(state_bits::COM_LOST));
    }

    #[test]
    fn multiconfig() {
        let (mut fe, mut d) = setup();
        // A session id needs CONFIG_IDS carrying it just before.
        send(&mut fe, &mut d, &[(1, config("custom:session_id", "abcd1234"))]);
        assert_eq!(fe.stats().configs_refused, 1);
        send(
            &mut fe,
            &mut d,
            &[
                (2, ids("abcd1234", DEFAULT_ID, DEFAULT_ID)),
                (3, config("custom:session_id", "abcd1234")),
                (4, ids("abcd1234", "11112222", DEFAULT_ID)),
                (5, config("custom:profile_id", "11112222")),
                (6, ids("abcd1234", "11112222", "33334444")),
                (7, config("custom:application_id", "33334444")),
            ],
        );
        assert_eq!(fe.stats().configs_applied, 3);
        send(&mut fe, &mut d, &[(8, AtKind::Ctrl { mode: 5, arg: 0 })]);
        // Now a CONFIG alone, or after other ids, or not right after them, is refused.
        send(&mut fe, &mut d, &[(9, config("general:navdata_demo", "TRUE"))]);
        send(
            &mut fe,
            &mut d,
            &[
                (10, ids("abcd1234", "99999999", "33334444")),
                (11, config("general:navdata_demo", "TRUE")),
            ],
        );
        send(
            &mut fe,
            &mut d,
            &[
                (12, ids("abcd1234", "11112222", "33334444")),
                (13, AtKind::Comwdg),
                (14, config("general:navdata_demo", "TRUE")),
            ],
        );
        assert_eq!(fe.stats().configs_refused, 4);
        assert!(!fe.ack());
        assert_eq!(fe.navdata_mode(), NavdataMode::Bootstrap);
        send(
            &mut fe,
            &mut d,
            &[
                (15, ids("abcd1234", "11112222", "33334444")),
                (16, config("general:navdata_demo", "TRUE")),
            ],
        );
        assert!(fe.ack());
        assert_eq!(fe.navdata_mode(), NavdataMode::Demo);
    }

    fn any_kind() -> impl proptest::strategy::Strategy<Value = AtKind> {
        use proptest::prelude::*;
        let pcmd = (0i32..4, -2.0f32..2.0, -2.0f32..2.0, -2.0f32..2.0, -2.0f32..2.0).prop_map(|(flag, roll, pitch, gaz, yaw)| Pcmd {
            flag,
            roll,
            pitch,
            gaz,
            yaw,
        });
        prop_oneof![
            prop::sample::select(vec![0u32, 512, 256, 768, REF_CONSTANT_BITS | REF_TAKEOFF, REF_CONSTANT_BITS])
                .prop_map(|bits| AtKind::Ref { bits }),
            pcmd.prop_map(AtKind::Pcmd),
            Just(AtKind::Ftrim),
            Just(AtKind::Comwdg),
            prop::sample::select(vec!["TRUE", "FALSE"]).prop_map(|v| config("general:navdata_demo", v)),
            Just(config("custom:session_id", "abcd1234")),
            Just(ids("abcd1234", DEFAULT_ID, DEFAULT_ID)),
            (0u32..6).prop_map(|mode| AtKind::Ctrl { mode, arg: 0 }),
        ]
    }

    proptest::proptest! {
        /// Whatever a client sends, in whatever order, nothing panics, the
        /// state stays finite and above the ground, and every navdata parses.
        #[test]
        fn any_command_sequence_is_safe(
            steps in proptest::collection::vec((0u32..50, any_kind(), 1usize..40), 1..60)
        ) {
            let (mut fe, mut d) = setup();
            for (seq, kind, ticks) in steps {
                send(&mut fe, &mut d, &[(seq, kind)]);
                for _ in 0..ticks {
                    d.step(0.004);
                }
                let s = d.true_state();
                proptest::prop_assert!(s.is_finite());
                proptest::prop_assert!(s.pose[2] >= 0.0);
                proptest::prop_assert!(d.applied_command().iter().all(|u| u.abs() <= 1.0));
                let nav = parse_navdata(&fe.navdata(&mut d)).unwrap();
                proptest::prop_assert_eq!(nav.has(state_bits::FLYING), d.flying());
            }
        }
    }

    #[test]
    fn garbage_is_counted_not_fatal() {
        let (mut fe, mut d) = setup();
        fe.handle_at(&[0xff; 2000], &mut d);
        fe.handle_at(b"AT*REF=1\rAT*PCMD=2,1,nan,0,0,0\rhello", &mut d);
        assert_eq!(fe.stats().rejected, 4);
        assert_eq!(fe.stats().commands, 0);
        assert_eq!(d.phase(), Phase::Landed);
    }
}
