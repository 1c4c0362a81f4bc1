//! The AR.Drone codec and emulator against an independent implementation:
//! the npm package `ar-drone` (node-ar-drone 0.3), installed by `scripts/test`
//! into `target/js` (or here, on first use, the same way).
//!
//! - its `parseNavdata` decodes the emulator's datagrams (bootstrap, demo,
//!   full) to the values our parser reads, and both refuse a bad checksum;
//! - its client, pointed at `quadapt sitl --vehicle ardrone`, takes off,
//!   flies forward and lands the emulated drone;
//! - our AT encoder writes its bytes for the same commands;
//! - our parser reads the navdata fixture shipped in the package to the
//!   values its own tests expect.
//!
//! A machine without `node` fails these with the install command, unless
//! `QUADAPT_ALLOW_MISSING_DEPS=1` (then each says SKIPPED on the terminal).

use crate::common;

use quadapt::codec::ardrone::{
    ctrl_state, encode_datagram, parse_datagram, parse_navdata, pcmd_from_paper, state_bits, AtCommand, AtKind, NavdataError, Pcmd,
    REF_CONSTANT_BITS, REF_TAKEOFF,
};
use quadapt::config::load_profile;
use quadapt::sitl::ardrone::{self, ArDroneOptions};
use serde_json::Value;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::Duration;

/// `node` and the installed package directory. Without node the test
/// fails with the install command, or, with `QUADAPT_ALLOW_MISSING_DEPS=1`,
/// says SKIPPED and gets `None`.
fn ar_drone(test: &str) -> Option<(PathBuf, PathBuf)> {
    static FOUND: OnceLock<Option<(PathBuf, PathBuf)>> = OnceLock::new();
    let found = FOUND.get_or_init(|| {
        let (node, module) = common::node_package("ar-drone", "ar-drone@0.3")?;
        let pkg: Value = serde_json::from_str(&std::fs::read_to_string(module.join("package.json")).unwrap()).unwrap();
        let version = pkg["version"].as_str().unwrap_or("");
        assert!(version.starts_with("0.3."), "ar-drone {version}, 0.3.x expected");
        Some((node, module))
    });
    if found.is_none() {
        common::missing_dependency(test, "node", common::NODE_INSTALL);
    }
    found.clone()
}

fn run_node(script: &str, args: &[String], stdin: Option<&str>) -> Value {
    let (node, module) = ar_drone("ardrone_interop").expect("checked by the caller");
    let mut child = Command::new(node)
        .arg(common::root().join("tests/js").join(script))
        .args(args)
        .env("QUADAPT_AR_DRONE", &module)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start node");
    {
        let mut pipe = child.stdin.take().unwrap();
        if let Some(s) = stdin {
            pipe.write_all(s.as_bytes()).unwrap();
        }
    }
    let out = child.wait_with_output().expect("node output");
    assert!(out.status.success(), "node {script} failed: {:?}", out.status);
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("node {script}: {e}: {:?}", out.stdout))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-9)
}

const NODE_STATE_NAMES: [(&str, u32); 8] = [
    ("flying", state_bits::FLYING),
    ("controlCommandAck", state_bits::COMMAND_ACK),
    ("navdataDemo", state_bits::NAVDATA_DEMO),
    ("navdataBootstrap", state_bits::NAVDATA_BOOTSTRAP),
    ("communicationLost", state_bits::COM_LOST),
    ("lowBattery", state_bits::LOW_BATTERY),
    ("comWatchdogProblem", state_bits::COM_WATCHDOG),
    ("emergencyLanding", state_bits::EMERGENCY),
];

const CONTROL_STATE_NAMES: [&str; 10] = [
    "CTRL_DEFAULT",
    "CTRL_INIT",
    "CTRL_LANDED",
    "CTRL_FLYING",
    "CTRL_HOVERING",
    "CTRL_TEST",
    "CTRL_TRANS_TAKEOFF",
    "CTRL_TRANS_GOTOFIX",
    "CTRL_TRANS_LANDING",
    "CTRL_TRANS_LOOPING",
];

/// Drives the emulator over raw sockets with our encoder and keeps every
/// navdata datagram: bootstrap, demo on the ground, take-off, forward
/// flight, then full navdata.
async fn collect_emulator_navdata() -> Vec<Vec<u8>> {
    let profile = load_profile(Path::new("sitl/ardrone2.toml")).unwrap();
    let h = ardrone::spawn(ArDroneOptions::loopback(profile)).await.unwrap();
    let at = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    at.connect(h.at_local_addr()).await.unwrap();
    let nav = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    nav.connect(h.navdata_local_addr()).await.unwrap();
    nav.send(&[1, 0, 0, 0]).await.unwrap();
    let mut seq = 1u32;
    let mut packets = Vec::new();
    let mut buf = [0u8; 4096];
    let start = tokio::time::Instant::now();
    let mut next_cmd = start;
    let mut asked_again = false;
    while start.elapsed() < Duration::from_millis(8800) {
        let t = start.elapsed().as_secs_f64();
        // 6.0..8.3 s: no command at all, the link the drone sees is lost;
        // then commands again, and a new navdata request clears COM_LOST.
        let silent = (6.0..8.3).contains(&t);
        if t > 8.5 && !asked_again {
            nav.send(&[1, 0, 0, 0]).await.unwrap();
            asked_again = true;
        }
        if silent {
            next_cmd = tokio::time::Instant::now();
        } else if tokio::time::Instant::now() >= next_cmd {
            next_cmd += Duration::from_millis(30);
            let mut kinds = Vec::new();
            if (0.5..0.6).contains(&t) {
                kinds.push(AtKind::Config {
                    key: "general:navdata_demo".into(),
                    value: "TRUE".into(),
                });
            }
            if (0.9..1.0).contains(&t) || (4.9..5.0).contains(&t) {
                kinds.push(AtKind::Ctrl { mode: 5, arg: 0 });
            }
            if (4.5..4.6).contains(&t) {
                kinds.push(AtKind::Config {
                    key: "general:navdata_demo".into(),
                    value: "FALSE".into(),
                });
            }
            let takeoff = t > 1.0;
            kinds.push(AtKind::Ref {
                bits: REF_CONSTANT_BITS | if takeoff { REF_TAKEOFF } else { 0 },
            });
            let u = if t > 3.0 { [0.4, -0.2, 0.1, 0.3] } else { [0.0; 4] };
            kinds.push(AtKind::Pcmd(if t > 3.0 { pcmd_from_paper(u) } else { Pcmd::HOVER }));
            let cmds: Vec<AtCommand> = kinds
                .into_iter()
                .map(|k| {
                    seq += 1;
                    AtCommand::new(seq, k)
                })
                .collect();
            at.send(&encode_datagram(&cmds).unwrap()).await.unwrap();
        }
        if let Ok(Ok(n)) = tokio::time::timeout(Duration::from_millis(10), nav.recv(&mut buf)).await {
            packets.push(buf[..n].to_vec());
        }
    }
    h.shutdown().await;
    packets
}

#[test]
fn node_parse_navdata_reads_the_emulator_packets_as_we_do() {
    if ar_drone("ardrone_interop::node_parse_navdata_reads_the_emulator_packets_as_we_do").is_none() {
        return;
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let all = rt.block_on(collect_emulator_navdata());
    assert!(all.len() > 100, "{} navdata datagrams", all.len());
    // Every bootstrap and demo datagram, and a sample of the 200 Hz full ones.
    let mut packets: Vec<Vec<u8>> = Vec::new();
    for (i, p) in all.iter().enumerate() {
        let nav = parse_navdata(p).expect("our parser reads the emulator");
        if nav.has(state_bits::NAVDATA_DEMO) || nav.has(state_bits::NAVDATA_BOOTSTRAP) || i % 10 == 0 {
            packets.push(p.clone());
        }
    }
    // A corrupted one: both must refuse it for its checksum.
    let mut bad = all[all.len() / 2].clone();
    bad[20] ^= 0x40;
    packets.push(bad.clone());
    let input = Value::from(packets.iter().map(|p| hex(p)).collect::<Vec<_>>()).to_string();
    let decoded = run_node("parse_navdata.js", &[], Some(&input));
    let decoded = decoded.as_array().unwrap();
    assert_eq!(decoded.len(), packets.len());

    let (mut bootstrap, mut demo, mut full, mut flying, mut com_lost) = (0, 0, 0, 0, 0);
    let mut max_vx = 0.0f64;
    for (p, js) in packets[..packets.len() - 1].iter().zip(decoded) {
        let ours = parse_navdata(p).unwrap();
        let js = js.get("ok").unwrap_or_else(|| panic!("node refused a datagram: {js}"));
        assert_eq!(js["sequenceNumber"].as_u64().unwrap(), ours.sequence as u64);
        assert_eq!(js["visionFlag"].as_u64().unwrap(), ours.vision_flag as u64);
        for (name, bit) in NODE_STATE_NAMES {
            assert_eq!(js["droneState"][name].as_u64().unwrap() == 1, ours.has(bit), "{name}");
        }
        if ours.has(state_bits::NAVDATA_BOOTSTRAP) {
            bootstrap += 1;
            assert!(js.get("demo").is_none());
            continue;
        }
        let d = ours.demo.expect("demo option");
        let jd = &js["demo"];
        let cs = ctrl_state::major(d.ctrl_state) as usize;
        assert_eq!(jd["controlState"].as_str().unwrap(), CONTROL_STATE_NAMES[cs]);
        assert_eq!(jd["flyState"].as_str().unwrap(), "FLYING_OK");
        assert_eq!(jd["batteryPercentage"].as_u64().unwrap(), d.battery_percent as u64);
        let pairs = [
            ("frontBackDegrees", d.theta_mdeg as f64 / 1000.0),
            ("leftRightDegrees", d.phi_mdeg as f64 / 1000.0),
            ("clockwiseDegrees", d.psi_mdeg as f64 / 1000.0),
            ("altitude", d.altitude_mm as f64 / 1000.0),
            ("xVelocity", d.vx_mmps as f64),
            ("yVelocity", d.vy_mmps as f64),
            ("zVelocity", d.vz_mmps as f64),
        ];
        for (name, v) in pairs {
            let j = jd[name].as_f64().unwrap();
            assert!(close(j, v), "{name}: node {j}, ours {v}");
        }
        if ours.has(state_bits::FLYING) {
            flying += 1;
            max_vx = max_vx.max(d.vx_mmps as f64);
        }
        if ours.has(state_bits::NAVDATA_DEMO) {
            demo += 1;
        } else {
            full += 1;
            let ms = js["time"].as_f64().expect("node reads the time option");
            let ours_s = ours.options[0].time_seconds().unwrap();
            assert!((ms - ours_s * 1000.0).abs() < 1e-6, "time {ms} ms vs {ours_s} s");
            let (theta, phi) = ours.options[1].euler_angles_mdeg().expect("our Euler angles option");
            let je = &js["eulerAngles"];
            assert!(close(je["theta"].as_f64().unwrap(), theta as f64), "theta {je} vs {theta}");
            assert!(close(je["phi"].as_f64().unwrap(), phi as f64), "phi {je} vs {phi}");
        }
        if ours.has(state_bits::COM_LOST) {
            com_lost += 1;
            assert!(js["droneState"]["communicationLost"].as_u64() == Some(1));
        }
    }
    // The pause shows COM_LOST (with the watchdog), and the new request clears it.
    assert!(com_lost > 5, "{com_lost} datagrams with COM_LOST");
    let last = parse_navdata(&all[all.len() - 1]).unwrap();
    assert!(
        !last.has(state_bits::COM_LOST) && !last.has(state_bits::COM_WATCHDOG),
        "{:#x}",
        last.state
    );
    assert!(
        bootstrap > 0 && demo > 20 && full > 20 && flying > 20,
        "{bootstrap} {demo} {full} {flying}"
    );
    assert!(max_vx > 300.0, "the sample covers forward flight: max vx {max_vx} mm/s");
    let last = decoded.last().unwrap();
    let err = last["error"]
        .as_str()
        .unwrap_or_else(|| panic!("node took a corrupted datagram: {last}"));
    assert!(err.contains("Invalid checksum"), "{err}");
    assert!(matches!(parse_navdata(&bad), Err(NavdataError::BadChecksum { .. })));
}

#[test]
fn node_client_takes_off_moves_and_lands_the_emulator() {
    if ar_drone("ardrone_interop::node_client_takes_off_moves_and_lands_the_emulator").is_none() {
        return;
    }
    let args = [&common::ARDRONE_EMULATOR[..], &["--duration", "90", "--json"]].concat();
    let p = common::spawn_sitl(&args, Stdio::inherit());
    // "sitl at=127.0.0.1:P navdata=127.0.0.1:Q"
    let (at, nav) = (p.port("at=").to_string(), p.port("navdata=").to_string());
    let common::SitlProcess {
        child: mut sitl,
        mut stdout,
        ..
    } = p;
    let report = run_node("fly.js", &[at, nav], None);
    // SIGINT: the emulator prints its counters and exits.
    unsafe {
        libc::kill(sitl.id() as i32, libc::SIGINT);
    }
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    assert!(sitl.wait().unwrap().success());
    let stats: Value = serde_json::from_str(rest.trim()).unwrap_or_else(|e| panic!("{e}: {rest:?}"));

    assert!(report.get("error").is_none(), "node client: {report}");
    let events: Vec<&str> = report["events"].as_array().unwrap().iter().map(|e| e.as_str().unwrap()).collect();
    for e in ["takeoff", "hovering", "flying", "landing", "landed"] {
        assert!(events.contains(&e), "event {e} missing from {events:?}");
    }
    let hover_alt = report["hoverAltitude"].as_f64().unwrap();
    assert!((0.6..0.9).contains(&hover_alt), "hover altitude {hover_alt} m");
    assert!(report["maxVx"].as_f64().unwrap() > 300.0, "{report}");
    // front(0.3) is pitch -0.3: nose down.
    assert!(report["minTheta"].as_f64().unwrap() < -2.0, "{report}");
    assert_eq!(report["finalState"], "CTRL_LANDED");
    // The emulator's side: landed, moved forward, every command understood.
    assert_eq!(stats["phase"], "Landed", "{stats}");
    assert!(stats["pose"][0].as_f64().unwrap() > 0.5, "{stats}");
    assert_eq!(stats["pose"][2].as_f64().unwrap(), 0.0);
    assert_eq!(stats["frontend"]["rejected"], 0, "{stats}");
    assert!(stats["frontend"]["configs_applied"].as_u64().unwrap() >= 1);
    assert_eq!(stats["navdata_demo"], true);
}

#[test]
fn our_encoder_writes_node_bytes() {
    if ar_drone("ardrone_interop::our_encoder_writes_node_bytes").is_none() {
        return;
    }
    let js = run_node("encode_at.js", &[], None);
    let datagrams: Vec<String> = js.as_array().unwrap().iter().map(|d| d.as_str().unwrap().to_string()).collect();
    // node-ar-drone starts its sequence at 0 and sends REF without the
    // constant bits (take-off = 512).
    let f = |u: [f64; 4]| AtKind::Pcmd(pcmd_from_paper(u));
    let ours: Vec<Vec<AtKind>> = vec![
        vec![AtKind::Ctrl { mode: 5, arg: 0 }],
        vec![AtKind::Ref { bits: 0 }],
        vec![AtKind::Ref { bits: 512 }],
        vec![AtKind::Ref { bits: 256 }],
        vec![AtKind::Pcmd(Pcmd::HOVER)],
        // front 0.5 = u_x 0.5
        vec![f([0.5, 0.0, 0.0, 0.0])],
        // back 0.8 = u_x -0.8; right 0.25 = u_y -0.25
        vec![f([-0.8, -0.25, 0.0, 0.0])],
        // left = +u_y, up = +u_z, clockwise = -u_psi
        vec![f([0.5, 0.25, 0.75, -0.1])],
        vec![f([0.0, 0.0, -0.3, 1.0])],
        vec![AtKind::Ftrim],
        vec![AtKind::Ref { bits: 512 }, f([0.2, 0.0, 0.0, 0.0])],
        vec![AtKind::Config {
            key: "general:navdata_demo".into(),
            value: "TRUE".into(),
        }],
    ];
    assert_eq!(datagrams.len(), ours.len());
    let mut seq = 0u32;
    for (theirs, kinds) in datagrams.iter().zip(ours) {
        let cmds: Vec<AtCommand> = kinds
            .into_iter()
            .map(|k| {
                let c = AtCommand::new(seq, k);
                seq += 1;
                c
            })
            .collect();
        let mine = String::from_utf8(encode_datagram(&cmds).unwrap()).unwrap();
        assert_eq!(&mine, theirs);
        // And our parser reads theirs back to the same commands.
        let parsed: Vec<AtCommand> = parse_datagram(theirs.as_bytes()).into_iter().map(|r| r.unwrap()).collect();
        assert_eq!(parsed, cmds);
    }
    // Our own take-off carries the constant bits; the emulator reads bit 9 of either.
    assert_eq!(
        AtCommand::new(
            3,
            AtKind::Ref {
                bits: REF_CONSTANT_BITS | REF_TAKEOFF
            }
        )
        .to_text()
        .unwrap(),
        "AT*REF=3,290718208\r"
    );
}

#[test]
fn our_parser_reads_the_package_fixture() {
    let Some((_, module)) = ar_drone("ardrone_interop::our_parser_reads_the_package_fixture") else {
        return;
    };
    // Read from node_modules, not copied into this repository.
    let bytes = std::fs::read(module.join("test/fixtures/navdata.bin")).expect("fixture in the npm package");
    let nav = parse_navdata(&bytes).expect("fixture parses");
    // The values node-ar-drone's test/unit/navdata/test-parseNavdata.js expects.
    assert_eq!(nav.sequence, 300711);
    assert_eq!(nav.vision_flag, 1);
    let expect_set = [
        state_bits::ALTITUDE_CONTROL,
        state_bits::COMMAND_ACK,
        state_bits::CAMERA_READY,
        state_bits::PIC_VERSION_OK,
        state_bits::ATCODEC_THREAD_ON,
        state_bits::NAVDATA_THREAD_ON,
        state_bits::VIDEO_THREAD_ON,
        state_bits::ACQ_THREAD_ON,
        state_bits::COM_WATCHDOG,
    ];
    let expected: u32 = expect_set.iter().fold(0, |a, b| a | b);
    assert_eq!(nav.state, expected, "state {:#034b}", nav.state);
    let d = nav.demo.expect("demo option");
    assert_eq!(d.ctrl_state & 0xFFFF, 0, "FLYING_OK");
    assert_eq!(ctrl_state::major(d.ctrl_state), ctrl_state::LANDED);
    assert_eq!(d.battery_percent, 50);
    assert_eq!(d.theta_mdeg as f64 / 1000.0, 2.974);
    assert_eq!(d.phi_mdeg as f64 / 1000.0, 0.55);
    assert_eq!(d.psi_mdeg as f64 / 1000.0, 1.933);
    assert_eq!(d.altitude_mm, 0);
    assert_eq!(d.vx_mmps as f64, 0.0585307739675045);
    assert_eq!(d.vy_mmps as f64, -0.8817979097366333);
    assert_eq!(d.vz_mmps, 0.0);
    // time option: 362979.125 ms
    let time = nav.options.iter().find(|o| o.tag == 1).expect("time option");
    assert!((time.time_seconds().unwrap() * 1000.0 - 362979.125).abs() < 1e-6);
    // rawMeasures (tag 2): accelerometers 2040, 2036, 2528 as u16 and battery 11686 mV.
    let raw = nav.options.iter().find(|o| o.tag == 2).expect("rawMeasures option");
    let u16_at = |i: usize| u16::from_le_bytes([raw.data[i], raw.data[i + 1]]);
    assert_eq!([u16_at(0), u16_at(2), u16_at(4)], [2040, 2036, 2528]);
    assert_eq!(u32::from_le_bytes(raw.data[16..20].try_into().unwrap()), 11686);
    // Every option up to the checksum is kept: 27 besides the demo option.
    assert_eq!(nav.options.len(), 27);
    // One flipped byte and the checksum catches it.
    let mut bad = bytes.clone();
    bad[100] ^= 1;
    assert!(matches!(parse_navdata(&bad), Err(NavdataError::BadChecksum { .. })));
}
