//! The SITL through its library API with a small MAVLink client: fault
//! injection (30 % loss, a blackout longer than COM_OF_LOSS_T), bad input,
//! MAVLink 1, plant fault overrides and the handle's accessors.

use crate::common;

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkVersion};
use quadapt::codec::mavlink::{decode_datagram, encode, FrameDecoder};
use quadapt::config::{load_profile, Profile};
use quadapt::core::plant::ParamStep;
use quadapt::sitl::faults::{Blackout, Direction};
use quadapt::sitl::{self, AutopilotKind, FaultConfig, SitlHandle, SitlOptions};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;

fn profile() -> Profile {
    load_profile(&common::root().join("sitl/px4-x500.toml")).expect("profile")
}

const ME: MavHeader = MavHeader {
    system_id: 245,
    component_id: 190,
    sequence: 0,
};

#[derive(Default)]
struct Seen {
    acks: Vec<(MavCmd, MavResult)>,
    statustexts: Vec<String>,
    heartbeats: u64,
}

/// A minimal ground-station/companion client over one UDP socket.
struct Client {
    sock: Arc<UdpSocket>,
    vehicle: SocketAddr,
    seen: Arc<Mutex<Seen>>,
    setpoint: Arc<Mutex<Option<SET_POSITION_TARGET_LOCAL_NED_DATA>>>,
}

impl Client {
    async fn bind() -> (Client, SocketAddr) {
        let sock = Arc::new(UdpSocket::bind("127.0.0.1:0").await.expect("bind"));
        let addr = sock.local_addr().unwrap();
        let c = Client {
            sock,
            vehicle: addr, // set once the SITL is up
            seen: Arc::default(),
            setpoint: Arc::default(),
        };
        (c, addr)
    }

    fn start(&mut self, vehicle: SocketAddr) {
        self.vehicle = vehicle;
        let sock = self.sock.clone();
        let seen = self.seen.clone();
        tokio::spawn(async move {
            let mut d = FrameDecoder::new();
            let mut frames = Vec::new();
            let mut buf = vec![0u8; 65536];
            loop {
                let Ok((n, _)) = sock.recv_from(&mut buf).await else {
                    continue;
                };
                frames.clear();
                decode_datagram(&mut d, &buf[..n], &mut frames);
                let mut s = seen.lock().unwrap();
                for f in &frames {
                    match &f.message {
                        MavMessage::COMMAND_ACK(a) => s.acks.push((a.command, a.result)),
                        MavMessage::STATUSTEXT(t) => {
                            let end = t.text.iter().position(|b| *b == 0).unwrap_or(50);
                            s.statustexts.push(String::from_utf8_lossy(&t.text[..end]).into_owned());
                        }
                        MavMessage::HEARTBEAT(_) => s.heartbeats += 1,
                        _ => {}
                    }
                }
            }
        });
        let sock = self.sock.clone();
        let sp = self.setpoint.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(50));
            loop {
                tick.tick().await;
                let m = sp.lock().unwrap().clone();
                if let Some(m) = m {
                    let bytes = encode(MavlinkVersion::V2, ME, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(m));
                    let _ = sock.send_to(&bytes, vehicle).await;
                }
            }
        });
    }

    async fn send_raw(&self, bytes: &[u8]) {
        self.sock.send_to(bytes, self.vehicle).await.expect("send");
    }

    async fn send(&self, m: &MavMessage) {
        self.send_raw(&encode(MavlinkVersion::V2, ME, m)).await;
    }

    /// COMMAND_LONG with retries (0.3 s x 15) until an ACK for it arrives.
    async fn command(&self, command: MavCmd, p: [f32; 7]) -> Option<MavResult> {
        for attempt in 0..15u8 {
            self.seen.lock().unwrap().acks.clear();
            self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                command,
                target_system: 1,
                target_component: 1,
                confirmation: attempt,
            }))
            .await;
            let until = Instant::now() + Duration::from_millis(300);
            while Instant::now() < until {
                tokio::time::sleep(Duration::from_millis(10)).await;
                let s = self.seen.lock().unwrap();
                if let Some((_, r)) = s.acks.iter().find(|(c, _)| *c == command) {
                    return Some(*r);
                }
            }
        }
        None
    }

    fn stream(&self, sp: Option<SET_POSITION_TARGET_LOCAL_NED_DATA>) {
        *self.setpoint.lock().unwrap() = sp;
    }
}

fn velocity_east(v: f32) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        vy: v,
        yaw: std::f32::consts::FRAC_PI_2,
        type_mask: PositionTargetTypemask::from_bits_truncate(0x09C7),
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }
}

async fn start(faults: FaultConfig) -> (SitlHandle, Client) {
    let (mut client, addr) = Client::bind().await;
    let mut opts = SitlOptions::new(AutopilotKind::Px4, profile(), addr);
    opts.faults = faults;
    let handle = sitl::spawn(opts).await.expect("spawn SITL");
    client.start(handle.api_local_addr());
    (handle, client)
}

/// Arm, take off, hover at 2.5 m, then OFFBOARD on a 1 m/s east stream.
async fn into_offboard(h: &SitlHandle, c: &Client) {
    let nan = f32::NAN;
    let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        c.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(
        c.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [nan; 7]).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    common::wait_until_async(Duration::from_secs_f64(10.0), "take-off", || h.truth().pose[2] > 2.35).await;
    common::wait_until_async(Duration::from_secs_f64(3.0), "hold after take-off", || {
        h.flight_mode() == "AUTO.LOITER"
    })
    .await;
    let accepted = h.stats().vehicle.setpoints_accepted;
    c.stream(Some(velocity_east(1.0)));
    // OFFBOARD needs a setpoint first.
    common::wait_until_async(Duration::from_secs(5), "a streamed setpoint", || {
        h.stats().vehicle.setpoints_accepted > accepted
    })
    .await;
    let offboard = [129.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        c.command(MavCmd::MAV_CMD_DO_SET_MODE, offboard).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(h.flight_mode(), "OFFBOARD");
}

/// 1.5 s of simulated time after OFFBOARD (the velocity step settles);
/// returns the true pose and the simulated time then.
async fn after_settling(h: &SitlHandle) -> (quadapt::core::frames::Vec4, f64) {
    let until = h.stats().sim_time_s + 1.5;
    common::wait_until_async(Duration::from_secs(15), "1.5 s of simulated flight", || {
        h.stats().sim_time_s >= until
    })
    .await;
    (h.truth().pose, h.stats().sim_time_s)
}

/// Fly `secs` of simulated time from `from`, the mode OFFBOARD throughout;
/// returns the simulated time at the end. Velocities are measured on the
/// simulated clock, so a loaded machine that slows the SITL changes nothing.
async fn fly_for(h: &SitlHandle, from: f64, secs: f64, what: &str) -> f64 {
    let t0 = Instant::now();
    loop {
        assert_eq!(h.flight_mode(), "OFFBOARD", "{what}");
        let now = h.stats().sim_time_s;
        if now >= from + secs {
            return now;
        }
        assert!(t0.elapsed() < Duration::from_secs_f64(10.0 * secs), "the SITL stalled at {now} s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thirty_percent_loss_still_follows_streamed_setpoints() {
    let mut faults = FaultConfig {
        seed: 11,
        ..Default::default()
    };
    faults.uplink.loss_pct = 30.0;
    faults.downlink.loss_pct = 30.0;
    let (h, c) = start(faults).await;
    into_offboard(&h, &c).await;
    let (p0, s0) = after_settling(&h).await;
    // 4 s of flight, checking the mode never leaves OFFBOARD.
    let s1 = fly_for(&h, s0, 4.0, "left OFFBOARD under 30 % loss").await;
    let p1 = h.truth().pose;
    let ve = (p1[0] - p0[0]) / (s1 - s0);
    let vn = (p1[1] - p0[1]) / (s1 - s0);
    assert!((ve - 1.0).abs() < 0.12, "east {ve} m/s");
    assert!(vn.abs() < 0.12, "north {vn} m/s");
    let s = h.stats();
    let up = s.uplink_faults;
    let rate = up.dropped as f64 / (up.dropped + up.passed) as f64;
    eprintln!("uplink loss {rate:.3}, stats {s:?}");
    assert!((0.2..0.4).contains(&rate), "uplink loss {rate}");
    assert!(s.downlink_faults.dropped > 100);
    assert_eq!(s.vehicle.failsafes, 0);
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn delay_jitter_duplicates_reordering_and_corruption_are_survived() {
    let link = quadapt::sitl::faults::LinkFaultConfig {
        loss_pct: 10.0,
        delay_ms: 20.0,
        jitter_ms: 15.0,
        duplicate_pct: 5.0,
        reorder_pct: 10.0,
        reorder_hold_ms: 40.0,
        corrupt_pct: 10.0,
    };
    let faults = FaultConfig {
        seed: 5,
        uplink: link,
        downlink: link,
        ..Default::default()
    };
    let (h, c) = start(faults).await;
    into_offboard(&h, &c).await;
    let (p0, s0) = after_settling(&h).await;
    let s1 = fly_for(&h, s0, 4.0, "left OFFBOARD under delay, jitter and corruption").await;
    let ve = (h.truth().pose[0] - p0[0]) / (s1 - s0);
    assert!((ve - 1.0).abs() < 0.12, "east {ve} m/s");
    let s = h.stats();
    eprintln!("{s:?}");
    let up = s.uplink_faults;
    assert!(up.corrupted >= 3 && up.duplicated >= 2 && up.reordered >= 3, "{up:?}");
    // Corrupted datagrams die at the CRC check (or as garbage), never as messages.
    assert!(s.decode.bad_crc + s.decode.garbage_bytes + s.decode.unknown_message > 0, "{s:?}");
    assert_eq!(s.vehicle.failsafes, 0);
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn blackout_longer_than_loss_timeout_falls_back_to_hold() {
    let faults = FaultConfig {
        blackout: vec![Blackout {
            start_s: 9.0,
            duration_s: 1.5,
            direction: Direction::Both,
        }],
        ..Default::default()
    };
    let (h, c) = start(faults).await;
    into_offboard(&h, &c).await;
    assert!(h.stats().sim_time_s < 8.5, "too slow to reach OFFBOARD before the blackout");
    common::wait_until_async(Duration::from_secs_f64(10.0), "blackout", || h.stats().sim_time_s >= 9.0).await;
    assert_eq!(h.flight_mode(), "OFFBOARD");
    let mut switched_at = None;
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        let (mode, t) = (h.flight_mode(), h.stats().sim_time_s);
        if mode != "OFFBOARD" {
            assert_eq!(mode, "AUTO.LOITER");
            switched_at = Some(t);
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let t = switched_at.expect("never left OFFBOARD");
    // Last setpoint before 9.0 s (20 Hz stream): the switch comes 1 s later.
    assert!((9.9..=10.1).contains(&t), "failsafe at {t} s");
    // Setpoints resume after the blackout; PX4 does not re-enter OFFBOARD on its own.
    common::wait_until_async(Duration::from_secs_f64(6.0), "end of blackout, braking", || {
        h.stats().sim_time_s > 13.5
    })
    .await;
    assert_eq!(h.flight_mode(), "AUTO.LOITER");
    let v = h.truth().vel_body;
    assert!(v[0].hypot(v[1]) < 0.15, "hold stops the vehicle: {v}");
    assert_eq!(h.stats().vehicle.failsafes, 1);
    assert!(h.stats().uplink_faults.blacked_out > 20);
    // The failsafe notice went out while the downlink was dark: not seen.
    h.shutdown().await;
}

fn frame_v2(msg_id: u32, payload: &[u8]) -> Vec<u8> {
    // A syntactically valid frame with a CRC that is wrong unless the id is known.
    let mut f = vec![0xFD, payload.len() as u8, 0, 0, 0, 245, 190];
    f.extend_from_slice(&msg_id.to_le_bytes()[..3]);
    f.extend_from_slice(payload);
    f.extend_from_slice(&[0x12, 0x34]);
    f
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_counted_and_ignored() {
    let (h, c) = start(FaultConfig::default()).await;
    common::wait_until_async(Duration::from_secs_f64(3.0), "heartbeat", || c.seen.lock().unwrap().heartbeats > 0).await;
    // Garbage, a bad CRC, an unknown message id.
    c.send_raw(&[0x00, 0x13, 0x37, 0xFD, 0x01]).await;
    let mut bad = encode(MavlinkVersion::V2, ME, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    let n = bad.len();
    bad[n - 1] ^= 0x55;
    c.send_raw(&bad).await;
    c.send_raw(&frame_v2(0xABCDE, &[1, 2, 3])).await;
    // Wrong target system and component.
    for (sys, comp) in [(7u8, 1u8), (1, 42)] {
        c.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 1.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: sys,
            target_component: comp,
            ..Default::default()
        }))
        .await;
    }
    // NaN in a used setpoint field.
    let mut sp = velocity_east(1.0);
    sp.vx = f32::NAN;
    c.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp)).await;
    // A message the vehicle does not act on.
    c.send(&MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA::default())).await;
    // Until the last of them is counted (loopback keeps their order).
    common::wait_until_async(Duration::from_secs(3), "the bad input to be counted", || {
        h.stats().vehicle.ignored >= 1
    })
    .await;
    let s = h.stats();
    eprintln!("{s:?}");
    assert!(s.decode.garbage_bytes >= 3, "{s:?}");
    assert_eq!(s.decode.bad_crc, 1, "{s:?}");
    assert!(s.decode.unknown_message >= 1, "{s:?}");
    assert_eq!(s.vehicle.wrong_target, 2, "{s:?}");
    assert_eq!(s.vehicle.setpoints_invalid, 1, "{s:?}");
    assert_eq!(s.vehicle.ignored, 1, "{s:?}");
    assert!(s.rejected_input() >= 8);
    assert!(!h.armed(), "a command for another system armed us");
    assert!(h.truth().is_finite());
    // Still alive, and MAVLink 1 is understood (answered in MAVLink 2).
    let v1 = encode(
        MavlinkVersion::V1,
        ME,
        &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 1.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }),
    );
    c.send_raw(&v1).await;
    common::wait_until_async(Duration::from_secs_f64(2.0), "ACK to a MAVLink 1 command", || {
        c.seen
            .lock()
            .unwrap()
            .acks
            .contains(&(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_ACCEPTED))
    })
    .await;
    assert!(h.armed());
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plant_fault_override_and_external_mode_change() {
    let p = profile();
    let xi0 = p.plant.gains.to_xi();
    let step = ParamStep {
        t_s: 1.0,
        ku: [5.0, 5.0, 4.0, 6.0],
        kv: [2.0, 2.0, 3.0, 4.0],
    };
    let faults = FaultConfig {
        plant: quadapt::sitl::faults::PlantFaults {
            wind: None,
            param_step: Some(step),
        },
        ..Default::default()
    };
    let (h, c) = start(faults).await;
    assert!((h.true_xi() - xi0).norm() < 1e-12);
    // A pilot cannot pick OFFBOARD without setpoints either.
    assert!(!h.set_mode_external("OFFBOARD").await);
    assert!(h.set_mode_external("POSCTL").await);
    assert_eq!(h.flight_mode(), "POSCTL");
    assert!(!h.set_mode_external("NO_SUCH_MODE").await);
    common::wait_until_async(Duration::from_secs_f64(3.0), "payload step", || h.stats().sim_time_s > 1.1).await;
    let xi1 = quadapt::core::model::ModelGains { ku: step.ku, kv: step.kv }.to_xi();
    assert!((h.true_xi() - xi1).norm() < 1e-12, "{}", h.true_xi());
    let accepted = h.stats().vehicle.setpoints_accepted;
    c.stream(Some(velocity_east(0.0)));
    common::wait_until_async(Duration::from_secs(5), "a streamed setpoint", || {
        h.stats().vehicle.setpoints_accepted > accepted
    })
    .await;
    assert!(h.set_mode_external("OFFBOARD").await);
    h.shutdown().await;
}

/// Receive datagrams on `sock` for `secs`, returning the decoded messages.
async fn collect(sock: &UdpSocket, secs: f64) -> Vec<(SocketAddr, MavMessage)> {
    let mut d = FrameDecoder::new();
    let mut frames = Vec::new();
    let mut out = Vec::new();
    let mut buf = vec![0u8; 65536];
    let until = Instant::now() + Duration::from_secs_f64(secs);
    while let Some(left) = until.checked_duration_since(Instant::now()) {
        let Ok(Ok((n, from))) = tokio::time::timeout(left, sock.recv_from(&mut buf)).await else {
            break;
        };
        frames.clear();
        decode_datagram(&mut d, &buf[..n], &mut frames);
        out.extend(frames.drain(..).map(|f| (from, f.message)));
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gcs_endpoint_and_udpin_api() {
    let gcs = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut opts = SitlOptions::new(AutopilotKind::Px4, profile(), "0.0.0.0:0".parse().unwrap());
    // udpin-style API: nobody to send to until a client speaks.
    opts.gcs_bind = Some("127.0.0.1:0".parse().unwrap());
    opts.gcs_target = Some(gcs.local_addr().unwrap());
    let h = sitl::spawn(opts).await.expect("spawn");
    let gcs_local = h.gcs_local_addr().expect("gcs endpoint");
    // The ground station gets PX4's normal-mode streams unasked.
    let got = collect(&gcs, 2.0).await;
    let count = |name: &str| got.iter().filter(|(_, m)| mavlink::Message::message_name(m) == name).count();
    assert!(got.iter().all(|(from, _)| *from == gcs_local));
    assert!((1..=3).contains(&count("HEARTBEAT")), "{}", count("HEARTBEAT"));
    assert!((20..=40).contains(&count("ATTITUDE")), "{}", count("ATTITUDE"));
    assert_eq!(count("ODOMETRY"), 0);
    // Commands from the ground station are answered there.
    let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    gcs.send_to(&encode(MavlinkVersion::V2, ME, &arm), gcs_local).await.unwrap();
    let got = collect(&gcs, 0.5).await;
    assert!(got.iter().any(|(_, m)| matches!(m, MavMessage::COMMAND_ACK(a)
        if a.result == MavResult::MAV_RESULT_ACCEPTED)));
    assert!(h.armed());
    // The API endpoint is silent until a client speaks, then streams to it.
    let api = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    assert!(collect(&api, 0.3).await.is_empty());
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        ..Default::default()
    });
    let api_addr: SocketAddr = format!("127.0.0.1:{}", h.api_local_addr().port()).parse().unwrap();
    api.send_to(&encode(MavlinkVersion::V2, ME, &hb), api_addr).await.unwrap();
    let got = collect(&api, 1.0).await;
    let n = got.iter().filter(|(_, m)| matches!(m, MavMessage::LOCAL_POSITION_NED(_))).count();
    assert!((20..=40).contains(&n), "onboard-mode LOCAL_POSITION_NED: {n} in 1 s");
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mavlink1_client_is_answered_in_mavlink1() {
    let opts = SitlOptions::new(AutopilotKind::Px4, profile(), "0.0.0.0:0".parse().unwrap());
    let h = sitl::spawn(opts).await.expect("spawn");
    let client = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let vehicle: SocketAddr = format!("127.0.0.1:{}", h.api_local_addr().port()).parse().unwrap();
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        ..Default::default()
    });
    client.send_to(&encode(MavlinkVersion::V1, ME, &hb), vehicle).await.unwrap();
    let mut buf = vec![0u8; 65536];
    let mut d = FrameDecoder::new();
    let mut frames = Vec::new();
    let until = Instant::now() + Duration::from_secs(1);
    while let Some(left) = until.checked_duration_since(Instant::now()) {
        let Ok(Ok((n, _))) = tokio::time::timeout(left, client.recv_from(&mut buf)).await else {
            break;
        };
        decode_datagram(&mut d, &buf[..n], &mut frames);
    }
    assert!(frames.len() > 50, "{}", frames.len());
    assert!(frames.iter().all(|f| f.version == MavlinkVersion::V1));
    assert!(frames.iter().any(|f| matches!(f.message, MavMessage::LOCAL_POSITION_NED(_))));
    assert!(!frames.iter().any(|f| matches!(f.message, MavMessage::ODOMETRY(_))));
    h.shutdown().await;
}
