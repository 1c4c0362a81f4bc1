//! Frames from ground stations into the router with signing on: the
//! decoder (unknown ids kept whole, as the router takes them), the signing
//! gate and the routing decision the bridge acts on (`GcsRouter`), and the
//! signing of the autopilot's frames. The input is cut into datagrams by
//! length bytes; a datagram's first byte picks the endpoint and whether the
//! fuzzer's frames are signed with the key first (the fuzzer cannot forge a
//! signature, so that the routed paths are reached too). Never a panic;
//! never a frame routed on (or taken as a command) unless it carries a
//! valid signature made with the key; every signed autopilot frame verifies.
#![no_main]
use libfuzzer_sys::fuzz_target;
use quadapt::ground::{GcsDecision, GcsRouter};
use quadapt::ground::signing::{Guard, Signer, Verdict, Verifier};
use quadapt::codec::mavlink::{decode_datagram, FrameDecoder};
use quadapt::ground::AnyFrame;
use std::time::{Duration, Instant};

const KEY: [u8; 32] = *b"router-signing fuzz target key!!";
const ENDPOINTS: usize = 3;
const BRIDGE: (u8, u8) = (1, 191);
/// 2026-01-01 in Unix microseconds: the signing timestamps of the run.
const T0_US: u64 = 1_767_225_600_000_000;

fn datagrams(data: &[u8]) -> Vec<&[u8]> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < data.len() {
        let n = (data[i] as usize) * 2 + 1;
        let end = (i + 1 + n).min(data.len());
        out.push(&data[(i + 1).min(end)..end]);
        i = end;
    }
    out
}

fuzz_target!(|data: &[u8]| {
    let t0 = Instant::now();
    let mut router = GcsRouter::new(Some(Guard::new(KEY, false)), vec![255], ENDPOINTS);
    // The autopilot has been heard, so that targeted frames have somewhere to go.
    router.from_autopilot((1, 1), None, t0);
    // Our clock: the run's timestamps (10 us units since 2015).
    router.set_signing_clock(quadapt::ground::signing::clock_timestamp(T0_US));
    let checker = Verifier::new(KEY);
    let mut signer = Signer::new(KEY, 7);
    let mut autopilot_signer = Signer::new(KEY, 1);
    let mut decoders: Vec<FrameDecoder> = (0..ENDPOINTS)
        .map(|_| {
            let mut d = FrameDecoder::new();
            d.keep_unknown(true);
            d
        })
        .collect();
    let (mut frames, mut unknown) = (Vec::new(), Vec::new());
    for (n, dg) in datagrams(data).into_iter().enumerate() {
        let Some((&ctl, bytes)) = dg.split_first() else { continue };
        let k = (ctl as usize) % ENDPOINTS;
        let sign_first = ctl & 0x80 != 0;
        let now = t0 + Duration::from_millis(n as u64 * 50);
        // Signed by us first: the datagram's frames as a keyed ground station sends them.
        let mut input = bytes.to_vec();
        if sign_first {
            let mut d = FrameDecoder::new();
            d.keep_unknown(true);
            let mut fs = Vec::new();
            decode_datagram(&mut d, bytes, &mut fs);
            let mut us = Vec::new();
            d.take_unknown_frames(&mut us);
            input.clear();
            let raws = fs.into_iter().map(|f| f.raw).chain(us.into_iter().map(|u| u.raw));
            for mut raw in raws {
                signer.sign(&mut raw, T0_US + n as u64 * 50_000);
                input.extend(raw);
            }
        }
        decode_datagram(&mut decoders[k], &input, &mut frames);
        decoders[k].take_unknown_frames(&mut unknown);
        let all = frames.drain(..).map(AnyFrame::Known).chain(unknown.drain(..).map(AnyFrame::Unknown));
        for f in all {
            let (decision, trusted) = router.from_gcs(k, &f, BRIDGE, now);
            let passes = match &decision {
                GcsDecision::Refused(v) => {
                    assert_ne!(*v, Verdict::Valid, "a valid frame refused");
                    false
                }
                GcsDecision::Command(v) => {
                    assert_eq!(*v, Some(Verdict::Valid), "a command to the bridge without a valid signature");
                    true
                }
                GcsDecision::OwnComponent => true,
                GcsDecision::Spoofed => {
                    assert!(f.source().0 == 1, "refused as spoofed, not the autopilot's id: {:?}", f.source());
                    false
                }
                GcsDecision::Forward { dests, .. } => {
                    assert!(!dests.contains(&(k + 1)), "routed back where it came from");
                    true
                }
            };
            if passes || trusted {
                assert!(checker.authentic(f.raw()), "a frame without our key's signature went through: {:02x?}", f.raw());
            }
        }
        // The same bytes as the autopilot's: what we sign verifies.
        let mut d = FrameDecoder::new();
        d.keep_unknown(true);
        let mut fs = Vec::new();
        decode_datagram(&mut d, bytes, &mut fs);
        for f in fs {
            let mut raw = f.raw.clone();
            let was_unsigned_v2 = raw[0] == 0xFD && raw[2] & 1 == 0;
            autopilot_signer.sign(&mut raw, T0_US + n as u64 * 50_000);
            if was_unsigned_v2 {
                assert!(checker.authentic(&raw), "our signature does not verify");
                // And the decoder still takes it: the CRC was corrected with the flag.
                let mut check = FrameDecoder::new();
                let mut again = Vec::new();
                decode_datagram(&mut check, &raw, &mut again);
                assert_eq!(again.len(), 1, "a frame we signed no longer decodes");
            }
        }
    }
});
