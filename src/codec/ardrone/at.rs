//! AT commands: `AT*NAME=seq,arg,...\r`, ASCII, several per UDP datagram of
//! at most 1024 bytes. Floats travel as the signed decimal int32 of their
//! IEEE-754 bits (-0.8 -> -1085485875); strings in double quotes.

/// AT command port of the drone.
pub const AT_PORT: u16 = 5556;
/// Largest AT datagram the firmware reads.
pub const MAX_DATAGRAM: usize = 1024;
/// `AT*REF` bits 18, 20, 22, 24 and 28, which the SDK always sets
/// (290717696 = land).
pub const REF_CONSTANT_BITS: u32 = (1 << 18) | (1 << 20) | (1 << 22) | (1 << 24) | (1 << 28);
/// `AT*REF` bit 9: take off (held set while flying), clear to land.
pub const REF_TAKEOFF: u32 = 1 << 9;
/// `AT*REF` bit 8: emergency; a rising edge cuts the motors, or resets an
/// emergency already latched.
pub const REF_EMERGENCY: u32 = 1 << 8;
/// `AT*PCMD` flag bit 0: the arguments count (clear = hover in place).
pub const PCMD_PROGRESSIVE: i32 = 1;
/// `AT*CTRL` mode that clears the configuration acknowledgement (state bit 6).
pub const CTRL_ACK_CONTROL_MODE: u32 = 5;
/// `AT*CTRL` mode asking for the configuration file (on TCP 5559).
pub const CTRL_GET_CONFIGURATION: u32 = 4;

/// Why bytes are not a valid AT command, or a command cannot be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AtError {
    #[error("AT datagram of {0} bytes exceeds {MAX_DATAGRAM}")]
    TooLong(usize),
    #[error("AT datagram is not ASCII")]
    NotAscii,
    #[error("AT command without its closing carriage return: {0:?}")]
    Unterminated(String),
    #[error("not an AT command (no `AT*NAME=`): {0:?}")]
    Malformed(String),
    #[error("unknown AT command {0}")]
    Unknown(String),
    #[error("AT*{name}: {got} arguments, {want} expected")]
    ArgCount { name: &'static str, got: usize, want: usize },
    #[error("AT*{name}: argument {index} ({text:?}) is not {what}")]
    BadArg {
        name: &'static str,
        index: usize,
        text: String,
        what: &'static str,
    },
    #[error("AT*{name}: argument {index} is not a finite float")]
    NonFinite { name: &'static str, index: usize },
    #[error("AT*{name}: string {text:?} holds a quote, a line break or a non-ASCII character")]
    BadString { name: &'static str, text: String },
}

/// `AT*PCMD` arguments: fractions in [-1, 1] of the configured maxima.
/// roll > 0 right, pitch < 0 forward (nose down), gaz > 0 up, yaw > 0
/// clockwise; `control:euler_angle_max` (0.21 rad), `control:control_vz_max`
/// (700 mm/s), `control:control_yaw` (1.75 rad/s) set the full scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pcmd {
    pub flag: i32,
    pub roll: f32,
    pub pitch: f32,
    pub gaz: f32,
    pub yaw: f32,
}

impl Pcmd {
    /// Flag 0 and zero arguments: hover in place (the firmware holds position).
    pub const HOVER: Pcmd = Pcmd {
        flag: 0,
        roll: 0.0,
        pitch: 0.0,
        gaz: 0.0,
        yaw: 0.0,
    };

    /// True when the arguments count (flag bit 0).
    pub fn progressive(&self) -> bool {
        self.flag & PCMD_PROGRESSIVE != 0
    }
}

/// One AT command: its sequence number and what it says.
#[derive(Debug, Clone, PartialEq)]
pub struct AtCommand {
    pub seq: u32,
    pub kind: AtKind,
}

#[derive(Debug, Clone, PartialEq)]
pub enum AtKind {
    /// `AT*REF=seq,bits`: take-off / land / emergency.
    Ref { bits: u32 },
    /// `AT*PCMD=seq,flag,roll,pitch,gaz,yaw`.
    Pcmd(Pcmd),
    /// `AT*PCMD_MAG=seq,flag,roll,pitch,gaz,yaw,psi,psi_accuracy` (magnetometer heading).
    PcmdMag { pcmd: Pcmd, psi: f32, psi_accuracy: f32 },
    /// `AT*FTRIM=seq`: flat trim, on the ground only.
    Ftrim,
    /// `AT*CONFIG=seq,"key","value"`.
    Config { key: String, value: String },
    /// `AT*CONFIG_IDS=seq,"session","profile","application"` (multiconfig).
    ConfigIds {
        session: String,
        profile: String,
        application: String,
    },
    /// `AT*CTRL=seq,mode,arg`: mode 5 clears the config ack.
    Ctrl { mode: u32, arg: u32 },
    /// `AT*COMWDG=seq`: resets the communication watchdog.
    Comwdg,
}

impl AtKind {
    /// The command's name on the wire.
    pub fn name(&self) -> &'static str {
        match self {
            AtKind::Ref { .. } => "REF",
            AtKind::Pcmd(_) => "PCMD",
            AtKind::PcmdMag { .. } => "PCMD_MAG",
            AtKind::Ftrim => "FTRIM",
            AtKind::Config { .. } => "CONFIG",
            AtKind::ConfigIds { .. } => "CONFIG_IDS",
            AtKind::Ctrl { .. } => "CTRL",
            AtKind::Comwdg => "COMWDG",
        }
    }
}

/// The int32 a float travels as: its IEEE-754 bits read as a signed integer.
pub fn float_arg(v: f32) -> i32 {
    v.to_bits() as i32
}

fn finite(name: &'static str, index: usize, v: f32) -> Result<f32, AtError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(AtError::NonFinite { name, index })
    }
}

fn quoted(name: &'static str, s: &str) -> Result<String, AtError> {
    if s.chars().all(|c| c.is_ascii() && c != '"' && c != '\r' && c != '\n') {
        Ok(format!("\"{s}\""))
    } else {
        Err(AtError::BadString { name, text: s.to_string() })
    }
}

fn pcmd_args(name: &'static str, p: &Pcmd) -> Result<String, AtError> {
    let mut s = p.flag.to_string();
    for (i, v) in [p.roll, p.pitch, p.gaz, p.yaw].into_iter().enumerate() {
        s.push(',');
        s.push_str(&float_arg(finite(name, i + 2, v)?).to_string());
    }
    Ok(s)
}

impl AtCommand {
    pub fn new(seq: u32, kind: AtKind) -> AtCommand {
        AtCommand { seq, kind }
    }

    /// Appends `AT*NAME=seq,...\r` to `out`. Fails on a non-finite float or
    /// a string the protocol cannot carry.
    pub fn write(&self, out: &mut String) -> Result<(), AtError> {
        let name = self.kind.name();
        let args = match &self.kind {
            AtKind::Ref { bits } => Some(bits.to_string()),
            AtKind::Pcmd(p) => Some(pcmd_args(name, p)?),
            AtKind::PcmdMag { pcmd, psi, psi_accuracy } => Some(format!(
                "{},{},{}",
                pcmd_args(name, pcmd)?,
                float_arg(finite(name, 6, *psi)?),
                float_arg(finite(name, 7, *psi_accuracy)?)
            )),
            AtKind::Ftrim | AtKind::Comwdg => None,
            AtKind::Config { key, value } => Some(format!("{},{}", quoted(name, key)?, quoted(name, value)?)),
            AtKind::ConfigIds {
                session,
                profile,
                application,
            } => Some(format!(
                "{},{},{}",
                quoted(name, session)?,
                quoted(name, profile)?,
                quoted(name, application)?
            )),
            AtKind::Ctrl { mode, arg } => Some(format!("{mode},{arg}")),
        };
        out.push_str("AT*");
        out.push_str(name);
        out.push('=');
        out.push_str(&self.seq.to_string());
        if let Some(a) = args {
            out.push(',');
            out.push_str(&a);
        }
        out.push('\r');
        Ok(())
    }

    /// The command alone, as text.
    pub fn to_text(&self) -> Result<String, AtError> {
        let mut s = String::new();
        self.write(&mut s)?;
        Ok(s)
    }
}

/// One datagram holding `commands` in order; fails past [`MAX_DATAGRAM`].
pub fn encode_datagram(commands: &[AtCommand]) -> Result<Vec<u8>, AtError> {
    let mut s = String::new();
    for c in commands {
        c.write(&mut s)?;
    }
    if s.len() > MAX_DATAGRAM {
        return Err(AtError::TooLong(s.len()));
    }
    Ok(s.into_bytes())
}

/// Splits `a,"b,c",d` at the commas outside quotes.
fn split_args(s: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut start = 0;
    let mut in_quotes = false;
    for (i, c) in s.char_indices() {
        match c {
            '"' => in_quotes = !in_quotes,
            ',' if !in_quotes => {
                out.push(&s[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    out.push(&s[start..]);
    out
}

struct Args<'a> {
    name: &'static str,
    args: Vec<&'a str>,
}

impl Args<'_> {
    fn expect(&self, want: usize) -> Result<(), AtError> {
        if self.args.len() == want {
            Ok(())
        } else {
            Err(AtError::ArgCount {
                name: self.name,
                got: self.args.len(),
                want,
            })
        }
    }

    fn bad(&self, index: usize, what: &'static str) -> AtError {
        AtError::BadArg {
            name: self.name,
            index,
            text: self.args[index].to_string(),
            what,
        }
    }

    /// Integers are read as i64 so that both the signed and the unsigned
    /// spelling of 32 bits are accepted.
    fn int(&self, index: usize) -> Result<i64, AtError> {
        let v: i64 = self.args[index].trim().parse().map_err(|_| self.bad(index, "an integer"))?;
        if (i32::MIN as i64..=u32::MAX as i64).contains(&v) {
            Ok(v)
        } else {
            Err(self.bad(index, "a 32-bit integer"))
        }
    }

    fn u32(&self, index: usize) -> Result<u32, AtError> {
        let v = self.int(index)?;
        if v < 0 {
            // A negative REF or CTRL argument is the signed spelling of its bits.
            Ok(v as i32 as u32)
        } else {
            Ok(v as u32)
        }
    }

    fn i32(&self, index: usize) -> Result<i32, AtError> {
        Ok(self.u32(index)? as i32)
    }

    fn float(&self, index: usize) -> Result<f32, AtError> {
        let v = f32::from_bits(self.u32(index)?);
        finite(self.name, index, v)
    }

    fn string(&self, index: usize) -> Result<String, AtError> {
        let s = self.args[index];
        match s.strip_prefix('"').and_then(|r| r.strip_suffix('"')) {
            Some(inner) if !inner.contains('"') => Ok(inner.to_string()),
            _ => Err(self.bad(index, "a quoted string")),
        }
    }

    fn pcmd(&self) -> Result<Pcmd, AtError> {
        Ok(Pcmd {
            flag: self.i32(1)?,
            roll: self.float(2)?,
            pitch: self.float(3)?,
            gaz: self.float(4)?,
            yaw: self.float(5)?,
        })
    }
}

fn static_name(name: &str) -> Option<&'static str> {
    Some(match name {
        "REF" => "REF",
        "PCMD" => "PCMD",
        "PCMD_MAG" => "PCMD_MAG",
        "FTRIM" => "FTRIM",
        "CONFIG" => "CONFIG",
        "CONFIG_IDS" => "CONFIG_IDS",
        "CTRL" => "CTRL",
        "COMWDG" => "COMWDG",
        _ => return None,
    })
}

/// Parses one command without its carriage return.
pub fn parse_command(text: &str) -> Result<AtCommand, AtError> {
    let body = text.strip_prefix("AT*").ok_or_else(|| AtError::Malformed(text.to_string()))?;
    let (name, rest) = body.split_once('=').ok_or_else(|| AtError::Malformed(text.to_string()))?;
    let name = static_name(name).ok_or_else(|| AtError::Unknown(name.to_string()))?;
    let a = Args {
        name,
        args: split_args(rest),
    };
    let seq = a.u32(0)?;
    let kind = match name {
        "REF" => {
            a.expect(2)?;
            AtKind::Ref { bits: a.u32(1)? }
        }
        "PCMD" => {
            a.expect(6)?;
            AtKind::Pcmd(a.pcmd()?)
        }
        "PCMD_MAG" => {
            a.expect(8)?;
            AtKind::PcmdMag {
                pcmd: a.pcmd()?,
                psi: a.float(6)?,
                psi_accuracy: a.float(7)?,
            }
        }
        "FTRIM" => {
            a.expect(1)?;
            AtKind::Ftrim
        }
        "COMWDG" => {
            a.expect(1)?;
            AtKind::Comwdg
        }
        "CONFIG" => {
            a.expect(3)?;
            AtKind::Config {
                key: a.string(1)?,
                value: a.string(2)?,
            }
        }
        "CONFIG_IDS" => {
            a.expect(4)?;
            AtKind::ConfigIds {
                session: a.string(1)?,
                profile: a.string(2)?,
                application: a.string(3)?,
            }
        }
        _ => {
            // CTRL; the SDK sends `AT*CTRL=seq,mode,0`.
            a.expect(3)?;
            AtKind::Ctrl {
                mode: a.u32(1)?,
                arg: a.u32(2)?,
            }
        }
    };
    Ok(AtCommand { seq, kind })
}

/// Parses a datagram into its commands, each on its own: one bad command
/// does not hide the good ones around it. A datagram over 1024 bytes or not
/// ASCII is one error.
pub fn parse_datagram(bytes: &[u8]) -> Vec<Result<AtCommand, AtError>> {
    if bytes.len() > MAX_DATAGRAM {
        return vec![Err(AtError::TooLong(bytes.len()))];
    }
    let Ok(text) = std::str::from_utf8(bytes) else {
        return vec![Err(AtError::NotAscii)];
    };
    if !text.is_ascii() {
        return vec![Err(AtError::NotAscii)];
    }
    let mut pieces: Vec<&str> = text.split('\r').collect();
    // The text after the last '\r' is empty for a well-formed datagram.
    let tail = pieces.pop().unwrap_or("");
    let mut out: Vec<Result<AtCommand, AtError>> = pieces
        .into_iter()
        // Some clients put "\r\n" or stray newlines between commands.
        .map(|p| p.trim_matches('\n'))
        .filter(|p| !p.is_empty())
        .map(parse_command)
        .collect();
    let tail = tail.trim_matches('\n');
    if !tail.is_empty() {
        out.push(Err(AtError::Unterminated(tail.to_string())));
    }
    out
}

fn fraction(v: f64) -> f32 {
    if v.is_finite() {
        // + 0.0 turns -0.0 into 0.0, which travels as "0" like other clients send it.
        (v.clamp(-1.0, 1.0) as f32) + 0.0
    } else {
        0.0
    }
}

/// `AT*PCMD` arguments for the paper's command `u = [u_x, u_y, u_z, u_psi]`
/// (body x forward, y left, z up, yaw counter-clockwise; each in [-1, 1]):
/// pitch = -u_x, roll = -u_y, gaz = u_z, yaw = -u_psi. Each entry is clamped
/// to [-1, 1] and a non-finite one is sent as 0, so no NaN reaches the
/// drone. The flag is always 1: u = 0 asks for level attitude, not for the
/// firmware's position hold (that is [`Pcmd::HOVER`]).
pub fn pcmd_from_paper(u: [f64; 4]) -> Pcmd {
    Pcmd {
        flag: PCMD_PROGRESSIVE,
        pitch: fraction(-u[0]),
        roll: fraction(-u[1]),
        gaz: fraction(u[2]),
        yaw: fraction(-u[3]),
    }
}

/// The inverse of [`pcmd_from_paper`], clamped to [-1, 1]; `None` when the
/// flag says hover.
pub fn paper_from_pcmd(p: &Pcmd) -> Option<[f64; 4]> {
    if !p.progressive() {
        return None;
    }
    let f = |v: f32| if v.is_finite() { (v as f64).clamp(-1.0, 1.0) } else { 0.0 };
    Some([-f(p.pitch), -f(p.roll), f(p.gaz), -f(p.yaw)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn one(text: &str) -> AtCommand {
        let mut v = parse_datagram(text.as_bytes());
        assert_eq!(v.len(), 1, "{text:?}");
        v.pop().unwrap().unwrap()
    }

    #[test]
    fn golden_floats_and_ref_bits() {
        assert_eq!(float_arg(-0.8), -1085485875);
        assert_eq!(float_arg(0.0), 0);
        assert_eq!(float_arg(0.5), 1056964608);
        assert_eq!(REF_CONSTANT_BITS, 290717696);
        assert_eq!(REF_CONSTANT_BITS | REF_TAKEOFF, 290718208);
        assert_eq!(REF_CONSTANT_BITS | REF_EMERGENCY, 290717952);
    }

    #[test]
    fn golden_commands() {
        let cases = [
            (
                AtKind::Ref {
                    bits: REF_CONSTANT_BITS | REF_TAKEOFF,
                },
                "AT*REF=1,290718208\r",
            ),
            (AtKind::Ref { bits: REF_CONSTANT_BITS }, "AT*REF=1,290717696\r"),
            (
                AtKind::Pcmd(Pcmd {
                    flag: 1,
                    roll: -0.8,
                    pitch: 0.5,
                    gaz: 0.0,
                    yaw: 0.0,
                }),
                "AT*PCMD=1,1,-1085485875,1056964608,0,0\r",
            ),
            (
                AtKind::PcmdMag {
                    pcmd: Pcmd::HOVER,
                    psi: 0.5,
                    psi_accuracy: -0.8,
                },
                "AT*PCMD_MAG=1,0,0,0,0,0,1056964608,-1085485875\r",
            ),
            (AtKind::Ftrim, "AT*FTRIM=1\r"),
            (AtKind::Comwdg, "AT*COMWDG=1\r"),
            (
                AtKind::Config {
                    key: "general:navdata_demo".into(),
                    value: "TRUE".into(),
                },
                "AT*CONFIG=1,\"general:navdata_demo\",\"TRUE\"\r",
            ),
            (
                AtKind::ConfigIds {
                    session: "d2e081a3".into(),
                    profile: "be27e2e4".into(),
                    application: "d87f7e0c".into(),
                },
                "AT*CONFIG_IDS=1,\"d2e081a3\",\"be27e2e4\",\"d87f7e0c\"\r",
            ),
            (AtKind::Ctrl { mode: 5, arg: 0 }, "AT*CTRL=1,5,0\r"),
        ];
        for (kind, text) in cases {
            let cmd = AtCommand::new(1, kind);
            assert_eq!(cmd.to_text().unwrap(), text);
            assert_eq!(one(text), cmd, "{text:?}");
        }
    }

    #[test]
    fn several_commands_per_datagram_and_bad_ones_alone() {
        let text = "AT*REF=7,290718208\rAT*BOGUS=8,1\rAT*PCMD=9,1,0,0,0\rAT*COMWDG=10\r";
        let v = parse_datagram(text.as_bytes());
        assert_eq!(v.len(), 4);
        assert_eq!(v[0].as_ref().unwrap().seq, 7);
        assert_eq!(v[1], Err(AtError::Unknown("BOGUS".into())));
        assert!(matches!(
            v[2],
            Err(AtError::ArgCount {
                name: "PCMD",
                got: 5,
                want: 6
            })
        ));
        assert_eq!(v[3].as_ref().unwrap().kind, AtKind::Comwdg);
    }

    #[test]
    fn config_values_may_hold_commas() {
        let c = one("AT*CONFIG=3,\"leds:leds_anim\",\"9,1073741824,3\"\r");
        assert_eq!(
            c.kind,
            AtKind::Config {
                key: "leds:leds_anim".into(),
                value: "9,1073741824,3".into()
            }
        );
    }

    #[test]
    fn bad_input_is_an_error() {
        let long = "AT*COMWDG=1\r".repeat(100);
        assert_eq!(parse_datagram(long.as_bytes()), vec![Err(AtError::TooLong(long.len()))]);
        assert_eq!(parse_datagram(&[0xff, 0x41]), vec![Err(AtError::NotAscii)]);
        assert!(matches!(parse_datagram(b"AT*REF=1,0")[..], [Err(AtError::Unterminated(_))]));
        assert!(matches!(parse_datagram(b"REF=1,0\r")[..], [Err(AtError::Malformed(_))]));
        assert!(matches!(parse_datagram(b"AT*REF=x,0\r")[..], [Err(AtError::BadArg { .. })]));
        assert!(matches!(
            parse_datagram(b"AT*REF=1,99999999999\r")[..],
            [Err(AtError::BadArg { .. })]
        ));
        assert!(matches!(
            parse_datagram(b"AT*CONFIG=1,key,\"v\"\r")[..],
            [Err(AtError::BadArg { .. })]
        ));
        // NaN bits (0x7fc00000) in a float argument.
        assert!(matches!(
            parse_datagram(b"AT*PCMD=1,1,2143289344,0,0,0\r")[..],
            [Err(AtError::NonFinite { index: 2, .. })]
        ));
        assert!(parse_datagram(b"").is_empty());
        let nan = AtCommand::new(
            1,
            AtKind::Pcmd(Pcmd {
                gaz: f32::NAN,
                ..Pcmd::HOVER
            }),
        );
        assert!(matches!(nan.to_text(), Err(AtError::NonFinite { .. })));
        let quote = AtCommand::new(
            1,
            AtKind::Config {
                key: "a\"b".into(),
                value: String::new(),
            },
        );
        assert!(matches!(quote.to_text(), Err(AtError::BadString { .. })));
        let many: Vec<_> = (0..100).map(|i| AtCommand::new(i, AtKind::Comwdg)).collect();
        assert!(matches!(encode_datagram(&many), Err(AtError::TooLong(_))));
    }

    #[test]
    fn unsigned_and_signed_spellings_agree() {
        assert_eq!(one("AT*PCMD=1,1,3209481421,0,0,0\r"), one("AT*PCMD=1,1,-1085485875,0,0,0\r"));
    }

    #[test]
    fn paper_mapping() {
        let p = pcmd_from_paper([0.5, 0.25, -0.75, 0.1]);
        assert_eq!(p.flag, 1);
        assert_eq!((p.pitch, p.roll, p.gaz, p.yaw), (-0.5, -0.25, -0.75, -0.1));
        let p = pcmd_from_paper([3.0, -2.0, f64::NAN, f64::INFINITY]);
        assert_eq!((p.pitch, p.roll, p.gaz, p.yaw), (-1.0, 1.0, 0.0, 0.0));
        // u = 0 travels as "0", not as the bits of -0.0.
        let zero = AtCommand::new(1, AtKind::Pcmd(pcmd_from_paper([0.0; 4])));
        assert_eq!(zero.to_text().unwrap(), "AT*PCMD=1,1,0,0,0,0\r");
        assert_eq!(paper_from_pcmd(&Pcmd::HOVER), None);
        let back = paper_from_pcmd(&pcmd_from_paper([0.5, 0.25, -0.75, 0.1])).unwrap();
        for (a, b) in back.iter().zip([0.5, 0.25, -0.75, 0.1]) {
            assert!((a - b).abs() < 1e-7);
        }
    }

    fn ascii_string() -> impl Strategy<Value = String> {
        "[a-zA-Z0-9:_ .,-]{0,20}"
    }

    fn finite_f32() -> impl Strategy<Value = f32> + Clone {
        prop::num::f32::NORMAL | prop::num::f32::ZERO | prop::num::f32::SUBNORMAL
    }

    fn pcmd() -> impl Strategy<Value = Pcmd> {
        (any::<i32>(), finite_f32(), finite_f32(), finite_f32(), finite_f32()).prop_map(|(flag, roll, pitch, gaz, yaw)| Pcmd {
            flag,
            roll,
            pitch,
            gaz,
            yaw,
        })
    }

    fn kind() -> impl Strategy<Value = AtKind> {
        prop_oneof![
            any::<u32>().prop_map(|bits| AtKind::Ref { bits }),
            pcmd().prop_map(AtKind::Pcmd),
            (pcmd(), finite_f32(), finite_f32()).prop_map(|(pcmd, psi, psi_accuracy)| AtKind::PcmdMag { pcmd, psi, psi_accuracy }),
            Just(AtKind::Ftrim),
            Just(AtKind::Comwdg),
            (ascii_string(), ascii_string()).prop_map(|(key, value)| AtKind::Config { key, value }),
            (ascii_string(), ascii_string(), ascii_string()).prop_map(|(session, profile, application)| {
                AtKind::ConfigIds {
                    session,
                    profile,
                    application,
                }
            }),
            (any::<u32>(), any::<u32>()).prop_map(|(mode, arg)| AtKind::Ctrl { mode, arg }),
        ]
    }

    proptest! {
        #[test]
        fn round_trip(cmds in prop::collection::vec((any::<u32>(), kind()), 0..8)) {
            let cmds: Vec<AtCommand> = cmds.into_iter().map(|(s, k)| AtCommand::new(s, k)).collect();
            let bytes = encode_datagram(&cmds).unwrap();
            let back: Vec<AtCommand> = parse_datagram(&bytes).into_iter().map(|r| r.unwrap()).collect();
            // Compare through the bits so that 0.0 and -0.0 stay distinct.
            prop_assert_eq!(format!("{back:?}"), format!("{cmds:?}"));
        }

        #[test]
        fn garbage_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..1100)) {
            let _ = parse_datagram(&bytes);
        }

        #[test]
        fn ascii_garbage_never_panics(text in "(AT\\*[A-Z_]{0,10}=[-0-9,\"a-z]{0,30}\r?){0,5}") {
            let _ = parse_datagram(text.as_bytes());
        }
    }
}
