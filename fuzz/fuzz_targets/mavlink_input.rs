//! Bytes off the wire into both MAVLink receivers: the bridge's client
//! (decoder -> handler -> published state) and the SITL vehicle (decoder ->
//! command/setpoint handler -> physics). The input is cut into datagrams by
//! length bytes. Neither may panic; the bridge publishes no non-finite
//! state; the vehicle's state stays finite.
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
        });
        datagrams(data, &mut w.ranges);
        let d: Vec<&[u8]> = w.ranges.iter().map(|r| &data[r.clone()]).collect();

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
    });
});
