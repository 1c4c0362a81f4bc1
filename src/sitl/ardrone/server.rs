//! The emulator's sockets and clock: AT in on one UDP socket, navdata out
//! of another to whoever last wrote to it, and (optionally) the true pose
//! as MAVLink ATT_POS_MOCAP at 30 Hz to a motion-capture consumer.

use super::drone::{Drone, DroneConfig, Phase};
use super::frontend::{FrontEnd, FrontEndStats, NavdataMode};
use crate::codec::mavlink::encode;
use crate::config::Profile;
use crate::core::frames::{enu_to_ned, yaw_enu_to_ned};
use crate::sitl::SitlError;
use mavlink::dialects::common::{MavMessage, ATT_POS_MOCAP_DATA};
use mavlink::{MavHeader, MavlinkVersion};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::UdpSocket;
use tokio::sync::oneshot;
use tokio::time::{Instant, MissedTickBehavior};

/// Navdata period in demo mode (the firmware's ~15 Hz) and in full mode (~200 Hz).
pub const DEMO_PERIOD: Duration = Duration::from_micros(66_667);
pub const FULL_PERIOD: Duration = Duration::from_millis(5);
/// The motion-capture stream's rate, as in the paper's lab.
pub const MOCAP_HZ: f64 = 30.0;
/// System and component id of the pose stream: a vision/mocap source.
pub const MOCAP_SYSTEM_ID: u8 = 1;
pub const MOCAP_COMPONENT_ID: u8 = 197;
const MAX_CATCH_UP: usize = 50;

#[derive(Debug, Clone)]
pub struct ArDroneOptions {
    pub profile: Profile,
    pub drone: DroneConfig,
    /// AT command socket (the drone's 5556).
    pub at_bind: SocketAddr,
    /// Navdata socket (the drone's 5554).
    pub navdata_bind: SocketAddr,
    /// The ATT_POS_MOCAP stream of the true pose; `None` = no stream.
    pub mocap: Option<MocapStream>,
    /// Physics rate (Hz), 50..=2000.
    pub physics_hz: f64,
}

impl ArDroneOptions {
    /// Both sockets on OS-chosen loopback ports, no pose stream, 250 Hz.
    pub fn loopback(profile: Profile) -> ArDroneOptions {
        ArDroneOptions {
            profile,
            drone: DroneConfig::default(),
            at_bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            navdata_bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            mocap: None,
            physics_hz: 250.0,
        }
    }
}

/// Where the motion-capture stream goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MocapStream {
    /// Sent to this address from the start (`--mocap udpout:HOST:PORT`).
    To(SocketAddr),
    /// Bound here and sent to whoever last sent a datagram to it, as
    /// mavlink-router's UDP server endpoints do (`--mocap udpin:HOST:PORT`):
    /// the bridge's HEARTBEAT on its pose link is enough. Port 0 lets the OS
    /// choose ([`ArDroneHandle::mocap_local_addr`] says which).
    Serve(SocketAddr),
}

/// Counters and the state, as the handle shows them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ArDroneStats {
    pub sim_time_s: f64,
    pub phase: Phase,
    pub pose: [f64; 4],
    pub vel_body: [f64; 4],
    pub battery_pct: f64,
    pub watchdog: bool,
    pub flat_trims: u32,
    pub navdata_demo: Option<bool>,
    pub mocap_sent: u64,
    pub send_errors: u64,
    pub frontend: FrontEndStats,
}

pub struct ArDroneHandle {
    at_local: SocketAddr,
    navdata_local: SocketAddr,
    mocap_local: Option<SocketAddr>,
    shared: Arc<Mutex<ArDroneStats>>,
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<()>,
}

impl ArDroneHandle {
    pub fn at_local_addr(&self) -> SocketAddr {
        self.at_local
    }

    pub fn navdata_local_addr(&self) -> SocketAddr {
        self.navdata_local
    }

    /// The bound address of a served pose stream ([`MocapStream::Serve`]).
    pub fn mocap_local_addr(&self) -> Option<SocketAddr> {
        self.mocap_local
    }

    pub fn stats(&self) -> ArDroneStats {
        match self.shared.lock() {
            Ok(s) => *s,
            Err(p) => *p.into_inner(),
        }
    }

    pub async fn shutdown(mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        let _ = (&mut self.task).await;
    }
}

impl Drop for ArDroneHandle {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }
}

async fn bind(addr: SocketAddr) -> Result<(UdpSocket, SocketAddr), SitlError> {
    let s = UdpSocket::bind(addr).await.map_err(|source| SitlError::Bind { addr, source })?;
    let local = s.local_addr().map_err(|source| SitlError::Bind { addr, source })?;
    Ok((s, local))
}

/// Starts the emulator (inside a tokio runtime).
pub async fn spawn(opts: ArDroneOptions) -> Result<ArDroneHandle, SitlError> {
    if !(opts.physics_hz.is_finite() && (50.0..=2000.0).contains(&opts.physics_hz)) {
        return Err(SitlError::Option {
            key: "physics_hz",
            value: opts.physics_hz.to_string(),
            reason: "must be in [50, 2000] Hz",
        });
    }
    let (at, at_local) = bind(opts.at_bind).await?;
    let (nav, navdata_local) = bind(opts.navdata_bind).await?;
    let (mocap, mocap_local) = match opts.mocap {
        Some(MocapStream::To(target)) => {
            let any = if target.is_ipv4() {
                SocketAddr::from(([0, 0, 0, 0], 0))
            } else {
                SocketAddr::from(([0u16; 8], 0))
            };
            (
                Some(Mocap {
                    socket: bind(any).await?.0,
                    target: Some(target),
                    serve: false,
                }),
                None,
            )
        }
        Some(MocapStream::Serve(at)) => {
            let (socket, local) = bind(at).await?;
            (
                Some(Mocap {
                    socket,
                    target: None,
                    serve: true,
                }),
                Some(local),
            )
        }
        None => (None, None),
    };
    let core = Core {
        drone: Drone::new(&opts.profile, opts.drone),
        frontend: FrontEnd::new(),
        mocap_sent: 0,
        send_errors: 0,
    };
    let shared = Arc::new(Mutex::new(core.snapshot()));
    let (stop, stop_rx) = oneshot::channel();
    tracing::info!(at = %at_local, navdata = %navdata_local, mocap = ?opts.mocap, "AR.Drone emulator up");
    let task = tokio::spawn(run(core, at, nav, mocap, opts.physics_hz, shared.clone(), stop_rx));
    Ok(ArDroneHandle {
        at_local,
        navdata_local,
        mocap_local,
        shared,
        stop: Some(stop),
        task,
    })
}

/// The pose stream's socket and where it goes now.
struct Mocap {
    socket: UdpSocket,
    /// `None` while a served stream has heard no one.
    target: Option<SocketAddr>,
    serve: bool,
}

/// A datagram on the pose socket, or never when there is none.
async fn recv_mocap(mocap: &Option<Mocap>, buf: &mut [u8]) -> std::io::Result<(usize, SocketAddr)> {
    match mocap {
        Some(m) => m.socket.recv_from(buf).await,
        None => std::future::pending().await,
    }
}

struct Core {
    drone: Drone,
    frontend: FrontEnd,
    mocap_sent: u64,
    send_errors: u64,
}

impl Core {
    fn snapshot(&self) -> ArDroneStats {
        let s = self.drone.true_state();
        ArDroneStats {
            sim_time_s: self.drone.time(),
            phase: self.drone.phase(),
            pose: s.pose.into(),
            vel_body: s.vel_body.into(),
            battery_pct: self.drone.battery_pct(),
            watchdog: self.drone.watchdog(),
            flat_trims: self.drone.flat_trims(),
            navdata_demo: match self.frontend.navdata_mode() {
                NavdataMode::Bootstrap => None,
                NavdataMode::Demo => Some(true),
                NavdataMode::Full => Some(false),
            },
            mocap_sent: self.mocap_sent,
            send_errors: self.send_errors,
            frontend: self.frontend.stats(),
        }
    }

    fn send(&mut self, sock: &UdpSocket, bytes: &[u8], to: SocketAddr) {
        if let Err(e) = sock.try_send_to(bytes, to) {
            self.send_errors += 1;
            tracing::debug!(%to, %e, "send failed");
        }
    }
}

/// ATT_POS_MOCAP of the drone's true pose (NED, FRD attitude).
pub fn mocap_message(drone: &Drone, time_usec: u64) -> MavMessage {
    let s = drone.true_state();
    let p = enu_to_ned([s.pose[0], s.pose[1], s.pose[2]]);
    let [phi, theta] = drone.attitude();
    let psi = yaw_enu_to_ned(s.pose[3]);
    let (sr, cr) = (phi * 0.5).sin_cos();
    let (sp, cp) = (theta * 0.5).sin_cos();
    let (sy, cy) = (psi * 0.5).sin_cos();
    let q = [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ];
    let mut covariance = [0.0f32; 21];
    // Diagonal of the 6x6 upper triangle: a motion-capture system's ~1 mm / 1 mrad.
    for i in [0, 6, 11, 15, 18, 20] {
        covariance[i] = 1e-6;
    }
    MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
        time_usec,
        q: q.map(|v| v as f32),
        x: p[0] as f32,
        y: p[1] as f32,
        z: p[2] as f32,
        covariance,
    })
}

fn publish(core: &Core, shared: &Mutex<ArDroneStats>) {
    crate::sitl::store(shared, core.snapshot());
}

async fn run(
    mut core: Core,
    at: UdpSocket,
    nav: UdpSocket,
    mut mocap: Option<Mocap>,
    physics_hz: f64,
    shared: Arc<Mutex<ArDroneStats>>,
    mut stop: oneshot::Receiver<()>,
) {
    let dt = 1.0 / physics_hz;
    let mut physics = tokio::time::interval(Duration::from_secs_f64(dt));
    physics.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let start = Instant::now();
    let mut sim_t = 0.0f64;
    let mut slipped = 0.0f64;
    let mut next_navdata = start;
    let mut next_mocap = start;
    let mocap_period = Duration::from_secs_f64(1.0 / MOCAP_HZ);
    let mut mocap_seq: u8 = 0;
    let mut navdata_client: Option<SocketAddr> = None;
    let mut buf_at = vec![0u8; 4096];
    let mut buf_nav = vec![0u8; 512];
    let mut buf_mocap = vec![0u8; 512];
    loop {
        tokio::select! {
            _ = physics.tick() => {
                let now = start.elapsed().as_secs_f64() - slipped;
                let mut n = 0;
                while sim_t + dt <= now + 1e-9 && n < MAX_CATCH_UP {
                    sim_t += dt;
                    core.drone.step(dt);
                    n += 1;
                }
                if n == MAX_CATCH_UP && now - sim_t > dt {
                    slipped += now - sim_t;
                }
                let wall = Instant::now();
                if let Some(client) = navdata_client {
                    if wall >= next_navdata {
                        let period = match core.frontend.navdata_mode() {
                            NavdataMode::Full => FULL_PERIOD,
                            NavdataMode::Demo | NavdataMode::Bootstrap => DEMO_PERIOD,
                        };
                        next_navdata += period;
                        if next_navdata < wall {
                            next_navdata = wall + period;
                        }
                        let packet = core.frontend.navdata(&mut core.drone);
                        core.send(&nav, &packet, client);
                    }
                }
                if let Some(Mocap { socket: sock, target: Some(target), .. }) = &mocap {
                    if wall >= next_mocap {
                        next_mocap += mocap_period;
                        if next_mocap < wall {
                            next_mocap = wall + mocap_period;
                        }
                        let header = MavHeader { system_id: MOCAP_SYSTEM_ID as _, component_id: MOCAP_COMPONENT_ID as _, sequence: mocap_seq as _ };
                        mocap_seq = mocap_seq.wrapping_add(1);
                        let bytes = encode(MavlinkVersion::V2, header, &mocap_message(&core.drone, (sim_t * 1e6) as u64));
                        core.send(sock, &bytes, *target);
                        core.mocap_sent += 1;
                    }
                }
                publish(&core, &shared);
            }
            r = at.recv_from(&mut buf_at) => match r {
                Ok((n, _from)) => {
                    core.frontend.handle_at(&buf_at[..n], &mut core.drone);
                    publish(&core, &shared);
                }
                Err(e) => tracing::debug!(%e, "AT receive error"),
            },
            r = nav.recv_from(&mut buf_nav) => match r {
                // Any datagram on the navdata port (4 bytes from the SDK,
                // 1 from node-ar-drone) names the client to stream to.
                Ok((n, from)) if n > 0 => {
                    if navdata_client != Some(from) {
                        tracing::info!(%from, "navdata client");
                        next_navdata = Instant::now();
                    }
                    navdata_client = Some(from);
                    core.frontend.navdata_requested(&core.drone);
                }
                Ok(_) => {}
                Err(e) => tracing::debug!(%e, "navdata receive error"),
            },
            r = recv_mocap(&mocap, &mut buf_mocap) => match (r, mocap.as_mut()) {
                // A served stream goes to whoever spoke last (the bridge's
                // HEARTBEAT); a sent one ignores what comes back.
                (Ok((_, from)), Some(m)) if m.serve => {
                    if m.target != Some(from) {
                        tracing::info!(%from, "pose stream client");
                        next_mocap = Instant::now();
                    }
                    m.target = Some(from);
                }
                (Ok(_), _) => {}
                (Err(e), _) => tracing::debug!(%e, "pose socket receive error"),
            },
            _ = &mut stop => break,
        }
    }
    tracing::info!(sim_t, "AR.Drone emulator down");
}
