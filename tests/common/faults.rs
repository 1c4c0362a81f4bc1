//! Fault injection on the real firmware (`tests/real_firmware_faults.rs`):
//! a UDP link proxy between the firmware and the bridge that counts our
//! setpoints and can cut the link, a small MAVLink client for ArduCopter's
//! second port (parameters with confirmation, mode switches), PX4 shell
//! commands (`px4-<cmd> --instance N`), and the mission clock read from the
//! run's `events.jsonl`.
//!
//! Every frame the proxy and the test link see is written, with its receipt
//! time, to a `.tlog` (8-byte big-endian Unix microseconds, then the raw
//! frame), which pymavlink reads with the ardupilotmega dialect
//! (`tests/python/fault_timeline.py`): the ArduPilot-only messages
//! (EKF_STATUS_REPORT, 193) are kept although the bridge's common dialect
//! does not decode them.
#![allow(dead_code)]

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use ::mavlink::dialects::common::{MavCmd, MavMessage, MavParamType, PARAM_SET_DATA, RC_CHANNELS_OVERRIDE_DATA};
use ::mavlink::{MavHeader, MavlinkVersion};
use quadapt::codec::mavlink::{command_long, decode_datagram, encode, param_name, FrameDecoder};

/// Microseconds since the Unix epoch (the clock `events.jsonl`'s `unix_ms` uses).
pub fn now_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}

/// One MAVLink frame of a datagram: its message id, system and component
/// ids, and its bytes.
#[derive(Debug, Clone, Copy)]
pub struct RawFrame<'a> {
    pub msgid: u32,
    pub sysid: u8,
    pub compid: u8,
    pub bytes: &'a [u8],
}

impl RawFrame<'_> {
    /// The payload (v2 trailing zeros are truncated by the sender: read
    /// past its end as zeros).
    pub fn payload(&self) -> &[u8] {
        let (start, len) = if self.bytes[0] == 0xFD {
            (10, self.bytes[1] as usize)
        } else {
            (6, self.bytes[1] as usize)
        };
        &self.bytes[start..start + len]
    }

    /// Byte `i` of the payload, zero past its (truncated) end.
    pub fn byte(&self, i: usize) -> u8 {
        self.payload().get(i).copied().unwrap_or(0)
    }

    pub fn u32_at(&self, i: usize) -> u32 {
        u32::from_le_bytes([self.byte(i), self.byte(i + 1), self.byte(i + 2), self.byte(i + 3)])
    }
}

/// Split a datagram into MAVLink v1/v2 frames (bytes between frames skipped).
pub fn split_frames(d: &[u8]) -> Vec<RawFrame<'_>> {
    let mut out = vec![];
    let mut i = 0;
    while i < d.len() {
        match d[i] {
            0xFD if i + 10 <= d.len() => {
                let len = d[i + 1] as usize;
                let signed = d[i + 2] & 1 == 1;
                let total = len + 12 + if signed { 13 } else { 0 };
                if i + total > d.len() {
                    break;
                }
                let msgid = d[i + 7] as u32 | (d[i + 8] as u32) << 8 | (d[i + 9] as u32) << 16;
                out.push(RawFrame {
                    msgid,
                    sysid: d[i + 5],
                    compid: d[i + 6],
                    bytes: &d[i..i + total],
                });
                i += total;
            }
            0xFE if i + 6 <= d.len() => {
                let total = d[i + 1] as usize + 8;
                if i + total > d.len() {
                    break;
                }
                out.push(RawFrame {
                    msgid: d[i + 5] as u32,
                    sysid: d[i + 3],
                    compid: d[i + 4],
                    bytes: &d[i..i + total],
                });
                i += total;
            }
            _ => i += 1,
        }
    }
    out
}

/// A `.tlog` being written: each frame after its receipt time.
pub struct Tlog(Mutex<BufWriter<File>>);

impl Tlog {
    pub fn create(path: &Path) -> Arc<Tlog> {
        let f = File::create(path).unwrap_or_else(|e| panic!("create {}: {e}", path.display()));
        Arc::new(Tlog(Mutex::new(BufWriter::new(f))))
    }

    pub fn frames(&self, t_us: u64, datagram: &[u8]) {
        let mut w = self.0.lock().unwrap_or_else(|p| p.into_inner());
        for f in split_frames(datagram) {
            let _ = w.write_all(&t_us.to_be_bytes());
            let _ = w.write_all(f.bytes);
        }
    }

    pub fn flush(&self) {
        let _ = self.0.lock().unwrap_or_else(|p| p.into_inner()).flush();
    }
}

/// MAVLink message id of SET_POSITION_TARGET_LOCAL_NED.
pub const SET_POSITION_TARGET_LOCAL_NED: u32 = 84;
/// MAVLink message id of COMMAND_LONG.
pub const COMMAND_LONG: u32 = 76;

/// A setpoint the bridge sent through the proxy: its receipt time and
/// whether the proxy dropped it (paused link).
#[derive(Debug, Clone, Copy)]
pub struct SeenSetpoint {
    pub t_us: u64,
    pub dropped: bool,
}

/// The autopilot's last HEARTBEAT seen by the proxy.
#[derive(Debug, Clone, Copy, Default)]
pub struct SeenHeartbeat {
    pub t_us: u64,
    pub custom_mode: u32,
    pub base_mode: u8,
    pub system_status: u8,
}

impl SeenHeartbeat {
    pub fn armed(&self) -> bool {
        self.base_mode & 0x80 != 0
    }
}

#[derive(Default)]
struct ProxyState {
    firmware: Option<SocketAddr>,
    bridge: Option<SocketAddr>,
    paused_until: Option<Instant>,
    setpoints: Vec<SeenSetpoint>,
    /// The bridge's COMMAND_LONGs: (t_us, command id, param 2, dropped).
    commands: Vec<(u64, u16, f32, bool)>,
    heartbeat: Option<SeenHeartbeat>,
    /// (t_us, armed) at each change of the armed flag.
    armed_changes: Vec<(u64, bool)>,
    dropped: u64,
}

/// A UDP proxy between the firmware and the bridge. The firmware sends to
/// `vehicle_side`; the proxy forwards to the bridge (a `udpin:` link, its
/// address given with [`LinkProxy::route_to`]) from `bridge_side`, and the
/// bridge's replies back to wherever the firmware last sent from. It can
/// pause: drop everything both ways for a while (a link gap).
pub struct LinkProxy {
    pub vehicle_side: SocketAddr,
    pub bridge_side: SocketAddr,
    state: Arc<Mutex<ProxyState>>,
    tlog: Arc<Tlog>,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl LinkProxy {
    /// Bind the firmware side on `vehicle_bind` (`127.0.0.1:0`, or PX4's
    /// fixed `127.0.0.1:14540+N`) and the bridge side on an OS-chosen port;
    /// every frame both ways goes to the tlog `tlog`.
    pub fn start(vehicle_bind: &str, tlog: &Path) -> LinkProxy {
        let v = UdpSocket::bind(vehicle_bind).unwrap_or_else(|e| panic!("proxy: bind {vehicle_bind}: {e}"));
        let b = UdpSocket::bind("127.0.0.1:0").expect("proxy bridge side");
        for s in [&v, &b] {
            s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        }
        let vehicle_side = v.local_addr().unwrap();
        let bridge_side = b.local_addr().unwrap();
        let state = Arc::new(Mutex::new(ProxyState::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let tlog = Tlog::create(tlog);
        let (v2, b2) = (v.try_clone().unwrap(), b.try_clone().unwrap());
        let down = {
            let (state, stop, tlog) = (state.clone(), stop.clone(), tlog.clone());
            std::thread::spawn(move || {
                let mut buf = [0u8; 65536];
                while !stop.load(Ordering::Relaxed) {
                    let Ok((n, from)) = v.recv_from(&mut buf) else { continue };
                    let t = now_us();
                    tlog.frames(t, &buf[..n]);
                    let mut st = state.lock().unwrap();
                    st.firmware = Some(from);
                    for f in split_frames(&buf[..n]) {
                        if f.msgid == 0 && f.compid == 1 {
                            let hb = SeenHeartbeat {
                                t_us: t,
                                custom_mode: f.u32_at(0),
                                base_mode: f.byte(6),
                                system_status: f.byte(7),
                            };
                            if st.heartbeat.is_none_or(|h| h.armed() != hb.armed()) {
                                st.armed_changes.push((t, hb.armed()));
                            }
                            st.heartbeat = Some(hb);
                        }
                    }
                    let paused = st.paused_until.is_some_and(|u| Instant::now() < u);
                    let bridge = st.bridge;
                    if paused {
                        st.dropped += 1;
                    }
                    drop(st);
                    if let (false, Some(to)) = (paused, bridge) {
                        let _ = b.send_to(&buf[..n], to);
                    }
                }
            })
        };
        let up = {
            let (state, stop, tlog) = (state.clone(), stop.clone(), tlog.clone());
            std::thread::spawn(move || {
                let mut buf = [0u8; 65536];
                while !stop.load(Ordering::Relaxed) {
                    let Ok((n, _)) = b2.recv_from(&mut buf) else { continue };
                    let t = now_us();
                    tlog.frames(t, &buf[..n]);
                    let mut st = state.lock().unwrap();
                    let paused = st.paused_until.is_some_and(|u| Instant::now() < u);
                    for f in split_frames(&buf[..n]) {
                        if f.msgid == SET_POSITION_TARGET_LOCAL_NED {
                            st.setpoints.push(SeenSetpoint { t_us: t, dropped: paused });
                        }
                        if f.msgid == COMMAND_LONG {
                            // params 1-7 (f32), then command (u16) at 28.
                            let command = u16::from_le_bytes([f.byte(28), f.byte(29)]);
                            let p2 = f32::from_bits(f.u32_at(4));
                            st.commands.push((t, command, p2, paused));
                        }
                    }
                    if paused {
                        st.dropped += 1;
                    }
                    let to = st.firmware;
                    drop(st);
                    if let (false, Some(to)) = (paused, to) {
                        let _ = v2.send_to(&buf[..n], to);
                    }
                }
            })
        };
        LinkProxy {
            vehicle_side,
            bridge_side,
            state,
            tlog,
            stop,
            threads: vec![down, up],
        }
    }

    /// Forward the firmware's frames to `bridge` from now on.
    pub fn route_to(&self, bridge: SocketAddr) {
        self.state.lock().unwrap().bridge = Some(bridge);
    }

    /// Drop everything both ways for `d` from now; returns (start, end) in
    /// Unix microseconds. Returns at once.
    pub fn pause(&self, d: Duration) -> (u64, u64) {
        let t = now_us();
        self.state.lock().unwrap().paused_until = Some(Instant::now() + d);
        (t, t + d.as_micros() as u64)
    }

    /// Every setpoint the bridge sent through the proxy so far.
    pub fn setpoints(&self) -> Vec<SeenSetpoint> {
        self.state.lock().unwrap().setpoints.clone()
    }

    /// Setpoints the bridge sent after `t_us` (forwarded, dropped).
    pub fn setpoints_after(&self, t_us: u64) -> (usize, usize) {
        let sp = self.setpoints();
        let after = sp.iter().filter(|s| s.t_us > t_us);
        let dropped = after.clone().filter(|s| s.dropped).count();
        (after.count() - dropped, dropped)
    }

    /// The bridge's COMMAND_LONGs through the proxy: (t_us, command id,
    /// param 2, dropped by a pause).
    pub fn commands(&self) -> Vec<(u64, u16, f32, bool)> {
        self.state.lock().unwrap().commands.clone()
    }

    /// The last setpoint the bridge sent, Unix microseconds.
    pub fn last_setpoint_us(&self) -> Option<u64> {
        self.setpoints().last().map(|s| s.t_us)
    }

    pub fn heartbeat(&self) -> Option<SeenHeartbeat> {
        self.state.lock().unwrap().heartbeat
    }

    /// (t_us, armed) at each change of the autopilot's armed flag.
    pub fn armed_changes(&self) -> Vec<(u64, bool)> {
        self.state.lock().unwrap().armed_changes.clone()
    }

    pub fn flush(&self) {
        self.tlog.flush();
    }
}

impl Drop for LinkProxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        self.tlog.flush();
    }
}

#[derive(Default)]
struct ApState {
    peer: Option<SocketAddr>,
    params: HashMap<String, (u64, f32)>,
    heartbeat: Option<SeenHeartbeat>,
    statustext: Vec<(u64, String)>,
    /// (t_us, result) of COMMAND_ACKs by command id.
    acks: Vec<(u64, u32, u8)>,
}

/// A ground station's link to ArduCopter's SERIAL1 (`--serial1
/// udpclient:127.0.0.1:PORT`, PORT this socket's): parameters set with
/// confirmation, mode switches, streams asked for, and everything it
/// hears written to a tlog.
pub struct ApLink {
    pub addr: SocketAddr,
    sock: UdpSocket,
    state: Arc<Mutex<ApState>>,
    seq: AtomicU64,
    tlog: Arc<Tlog>,
    /// Send RC_CHANNELS_OVERRIDE with the sticks centred at 10 Hz.
    sticks: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// RC_CHANNELS_OVERRIDE: roll, pitch, throttle, yaw at 1500 µs (a pilot's
/// sticks centred: LOITER holds its height), channels 5-8 released to the
/// RC input (0), 9-18 ignored (0).
fn sticks_centred() -> MavMessage {
    MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
        chan1_raw: 1500,
        chan2_raw: 1500,
        chan3_raw: 1500,
        chan4_raw: 1500,
        target_system: 1,
        target_component: 1,
        ..RC_CHANNELS_OVERRIDE_DATA::DEFAULT
    })
}

/// Our identity on the test link: a ground station (255), Mission Planner's component (190).
const GCS_SYSID: u8 = 255;
const GCS_COMPID: u8 = 190;

impl ApLink {
    pub fn bind(tlog: &Path) -> ApLink {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("test link socket");
        sock.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        let addr = sock.local_addr().unwrap();
        let state = Arc::new(Mutex::new(ApState::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let tlog = Tlog::create(tlog);
        let sticks = Arc::new(AtomicBool::new(false));
        let thread = {
            let (sock, state, stop, tlog) = (sock.try_clone().unwrap(), state.clone(), stop.clone(), tlog.clone());
            let sticks = sticks.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 65536];
                let mut dec = FrameDecoder::new();
                let mut frames = vec![];
                let mut last_sticks = Instant::now();
                let mut seq = 0u8;
                while !stop.load(Ordering::Relaxed) {
                    let Ok((n, from)) = sock.recv_from(&mut buf) else { continue };
                    let t = now_us();
                    if sticks.load(Ordering::Relaxed) && last_sticks.elapsed() >= Duration::from_millis(100) {
                        last_sticks = Instant::now();
                        seq = seq.wrapping_add(1);
                        let header = MavHeader {
                            system_id: GCS_SYSID.into(),
                            component_id: GCS_COMPID,
                            sequence: seq,
                        };
                        let bytes = encode(MavlinkVersion::V2, header, &sticks_centred());
                        tlog.frames(t, &bytes);
                        let _ = sock.send_to(&bytes, from);
                    }
                    tlog.frames(t, &buf[..n]);
                    decode_datagram(&mut dec, &buf[..n], &mut frames);
                    let mut st = state.lock().unwrap();
                    st.peer = Some(from);
                    for f in frames.drain(..) {
                        if f.header.component_id != 1 {
                            continue;
                        }
                        match &f.message {
                            MavMessage::HEARTBEAT(h) => {
                                st.heartbeat = Some(SeenHeartbeat {
                                    t_us: t,
                                    custom_mode: h.custom_mode,
                                    base_mode: h.base_mode.bits(),
                                    system_status: h.system_status as u8,
                                })
                            }
                            MavMessage::PARAM_VALUE(p) => {
                                st.params.insert(param_name(&p.param_id[..]), (t, p.param_value));
                            }
                            MavMessage::STATUSTEXT(s) => {
                                st.statustext.push((t, param_name(&s.text[..])));
                            }
                            MavMessage::COMMAND_ACK(a) => st.acks.push((t, a.command as u32, a.result as u8)),
                            _ => {}
                        }
                    }
                }
            })
        };
        ApLink {
            addr,
            sock,
            state,
            seq: AtomicU64::new(0),
            tlog,
            sticks,
            stop,
            thread: Some(thread),
        }
    }

    fn send(&self, msg: &MavMessage) {
        let Some(peer) = self.state.lock().unwrap().peer else {
            return;
        };
        let header = MavHeader {
            system_id: GCS_SYSID.into(),
            component_id: GCS_COMPID,
            sequence: self.seq.fetch_add(1, Ordering::Relaxed) as u8,
        };
        let bytes = encode(MavlinkVersion::V2, header, msg);
        self.tlog.frames(now_us(), &bytes);
        let _ = self.sock.send_to(&bytes, peer);
    }

    /// Wait for the autopilot's HEARTBEAT on this link.
    pub fn wait_heartbeat(&self, limit: Duration) -> SeenHeartbeat {
        let t0 = Instant::now();
        loop {
            if let Some(h) = self.heartbeat() {
                return h;
            }
            assert!(t0.elapsed() < limit, "no HEARTBEAT on ArduCopter's SERIAL1 within {limit:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn heartbeat(&self) -> Option<SeenHeartbeat> {
        self.state.lock().unwrap().heartbeat
    }

    /// Ask (MAV_CMD_SET_MESSAGE_INTERVAL) for the messages the fault table
    /// reads at `hz`: SYS_STATUS (1), GPS_RAW_INT (24), LOCAL_POSITION_NED
    /// (32), GLOBAL_POSITION_INT (33), RC_CHANNELS (65), BATTERY_STATUS
    /// (147), SIMSTATE (164, ardupilotmega: the simulator's truth),
    /// EKF_STATUS_REPORT (193, ardupilotmega), ESTIMATOR_STATUS (230).
    pub fn request_streams(&self, hz: u16) {
        for id in [1.0, 24.0, 32.0, 33.0, 65.0, 147.0, 164.0, 193.0, 230.0] {
            self.send(&command_long(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id, 1e6 / hz as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
                (1, 1),
                0,
            ));
        }
    }

    /// PARAM_SET until the PARAM_VALUE echo shows `value` (resent every
    /// 0.5 s); returns the echo's receipt time, Unix microseconds. Panics
    /// after `limit` (a parameter this version does not have is never echoed).
    pub fn set_param(&self, name: &str, value: f32, limit: Duration) -> u64 {
        let t0 = Instant::now();
        let sent = now_us();
        loop {
            self.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: value,
                target_system: 1,
                target_component: 1,
                param_id: name.into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }));
            let resend = Instant::now() + Duration::from_millis(500);
            while Instant::now() < resend {
                if let Some((t, v)) = self.state.lock().unwrap().params.get(name).copied() {
                    if t >= sent && (v - value).abs() <= 1e-6 * value.abs().max(1.0) {
                        return t;
                    }
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            assert!(t0.elapsed() < limit, "ArduCopter did not confirm {name} = {value} within {limit:?}");
        }
    }

    /// MAV_CMD_DO_SET_MODE to `custom_mode` (5 LOITER, 6 RTL, 9 LAND), as a
    /// ground station would, until the HEARTBEAT shows it; returns when the
    /// command was first sent and when the HEARTBEAT showed the mode.
    pub fn set_mode(&self, custom_mode: u32, limit: Duration) -> (u64, u64) {
        let t0 = Instant::now();
        let sent = now_us();
        loop {
            self.send(&command_long(
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, custom_mode as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
                (1, 1),
                0,
            ));
            let resend = Instant::now() + Duration::from_millis(500);
            while Instant::now() < resend {
                if let Some(h) = self.heartbeat() {
                    if h.t_us > sent && h.custom_mode == custom_mode {
                        return (sent, h.t_us);
                    }
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            assert!(
                t0.elapsed() < limit,
                "ArduCopter did not switch to mode {custom_mode} within {limit:?}"
            );
        }
    }

    /// From now on a pilot holds the sticks centred (RC_CHANNELS_OVERRIDE
    /// at 10 Hz from this ground station, SYSID_MYGCS 255): SITL's own RC
    /// input holds the throttle at 1000 µs, stick down, and LOITER would
    /// descend at full rate.
    pub fn hold_sticks_centred(&self) {
        self.sticks.store(true, Ordering::Relaxed);
    }

    /// STATUSTEXTs heard so far: (Unix microseconds, text).
    pub fn statustext(&self) -> Vec<(u64, String)> {
        self.state.lock().unwrap().statustext.clone()
    }

    pub fn flush(&self) {
        self.tlog.flush();
    }
}

impl Drop for ApLink {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.tlog.flush();
    }
}

/// `px4-<cmd> --instance N ARGS` (the PX4 shell's client for that
/// instance's server); returns its exit success and its output.
pub fn px4_shell(instance: u32, cmd: &str, args: &[&str]) -> (bool, String) {
    super::firmware::autopilots()
        .px4_shell(instance, cmd, args)
        .unwrap_or_else(|e| panic!("{e}"))
}

/// `param set NAME VALUE` on PX4 instance `n`, checked with `param show`.
pub fn px4_param_set(n: u32, name: &str, value: &str) {
    let (ok, text) = px4_shell(n, "param", &["set", name, value]);
    assert!(ok, "px4-param set {name} {value}: {text}");
    let (_, shown) = px4_shell(n, "param", &["show", name]);
    assert!(shown.contains(name), "px4-param show {name}: {shown}");
}

/// The value `param show NAME` prints on PX4 instance `n`.
pub fn px4_param_show(n: u32, name: &str) -> Option<String> {
    let (_, shown) = px4_shell(n, "param", &["show", name]);
    shown
        .lines()
        .find(|l| l.contains(name))
        .and_then(|l| l.rsplit(':').next())
        .map(|v| v.trim().to_string())
}

/// The events of a run's `events.jsonl` so far.
pub fn events(out: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(out.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// When the mission clock started (Unix ms of the `"phase":"mission"`
/// event), waiting up to `limit` while `alive` says the flight goes on;
/// None when it did not start.
pub fn wait_mission_start(out: &Path, limit: Duration, mut alive: impl FnMut() -> bool) -> Option<u64> {
    let t0 = Instant::now();
    while t0.elapsed() < limit && alive() {
        if let Some(ms) = events(out)
            .iter()
            .find(|e| e["event"] == "phase" && e["phase"] == "mission")
            .and_then(|e| e["unix_ms"].as_u64())
        {
            return Some(ms);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    None
}

/// Sleep until mission time `t_s` (mission start at Unix ms `start_ms`).
pub fn sleep_until_mission(start_ms: u64, t_s: f64) {
    let at_us = start_ms * 1000 + (t_s * 1e6) as u64;
    let now = now_us();
    if at_us > now {
        std::thread::sleep(Duration::from_micros(at_us - now));
    }
}
