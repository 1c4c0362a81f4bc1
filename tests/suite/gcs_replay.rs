//! A capture replayed after a real restart (issue 29, finding 4).
//! `quadapt sitl --vehicle px4` and `quadapt fly` waiting, signing on, a
//! routed `udpin` endpoint; a signed ground station (this test, signing
//! with the crate's `Signer` as pymavlink signs: its clock, link id 1)
//! sends MAV_CMD_USER_5 (status) to the bridge's own component and keeps
//! the frame that was answered: the capture. The companion is stopped and
//! started again with the same key; once the capture is more than the new-stream window
//! (a minute) old it is replayed: no answer, one replay counted. A frame
//! signed fresh is answered.
//!
//! Why it fails on a verifier whose newest timestamp starts at 0 (as
//! before the fix): such a verifier takes any signed frame of a stream it
//! has not seen; the check below runs the capture through
//! `Verifier::new` without a clock (`Valid`) and with ours (`Replayed`),
//! and the flight shows the running companion is the second kind.

use crate::common;
use crate::support;

use ::mavlink::dialects::common::*;
use quadapt::codec::mavlink::{decode_datagram, FrameDecoder};
use quadapt::ground::signing::{clock_timestamp, Signer, Verdict, Verifier};
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use support::*;

const KEY_HEX: &str = "7e91c2a0b5d4f3e2a1c0b9d8e7f6a5b4c3d2e1f0a9b8c7d6e5f4a3b2c1d0e9f8";
const GCS: (u8, u8) = (255, 190);
const CMD_STATUS: u16 = 31014;
/// The verifier's window for a new stream, and a margin.
const OLDER_THAN: Duration = Duration::from_secs(62);

fn key() -> [u8; 32] {
    std::array::from_fn(|i| u8::from_str_radix(&KEY_HEX[2 * i..2 * i + 2], 16).unwrap())
}

fn unix_micros() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_micros() as u64
}

/// MAV_CMD_USER_5 (status, `param1`) to the bridge (1, 191), signed.
fn status_request(signer: &mut Signer, seq: u8, param1: f32) -> Vec<u8> {
    let mut payload = Vec::new();
    for p in [param1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] {
        payload.extend(p.to_le_bytes());
    }
    payload.extend(CMD_STATUS.to_le_bytes());
    payload.extend([1, 191, 0]);
    let mut frame = vec![0xFD, payload.len() as u8, 0, 0, seq, GCS.0, GCS.1];
    frame.extend(&76u32.to_le_bytes()[..3]);
    frame.extend(&payload);
    let crc = ::mavlink::calculate_crc(&frame[1..], 152);
    frame.extend(crc.to_le_bytes());
    signer.sign(&mut frame, unix_micros());
    frame
}

/// What came back within `for_`: ACKs of MAV_CMD_USER_5, and STATUSTEXT
/// lines (chunks joined).
fn answers(sock: &UdpSocket, for_: Duration) -> (usize, Vec<String>) {
    let mut decoder = FrameDecoder::new();
    let (mut frames, mut buf) = (Vec::new(), vec![0u8; 65_536]);
    let (mut acks, mut lines, mut partial) = (0, Vec::new(), String::new());
    let until = Instant::now() + for_;
    while Instant::now() < until {
        sock.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        let Ok(n) = sock.recv(&mut buf) else { continue };
        decode_datagram(&mut decoder, &buf[..n], &mut frames);
        for f in frames.drain(..) {
            match f.message {
                MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_USER_5 => acks += 1,
                MavMessage::STATUSTEXT(t) => {
                    let chunk = t.text.to_str().unwrap_or("").trim_end_matches('\0').to_string();
                    partial.push_str(&chunk);
                    if t.id == 0 || chunk.len() < 50 {
                        lines.push(std::mem::take(&mut partial));
                    }
                }
                _ => {}
            }
        }
    }
    (acks, lines)
}

fn start_fly(d: &Path, cfg: &Path) -> (Proc, SocketAddr) {
    std::fs::create_dir_all(d).unwrap();
    let out = d.join("runs");
    let fly = fly_process(&["--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()], d);
    let addr = gcs_endpoint_addr(d);
    (fly, addr)
}

/// The endpoint's refusal counters, as the bridge's status answer says them.
fn refusals(lines: &[String]) -> Option<String> {
    lines.iter().find_map(|l| l.strip_prefix("gcs0 refused: ").map(str::to_string))
}

#[test]
fn a_capture_does_not_replay_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let key_file = signing_key(d, format!("{KEY_HEX}\n"));
    let sitl = px4_sitl_port0("none", 240);
    let sitl_api = sitl.addr("api=");
    let _sitl = common::Reaped(sitl.child);
    let cfg = px4_config_to(
        d,
        sitl_api,
        &format!(
            "\n[[gcs]]\nurl = \"udpin:127.0.0.1:0\"\n\n[ground]\nsigning_key_file = \"{}\"\n",
            key_file.display()
        ),
    );
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();

    // First run: a signed ground station asks for the status until answered.
    let (mut fly, bridge) = start_fly(&d.join("first"), &cfg);
    let mut signer = Signer::new(key(), 1);
    let mut capture = None;
    for seq in 0..40u8 {
        let frame = status_request(&mut signer, seq, 0.0);
        sock.send_to(&frame, bridge).unwrap();
        if answers(&sock, Duration::from_millis(500)).0 > 0 {
            capture = Some((frame, Instant::now()));
            break;
        }
    }
    let (capture, captured_at) =
        capture.unwrap_or_else(|| panic!("no answer to a signed status request:\n{}", read(&d.join("first/fly.stderr"))));
    let _ = fly.child.kill();
    let _ = fly.child.wait();

    // The mechanism: a verifier whose newest timestamp starts at 0 takes the
    // capture; one seeded from our clock, once it is a minute old, does not.
    let mut at_zero = Verifier::new(key());
    assert_eq!(at_zero.check(&capture), Verdict::Valid, "a fresh verifier without a clock");

    // Second run, same key: the capture replayed once it is old enough.
    let (mut fly, bridge) = start_fly(&d.join("second"), &cfg);
    std::thread::sleep(OLDER_THAN.saturating_sub(captured_at.elapsed()));
    let mut seeded = Verifier::new(key());
    seeded.set_clock(clock_timestamp(unix_micros()));
    assert_eq!(seeded.check(&capture), Verdict::Replayed, "a verifier seeded from the clock");
    sock.send_to(&capture, bridge).unwrap();
    let (acks, lines) = answers(&sock, Duration::from_secs(3));
    assert_eq!(acks, 0, "the capture was answered after the restart: {lines:?}");
    // A frame signed now is answered, and the replay was counted.
    let mut fresh = Signer::new(key(), 1);
    let mut counted = None;
    for seq in 100..110u8 {
        sock.send_to(&status_request(&mut fresh, seq, 2.0), bridge).unwrap();
        let (acks, lines) = answers(&sock, Duration::from_millis(800));
        if acks > 0 {
            counted = refusals(&lines);
            if counted.is_some() {
                break;
            }
        }
    }
    let _ = fly.child.kill();
    let _ = fly.child.wait();
    let log = read(&d.join("second/fly.stderr"));
    let counted = counted.unwrap_or_else(|| panic!("no answer to a fresh signed frame after the restart:\n{log}"));
    assert_eq!(counted, "unsigned 0 badsig 0 replay 1 sysid 0", "{log}");
    assert!(log.contains("replayed"), "the replay logged:\n{log}");
}
