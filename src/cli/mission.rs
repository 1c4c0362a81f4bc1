//! `quadapt mission list|start|abort|status|watch --connect URL [NAME]`:
//! the ground-station side for scripts, over MAVLink to a running bridge's
//! `[[gcs]]` endpoint (the commands of `ground`).

use crate::codec::mavlink::{encode, Frame};
use crate::ground::{CMD_ABORT, CMD_START, CMD_STATUS};
use crate::link::{FrameHandler, Handled, Link, LinkUrl};
use ::mavlink::dialects::common::*;
use ::mavlink::{MavHeader, MavlinkVersion};
use anyhow::{bail, Context};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MissionAction {
    List,
    Start,
    Abort,
    Status,
    Watch,
}

#[derive(Debug, clap::Args)]
pub struct MissionArgs {
    pub action: MissionAction,
    /// Mission name or index (start; watch after starting it).
    pub name: Option<String>,
    /// The bridge's ground-station endpoint, e.g. udpout:127.0.0.1:14550.
    #[arg(long)]
    pub connect: String,
    /// Our system id (must be in the bridge's ground.allowed_system_ids).
    #[arg(long, default_value_t = 255)]
    pub system_id: u8,
    /// MAVLink 2 signing key (the bridge's `ground.signing_key_file`): sign what we send.
    #[arg(long)]
    pub key_file: Option<std::path::PathBuf>,
    /// Give up after this long without the bridge's answer, s.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
}

struct Client {
    link: Link,
    rx: mpsc::UnboundedReceiver<Frame>,
    sys: u8,
    seq: u8,
    bridge: (u8, u8),
    signer: Option<crate::ground::signing::Signer>,
}

impl Client {
    fn send(&mut self, msg: &MavMessage) -> anyhow::Result<()> {
        let h = MavHeader {
            system_id: self.sys as _,
            component_id: 190,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut bytes = encode(MavlinkVersion::V2, h, msg);
        if let Some(s) = &mut self.signer {
            let us = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_micros() as u64)
                .unwrap_or(0);
            s.sign(&mut bytes, us);
        }
        self.link.tx().send(&bytes)?;
        Ok(())
    }

    fn heartbeat(&mut self) -> anyhow::Result<()> {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }))
    }

    /// Wait for the bridge's HEARTBEAT (component 191, onboard controller).
    async fn find_bridge(&mut self, timeout: Duration) -> anyhow::Result<()> {
        let deadline = Instant::now() + timeout;
        let mut beat = tokio::time::interval(Duration::from_millis(500));
        loop {
            tokio::select! {
                _ = beat.tick() => {
                    if Instant::now() > deadline {
                        bail!("no bridge HEARTBEAT (component 191) within {:.0} s", timeout.as_secs_f64());
                    }
                    self.heartbeat()?;
                }
                f = self.rx.recv() => {
                    let Some(f) = f else { bail!("link closed") };
                    if let MavMessage::HEARTBEAT(h) = &f.message {
                        if h.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER && f.header.component_id == 191 {
                            self.bridge = (f.header.system_id as u8, 191);
                            return Ok(());
                        }
                    }
                }
            }
        }
    }

    /// COMMAND_LONG to the bridge, resent every 0.5 s until an ACK; prints
    /// the STATUSTEXT lines that come meanwhile and for `linger` after.
    async fn command(&mut self, cmd: MavCmd, param1: f32, linger: Duration) -> anyhow::Result<(MavResult, Vec<String>)> {
        let mut texts = Vec::new();
        let mut result = None;
        let mut resend = tokio::time::interval(Duration::from_millis(500));
        let mut attempts = 0u8;
        let mut until: Option<Instant> = None;
        loop {
            tokio::select! {
                _ = resend.tick() => {
                    if let Some(u) = until {
                        if Instant::now() >= u {
                            break;
                        }
                        continue;
                    }
                    if attempts >= 6 {
                        bail!("{cmd:?}: no COMMAND_ACK from the bridge after {attempts} attempts");
                    }
                    self.heartbeat()?;
                    self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                        param1,
                        command: cmd,
                        target_system: self.bridge.0,
                        target_component: self.bridge.1,
                        confirmation: attempts,
                        ..Default::default()
                    }))?;
                    attempts += 1;
                }
                f = self.rx.recv() => {
                    let Some(f) = f else { bail!("link closed") };
                    if (f.header.system_id as u8, f.header.component_id) != self.bridge {
                        continue;
                    }
                    match &f.message {
                        MavMessage::STATUSTEXT(t) => {
                            let s = t.text.to_str().unwrap_or("").trim_end_matches('\0').to_string();
                            eprintln!("bridge: {s}");
                            texts.push(s);
                        }
                        MavMessage::COMMAND_ACK(a) if a.command == cmd && result.is_none() => {
                            result = Some(a.result);
                            until = Some(Instant::now() + linger);
                        }
                        _ => {}
                    }
                }
            }
        }
        Ok((result.expect("an ACK ended the wait"), texts))
    }

    /// Print err and xi_hat as they come; return at the mission's result.
    async fn watch(&mut self) -> anyhow::Result<bool> {
        let mut xi = [f32::NAN; 8];
        let mut beat = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                _ = beat.tick() => self.heartbeat()?,
                f = self.rx.recv() => {
                    let Some(f) = f else { bail!("link closed") };
                    if (f.header.system_id as u8, f.header.component_id) != self.bridge {
                        continue;
                    }
                    match &f.message {
                        MavMessage::NAMED_VALUE_FLOAT(v) => {
                            let name = v.name.to_str().unwrap_or("").trim_end_matches('\0');
                            if let Some(i) = name.strip_prefix("xi").and_then(|i| i.parse::<usize>().ok()).filter(|i| (1..=8).contains(i)) {
                                xi[i - 1] = v.value;
                                if i == 8 {
                                    println!("xi_hat {}", xi.iter().map(|x| format!("{x:.4}")).collect::<Vec<_>>().join(" "));
                                }
                            } else if name == "err" {
                                println!("err {:.4}", v.value);
                            }
                        }
                        MavMessage::STATUSTEXT(t) => {
                            let s = t.text.to_str().unwrap_or("").trim_end_matches('\0').to_string();
                            println!("bridge: {s}");
                            if s.starts_with("result ") {
                                return Ok(s.contains(" completed"));
                            }
                        }
                        _ => {}
                    }
                }
            }
        }
    }
}

/// Index of `name` in the bridge's list (`mission i: NAME (...)` lines), or `name` itself if a number.
fn find_index(texts: &[String], name: &str) -> Option<usize> {
    if let Ok(i) = name.parse::<usize>() {
        return Some(i);
    }
    texts.iter().find_map(|t| {
        let rest = t.strip_prefix("mission ")?;
        let (i, r) = rest.split_once(": ")?;
        let n = r.split(" (").next()?;
        (n == name).then(|| i.parse().ok()).flatten()
    })
}

pub fn run(a: MissionArgs) -> anyhow::Result<()> {
    let url = LinkUrl::parse(&a.connect)?;
    if !(a.timeout.is_finite() && a.timeout > 0.0 && a.timeout <= 3600.0) {
        bail!("--timeout {}: must be in (0, 3600] s", a.timeout);
    }
    let timeout = Duration::from_secs_f64(a.timeout);
    let signer = match &a.key_file {
        Some(p) => Some(crate::ground::signing::Signer::new(crate::ground::signing::read_key(p)?, 2)),
        None => None,
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    rt.block_on(async move {
        let (tx, rx) = mpsc::unbounded_channel();
        let handler: FrameHandler = Box::new(move |f, _| {
            let _ = tx.send(f);
            Handled {
                urgent: false,
                from_peer: true,
            }
        });
        let link = Link::open(&url, handler).await?;
        let mut c = Client {
            link,
            rx,
            sys: a.system_id,
            seq: 0,
            bridge: (0, 0),
            signer,
        };
        c.find_bridge(timeout).await?;
        let linger = Duration::from_millis(600);
        match a.action {
            MissionAction::List => {
                let (r, texts) = c.command(CMD_STATUS, 1.0, linger).await?;
                for t in texts.iter().filter(|t| t.starts_with("mission ")) {
                    println!("{t}");
                }
                ensure_ok(r)
            }
            MissionAction::Status => {
                let (r, texts) = c.command(CMD_STATUS, 0.0, linger).await?;
                for t in texts.iter().filter(|t| t.starts_with("status")) {
                    println!("{t}");
                }
                ensure_ok(r)
            }
            MissionAction::Abort => {
                let (r, _) = c.command(CMD_ABORT, 0.0, Duration::ZERO).await?;
                ensure_ok(r)
            }
            MissionAction::Start | MissionAction::Watch => {
                if let Some(name) = &a.name {
                    let (_, texts) = c.command(CMD_STATUS, 1.0, linger).await?;
                    let Some(i) = find_index(&texts, name) else {
                        bail!("no mission {name:?} on the bridge (quadapt mission list)");
                    };
                    let (r, _) = c.command(CMD_START, i as f32, Duration::ZERO).await?;
                    if r != MavResult::MAV_RESULT_IN_PROGRESS && r != MavResult::MAV_RESULT_ACCEPTED {
                        bail!("start refused: {r:?}");
                    }
                    println!("started {name}");
                } else if a.action == MissionAction::Start {
                    bail!("give the mission's NAME or index");
                }
                if a.action == MissionAction::Watch {
                    if c.watch().await? {
                        Ok(())
                    } else {
                        bail!("the mission did not complete")
                    }
                } else {
                    Ok(())
                }
            }
        }
    })
}

fn ensure_ok(r: MavResult) -> anyhow::Result<()> {
    if r == MavResult::MAV_RESULT_ACCEPTED {
        Ok(())
    } else {
        bail!("the bridge answered {r:?}")
    }
}
