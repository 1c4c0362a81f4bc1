//! The allowlist (`ground.allowed_system_ids`) as the router applies it,
//! without signing (where a system id is all there is): frames of any id,
//! system and payload from ground-station endpoints. Asserted, from the
//! raw bytes and independently of the router's own helpers: a frame from a
//! system not allowed reaches the autopilot only when its message id (and,
//! for COMMAND_LONG / COMMAND_INT, the command id at payload offset 28) is
//! one a read-only observer may send; nothing from the ground in the
//! autopilot's system id is routed; a frame never goes back to its
//! endpoint; a policy refusal's answer is one frame that decodes. Never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use quadapt::ground::{refusal_answer, GcsDecision, GcsRouter, AUTOPILOT};
use quadapt::codec::mavlink::{decode_datagram, FrameDecoder};
use quadapt::ground::AnyFrame;
use std::time::{Duration, Instant};

const ENDPOINTS: usize = 2;
const BRIDGE: (u8, u8) = (1, 191);
const ALLOWED: [u8; 2] = [245, 255];
/// HEARTBEAT, SYSTEM_TIME, PARAM_REQUEST_READ/LIST, MISSION_REQUEST,
/// MISSION_REQUEST_LIST, MISSION_ACK, MISSION_REQUEST_INT,
/// REQUEST_DATA_STREAM, TIMESYNC.
const OBSERVER_IDS: [u32; 10] = [0, 2, 20, 21, 40, 43, 47, 51, 66, 111];
/// SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_PROTOCOL_VERSION, REQUEST_AUTOPILOT_CAPABILITIES.
const OBSERVER_COMMANDS: [u16; 4] = [511, 512, 519, 520];

fn msg_id(raw: &[u8]) -> u32 {
    if raw[0] == 0xFD {
        u32::from_le_bytes([raw[7], raw[8], raw[9], 0])
    } else {
        raw[5] as u32
    }
}

fn command(raw: &[u8]) -> u16 {
    let (hdr, len) = if raw[0] == 0xFD { (10, raw[1] as usize) } else { (6, raw[1] as usize) };
    let p = &raw[hdr..hdr + len];
    let at = |i: usize| p.get(i).copied().unwrap_or(0);
    u16::from_le_bytes([at(28), at(29)])
}

fuzz_target!(|data: &[u8]| {
    let t0 = Instant::now();
    let mut router = GcsRouter::new(None, ALLOWED.to_vec(), ENDPOINTS);
    router.from_autopilot((1, 1), None, t0);
    let mut decoder = FrameDecoder::new();
    decoder.keep_unknown(true);
    let (mut frames, mut unknown) = (Vec::new(), Vec::new());
    // Datagrams: a length byte, then the endpoint byte and the bytes.
    let mut i = 0;
    let mut n = 0u64;
    while i < data.len() {
        let len = data[i] as usize + 1;
        let dg = &data[i + 1..(i + 1 + len).min(data.len())];
        i += 1 + len;
        let Some((&ctl, bytes)) = dg.split_first() else { continue };
        let k = ctl as usize % ENDPOINTS;
        n += 1;
        let now = t0 + Duration::from_millis(n * 20);
        decode_datagram(&mut decoder, bytes, &mut frames);
        decoder.take_unknown_frames(&mut unknown);
        let all: Vec<AnyFrame> = frames.drain(..).map(AnyFrame::Known).chain(unknown.drain(..).map(AnyFrame::Unknown)).collect();
        for f in all {
            let raw = f.raw().to_vec();
            let sys = raw[if raw[0] == 0xFD { 5 } else { 3 }];
            let (decision, _) = router.from_gcs(k, &f, BRIDGE, now);
            match decision {
                GcsDecision::Spoofed => assert!(sys == 1, "spoofed without the autopilot's id: {sys}"),
                GcsDecision::Forward { dests, refused_system_id } => {
                    assert_ne!(sys, 1, "a frame in the autopilot's system id routed");
                    assert!(!dests.contains(&(k + 1)), "routed back where it came from");
                    if dests.contains(&AUTOPILOT) && !ALLOWED.contains(&sys) {
                        let id = msg_id(&raw);
                        let ok = if id == 75 || id == 76 {
                            OBSERVER_COMMANDS.contains(&command(&raw))
                        } else {
                            OBSERVER_IDS.contains(&id)
                        };
                        assert!(ok, "system {sys} (not allowed) reached the autopilot with id {id}: {raw:02x?}");
                    }
                    if refused_system_id {
                        assert!(!ALLOWED.contains(&sys));
                        if let Some(answer) = refusal_answer(&f, (1, 1), 0) {
                            // One frame: decoded, or kept whole (an ACK of a command
                            // id outside the dialect does not decode, by design).
                            let mut d = FrameDecoder::new();
                            d.keep_unknown(true);
                            let (mut out, mut raw) = (Vec::new(), Vec::new());
                            decode_datagram(&mut d, &answer, &mut out);
                            d.take_unknown_frames(&mut raw);
                            assert_eq!(out.len() + raw.len(), 1, "the refusal's answer is not one frame: {answer:02x?}");
                            assert_eq!(d.stats().rejected(), 0, "{answer:02x?}");
                        }
                    }
                }
                GcsDecision::Refused(_) => panic!("refused by a gate that is off"),
                GcsDecision::Command(_) | GcsDecision::OwnComponent => {}
            }
        }
    }
});
