//! The bridge over byte-stream links: a serial line (a pty pair, with the
//! device disappearing and returning mid-flight, as a USB autopilot does when
//! it reboots) and TCP. A relay in the test copies between the stream and the
//! SITL's UDP endpoint, one MAVLink frame per datagram.
use crate::common;
use crate::support;

use quadapt::codec::mavlink::FrameDecoder;
use quadapt::sitl::AutopilotKind;
use std::io::{Read, Write};
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use support::*;

const MISSION_S: f64 = 18.0;
/// See tests/suite/bridge_sitl.rs: the offline sim's figure plus about 40 %.
const RMS_BOUND_M: f64 = 0.65;

/// Copies frames between a byte stream and the SITL's UDP endpoint until
/// the stream ends or `stop` is set.
struct StreamRelay {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl StreamRelay {
    fn start<R, W>(mut rd: R, mut wr: W, udp: &UdpSocket, sitl: Arc<std::sync::Mutex<Option<SocketAddr>>>) -> StreamRelay
    where
        R: Read + Send + 'static,
        W: Write + Send + 'static,
    {
        let stop = Arc::new(AtomicBool::new(false));
        let up_sock = udp.try_clone().unwrap();
        let down_sock = udp.try_clone().unwrap();
        let up = {
            let sitl = sitl.clone();
            let stop = stop.clone();
            std::thread::spawn(move || {
                // Stream -> frames -> one datagram each.
                let mut dec = FrameDecoder::new();
                let mut buf = [0u8; 4096];
                while !stop.load(Ordering::Relaxed) {
                    let n = match rd.read(&mut buf) {
                        Err(e) if matches!(e.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock) => continue,
                        Ok(0) | Err(_) => return, // the other end closed: this relay is done
                        Ok(n) => n,
                    };
                    dec.push(&buf[..n]);
                    while let Some(f) = dec.next_frame() {
                        if let Some(to) = *sitl.lock().unwrap() {
                            up_sock.send_to(&f.raw, to).expect("relay to the SITL");
                        }
                    }
                }
            })
        };
        let down = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 65536];
                down_sock.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((n, from)) = down_sock.recv_from(&mut buf) {
                        *sitl.lock().unwrap() = Some(from);
                        if wr.write_all(&buf[..n]).is_err() {
                            return;
                        }
                    }
                }
            })
        };
        StreamRelay {
            stop,
            threads: vec![up, down],
        }
    }

    /// Stop the UDP side; the stream side ends when its stream closes.
    fn stop(mut self) -> Vec<std::thread::JoinHandle<()>> {
        self.stop.store(true, Ordering::Relaxed);
        std::mem::take(&mut self.threads)
    }
}

/// A pty master whose reads time out after 50 ms, so the relay can stop
/// (and close it: that is the unplug) while the bridge keeps writing.
struct PtyReader(std::fs::File);

impl Read for PtyReader {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        use std::os::fd::AsRawFd;
        let mut fds = libc::pollfd {
            fd: self.0.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd for the duration of the call.
        let r = unsafe { libc::poll(&mut fds, 1, 50) };
        match r {
            0 => Err(std::io::ErrorKind::TimedOut.into()),
            r if r < 0 => Err(std::io::Error::last_os_error()),
            _ => self.0.read(buf),
        }
    }
}

fn point(link: &Path, target: &str) {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).unwrap();
    std::fs::rename(&tmp, link).unwrap();
}

#[test]
fn serial_link_over_a_pty_with_the_device_unplugged_and_back_mid_flight() {
    let dir = tempfile::tempdir().unwrap();
    let rt = runtime();
    let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
    let handle = spawn_sitl_in_process(&rt, AutopilotKind::Px4, udp.local_addr().unwrap());
    let sitl_addr = Arc::new(std::sync::Mutex::new(None));
    // The device path the bridge opens: a symlink, so the test can "replug"
    // the autopilot as a new pty behind the same name.
    let dev = dir.path().join("ttyACM0");
    let cfg = config_with(dir.path(), "px4-serial.toml", &[("hold_after_s = 1.5", "hold_after_s = 4.0")]);
    let mission = mission(dir.path(), MISSION_S, "land");
    let out = dir.path().join("run");
    let url = format!("serial:{}:921600", dev.display());
    // The bridge starts before the device exists and must wait for it.
    let mut fly = fly_mission(&cfg, &mission, &url, &out, &[], dir.path());
    wait_until(Duration::from_secs(20), "the bridge to miss the device", || {
        std::fs::read_to_string(dir.path().join("fly.stderr")).is_ok_and(|s| s.contains("cannot open serial device"))
    });
    let (master, slave, path) = common::pty();
    point(&dev, &path);
    let relay = StreamRelay::start(PtyReader(master.try_clone().unwrap()), master, &udp, sitl_addr.clone());
    wait_until(Duration::from_secs(30), "the mission to start", || {
        std::fs::read_to_string(dir.path().join("fly.stderr"))
            .map(|s| s.contains("mission figure8"))
            .unwrap_or(false)
    });
    wait_mission_time(&out, 4.0, Duration::from_secs(30));
    // Unplug: the pty goes away (both ends closed), then a new one appears.
    let threads = relay.stop();
    drop(slave);
    for t in threads {
        t.join().unwrap();
    }
    std::fs::remove_file(&dev).unwrap();
    // How long the device is gone is the test's subject (a cable unplugged
    // for a moment; the bridge holds and must reopen the new device).
    std::thread::sleep(Duration::from_millis(300));
    let (master2, slave2, path2) = common::pty();
    point(&dev, &path2);
    let relay2 = StreamRelay::start(PtyReader(master2.try_clone().unwrap()), master2, &udp, sitl_addr);
    let status = fly.wait_for(Duration::from_secs(45));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(status.success(), "{stderr}");
    rt.block_on(handle.shutdown());
    drop(relay2.stop());
    drop(slave2);

    assert!(
        stderr.contains("cannot open serial device"),
        "the missing device was not reported:\n{stderr}"
    );
    assert!(stderr.matches("serial device open").count() >= 2, "not reopened:\n{stderr}");
    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    let fs = logs.failsafes();
    // The unplugged second is a stale-telemetry episode, and only that.
    assert!(fs.iter().all(|f| f.starts_with("telemetry_stale")), "{fs:?}");
    assert!(!fs.is_empty(), "the unplug went unnoticed");
    let rms = logs.rms_from(MISSION_S - 8.0);
    assert!(rms < RMS_BOUND_M, "rms over the last 8 s = {rms:.3} m");
    assert!(stderr.contains("landed"), "{stderr}");
}

#[test]
fn tcp_link_tcpin_with_the_autopilot_connecting() {
    let dir = tempfile::tempdir().unwrap();
    let rt = runtime();
    let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
    let handle = spawn_sitl_in_process(&rt, AutopilotKind::Px4, udp.local_addr().unwrap());
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[]);
    let mission = mission(dir.path(), MISSION_S, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, "tcpin:127.0.0.1:0", &out, &[], dir.path());
    // The listener is up once it says where it is.
    let listener = fly.link_addr(BIND_LIMIT);
    let stream = std::net::TcpStream::connect(listener).expect("connect to the bridge's TCP listener");
    stream.set_nodelay(true).unwrap();
    stream.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    let relay = StreamRelay::start(stream.try_clone().unwrap(), stream, &udp, Arc::new(std::sync::Mutex::new(None)));
    let status = fly.wait_for(Duration::from_secs(60));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(status.success(), "{stderr}");
    rt.block_on(handle.shutdown());
    drop(relay.stop());
    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    assert!(logs.failsafes().is_empty(), "{:?}", logs.failsafes());
    let rms = logs.rms_from(MISSION_S - 8.0);
    assert!(rms < RMS_BOUND_M, "rms over the last 8 s = {rms:.3} m");
}
