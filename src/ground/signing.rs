//! MAVLink 2 message signing on ground-station links (the MAVLink signing
//! spec): a 13-byte block after the CRC, link id, a 48-bit timestamp in
//! 10 us units since 2015-01-01 UTC, and the first 48 bits of
//! SHA-256(secret key, header, payload, CRC, link id, timestamp). Frames are
//! accepted only with a valid signature whose timestamp is newer than the
//! last one of its (system, component, link) stream, not more than
//! [`FUTURE_WINDOW`] ahead of our clock, and for a new stream not more than
//! a minute behind our clock (so a capture does not replay after a
//! restart, and one client's far-future timestamp locks nobody out). A
//! clock before 2015 (a companion without RTC or GPS time) is warned about
//! at start; the newest timestamp seen is then the reference, as before.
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
/// A timestamp may be at most this far (10 us units: 5 min) ahead of our clock.
pub const FUTURE_WINDOW: u64 = 30_000_000;
/// Larger key files are refused unread.
const KEY_FILE_MAX: u64 = 4096;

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
/// The file is opened once, without following a symbolic link, and checked
/// on the open file (a regular file, not readable by group or others), so
/// that what is checked is what is read.
pub fn read_key(path: &Path) -> Result<[u8; 32], SigningError> {
    use std::io::Read;
    let read_err = |source| SigningError::Read {
        path: path.to_path_buf(),
        source,
    };
    let mut open = std::fs::OpenOptions::new();
    open.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        open.custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC);
    }
    let file = open.open(path).map_err(|e| {
        if e.raw_os_error() == Some(libc::ELOOP) {
            read_err(std::io::Error::other("a symbolic link (refused: give the key file itself)"))
        } else {
            read_err(e)
        }
    })?;
    let meta = file.metadata().map_err(read_err)?;
    if !meta.is_file() {
        return Err(read_err(std::io::Error::other("not a regular file")));
    }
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
    let mut bytes = Vec::new();
    file.take(KEY_FILE_MAX + 1).read_to_end(&mut bytes).map_err(read_err)?;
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

/// The signing timestamp of a Unix time in microseconds, `None` before
/// 2015 (a clock that was never set: no reference to check timestamps by).
pub fn clock_timestamp(unix_micros: u64) -> Option<u64> {
    (unix_micros > EPOCH_2015_S * 1_000_000).then(|| timestamp_of_unix_micros(unix_micros))
}

/// Equal, in a time that does not depend on where they differ.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let diff = a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y));
    std::hint::black_box(diff) == 0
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

/// Signs our frames (monotonic timestamps, one link id). Prints without its key.
#[derive(Clone)]
pub struct Signer {
    key: [u8; 32],
    link_id: u8,
    last: u64,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signer")
            .field("link_id", &self.link_id)
            .field("last", &self.last)
            .finish_non_exhaustive()
    }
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

/// Checks received frames: signature, then timestamp per stream. Prints
/// without its key.
#[derive(Clone)]
pub struct Verifier {
    key: [u8; 32],
    streams: HashMap<(u8, u8, u8), u64>,
    newest: u64,
    /// Our clock as a signing timestamp (see [`Verifier::set_clock`]).
    clock: Option<u64>,
}

impl std::fmt::Debug for Verifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Verifier")
            .field("streams", &self.streams.len())
            .field("newest", &self.newest)
            .field("clock", &self.clock)
            .finish_non_exhaustive()
    }
}

impl Verifier {
    pub fn new(key: [u8; 32]) -> Verifier {
        Verifier {
            key,
            streams: HashMap::new(),
            newest: 0,
            clock: None,
        }
    }

    /// Our clock now, as a signing timestamp ([`clock_timestamp`]; `None`:
    /// a clock before 2015). With a clock, a new stream must start within a
    /// minute of it and no timestamp may be more than [`FUTURE_WINDOW`]
    /// ahead; without, the newest timestamp seen is the reference.
    pub fn set_clock(&mut self, now: Option<u64>) {
        self.clock = now;
    }

    /// Signed with our key (a replay too): without it a frame teaches the
    /// router nothing, so a stranger using a ground station's ids cannot
    /// draw its traffic (our ACKs, telemetry) to itself.
    pub fn authentic(&self, frame: &[u8]) -> bool {
        if frame.len() < HEADER_LEN + 2 + SIGNATURE_LEN || frame[0] != 0xFD || frame[2] & IFLAG_SIGNED == 0 {
            return false;
        }
        let sig_at = frame.len() - 6;
        constant_time_eq(&signature(&self.key, &frame[..sig_at]), &frame[sig_at..])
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
        if self.clock.is_some_and(|now| ts > now + FUTURE_WINDOW) {
            return Verdict::Replayed;
        }
        let reference = self.clock.unwrap_or(self.newest);
        match self.streams.get(&stream) {
            Some(last) if ts <= *last => return Verdict::Replayed,
            None if ts + NEW_STREAM_WINDOW < reference => return Verdict::Replayed,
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
    /// The signature's verdict (`Replayed` also for a timestamp out of the
    /// window around our clock).
    pub verdict: Verdict,
    /// Routed on (to the autopilot, other ground stations, the bridge).
    pub route: bool,
    /// A valid signature: may teach the router where its sender is (a
    /// replay may not, or a captured frame resent from elsewhere would draw
    /// the ground station's traffic there).
    pub trusted: bool,
}

/// The gate in front of the router when signing is on: a frame from a
/// ground station that is unsigned, badly signed or replayed is dropped
/// before routing, so that nobody without the key reaches the autopilot
/// through us (its own link to us is usually unsigned). `allow_unsigned`
/// routes unsigned frames again (badly signed and replayed ones are still
/// dropped; the bridge's own commands still need a valid signature).
/// Pure: no I/O, no clock (the caller sets it, [`Guard::set_clock`]).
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

    /// See [`Verifier::set_clock`].
    pub fn set_clock(&mut self, now: Option<u64>) {
        self.verifier.set_clock(now);
    }

    pub fn admit(&mut self, frame: &[u8]) -> Admission {
        let verdict = self.verifier.check(frame);
        Admission {
            verdict,
            route: verdict == Verdict::Valid || (self.allow_unsigned && verdict == Verdict::Unsigned),
            trusted: verdict == Verdict::Valid,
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
        // Our key's signature, replayed or not.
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
            // allow_unsigned admits unsigned frames only: a bad signature
            // or a replay is an attack, not an old ground station.
            let a = g.admit(&wrong);
            assert_eq!((a.verdict, a.route, a.trusted), (Verdict::BadSignature, false, false));
            let a = g.admit(&signed);
            assert_eq!((a.verdict, a.route, a.trusted), (Verdict::Valid, true, true));
            let a = g.admit(&signed);
            assert_eq!((a.verdict, a.route, a.trusted), (Verdict::Replayed, false, false));
        }
    }

    #[test]
    fn after_a_restart_a_capture_does_not_replay_and_the_future_is_bounded() {
        let key = [4u8; 32];
        let now_us = (EPOCH_2015_S + 400_000_000) * 1_000_000;
        let now = clock_timestamp(now_us).unwrap();
        // A PARAM_SET-like frame captured ten minutes before the restart.
        let mut capture = command_frame();
        Signer::new(key, 1).sign(&mut capture, now_us - 600_000_000);
        // A fresh verifier (the restart), with the clock: refused.
        let mut v = Verifier::new(key);
        v.set_clock(Some(now));
        assert_eq!(v.check(&capture), Verdict::Replayed, "an old capture replayed after a restart");
        // A client an hour ahead is refused, and locks nobody out.
        let mut ahead = command_frame();
        Signer::new(key, 2).sign(&mut ahead, now_us + 3_600_000_000);
        assert_eq!(v.check(&ahead), Verdict::Replayed, "an hour in the future");
        let mut fresh = command_frame();
        Signer::new(key, 3).sign(&mut fresh, now_us);
        assert_eq!(v.check(&fresh), Verdict::Valid, "a new stream at our clock");
        // Within FUTURE_WINDOW ahead is taken; a new stream at our clock still is.
        let mut soon = command_frame();
        Signer::new(key, 4).sign(&mut soon, now_us + 120_000_000);
        assert_eq!(v.check(&soon), Verdict::Valid);
        let mut other = command_frame();
        Signer::new(key, 5).sign(&mut other, now_us);
        assert_eq!(v.check(&other), Verdict::Valid, "locked out by a client two minutes ahead");
        // Without a clock (before 2015) the newest timestamp seen is the reference.
        assert_eq!(clock_timestamp(1_000_000), None);
    }

    #[test]
    fn key_types_print_without_the_key() {
        let key = [0xABu8; 32];
        let text = format!("{:?} {:?} {:?}", Signer::new(key, 1), Verifier::new(key), Guard::new(key, false));
        assert!(!text.contains("171"), "{text}");
        assert!(constant_time_eq(b"abc", b"abc") && !constant_time_eq(b"abc", b"abd") && !constant_time_eq(b"a", b"ab"));
    }

    #[cfg(unix)]
    #[test]
    fn a_key_file_behind_a_symbolic_link_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("key");
        std::fs::write(&p, [1u8; 32]).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(read_key(&p).unwrap(), [1u8; 32]);
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&p, &link).unwrap();
        let e = read_key(&link).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
        assert!(read_key(dir.path()).is_err(), "a directory");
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
