//! Bytes off the wire into both MAVLink receivers: the bridge's client
//! (decoder -> handler -> published state) and the SITL vehicle (decoder ->
//! command/setpoint handler -> physics). The input is cut into datagrams by
//! length bytes. Neither may panic; the bridge publishes no non-finite
//! state; the vehicle's state stays finite.
//!
//! Inputs of odd length have the checksum of every frame in them made
//! right before they are read (each MAVLink 1 or 2 header found, its CRC
//! recomputed with the message's CRC extra): a mutated payload otherwise
//! almost never passes the CRC, and the handlers behind it stay unreached
//! (line coverage of `backend/mavlink/receiver.rs` was 17 % without). Even
//! lengths keep the bytes as they are, for the decoder's own refusals.
//!
//! What does not depend on the input is built once: the client config and
//! the profile are parsed once, and each input starts from a clone of one
//! fresh vehicle and scheduler (the same state `Vehicle::new` gives,
//! without parsing or filling the parameter table again). The decoder and
//! the buffers are reused; `decode_datagram` clears the decoder after each
//! datagram, so nothing carries over from one input to the next.
#![no_main]
use libfuzzer_sys::fuzz_target;
use quadapt::backend::mavlink::{offline, ClientConfig};
use quadapt::codec::mavlink::{decode_datagram, Frame, FrameDecoder};
use quadapt::config::Profile;
use quadapt::sitl::mavlink::telemetry::{Scheduler, PX4_ONBOARD_DEFAULTS};
use quadapt::sitl::mavlink::vehicle::Vehicle;
use quadapt::sitl::AutopilotKind;
use mavlink::dialects::common::MavMessage;
use mavlink::Message;
use std::cell::RefCell;
use std::sync::OnceLock;

/// Physics steps run after each datagram (4 ms each, the SITL's tick).
const STEPS_PER_DATAGRAM: usize = 5;
const TICK_S: f64 = 0.004;

fn datagrams(data: &[u8], out: &mut Vec<std::ops::Range<usize>>) {
    out.clear();
    let mut i = 0;
    while i < data.len() {
        let n = (data[i] as usize) * 2 + 1;
        let end = (i + 1 + n).min(data.len());
        out.push((i + 1).min(end)..end);
        i = end;
    }
}

/// Recompute the CRC of every frame header found in `d`, in place.
fn fix_checksums(d: &mut [u8]) {
    let mut i = 0;
    while i < d.len() {
        // (header length after the magic byte, message id, signature length)
        let frame = match d[i] {
            0xFD if i + 10 <= d.len() => Some((
                9,
                u32::from_le_bytes([d[i + 7], d[i + 8], d[i + 9], 0]),
                if d[i + 2] & 1 != 0 { 13 } else { 0 },
            )),
            0xFE if i + 6 <= d.len() => Some((5, d[i + 5] as u32, 0)),
            _ => None,
        };
        let Some((header, id, signature)) = frame else {
            i += 1;
            continue;
        };
        let crc_at = i + 1 + header + d[i + 1] as usize;
        if crc_at + 2 > d.len() {
            return;
        }
        let crc = mavlink::calculate_crc(&d[i + 1..crc_at], MavMessage::extra_crc(id));
        d[crc_at..crc_at + 2].copy_from_slice(&crc.to_le_bytes());
        i = crc_at + 2 + signature;
    }
}

/// The input-independent parts, built on the first input.
struct Fixture {
    client: ClientConfig,
    fresh_vehicle: Vehicle,
    fresh_scheduler: Scheduler,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let p = Profile::parse(quadapt::config::embedded::PX4_X500, std::path::Path::new("px4-x500.toml")).unwrap();
        Fixture {
            client: offline::px4_client(),
            fresh_vehicle: Vehicle::new(AutopilotKind::Px4, p.plant.clone(), p.command, 1),
            fresh_scheduler: Scheduler::new(PX4_ONBOARD_DEFAULTS),
        }
    })
}

/// What one input mutates, reset at the start of the next.
struct Work {
    vehicle: Vehicle,
    scheduler: Scheduler,
    decoder: FrameDecoder,
    ranges: Vec<std::ops::Range<usize>>,
    frames: Vec<Frame>,
    out: Vec<mavlink::dialects::common::MavMessage>,
    bytes: Vec<u8>,
}

thread_local! {
    static WORK: RefCell<Option<Work>> = const { RefCell::new(None) };
}

fuzz_target!(|data: &[u8]| {
    let fx = fixture();
    WORK.with(|w| {
        let mut w = w.borrow_mut();
        let w = w.get_or_insert_with(|| Work {
            vehicle: fx.fresh_vehicle.clone(),
            scheduler: fx.fresh_scheduler.clone(),
            decoder: FrameDecoder::new(),
            ranges: Vec::new(),
            frames: Vec::new(),
            out: Vec::new(),
            bytes: Vec::new(),
        });
        datagrams(data, &mut w.ranges);
        let mut bytes = std::mem::take(&mut w.bytes);
        bytes.clear();
        bytes.extend_from_slice(data);
        if data.len() % 2 == 1 {
            for r in &w.ranges {
                fix_checksums(&mut bytes[r.clone()]);
            }
        }
        let d: Vec<&[u8]> = w.ranges.iter().map(|r| &bytes[r.clone()]).collect();

        let r = offline::receive(fx.client.clone(), &d);
        if let Some(t) = r.telemetry {
            assert!(t.state.pose.iter().chain(t.state.vel_body.iter()).all(|x| x.is_finite()));
        }

        w.vehicle.clone_from(&fx.fresh_vehicle);
        w.scheduler.clone_from(&fx.fresh_scheduler);
        let mut t = 0.0;
        for g in d {
            decode_datagram(&mut w.decoder, g, &mut w.frames);
            for f in w.frames.drain(..) {
                w.vehicle.handle(t, &mut w.scheduler, &f.header, &f.message, &mut w.out);
                w.out.clear();
            }
            for _ in 0..STEPS_PER_DATAGRAM {
                t += TICK_S;
                w.vehicle.step(t, TICK_S);
            }
        }
        let s = w.vehicle.truth();
        assert!(s.pose.iter().chain(s.vel_body.iter()).all(|x| x.is_finite()), "{s:?}");
        w.bytes = bytes;
    });
});
