//! The client's receive path without a socket: datagrams through the frame
//! decoder into the same handler the link's reader runs. For the fuzz
//! targets (fuzz/) and the property tests below: whatever bytes arrive, the
//! handler does not panic and publishes no non-finite state.

use super::{AutopilotStatus, ClientConfig, Receiver, Shared};
use crate::backend::Telemetry;
use crate::codec::mavlink::{decode_datagram, FrameDecoder};

use std::sync::Arc;
use tokio::sync::watch;

/// What the receive path made of some input.
#[derive(Debug, Clone)]
pub struct Received {
    pub frames: u64,
    pub rejected: u64,
    pub status: AutopilotStatus,
    pub telemetry: Option<Telemetry>,
    pub states: u64,
    pub non_finite_states: u64,
}

/// Feed `datagrams` to a fresh receiver of `cfg`, as the UDP reader would.
pub fn receive(cfg: ClientConfig, datagrams: &[&[u8]]) -> Received {
    let shared = Arc::new(Shared::new(cfg.system_id));
    let (status_tx, status) = watch::channel(AutopilotStatus::default());
    let (telemetry_tx, telemetry) = watch::channel(None);
    let mut rx = Receiver {
        cfg,
        shared: shared.clone(),
        tap: Arc::new(|_| {}),
        status: status_tx,
        telemetry: telemetry_tx,
        attitude: None,
        health: Default::default(),
        reset_counter: None,
        truth_origin: None,
    };
    let mut decoder = FrameDecoder::new();
    let mut frames = Vec::new();
    let mut n = 0;
    for d in datagrams {
        decode_datagram(&mut decoder, d, &mut frames);
        for f in frames.drain(..) {
            n += 1;
            rx.on_frame(f, crate::clock::now());
        }
    }
    let status = status.borrow().clone();
    let telemetry = *telemetry.borrow();
    Received {
        frames: n,
        rejected: decoder.stats().rejected(),
        status,
        telemetry,
        states: shared.states.load(std::sync::atomic::Ordering::Relaxed),
        non_finite_states: shared.non_finite_states.load(std::sync::atomic::Ordering::Relaxed),
    }
}

/// A PX4 client config listening on loopback (the fuzz targets' default).
pub fn px4_client() -> ClientConfig {
    crate::config::companion::CompanionConfig::parse(crate::config::companion::embedded::PX4_SITL, std::path::Path::new("px4-sitl.toml"))
        .map(|c| c.client)
        .expect("the shipped config parses")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::mavlink::encode;
    use ::mavlink::dialects::common::*;
    use ::mavlink::{MavHeader, MavlinkVersion};
    use proptest::prelude::*;

    fn frames() -> Vec<Vec<u8>> {
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_mode: 6 << 16,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        let pos = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: 1000,
            x: 1.0,
            y: 2.0,
            z: -1.0,
            vx: 0.1,
            vy: 0.2,
            vz: 0.0,
        });
        let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 1000,
            yaw: 0.3,
            ..Default::default()
        });
        [hb, att, pos].iter().map(|m| encode(MavlinkVersion::V2, h, m)).collect()
    }

    #[test]
    fn valid_frames_publish_a_state() {
        let f = frames();
        let d: Vec<&[u8]> = f.iter().map(|x| x.as_slice()).collect();
        let r = receive(px4_client(), &d);
        assert_eq!(r.frames, 3);
        assert_eq!(r.status.heartbeats, 1);
        assert_eq!(r.states, 1);
        assert!(r.telemetry.is_some());
    }

    /// Property-test cases of the receive path.
    const RECEIVE_CASES: u32 = 2000;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(RECEIVE_CASES))]
        #[test]
        fn any_bytes_are_handled_without_a_panic_or_a_non_finite_state(
            garbage in proptest::collection::vec(any::<u8>(), 0..600),
            flips in proptest::collection::vec((0usize..400, any::<u8>()), 0..6),
            floats in proptest::collection::vec(prop_oneof![Just(f32::NAN), Just(f32::INFINITY), Just(-1e38f32), any::<f32>()], 7),
        ) {
            // Valid frames with flipped bytes (most fail the CRC) and a
            // position whose fields are anything, NaN included, CRC valid.
            let mut f = frames();
            for (i, x) in &flips {
                let k = i % f.len();
                let n = f[k].len();
                f[k][i % n] ^= x | 1;
            }
            let pos = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: 2000,
                x: floats[0], y: floats[1], z: floats[2], vx: floats[3], vy: floats[4], vz: floats[5],
            });
            let h = MavHeader { system_id: 1, component_id: 1, sequence: 9 };
            let mut all: Vec<Vec<u8>> = f;
            all.push(garbage);
            all.push(encode(MavlinkVersion::V2, h, &pos));
            let d: Vec<&[u8]> = all.iter().map(|x| x.as_slice()).collect();
            let r = receive(px4_client(), &d);
            if let Some(t) = r.telemetry {
                prop_assert!(t.state.pose.iter().chain(t.state.vel_body.iter()).all(|x| x.is_finite()), "{:?}", t.state);
            }
            prop_assert!(r.states + r.non_finite_states <= r.frames);
        }
    }
}
