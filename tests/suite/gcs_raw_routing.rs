//! The router forwards by header: ardupilotmega-only messages, which our
//! (common) dialect cannot decode, go through the bridge both ways.
//! `quadapt sitl --vehicle px4` behind a relay (this test) that adds
//! ArduPilot's EKF_STATUS_REPORT (id 193) to the autopilot's stream and
//! watches what the bridge writes to the autopilot; `quadapt fly` waiting,
//! with signing on; a pymavlink ground station in the ardupilotmega dialect
//! that requires signatures (tests/python/gcs_raw.py) receives the report
//! and sends RALLY_FETCH_POINT (id 176) back.

use crate::common;
use crate::support;

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use support::*;

/// ardupilotmega.xml: EKF_STATUS_REPORT, CRC extra 71.
const EKF_STATUS_REPORT: u32 = 193;
const EKF_CRC_EXTRA: u8 = 71;
const RALLY_FETCH_POINT: u32 = 176;

/// EKF_STATUS_REPORT from 1/1: velocity, horizontal position, vertical
/// position, compass, terrain variances (f32), flags (u16), in wire order.
fn ekf_status_report(seq: u8) -> Vec<u8> {
    let mut payload = Vec::new();
    for v in [0.25f32, 0.5, 0.75, 0.125, 0.0] {
        payload.extend(v.to_le_bytes());
    }
    payload.extend(0x01A7u16.to_le_bytes());
    let mut frame = vec![0xFD, payload.len() as u8, 0, 0, seq, 1, 1];
    frame.extend(&EKF_STATUS_REPORT.to_le_bytes()[..3]);
    frame.extend(&payload);
    let crc = ::mavlink::calculate_crc(&frame[1..], EKF_CRC_EXTRA);
    frame.extend(crc.to_le_bytes());
    frame
}

/// Message id, source and payload of a MAVLink 2 frame.
type Seen = (u32, (u8, u8), Vec<u8>);

/// Each MAVLink 2 frame of a datagram, read by its header.
fn frames_of(datagram: &[u8]) -> Vec<Seen> {
    let mut out = Vec::new();
    let mut at = 0;
    while at + 12 <= datagram.len() && datagram[at] == 0xFD {
        let len = datagram[at + 1] as usize;
        let signed = datagram[at + 2] & 1 != 0;
        let total = 10 + len + 2 + if signed { 13 } else { 0 };
        if at + total > datagram.len() {
            break;
        }
        let id = u32::from_le_bytes([datagram[at + 7], datagram[at + 8], datagram[at + 9], 0]);
        out.push((id, (datagram[at + 5], datagram[at + 6]), datagram[at + 10..at + 10 + len].to_vec()));
        at += total;
    }
    out
}

#[test]
fn ardupilotmega_messages_cross_the_router_both_ways() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let key = signing_key(d, "00112233445566778899aabbccddeeff0123456789abcdef0011223344556677\n");
    let sitl = px4_sitl_port0("none", 90);
    let sitl_api = sitl.addr("api=");
    let _sitl = common::Reaped(sitl.child);

    // The relay: the bridge sends to `bridge_side`, the relay to the SITL
    // from `sitl_side`, and back; EKF_STATUS_REPORT added every 100 ms.
    let bridge_side = UdpSocket::bind("127.0.0.1:0").unwrap();
    let sitl_side = UdpSocket::bind("127.0.0.1:0").unwrap();
    for s in [&bridge_side, &sitl_side] {
        s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    }
    let relay_addr = bridge_side.local_addr().unwrap();
    let bridge_addr: Arc<Mutex<Option<SocketAddr>>> = Arc::default();
    let stop = Arc::new(AtomicBool::new(false));
    let uplink: Arc<Mutex<Vec<Seen>>> = Arc::default();
    let up = {
        let (b, s) = (bridge_side.try_clone().unwrap(), sitl_side.try_clone().unwrap());
        let (bridge_addr, stop, uplink) = (bridge_addr.clone(), stop.clone(), uplink.clone());
        std::thread::spawn(move || {
            let mut buf = [0u8; 65536];
            while !stop.load(Ordering::Relaxed) {
                if let Ok((n, from)) = b.recv_from(&mut buf) {
                    *bridge_addr.lock().unwrap() = Some(from);
                    uplink.lock().unwrap().extend(frames_of(&buf[..n]));
                    let _ = s.send_to(&buf[..n], sitl_api);
                }
            }
        })
    };
    let down = {
        let (b, s) = (bridge_side.try_clone().unwrap(), sitl_side.try_clone().unwrap());
        let (bridge_addr, stop) = (bridge_addr.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut buf = [0u8; 65536];
            let mut last_ekf = std::time::Instant::now();
            let mut seq = 0u8;
            while !stop.load(Ordering::Relaxed) {
                let to = *bridge_addr.lock().unwrap();
                if let Ok((n, _)) = s.recv_from(&mut buf) {
                    if let Some(to) = to {
                        let _ = b.send_to(&buf[..n], to);
                    }
                }
                if let Some(to) = to.filter(|_| last_ekf.elapsed() >= Duration::from_millis(100)) {
                    last_ekf = std::time::Instant::now();
                    seq = seq.wrapping_add(1);
                    let _ = b.send_to(&ekf_status_report(seq), to);
                }
            }
        })
    };

    let cfg = px4_config_to(
        d,
        relay_addr,
        &format!(
            "\n[[gcs]]\nurl = \"udpin:127.0.0.1:0\"\n\n[ground]\nallowed_system_ids = [255]\nsigning_key_file = \"{}\"\n",
            key.display()
        ),
    );
    let out = d.join("runs");
    let mut fly = fly_process(&["--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()], d);
    let gcs_addr = gcs_endpoint_addr(d);
    let py = std::process::Command::new(common::python())
        .arg(root().join("tests/python/gcs_raw.py"))
        .args(["--connect", &format!("udpout:{gcs_addr}"), "--key"])
        .arg(&key)
        .output()
        .expect("run the pymavlink ground station");
    let _ = fly.child.kill();
    let _ = fly.child.wait();
    stop.store(true, Ordering::Relaxed);
    up.join().unwrap();
    down.join().unwrap();
    let fly_log = read(&d.join("fly.stderr"));
    let r = python_json(&py, &fly_log);
    // Autopilot -> ground station: the report, intact, signed by the bridge
    // (the ground station takes only frames signed with the key).
    let ekf = &r["ekf"];
    assert!(!ekf.is_null(), "no EKF_STATUS_REPORT through the router: {r}\n{fly_log}");
    assert_eq!(ekf["flags"], 0x01A7);
    assert_eq!(ekf["velocity_variance"], 0.25);
    assert_eq!(ekf["pos_horiz_variance"], 0.5);
    assert_eq!(ekf["compass_variance"], 0.125);
    assert_eq!(ekf["signed"], true);
    assert_eq!(r["autopilot_heartbeat_signed"], true, "{r}");
    // Ground station -> autopilot: RALLY_FETCH_POINT(target 1/1, idx 7) as sent.
    let uplink = uplink.lock().unwrap();
    let rally: Vec<_> = uplink.iter().filter(|(id, _, _)| *id == RALLY_FETCH_POINT).collect();
    assert!(
        !rally.is_empty(),
        "no RALLY_FETCH_POINT reached the autopilot side; ids seen: {:?}",
        {
            let mut ids: Vec<u32> = uplink.iter().map(|f| f.0).collect();
            ids.sort_unstable();
            ids.dedup();
            ids
        }
    );
    for (_, from, payload) in &rally {
        assert_eq!(*from, (255, 190));
        assert_eq!(payload.as_slice(), &[1, 1, 7]);
    }
}
