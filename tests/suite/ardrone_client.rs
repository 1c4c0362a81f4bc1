//! The AR.Drone client (`backend::ardrone`) against the emulator
//! (`sitl::ardrone`) over loopback UDP: bootstrap with multiconfig, flat
//! trim, take-off, a forward command seen in navdata velocity and attitude,
//! a yaw command seen in the heading, landing, and the emergency cut.

use crate::common;
use quadapt::backend::ardrone::{ArDroneClient, ClientConfig, ConfigIds, NavdataSample};
use quadapt::codec::ardrone::{ctrl_state, state_bits};
use quadapt::config::load_profile;
use quadapt::sitl::ardrone::{self, ArDroneHandle, ArDroneOptions, Phase};
use std::path::Path;
use std::time::Duration;

async fn emulator() -> ArDroneHandle {
    let profile = load_profile(Path::new("sitl/ardrone2.toml")).expect("profile");
    ardrone::spawn(ArDroneOptions::loopback(profile)).await.expect("emulator")
}

fn config(h: &ArDroneHandle) -> ClientConfig {
    let mut c = ClientConfig::new(h.at_local_addr().ip());
    c.at_addr = h.at_local_addr();
    c.navdata_addr = h.navdata_local_addr();
    // Two noisy cores: generous, never asserted as a speed.
    c.timeout = Duration::from_secs(10);
    c
}

/// Samples navdata for `d`, returning every datagram seen.
async fn watch_for(client: &ArDroneClient, d: Duration) -> Vec<NavdataSample> {
    let mut rx = client.navdata();
    let mut out = Vec::new();
    let end = tokio::time::Instant::now() + d;
    while let Ok(Ok(())) = tokio::time::timeout_at(end, rx.changed()).await {
        if let Some(s) = rx.borrow_and_update().clone() {
            out.push(s);
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn take_off_fly_forward_yaw_and_land() {
    let h = emulator().await;
    let mut cfg = config(&h);
    cfg.ids = Some(ConfigIds {
        session: "5e551011".into(),
        profile: "0a0b0c0d".into(),
        application: "9a9a0001".into(),
    });
    let client = ArDroneClient::connect(cfg).await.expect("bootstrap");
    let s = h.stats();
    assert_eq!(s.navdata_demo, Some(true));
    assert_eq!(s.frontend.configs_applied, 4, "{s:?}");
    client.flat_trim().unwrap();
    client
        .wait_for("landed navdata", |n| n.control_state() == Some(ctrl_state::LANDED))
        .await
        .unwrap();
    client.take_off();
    let hover = client
        .wait_for("hovering", |n| n.control_state() == Some(ctrl_state::HOVERING))
        .await
        .unwrap();
    assert!(hover.navdata.has(state_bits::FLYING));
    assert!(h.stats().flat_trims >= 1);
    let alt = hover.navdata.demo.unwrap().altitude_mm;
    assert!((650..=850).contains(&alt), "altitude after take-off {alt} mm");

    // Forward at 0.3: positive vx on the wire, nose down (theta < 0).
    client.set_command([0.3, 0.0, 0.0, 0.0]);
    let seen = watch_for(&client, Duration::from_millis(2500)).await;
    let last = seen.last().expect("navdata while flying");
    let demo = last.navdata.demo.unwrap();
    assert_eq!(last.control_state(), Some(ctrl_state::FLYING));
    assert!(demo.vx_mmps > 500.0, "vx {} mm/s", demo.vx_mmps);
    assert!(demo.theta_mdeg < -2000.0, "theta {} mdeg", demo.theta_mdeg);
    // The same in the paper's frames: forward, at the take-off height.
    let paper = last.paper().unwrap();
    assert!(paper.vel_body_mps[0] > 0.5 && (0.6..0.9).contains(&paper.altitude_m), "{paper:?}");
    // The stream kept the watchdog quiet although set_command was called once.
    assert!(seen.iter().all(|n| !n.navdata.has(state_bits::COM_WATCHDOG)));
    assert!(h.stats().pose[0] > 0.5, "moved forward: {:?}", h.stats().pose);

    // Counter-clockwise yaw in the paper's frame: the wire's heading falls.
    client.set_command([0.0, 0.0, 0.0, 0.5]);
    let psi0 = demo.psi_mdeg;
    let seen = watch_for(&client, Duration::from_millis(1000)).await;
    let psi1 = seen.last().unwrap().navdata.demo.unwrap().psi_mdeg;
    assert!(psi1 < psi0 - 10_000.0, "heading {psi0} -> {psi1} mdeg");
    assert!(h.stats().pose[3] > 0.2);

    client.land();
    let landed = client
        .wait_for("landed", |n| {
            n.control_state() == Some(ctrl_state::LANDED) && !n.navdata.has(state_bits::FLYING)
        })
        .await
        .unwrap();
    assert_eq!(landed.navdata.demo.unwrap().altitude_mm, 0);
    assert_eq!(h.stats().phase, Phase::Landed);
    assert_eq!(h.stats().frontend.rejected, 0);
    client.shutdown().await;
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn emergency_cuts_the_motors_then_resets() {
    let h = emulator().await;
    let mut cfg = config(&h);
    cfg.navdata_demo = false;
    let client = ArDroneClient::connect(cfg).await.expect("bootstrap");
    assert_eq!(h.stats().navdata_demo, Some(false));
    client.take_off();
    client
        .wait_for("hovering", |n| n.control_state() == Some(ctrl_state::HOVERING))
        .await
        .unwrap();
    client.emergency();
    let cut = client
        .wait_for("emergency bit", |n| n.navdata.has(state_bits::EMERGENCY))
        .await
        .unwrap();
    assert!(!cut.navdata.has(state_bits::FLYING));
    // Full navdata carries more than the demo option.
    assert!(!cut.navdata.has(state_bits::NAVDATA_DEMO));
    assert!(!cut.navdata.options.is_empty());
    client
        .wait_for("on the ground", |n| n.navdata.demo.is_some_and(|d| d.altitude_mm == 0))
        .await
        .unwrap();
    // A new edge on the ground resets the emergency.
    client.emergency();
    client
        .wait_for("emergency cleared", |n| !n.navdata.has(state_bits::EMERGENCY))
        .await
        .unwrap();
    assert_eq!(h.stats().phase, Phase::Landed);
    client.shutdown().await;
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silence_trips_the_watchdog_and_the_drone_hovers() {
    let h = emulator().await;
    let client = ArDroneClient::connect(config(&h)).await.expect("bootstrap");
    client.take_off();
    client
        .wait_for("hovering", |n| n.control_state() == Some(ctrl_state::HOVERING))
        .await
        .unwrap();
    client.set_command([0.2, 0.0, 0.0, 0.0]);
    client
        .wait_for("flying", |n| n.control_state() == Some(ctrl_state::FLYING))
        .await
        .unwrap();
    // The client goes away; a raw navdata listener keeps watching.
    let nav_addr = h.navdata_local_addr();
    client.shutdown().await;
    let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    sock.send_to(&[1, 0, 0, 0], nav_addr).await.unwrap();
    let mut buf = [0u8; 2048];
    let end = tokio::time::Instant::now() + Duration::from_secs(10);
    let mut hovering_with_watchdog = false;
    while let Ok(Ok(n)) = tokio::time::timeout_at(end, sock.recv(&mut buf)).await {
        let nav = quadapt::codec::ardrone::parse_navdata(&buf[..n]).unwrap();
        if nav.has(state_bits::COM_WATCHDOG) && nav.demo.map(|d| ctrl_state::major(d.ctrl_state)) == Some(ctrl_state::HOVERING) {
            hovering_with_watchdog = true;
            break;
        }
    }
    assert!(hovering_with_watchdog, "{:?}", h.stats());
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pose_stream_is_att_pos_mocap_of_the_true_pose() {
    use mavlink::dialects::common::MavMessage;
    use quadapt::codec::mavlink::{decode_datagram, FrameDecoder};
    let mocap = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let profile = load_profile(Path::new("sitl/ardrone2.toml")).unwrap();
    let mut opts = ArDroneOptions::loopback(profile);
    opts.mocap = Some(ardrone::MocapStream::To(mocap.local_addr().unwrap()));
    let h = ardrone::spawn(opts).await.unwrap();
    let client = ArDroneClient::connect(config(&h)).await.expect("bootstrap");
    client.take_off();
    client
        .wait_for("hovering", |n| n.control_state() == Some(ctrl_state::HOVERING))
        .await
        .unwrap();
    // Counter-clockwise yaw until the true (ENU) yaw has turned 0.3 rad: the
    // NED yaw of the stream falls.
    client.set_command([0.0, 0.0, 0.0, 0.5]);
    common::wait_until_async(Duration::from_secs(10), "0.3 rad of yaw", || h.stats().pose[3] > 0.3).await;
    client.hover();
    common::wait_until_async(Duration::from_secs(10), "the yaw to stop", || h.stats().vel_body[3].abs() < 0.05).await;
    let mut dec = FrameDecoder::new();
    let mut buf = [0u8; 512];
    let mut frames = Vec::new();
    let (mut count, mut last_usec) = (0, None::<u64>);
    let mut last = None;
    let end = tokio::time::Instant::now() + Duration::from_millis(500);
    while let Ok(Ok(n)) = tokio::time::timeout_at(end, mocap.recv(&mut buf)).await {
        frames.clear();
        decode_datagram(&mut dec, &buf[..n], &mut frames);
        for f in &frames {
            if let MavMessage::ATT_POS_MOCAP(m) = &f.message {
                assert!(last_usec.is_none_or(|t| m.time_usec > t), "time goes forward");
                last_usec = Some(m.time_usec);
                count += 1;
                last = Some(m.clone());
            }
        }
    }
    // 30 Hz over half a second, with room for two noisy cores.
    assert!(count >= 5, "{count} ATT_POS_MOCAP in 0.5 s");
    let m = last.unwrap();
    let truth = h.stats().pose;
    // NED: north = y, east = x, down = -z.
    assert!((m.x as f64 - truth[1]).abs() < 0.05 && (m.y as f64 - truth[0]).abs() < 0.05);
    assert!((m.z as f64 + truth[2]).abs() < 0.05, "z {} vs {}", m.z, truth[2]);
    assert!(m.z < -0.6);
    // Yaw from the quaternion: NED yaw = pi/2 - ENU yaw.
    let q = m.q.map(|v| v as f64);
    let yaw_ned = (2.0 * (q[0] * q[3] + q[1] * q[2])).atan2(1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]));
    let expected = quadapt::core::frames::yaw_enu_to_ned(truth[3]);
    assert!(
        quadapt::core::frames::wrap_pi(yaw_ned - expected).abs() < 0.05,
        "{yaw_ned} vs {expected}"
    );
    assert!(truth[3] > 0.2);
    client.shutdown().await;
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_both_ports_is_counted_and_the_drone_still_flies() {
    let h = emulator().await;
    let junk = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut x: u32 = 0x1234_5678;
    for i in 0..200usize {
        // xorshift: reproducible junk of every length up to 1500 bytes.
        let len = (i * 37) % 1500;
        let bytes: Vec<u8> = (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                x as u8
            })
            .collect();
        junk.send_to(&bytes, h.at_local_addr()).await.unwrap();
        if i % 20 == 19 {
            // Loopback drops a burst beyond the socket buffer; pace it (not a wait).
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
    for text in ["AT*REF=1\r", "AT*PCMD=2,1,2143289344,0,0,0\r", "AT*REF=3,290718208", "AT*NOPE=4\r"] {
        junk.send_to(text.as_bytes(), h.at_local_addr()).await.unwrap();
    }
    junk.send_to(&[0u8; 3000], h.at_local_addr()).await.unwrap();
    // Anything on the navdata port names a client; the real one takes over when it speaks.
    for bytes in [&[][..], &[0xde, 0xad][..], &[0xff; 600][..]] {
        junk.send_to(bytes, h.navdata_local_addr()).await.unwrap();
    }
    // The emulator took the last datagram (the navdata port's junk names a
    // client, which it then streams to): what arrived before is counted.
    common::wait_until_async(Duration::from_secs(5), "navdata to the junk's address", || {
        h.stats().frontend.navdata_sent > 0
    })
    .await;
    let s = h.stats();
    // Every datagram that arrived holds at least one refused command (the
    // empty one holds none).
    assert!(s.frontend.at_datagrams >= 50, "{s:?}");
    assert!(s.frontend.rejected + 1 >= s.frontend.at_datagrams, "{s:?}");
    assert_eq!(s.frontend.commands, 0, "{s:?}");
    assert_eq!(s.phase, Phase::Landed, "no junk took off");
    let client = ArDroneClient::connect(config(&h)).await.expect("bootstrap after junk");
    client.take_off();
    client
        .wait_for("hovering", |n| n.control_state() == Some(ctrl_state::HOVERING))
        .await
        .unwrap();
    client.land();
    client
        .wait_for("landed", |n| n.control_state() == Some(ctrl_state::LANDED))
        .await
        .unwrap();
    client.shutdown().await;
    h.shutdown().await;
}

/// The client against a fake drone made of two raw sockets: its AT stream
/// (sequence from 1, REF then PCMD in every datagram, the mapped command
/// repeated without new calls) and its navdata receiver (junk, bad
/// checksums and late datagrams are counted and never published).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_stream_and_navdata_filtering_against_a_fake_drone() {
    use quadapt::codec::ardrone::{encode_navdata, parse_datagram, pcmd_from_paper, AtKind, Navdata};
    use std::sync::atomic::Ordering;
    let at = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let nav = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut cfg = ClientConfig::new("127.0.0.1".parse().unwrap());
    cfg.at_addr = at.local_addr().unwrap();
    cfg.navdata_addr = nav.local_addr().unwrap();
    let client = ArDroneClient::start(cfg).await.unwrap();
    let mut buf = [0u8; 2048];
    let (n, client_nav) = tokio::time::timeout(Duration::from_secs(10), nav.recv_from(&mut buf))
        .await
        .expect("the client asks for navdata")
        .unwrap();
    assert_eq!(&buf[..n], &[1, 0, 0, 0]);

    let packet = |seq: u32| {
        encode_navdata(&Navdata {
            state: state_bits::NAVDATA_DEMO,
            sequence: seq,
            demo: Some(Default::default()),
            ..Navdata::default()
        })
        .unwrap()
    };
    let mut bad_sum = packet(6);
    bad_sum[30] ^= 1;
    for bytes in [vec![0xAB; 40], packet(5), packet(3), bad_sum, vec![], packet(7)] {
        nav.send_to(&bytes, client_nav).await.unwrap();
        // Spaced so each arrives on its own, in this order (the subject: late
        // and bad datagrams among good ones), not a wait.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let got = client.wait_for("navdata 7", |s| s.navdata.sequence == 7).await.unwrap();
    assert!(got.received <= tokio::time::Instant::now());
    let stats = client.stats();
    assert_eq!(stats.navdata.load(Ordering::Relaxed), 2);
    assert_eq!(stats.navdata_out_of_order.load(Ordering::Relaxed), 1);
    // The empty datagram is no navdata either.
    assert_eq!(stats.navdata_errors.load(Ordering::Relaxed), 3);

    client.set_command([0.5, 0.25, -0.75, 0.1]);
    let want = pcmd_from_paper([0.5, 0.25, -0.75, 0.1]);
    let mut last_seq = 0;
    let mut with_command = 0;
    while with_command < 10 {
        let n = tokio::time::timeout(Duration::from_secs(10), at.recv(&mut buf))
            .await
            .expect("AT keeps coming without new calls")
            .unwrap();
        let cmds: Vec<_> = parse_datagram(&buf[..n]).into_iter().map(|r| r.unwrap()).collect();
        assert!(cmds.len() >= 2);
        if last_seq == 0 {
            assert_eq!(cmds[0].seq, 1, "the first command resets the drone's counter");
        }
        for c in &cmds {
            assert!(c.seq > last_seq, "sequence strictly increases");
            last_seq = c.seq;
        }
        let [.., AtKind::Ref { .. }, AtKind::Pcmd(p)] = cmds.iter().map(|c| c.kind.clone()).collect::<Vec<_>>()[..] else {
            panic!("REF then PCMD last: {cmds:?}");
        };
        if p == want {
            with_command += 1;
        }
    }
    client.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn com_watchdog_gets_comwdg_and_com_lost_a_new_navdata_request() {
    use quadapt::codec::ardrone::{encode_navdata, parse_datagram, AtKind, Navdata};
    use std::sync::atomic::Ordering;
    let at = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let nav = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut cfg = ClientConfig::new("127.0.0.1".parse().unwrap());
    cfg.at_addr = at.local_addr().unwrap();
    cfg.navdata_addr = nav.local_addr().unwrap();
    let client = ArDroneClient::start(cfg).await.unwrap();
    let mut buf = [0u8; 2048];
    let (_, client_nav) = tokio::time::timeout(Duration::from_secs(10), nav.recv_from(&mut buf))
        .await
        .expect("the client asks for navdata")
        .unwrap();
    // The drone reports a lost link: both bits.
    let lost = encode_navdata(&Navdata {
        state: state_bits::NAVDATA_DEMO | state_bits::COM_LOST | state_bits::COM_WATCHDOG,
        sequence: 1,
        demo: Some(Default::default()),
        ..Navdata::default()
    })
    .unwrap();
    nav.send_to(&lost, client_nav).await.unwrap();
    // It asks for navdata again (on the same port, as the SDK does)...
    let (n, from) = tokio::time::timeout(Duration::from_secs(10), nav.recv_from(&mut buf))
        .await
        .expect("a new navdata request")
        .unwrap();
    assert_eq!((&buf[..n], from), (&[1u8, 0, 0, 0][..], client_nav));
    // ...and resets the com watchdog.
    let end = tokio::time::Instant::now() + Duration::from_secs(10);
    let mut comwdg = false;
    while let Ok(Ok(n)) = tokio::time::timeout_at(end, at.recv(&mut buf)).await {
        if parse_datagram(&buf[..n]).into_iter().flatten().any(|c| c.kind == AtKind::Comwdg) {
            comwdg = true;
            break;
        }
    }
    assert!(comwdg, "AT*COMWDG after the watchdog bit");
    assert_eq!(client.stats().navdata_requests.load(Ordering::Relaxed), 1);
    client.shutdown().await;
}
