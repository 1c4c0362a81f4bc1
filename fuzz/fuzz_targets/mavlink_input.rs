//! Bytes off the wire into both MAVLink receivers: the bridge's client
//! (decoder -> handler -> published state) and the SITL vehicle (decoder ->
//! command/setpoint handler -> physics). The input is cut into datagrams by
//! length bytes. Neither may panic; the bridge publishes no non-finite
//! state; the vehicle's state stays finite.
#![no_main]
use libfuzzer_sys::fuzz_target;
use quadapt::backend::mavlink::offline;
use quadapt::codec::mavlink::{decode_datagram, FrameDecoder};
use quadapt::config::Profile;
use quadapt::sitl::telemetry::{Scheduler, PX4_ONBOARD_DEFAULTS};
use quadapt::sitl::vehicle::Vehicle;
use quadapt::sitl::AutopilotKind;
use std::sync::OnceLock;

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

fn profile() -> &'static Profile {
    static P: OnceLock<Profile> = OnceLock::new();
    P.get_or_init(|| Profile::parse(quadapt::config::embedded::PX4_X500, std::path::Path::new("px4-x500.toml")).unwrap())
}

fuzz_target!(|data: &[u8]| {
    let d = datagrams(data);
    let r = offline::receive(offline::px4_client(), &d);
    if let Some(t) = r.telemetry {
        assert!(t.state.pose.iter().chain(t.state.vel_body.iter()).all(|x| x.is_finite()));
    }
    let p = profile();
    let mut v = Vehicle::new(AutopilotKind::Px4, p.plant.clone(), p.command, 1);
    let mut sched = Scheduler::new(PX4_ONBOARD_DEFAULTS);
    let mut dec = FrameDecoder::new();
    let mut frames = Vec::new();
    let mut out = Vec::new();
    let mut t = 0.0;
    for g in d {
        decode_datagram(&mut dec, g, &mut frames);
        for f in frames.drain(..) {
            v.handle(t, &mut sched, &f.header, &f.message, &mut out);
            out.clear();
        }
        for _ in 0..5 {
            t += 0.004;
            v.step(t, 0.004);
        }
    }
    let s = v.truth();
    assert!(s.pose.iter().chain(s.vel_body.iter()).all(|x| x.is_finite()), "{s:?}");
});
