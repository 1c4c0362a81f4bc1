//! MAVLink 2 message signing on ground-station links (the MAVLink signing
//! spec): a 13-byte block after the CRC, link id, a 48-bit timestamp in
//! 10 us units since 2015-01-01 UTC, and the first 48 bits of
//! SHA-256(secret key, header, payload, CRC, link id, timestamp). Frames are
//! accepted only with a valid signature whose timestamp is newer than the
//! last one of its (system, component, link) stream, and for a new stream
//! not more than a minute older than the newest timestamp seen.
//!
//! [`Guard`] applies this to every frame from a ground station before the
//! router sees it (signing on: only valid frames are routed); [`Signer`]
//! signs our frames and the autopilot's we forward, of any message id.
//!
//! The hash is the `sha2` crate's; the signing block, the timestamps and
//! the replay rules here follow the spec and are checked against
//! pymavlink's signed frames (`tests/suite/gcs_mission.rs`, `tests/suite/gcs_raw_routing.rs`).

use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

const SIGNATURE_LEN: usize = 13;
const HEADER_LEN: usize = 10;
const IFLAG_SIGNED: u8 = 0x01;
/// 2015-01-01T00:00:00Z in Unix seconds.
const EPOCH_2015_S: u64 = 1_420_070_400;
/// A new stream may start at most this far (10 us units: 60 s) behind.
const NEW_STREAM_WINDOW: u64 = 6_000_000;

/// Why a key file is refused.
#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    #[error("signing key {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("signing key {path} is readable by group or others (mode {mode:o}); chmod 600 it")]
    Permissions { path: PathBuf, mode: u32 },
    #[error("signing key {path}: {reason}")]
    Format { path: PathBuf, reason: String },
}

/// Read a 32-byte key: the raw bytes, or 64 hex digits (whitespace ignored).
/// Refused when the file is readable by group or others.
pub fn read_key(path: &Path) -> Result<[u8; 32], SigningError> {
    let meta = std::fs::metadata(path).map_err(|source| SigningError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(SigningError::Permissions {
                path: path.to_path_buf(),
                mode,
            });
        }
    }
    let bytes = std::fs::read(path).map_err(|source| SigningError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_key(&bytes).map_err(|reason| SigningError::Format {
        path: path.to_path_buf(),
        reason,
    })
}

fn parse_key(bytes: &[u8]) -> Result<[u8; 32], String> {
    if bytes.len() == 32 {
        let mut k = [0u8; 32];
        k.copy_from_slice(bytes);
        return Ok(k);
    }
    let text: String = String::from_utf8_lossy(bytes).chars().filter(|c| !c.is_whitespace()).collect();
    if text.len() != 64 || !text.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err(format!("{} bytes: give 32 raw bytes or 64 hex digits", bytes.len()));
    }
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
    }
    Ok(k)
}

/// Signing timestamp (10 us since 2015) of a Unix time in microseconds.
pub fn timestamp_of_unix_micros(us: u64) -> u64 {
    us.saturating_sub(EPOCH_2015_S * 1_000_000) / 10
}

fn signature(key: &[u8; 32], frame_to_timestamp: &[u8]) -> [u8; 6] {
    let mut h = Sha256::new();
    h.update(key);
    h.update(frame_to_timestamp);
    let d = h.finalize();
    let mut s = [0u8; 6];
    s.copy_from_slice(&d[..6]);
    s
}

/// Signs our frames (monotonic timestamps, one link id).
#[derive(Debug, Clone)]
pub struct Signer {
    key: [u8; 32],
    link_id: u8,
    last: u64,
}

impl Signer {
    pub fn new(key: [u8; 32], link_id: u8) -> Signer {
        Signer { key, link_id, last: 0 }
    }

    /// Turn an unsigned MAVLink 2 frame into a signed one (flag set, CRC
    /// corrected, block appended). Other frames are left as they are.
    /// Any message id: the frames of the autopilot we forward include ids
    /// our dialect does not know (see [`crc_with_signed_flag`]).
    pub fn sign(&mut self, frame: &mut Vec<u8>, unix_micros: u64) {
        if frame.len() < HEADER_LEN + 2 || frame[0] != 0xFD || frame[2] & IFLAG_SIGNED != 0 {
            return;
        }
        let len = frame[1] as usize;
        let crc_at = HEADER_LEN + len;
        if frame.len() != crc_at + 2 {
            return;
        }
        let crc = u16::from_le_bytes([frame[crc_at], frame[crc_at + 1]]);
        let crc = crc_with_signed_flag(crc, len);
        frame[2] |= IFLAG_SIGNED;
        frame[crc_at..crc_at + 2].copy_from_slice(&crc.to_le_bytes());
        let ts = timestamp_of_unix_micros(unix_micros).max(self.last + 1);
        self.last = ts;
        frame.push(self.link_id);
        frame.extend_from_slice(&ts.to_le_bytes()[..6]);
        let sig = signature(&self.key, frame);
        frame.extend_from_slice(&sig);
    }
}

/// The CRC of a MAVLink 2 frame of `payload_len` bytes once its
/// signed flag is set, from its CRC without it, for any message id.
/// The CRC (X.25, no final xor) is affine over GF(2): for two inputs of
/// one length, crc(a) ^ crc(b) = crc(a ^ b) ^ crc(0). Setting the flag
/// flips one bit of the checked bytes, so the CRC moves by the same
/// amount whatever the message and its CRC extra (unknown to us for
/// another dialect's message) are.
fn crc_with_signed_flag(crc: u16, payload_len: usize) -> u16 {
    // Checked bytes: header from `len` (9), payload, then the CRC extra.
    let n = HEADER_LEN - 1 + payload_len;
    let zeros = [0u8; HEADER_LEN - 1 + 255];
    let mut flag = zeros;
    flag[1] = IFLAG_SIGNED; // incompat_flags, right after `len`
    crc ^ ::mavlink::calculate_crc(&flag[..n], 0) ^ ::mavlink::calculate_crc(&zeros[..n], 0)
}

/// What a received frame's signature says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Valid,
    Unsigned,
    BadSignature,
    Replayed,
}

/// Checks received frames: signature, then timestamp per stream.
#[derive(Debug, Clone)]
pub struct Verifier {
    key: [u8; 32],
    streams: HashMap<(u8, u8, u8), u64>,
    newest: u64,
}

impl Verifier {
    pub fn new(key: [u8; 32]) -> Verifier {
        Verifier {
            key,
            streams: HashMap::new(),
            newest: 0,
        }
    }

    /// Signed with our key (a replay too): without it a frame teaches the
    /// router nothing, so a stranger using a ground station's ids cannot
    /// draw its traffic (our ACKs, telemetry) to itself.
    pub fn authentic(&self, frame: &[u8]) -> bool {
        if frame.len() < HEADER_LEN + 2 + SIGNATURE_LEN || frame[0] != 0xFD || frame[2] & IFLAG_SIGNED == 0 {
            return false;
        }
        let sig_at = frame.len() - 6;
        signature(&self.key, &frame[..sig_at]) == frame[sig_at..]
    }

    /// Check one whole frame (as the decoder returns it: with its signature block).
    pub fn check(&mut self, frame: &[u8]) -> Verdict {
        if frame.len() < HEADER_LEN + 2 + SIGNATURE_LEN || frame[0] != 0xFD || frame[2] & IFLAG_SIGNED == 0 {
            return Verdict::Unsigned;
        }
        if !self.authentic(frame) {
            return Verdict::BadSignature;
        }
        let sig_at = frame.len() - 6;
        let link = frame[sig_at - 7];
        let mut ts_bytes = [0u8; 8];
        ts_bytes[..6].copy_from_slice(&frame[sig_at - 6..sig_at]);
        let ts = u64::from_le_bytes(ts_bytes);
        let stream = (frame[5], frame[6], link);
        match self.streams.get(&stream) {
            Some(last) if ts <= *last => return Verdict::Replayed,
            None if ts + NEW_STREAM_WINDOW < self.newest => return Verdict::Replayed,
            _ => {}
        }
        // Bounded: a flood of forged (system, component, link) streams
        // would need our key, but keep memory finite regardless.
        if self.streams.len() >= MAX_STREAMS && !self.streams.contains_key(&stream) {
            let oldest = self.streams.iter().min_by_key(|(_, t)| **t).map(|(k, _)| *k);
            if let Some(k) = oldest {
                self.streams.remove(&k);
            }
        }
        self.streams.insert(stream, ts);
        self.newest = self.newest.max(ts);
        Verdict::Valid
    }
}

/// Replay-protection streams kept (MAVLink's (system, component, link)).
const MAX_STREAMS: usize = 4096;

/// What happens to one frame from a ground station.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Admission {
    /// The signature's verdict.
    pub verdict: Verdict,
    /// Routed on (to the autopilot, other ground stations, the bridge).
    pub route: bool,
    /// Signed with our key (a replay too): may teach the router where its
    /// sender is.
    pub trusted: bool,
}

/// The gate in front of the router when signing is on: a frame from a
/// ground station that is unsigned, badly signed or replayed is dropped
/// before routing, so that nobody without the key reaches the autopilot
/// through us (its own link to us is usually unsigned). `allow_unsigned`
/// routes every frame again (the bridge's own commands still need a
/// valid signature). Pure: no I/O, no clock.
#[derive(Debug, Clone)]
pub struct Guard {
    verifier: Verifier,
    allow_unsigned: bool,
}

impl Guard {
    pub fn new(key: [u8; 32], allow_unsigned: bool) -> Guard {
        Guard {
            verifier: Verifier::new(key),
            allow_unsigned,
        }
    }

    pub fn admit(&mut self, frame: &[u8]) -> Admission {
        let verdict = self.verifier.check(frame);
        Admission {
            verdict,
            route: verdict == Verdict::Valid || self.allow_unsigned,
            trusted: matches!(verdict, Verdict::Valid | Verdict::Replayed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::mavlink::dialects::common::*;

    fn hex(d: &[u8]) -> String {
        d.iter().map(|b| format!("{b:02x}")).collect()
    }

    fn sha(data: &[u8]) -> String {
        hex(&Sha256::digest(data))
    }

    #[test]
    fn sha256_matches_the_fips_vectors() {
        assert_eq!(sha(b""), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
        assert_eq!(sha(b"abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
        assert_eq!(
            sha(b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
            "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"
        );
        assert_eq!(
            sha(&vec![b'a'; 1_000_000]),
            "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"
        );
    }

    fn command_frame() -> Vec<u8> {
        crate::codec::mavlink::encode(
            ::mavlink::MavlinkVersion::V2,
            ::mavlink::MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 7,
            },
            &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_USER_5,
                target_system: 1,
                target_component: 191,
                ..Default::default()
            }),
        )
    }

    #[test]
    fn signed_frames_verify_and_tampering_or_replay_is_refused() {
        let key = [7u8; 32];
        let mut signer = Signer::new(key, 3);
        let mut verifier = Verifier::new(key);
        let t = (EPOCH_2015_S + 100_000_000) * 1_000_000;
        let mut f = command_frame();
        assert_eq!(verifier.check(&f), Verdict::Unsigned);
        signer.sign(&mut f, t);
        assert_eq!(f.len(), command_frame().len() + SIGNATURE_LEN);
        // Our decoder accepts the signed frame (CRC recomputed with the flag).
        let mut d = crate::codec::mavlink::FrameDecoder::new();
        let mut out = Vec::new();
        crate::codec::mavlink::decode_datagram(&mut d, &f, &mut out);
        assert_eq!(out.len(), 1, "{:?}", d.stats());
        assert_eq!(verifier.check(&f), Verdict::Valid);
        assert_eq!(verifier.check(&f), Verdict::Replayed, "the same frame again");
        let mut g = command_frame();
        signer.sign(&mut g, t);
        assert_eq!(verifier.check(&g), Verdict::Valid, "the next timestamp");
        let mut bad = command_frame();
        Signer::new([8u8; 32], 3).sign(&mut bad, t + 10_000_000);
        assert_eq!(verifier.check(&bad), Verdict::BadSignature);
        let mut flipped = g.clone();
        let n = flipped.len();
        flipped[n - 1] ^= 1;
        assert_eq!(verifier.check(&flipped), Verdict::BadSignature);
        // A new stream (another link id) far in the past: a replay of an old capture.
        let mut old = command_frame();
        Signer::new(key, 9).sign(&mut old, t - 120_000_000);
        assert_eq!(verifier.check(&old), Verdict::Replayed);
        // What may teach the router: our key's signature, replayed or not.
        assert!(verifier.authentic(&f) && verifier.authentic(&old));
        assert!(!verifier.authentic(&bad) && !verifier.authentic(&flipped) && !verifier.authentic(&command_frame()));
    }

    #[test]
    fn signing_corrects_the_crc_without_knowing_the_message() {
        // A known message: the CRC our decoder checks with its CRC extra.
        let key = [5u8; 32];
        let mut f = command_frame();
        Signer::new(key, 1).sign(&mut f, (EPOCH_2015_S + 10) * 1_000_000);
        let crc_at = HEADER_LEN + f[1] as usize;
        let extra = <MavMessage as ::mavlink::Message>::extra_crc(76);
        assert_eq!(
            u16::from_le_bytes([f[crc_at], f[crc_at + 1]]),
            ::mavlink::calculate_crc(&f[1..crc_at], extra)
        );
        // An id of another dialect, CRC extra 0x5A (pretend): the corrected
        // CRC is the one computed from scratch with that extra, at every length.
        for len in [1usize, 22, 255] {
            let mut g = vec![0xFD, len as u8, 0, 0, 4, 1, 1, 193, 0, 0];
            g.extend((0..len).map(|i| (i * 31 + 7) as u8));
            let crc = ::mavlink::calculate_crc(&g[1..], 0x5A);
            g.extend(crc.to_le_bytes());
            let mut verifier = Verifier::new(key);
            Signer::new(key, 1).sign(&mut g, (EPOCH_2015_S + 10) * 1_000_000);
            let at = HEADER_LEN + len;
            assert_eq!(
                u16::from_le_bytes([g[at], g[at + 1]]),
                ::mavlink::calculate_crc(&g[1..at], 0x5A),
                "len {len}"
            );
            assert_eq!(verifier.check(&g), Verdict::Valid);
        }
    }

    #[test]
    fn the_guard_routes_only_valid_frames_unless_told() {
        let key = [9u8; 32];
        let t = (EPOCH_2015_S + 1_000) * 1_000_000;
        let mut signed = command_frame();
        Signer::new(key, 1).sign(&mut signed, t);
        let mut wrong = command_frame();
        Signer::new([1u8; 32], 1).sign(&mut wrong, t);
        for allow_unsigned in [false, true] {
            let mut g = Guard::new(key, allow_unsigned);
            let a = g.admit(&command_frame());
            assert_eq!((a.verdict, a.route, a.trusted), (Verdict::Unsigned, allow_unsigned, false));
            let a = g.admit(&wrong);
            assert_eq!((a.verdict, a.route, a.trusted), (Verdict::BadSignature, allow_unsigned, false));
            let a = g.admit(&signed);
            assert_eq!((a.verdict, a.route, a.trusted), (Verdict::Valid, true, true));
            let a = g.admit(&signed);
            assert_eq!((a.verdict, a.route, a.trusted), (Verdict::Replayed, allow_unsigned, true));
        }
    }

    #[test]
    fn key_files_readable_by_others_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("key");
        std::fs::write(&p, "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n").unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
            let e = read_key(&p).unwrap_err().to_string();
            assert!(e.contains("chmod 600"), "{e}");
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        let k = read_key(&p).unwrap();
        assert_eq!(k[1], 0x11);
        std::fs::write(&p, "short").unwrap();
        assert!(read_key(&p).unwrap_err().to_string().contains("64 hex digits"));
    }
}
