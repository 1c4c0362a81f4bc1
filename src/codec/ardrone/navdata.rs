//! Navdata: the drone's telemetry datagram, little-endian.
//!
//! `header u32 (0x55667788) | state u32 | sequence u32 | vision flag u32 |
//! options...`; each option is `tag u16 | size u16 | payload` with `size`
//! counting its own 4-byte header; the last option is the checksum (tag
//! 0xFFFF, size 8): the u32 sum of every byte before it.
//!
//! Body-frame convention of the demo option (the firmware's): x forward,
//! y right, z down; theta > 0 nose up, phi > 0 right wing down, psi > 0
//! clockwise; angles in millidegrees, speeds in mm/s, altitude in mm up.

/// Navdata port of the drone (and of the client's first 4 bytes).
pub const NAVDATA_PORT: u16 = 5554;
/// First word of a navdata datagram.
pub const NAVDATA_HEADER: u32 = 0x5566_7788;
/// The header some firmware versions send; read as the same thing.
pub const NAVDATA_HEADER_ALT: u32 = 0x5566_7789;
pub const TAG_DEMO: u16 = 0;
pub const TAG_TIME: u16 = 1;
/// `navdata_euler_angles_t`: theta then phi, f32 millidegrees (the full
/// set's attitude estimate, the same angles as the demo option's).
pub const TAG_EULER_ANGLES: u16 = 5;
pub const TAG_CHECKSUM: u16 = 0xFFFF;
/// Payload bytes of the demo option (148 with its header).
pub const DEMO_PAYLOAD: usize = 144;
const HEADER_LEN: usize = 16;

/// Bits of the state word (ARDrone SDK `config.h`).
pub mod state_bits {
    pub const FLYING: u32 = 1 << 0;
    pub const VIDEO: u32 = 1 << 1;
    pub const VISION: u32 = 1 << 2;
    pub const ALTITUDE_CONTROL: u32 = 1 << 4;
    /// A configuration command was received (cleared by `AT*CTRL=seq,5,0`).
    pub const COMMAND_ACK: u32 = 1 << 6;
    pub const CAMERA_READY: u32 = 1 << 7;
    /// Only the demo option is sent.
    pub const NAVDATA_DEMO: u32 = 1 << 10;
    /// No option sent until `general:navdata_demo` is configured.
    pub const NAVDATA_BOOTSTRAP: u32 = 1 << 11;
    pub const COM_LOST: u32 = 1 << 13;
    pub const LOW_BATTERY: u32 = 1 << 15;
    pub const PIC_VERSION_OK: u32 = 1 << 23;
    pub const ATCODEC_THREAD_ON: u32 = 1 << 24;
    pub const NAVDATA_THREAD_ON: u32 = 1 << 25;
    pub const VIDEO_THREAD_ON: u32 = 1 << 26;
    pub const ACQ_THREAD_ON: u32 = 1 << 27;
    /// No AT command for 2 s: the drone hovers.
    pub const COM_WATCHDOG: u32 = 1 << 30;
    pub const EMERGENCY: u32 = 1 << 31;
}

/// Control states: the high 16 bits of the demo option's `ctrl_state`
/// (the low 16 bits carry the fly state, 0 = FLYING_OK).
pub mod ctrl_state {
    pub const DEFAULT: u32 = 0;
    pub const INIT: u32 = 1;
    pub const LANDED: u32 = 2;
    pub const FLYING: u32 = 3;
    pub const HOVERING: u32 = 4;
    pub const TEST: u32 = 5;
    pub const TAKEOFF: u32 = 6;
    pub const GOTOFIX: u32 = 7;
    pub const LANDING: u32 = 8;
    pub const LOOPING: u32 = 9;

    /// The control state of a `ctrl_state` word.
    pub fn major(word: u32) -> u32 {
        word >> 16
    }

    /// A `ctrl_state` word for control state `major` and fly state 0.
    pub fn word(major: u32) -> u32 {
        major << 16
    }
}

/// Why bytes are not valid navdata.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NavdataError {
    #[error("navdata of {got} bytes, at least {need} expected")]
    Short { need: usize, got: usize },
    #[error("navdata header {0:#010x}, 0x55667788 expected")]
    BadHeader(u32),
    #[error("navdata option {tag:#06x} at byte {at} has size {size}, beyond the datagram or under 4")]
    OptionSize { tag: u16, size: usize, at: usize },
    #[error("navdata demo option of {0} payload bytes, 144 expected")]
    ShortDemo(usize),
    #[error("navdata checksum {got}, the bytes sum to {expected}")]
    BadChecksum { expected: u32, got: u32 },
    #[error("navdata without a checksum option")]
    MissingChecksum,
    #[error("{0} bytes after the navdata checksum option")]
    TrailingBytes(usize),
    #[error("navdata option {tag:#06x} of {len} bytes does not fit a u16 size")]
    OptionTooLarge { tag: u16, len: usize },
}

/// The demo option (tag 0), the only one sent in demo mode.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DemoOption {
    /// Control state in the high 16 bits ([`ctrl_state`]), fly state low.
    pub ctrl_state: u32,
    pub battery_percent: u32,
    /// Pitch, nose up positive (millidegrees).
    pub theta_mdeg: f32,
    /// Roll, right wing down positive (millidegrees).
    pub phi_mdeg: f32,
    /// Heading, clockwise positive (millidegrees).
    pub psi_mdeg: f32,
    pub altitude_mm: i32,
    /// Body velocity, forward / right / down (mm/s).
    pub vx_mmps: f32,
    pub vy_mmps: f32,
    pub vz_mmps: f32,
    pub frame_index: u32,
    pub detection_camera_rot: [f32; 9],
    pub detection_camera_trans: [f32; 3],
    pub detection_tag_index: u32,
    pub detection_camera_type: u32,
    pub drone_camera_rot: [f32; 9],
    pub drone_camera_trans: [f32; 3],
}

/// The demo option in the paper's frames: altitude up, heading
/// counter-clockwise, body velocity forward / left / up; roll and pitch stay
/// the firmware's (phi > 0 right wing down, theta > 0 nose up), in radians.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PaperDemo {
    pub altitude_m: f64,
    pub psi_rad: f64,
    pub vel_body_mps: [f64; 3],
    pub phi_rad: f64,
    pub theta_rad: f64,
}

const MDEG_TO_RAD: f64 = std::f64::consts::PI / 180_000.0;

impl DemoOption {
    /// The demo values in the paper's frames; `None` when one is not finite.
    pub fn paper(&self) -> Option<PaperDemo> {
        let p = PaperDemo {
            altitude_m: self.altitude_mm as f64 / 1000.0,
            psi_rad: crate::core::frames::wrap_pi(-(self.psi_mdeg as f64) * MDEG_TO_RAD),
            vel_body_mps: [
                self.vx_mmps as f64 / 1000.0,
                -(self.vy_mmps as f64) / 1000.0,
                -(self.vz_mmps as f64) / 1000.0,
            ],
            phi_rad: self.phi_mdeg as f64 * MDEG_TO_RAD,
            theta_rad: self.theta_mdeg as f64 * MDEG_TO_RAD,
        };
        let all = [p.altitude_m, p.psi_rad, p.phi_rad, p.theta_rad];
        (all.iter().chain(&p.vel_body_mps).all(|v| v.is_finite())).then_some(p)
    }

    /// Writes `p` into the attitude, altitude and velocity fields (a
    /// non-finite value is written as 0).
    pub fn set_paper(&mut self, p: &PaperDemo) {
        let f = |v: f64| if v.is_finite() { v as f32 } else { 0.0 };
        let psi = if p.psi_rad.is_finite() {
            crate::core::frames::wrap_pi(p.psi_rad)
        } else {
            0.0
        };
        self.psi_mdeg = f(-psi / MDEG_TO_RAD) + 0.0;
        self.phi_mdeg = f(p.phi_rad / MDEG_TO_RAD);
        self.theta_mdeg = f(p.theta_rad / MDEG_TO_RAD);
        let mm = p.altitude_m * 1000.0;
        self.altitude_mm = if mm.is_finite() {
            mm.round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
        } else {
            0
        };
        self.vx_mmps = f(p.vel_body_mps[0] * 1000.0);
        self.vy_mmps = f(-p.vel_body_mps[1] * 1000.0) + 0.0;
        self.vz_mmps = f(-p.vel_body_mps[2] * 1000.0) + 0.0;
    }
}

/// Any other option, kept as bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct RawOption {
    pub tag: u16,
    pub data: Vec<u8>,
}

impl RawOption {
    /// The time option (tag 1): 11 bits of seconds over 21 bits of microseconds.
    pub fn time(seconds: f64) -> RawOption {
        let s = if seconds.is_finite() && seconds > 0.0 { seconds } else { 0.0 };
        let whole = (s.floor() as u64 % (1 << 11)) as u32;
        let micros = (((s - s.floor()) * 1e6) as u32).min(999_999);
        RawOption {
            tag: TAG_TIME,
            data: ((whole << 21) | micros).to_le_bytes().to_vec(),
        }
    }

    /// The Euler-angles option (tag 5): pitch theta (nose up) and roll phi
    /// (right wing down), f32 millidegrees; a non-finite angle is sent as 0.
    pub fn euler_angles(theta_mdeg: f32, phi_mdeg: f32) -> RawOption {
        let f = |v: f32| if v.is_finite() { v } else { 0.0 };
        let mut data = f(theta_mdeg).to_le_bytes().to_vec();
        data.extend_from_slice(&f(phi_mdeg).to_le_bytes());
        RawOption {
            tag: TAG_EULER_ANGLES,
            data,
        }
    }

    /// `(theta, phi)` in millidegrees of an Euler-angles option; `None` for
    /// another tag or size.
    pub fn euler_angles_mdeg(&self) -> Option<(f32, f32)> {
        if self.tag != TAG_EULER_ANGLES || self.data.len() != 8 {
            return None;
        }
        let f = |i: usize| f32::from_le_bytes([self.data[i], self.data[i + 1], self.data[i + 2], self.data[i + 3]]);
        Some((f(0), f(4)))
    }

    /// Seconds of a time option; `None` for another tag or size.
    pub fn time_seconds(&self) -> Option<f64> {
        if self.tag != TAG_TIME || self.data.len() != 4 {
            return None;
        }
        let w = u32::from_le_bytes([self.data[0], self.data[1], self.data[2], self.data[3]]);
        Some((w >> 21) as f64 + (w & 0x1F_FFFF) as f64 * 1e-6)
    }
}

/// A decoded navdata datagram (the checksum is checked, not kept).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Navdata {
    pub state: u32,
    pub sequence: u32,
    pub vision_flag: u32,
    /// The first demo option, if any.
    pub demo: Option<DemoOption>,
    /// Every other option in order (a second demo option lands here too).
    pub options: Vec<RawOption>,
}

impl Navdata {
    pub fn has(&self, bit: u32) -> bool {
        self.state & bit != 0
    }
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    // Callers check the length first; a short read yields zeros rather than a panic.
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        if let Some(s) = self.b.get(self.at..self.at + N) {
            out.copy_from_slice(s);
        }
        self.at += N;
        out
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f32s<const N: usize>(&mut self) -> [f32; N] {
        std::array::from_fn(|_| self.f32())
    }
}

fn sum(bytes: &[u8]) -> u32 {
    bytes.iter().fold(0u32, |acc, &b| acc.wrapping_add(b as u32))
}

fn parse_demo(payload: &[u8]) -> Result<DemoOption, NavdataError> {
    if payload.len() < DEMO_PAYLOAD {
        return Err(NavdataError::ShortDemo(payload.len()));
    }
    let mut r = Reader { b: payload, at: 0 };
    Ok(DemoOption {
        ctrl_state: r.u32(),
        battery_percent: r.u32(),
        theta_mdeg: r.f32(),
        phi_mdeg: r.f32(),
        psi_mdeg: r.f32(),
        altitude_mm: r.i32(),
        vx_mmps: r.f32(),
        vy_mmps: r.f32(),
        vz_mmps: r.f32(),
        frame_index: r.u32(),
        detection_camera_rot: r.f32s(),
        detection_camera_trans: r.f32s(),
        detection_tag_index: r.u32(),
        detection_camera_type: r.u32(),
        drone_camera_rot: r.f32s(),
        drone_camera_trans: r.f32s(),
    })
}

fn write_demo(d: &DemoOption, out: &mut Vec<u8>) {
    let mut put = |b: [u8; 4]| out.extend_from_slice(&b);
    put(d.ctrl_state.to_le_bytes());
    put(d.battery_percent.to_le_bytes());
    for v in [d.theta_mdeg, d.phi_mdeg, d.psi_mdeg] {
        put(v.to_le_bytes());
    }
    put(d.altitude_mm.to_le_bytes());
    for v in [d.vx_mmps, d.vy_mmps, d.vz_mmps] {
        put(v.to_le_bytes());
    }
    put(d.frame_index.to_le_bytes());
    for v in d.detection_camera_rot.iter().chain(&d.detection_camera_trans) {
        put(v.to_le_bytes());
    }
    put(d.detection_tag_index.to_le_bytes());
    put(d.detection_camera_type.to_le_bytes());
    for v in d.drone_camera_rot.iter().chain(&d.drone_camera_trans) {
        put(v.to_le_bytes());
    }
}

/// Parses and checks one datagram: header, option sizes, the checksum
/// (which must be the last option).
pub fn parse_navdata(bytes: &[u8]) -> Result<Navdata, NavdataError> {
    if bytes.len() < HEADER_LEN {
        return Err(NavdataError::Short {
            need: HEADER_LEN,
            got: bytes.len(),
        });
    }
    let mut r = Reader { b: bytes, at: 0 };
    let header = r.u32();
    if header != NAVDATA_HEADER && header != NAVDATA_HEADER_ALT {
        return Err(NavdataError::BadHeader(header));
    }
    let mut nav = Navdata {
        state: r.u32(),
        sequence: r.u32(),
        vision_flag: r.u32(),
        ..Navdata::default()
    };
    let mut at = HEADER_LEN;
    loop {
        if at + 4 > bytes.len() {
            return Err(if at == bytes.len() {
                NavdataError::MissingChecksum
            } else {
                NavdataError::Short {
                    need: at + 4,
                    got: bytes.len(),
                }
            });
        }
        let tag = u16::from_le_bytes([bytes[at], bytes[at + 1]]);
        let size = u16::from_le_bytes([bytes[at + 2], bytes[at + 3]]) as usize;
        if size < 4 || at + size > bytes.len() {
            return Err(NavdataError::OptionSize { tag, size, at });
        }
        let payload = &bytes[at + 4..at + size];
        if tag == TAG_CHECKSUM {
            if payload.len() != 4 {
                return Err(NavdataError::OptionSize { tag, size, at });
            }
            let got = u32::from_le_bytes([payload[0], payload[1], payload[2], payload[3]]);
            let expected = sum(&bytes[..at]);
            if got != expected {
                return Err(NavdataError::BadChecksum { expected, got });
            }
            let rest = bytes.len() - (at + size);
            if rest != 0 {
                return Err(NavdataError::TrailingBytes(rest));
            }
            return Ok(nav);
        }
        if tag == TAG_DEMO && nav.demo.is_none() {
            nav.demo = Some(parse_demo(payload)?);
        } else {
            nav.options.push(RawOption {
                tag,
                data: payload.to_vec(),
            });
        }
        at += size;
    }
}

fn push_option(tag: u16, payload_len: usize, out: &mut Vec<u8>) -> Result<(), NavdataError> {
    let size = u16::try_from(payload_len + 4).map_err(|_| NavdataError::OptionTooLarge { tag, len: payload_len })?;
    out.extend_from_slice(&tag.to_le_bytes());
    out.extend_from_slice(&size.to_le_bytes());
    Ok(())
}

/// Encodes `nav` (demo option first, then the others in order) and appends
/// the checksum.
pub fn encode_navdata(nav: &Navdata) -> Result<Vec<u8>, NavdataError> {
    let mut out = Vec::with_capacity(HEADER_LEN + 4 + DEMO_PAYLOAD + 8);
    for w in [NAVDATA_HEADER, nav.state, nav.sequence, nav.vision_flag] {
        out.extend_from_slice(&w.to_le_bytes());
    }
    if let Some(d) = &nav.demo {
        push_option(TAG_DEMO, DEMO_PAYLOAD, &mut out)?;
        write_demo(d, &mut out);
    }
    for o in &nav.options {
        push_option(o.tag, o.data.len(), &mut out)?;
        out.extend_from_slice(&o.data);
    }
    let checksum = sum(&out);
    push_option(TAG_CHECKSUM, 4, &mut out)?;
    out.extend_from_slice(&checksum.to_le_bytes());
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> Navdata {
        Navdata {
            state: state_bits::FLYING | state_bits::NAVDATA_DEMO,
            sequence: 42,
            vision_flag: 1,
            demo: Some(DemoOption {
                ctrl_state: ctrl_state::word(ctrl_state::HOVERING),
                battery_percent: 87,
                theta_mdeg: -1500.0,
                phi_mdeg: 250.5,
                psi_mdeg: 90000.0,
                altitude_mm: 1000,
                vx_mmps: 120.0,
                vy_mmps: -30.0,
                vz_mmps: 0.0,
                ..DemoOption::default()
            }),
            options: vec![RawOption::time(3.25)],
        }
    }

    #[test]
    fn golden_bytes() {
        let bytes = encode_navdata(&Navdata {
            state: state_bits::NAVDATA_BOOTSTRAP,
            sequence: 1,
            vision_flag: 0,
            demo: None,
            options: vec![],
        })
        .unwrap();
        let expected: Vec<u8> = [
            [0x88, 0x77, 0x66, 0x55],
            [0x00, 0x08, 0x00, 0x00],
            [0x01, 0x00, 0x00, 0x00],
            [0x00, 0x00, 0x00, 0x00],
            [0xff, 0xff, 0x08, 0x00],
            // 0x88 + 0x77 + 0x66 + 0x55 + 0x08 + 0x01 = 0x1c3
            [0xc3, 0x01, 0x00, 0x00],
        ]
        .concat();
        assert_eq!(bytes, expected);
        let with_demo = encode_navdata(&sample()).unwrap();
        assert_eq!(with_demo.len(), 16 + 148 + 8 + 8);
        assert_eq!(&with_demo[16..20], &[0, 0, 148, 0]);
        // Control state HOVERING in the high half: low u16 0, high u16 4.
        assert_eq!(&with_demo[20..24], &[0, 0, 4, 0]);
    }

    #[test]
    fn round_trip_sample() {
        let nav = sample();
        let back = parse_navdata(&encode_navdata(&nav).unwrap()).unwrap();
        assert_eq!(back, nav);
        assert_eq!(back.options[0].time_seconds(), Some(3.25));
        assert!(back.has(state_bits::FLYING));
        assert_eq!(ctrl_state::major(back.demo.unwrap().ctrl_state), ctrl_state::HOVERING);
    }

    #[test]
    fn paper_frames() {
        let mut d = DemoOption::default();
        let p = PaperDemo {
            altitude_m: 0.75,
            psi_rad: 0.5,
            vel_body_mps: [1.0, 0.25, -0.5],
            phi_rad: 0.1,
            theta_rad: -0.2,
        };
        d.set_paper(&p);
        // Heading clockwise, velocity forward / right / down on the wire.
        assert!((d.psi_mdeg + 28647.89).abs() < 0.1);
        assert_eq!((d.altitude_mm, d.vx_mmps, d.vy_mmps, d.vz_mmps), (750, 1000.0, -250.0, 500.0));
        let back = d.paper().unwrap();
        assert!((back.psi_rad - 0.5).abs() < 1e-6 && (back.theta_rad + 0.2).abs() < 1e-6);
        assert_eq!(back.vel_body_mps, [1.0, 0.25, -0.5]);
        d.vx_mmps = f32::NAN;
        assert_eq!(d.paper(), None);
    }

    #[test]
    fn euler_angles_and_unknown_options() {
        let nav = Navdata {
            state: 1,
            options: vec![
                RawOption::time(2.5),
                RawOption::euler_angles(-1500.25, 250.5),
                // An option this parser does not decode is kept, not refused.
                RawOption {
                    tag: 22,
                    data: vec![7; 10],
                },
            ],
            ..Navdata::default()
        };
        let bytes = encode_navdata(&nav).unwrap();
        // Header 16, time 8, euler 12, unknown 14, checksum 8.
        assert_eq!(bytes.len(), 16 + 8 + 12 + 14 + 8);
        assert_eq!(&bytes[24..28], &[5, 0, 12, 0]);
        assert_eq!(&bytes[28..32], &(-1500.25f32).to_le_bytes());
        let back = parse_navdata(&bytes).unwrap();
        assert_eq!(back, nav);
        assert_eq!(back.options[1].euler_angles_mdeg(), Some((-1500.25, 250.5)));
        assert_eq!(back.options[0].euler_angles_mdeg(), None);
        assert_eq!(back.options[2].data, vec![7; 10]);
        let short = RawOption {
            tag: TAG_EULER_ANGLES,
            data: vec![0; 4],
        };
        assert_eq!(short.euler_angles_mdeg(), None);
        assert_eq!(
            RawOption::euler_angles(f32::NAN, f32::INFINITY).euler_angles_mdeg(),
            Some((0.0, 0.0))
        );
    }

    #[test]
    fn bad_input_is_an_error() {
        let good = encode_navdata(&sample()).unwrap();
        assert!(matches!(parse_navdata(&good[..10]), Err(NavdataError::Short { .. })));
        let mut bad_header = good.clone();
        bad_header[0] = 0;
        assert!(matches!(parse_navdata(&bad_header), Err(NavdataError::BadHeader(_))));
        let mut bad_sum = good.clone();
        bad_sum[30] ^= 1;
        assert!(matches!(parse_navdata(&bad_sum), Err(NavdataError::BadChecksum { .. })));
        let mut huge = good.clone();
        huge[18] = 0xff;
        huge[19] = 0xff;
        assert!(matches!(parse_navdata(&huge), Err(NavdataError::OptionSize { .. })));
        let mut tiny = good.clone();
        tiny[18] = 2;
        tiny[19] = 0;
        assert!(matches!(parse_navdata(&tiny), Err(NavdataError::OptionSize { size: 2, .. })));
        assert_eq!(parse_navdata(&good[..16]), Err(NavdataError::MissingChecksum));
        assert!(matches!(
            parse_navdata(&good[..good.len() - 2]),
            Err(NavdataError::OptionSize { .. })
        ));
        let mut trailing = good.clone();
        trailing.push(0);
        assert_eq!(parse_navdata(&trailing), Err(NavdataError::TrailingBytes(1)));
        // A demo option shorter than 144 bytes of payload.
        let short_demo = encode_navdata(&Navdata {
            options: vec![RawOption {
                tag: TAG_DEMO,
                data: vec![0; 20],
            }],
            ..Navdata::default()
        })
        .unwrap();
        assert_eq!(parse_navdata(&short_demo), Err(NavdataError::ShortDemo(20)));
        let too_big = Navdata {
            options: vec![RawOption {
                tag: 3,
                data: vec![0; 70_000],
            }],
            ..Navdata::default()
        };
        assert!(matches!(encode_navdata(&too_big), Err(NavdataError::OptionTooLarge { .. })));
    }

    fn demo() -> impl Strategy<Value = DemoOption> {
        let f = || prop::num::f32::NORMAL | prop::num::f32::ZERO;
        (
            (any::<u32>(), any::<u32>(), f(), f(), f(), any::<i32>()),
            (f(), f(), f(), any::<u32>(), any::<u32>(), any::<u32>()),
            (prop::array::uniform9(f()), prop::array::uniform3(f())),
        )
            .prop_map(|((cs, bat, th, ph, ps, alt), (vx, vy, vz, fi, ti, ct), (rot, tr))| DemoOption {
                ctrl_state: cs,
                battery_percent: bat,
                theta_mdeg: th,
                phi_mdeg: ph,
                psi_mdeg: ps,
                altitude_mm: alt,
                vx_mmps: vx,
                vy_mmps: vy,
                vz_mmps: vz,
                frame_index: fi,
                detection_camera_rot: rot,
                detection_camera_trans: tr,
                detection_tag_index: ti,
                detection_camera_type: ct,
                drone_camera_rot: rot,
                drone_camera_trans: tr,
            })
    }

    proptest! {
        #[test]
        fn round_trip(state in any::<u32>(), sequence in any::<u32>(), vision in any::<u32>(),
                      demo in prop::option::of(demo()),
                      options in prop::collection::vec((1u16..0xFFFE, prop::collection::vec(any::<u8>(), 0..64)), 0..4)) {
            let nav = Navdata {
                state, sequence, vision_flag: vision, demo,
                options: options.into_iter().map(|(tag, data)| RawOption { tag, data }).collect(),
            };
            let bytes = encode_navdata(&nav).unwrap();
            prop_assert_eq!(parse_navdata(&bytes).unwrap(), nav);
        }

        #[test]
        fn garbage_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
            let _ = parse_navdata(&bytes);
        }

        #[test]
        fn corrupted_valid_packets_never_panic(idx in 0usize..180, byte in any::<u8>()) {
            let mut bytes = encode_navdata(&sample()).unwrap();
            let i = idx % bytes.len();
            bytes[i] = byte;
            let _ = parse_navdata(&bytes);
        }
    }
}
