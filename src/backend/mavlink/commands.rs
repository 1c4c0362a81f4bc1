//! COMMAND_LONG with ACK matching and retries, and what explains a refusal
//! (the autopilot's STATUSTEXTs and PX4's events around it).

use super::client::MavClient;
use super::shared::AckWaiters;
use crate::backend::BackendError;
use crate::codec::mavlink::command_long;
use ::mavlink::dialects::common::*;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// How long before a command the autopilot's messages may explain its refusal.
pub const REFUSAL_LOOKBACK: Duration = Duration::from_secs(3);

/// How long after a refusal the autopilot's explanation may still arrive.
pub const REFUSAL_TEXT_WAIT: Duration = Duration::from_millis(150);

/// ArduPilot's reasons for refusing to arm ("PreArm: Gyros inconsistent",
/// "Arm: Throttle too high"): checks that pass once the vehicle is ready.
pub fn is_prearm_text(text: &str) -> bool {
    text.starts_with("PreArm:") || text.starts_with("Arm:")
}

/// Removes a command's ACK waiter however the wait ends.
struct AckGuard<'a> {
    acks: &'a AckWaiters,
    id: u32,
}

impl Drop for AckGuard<'_> {
    fn drop(&mut self) {
        self.acks.lock().unwrap_or_else(|p| p.into_inner()).remove(&self.id);
    }
}

impl MavClient {
    /// The autopilot's STATUSTEXTs since `since`.
    pub fn texts_since(&self, since: Instant) -> Vec<String> {
        let texts = self.shared.texts.lock().unwrap_or_else(|p| p.into_inner());
        texts.iter().filter(|(at, _, _)| *at >= since).map(|(_, t, _)| t.clone()).collect()
    }

    /// What explains a command sent at `sent`: STATUSTEXTs since then, and
    /// PX4's error events since [`REFUSAL_LOOKBACK`] before it (PX4 reports
    /// a failing check when it changes, not with each refusal).
    pub fn texts_explaining(&self, sent: Instant) -> Vec<String> {
        let events_from = sent.checked_sub(REFUSAL_LOOKBACK).unwrap_or(sent);
        let texts = self.shared.texts.lock().unwrap_or_else(|p| p.into_inner());
        texts
            .iter()
            .filter(|(at, _, event)| *at >= if *event { events_from } else { sent })
            .map(|(_, t, _)| t.clone())
            .collect()
    }

    /// COMMAND_LONG with ACK: resent after `command_timeout` with
    /// `confirmation` incremented, `command_attempts` sends in all; after
    /// MAV_RESULT_IN_PROGRESS it waits `in_progress_timeout` without resending.
    pub async fn command(&self, command: MavCmd, params: [f32; 7]) -> Result<(), BackendError> {
        let id = command as u32;
        let name = format!("{command:?}");
        let (tx, mut rx) = mpsc::unbounded_channel();
        self.shared.acks.lock().unwrap_or_else(|p| p.into_inner()).insert(id, tx);
        let _guard = AckGuard {
            acks: &self.shared.acks,
            id,
        };
        let started = crate::clock::now();
        for attempt in 0..self.cfg.command_attempts {
            let target = (self.target_system(), self.cfg.component_id);
            let msg = command_long(command, params, target, attempt.min(255) as u8);
            self.send(&msg)?;
            let mut deadline = tokio::time::Instant::now() + self.cfg.command_timeout;
            let mut in_progress = false;
            loop {
                match tokio::time::timeout_at(deadline, rx.recv()).await {
                    Ok(Some(ack)) => match ack.result {
                        MavResult::MAV_RESULT_ACCEPTED => return Ok(()),
                        MavResult::MAV_RESULT_IN_PROGRESS => {
                            in_progress = true;
                            deadline = tokio::time::Instant::now() + self.cfg.in_progress_timeout;
                        }
                        r => {
                            // The autopilot says why in a STATUSTEXT sent with
                            // (or just after) the ACK.
                            tokio::time::sleep(REFUSAL_TEXT_WAIT).await;
                            // PX4 reports its failing checks as they change,
                            // often just before the command it refuses.
                            let texts = self.texts_explaining(started);
                            let code = format!("{r:?}");
                            let mut result = format!(
                                "{}: {}",
                                code.trim_start_matches("MAV_RESULT_"),
                                crate::codec::words::command_result(&code)
                            );
                            if !texts.is_empty() {
                                result.push_str(&format!("; the autopilot said \"{}\"", texts.join("\"; \"")));
                            }
                            let not_ready = r == MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                                || (r == MavResult::MAV_RESULT_FAILED && texts.iter().any(|t| is_prearm_text(t)));
                            return Err(BackendError::Refused {
                                command: name,
                                result,
                                not_ready,
                            });
                        }
                    },
                    Ok(None) => return Err(BackendError::Closed),
                    Err(_) if in_progress => {
                        return Err(BackendError::Timeout {
                            after: self.cfg.in_progress_timeout,
                            what: format!("{name} to finish after IN_PROGRESS"),
                        })
                    }
                    Err(_) => break,
                }
            }
            tracing::debug!(command = %name, attempt, "no ACK; resending");
        }
        Err(BackendError::NoAnswer {
            command: name,
            attempts: self.cfg.command_attempts,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::mavlink::ClientConfig;
    use crate::codec::mavlink::encode;
    use crate::codec::mavlink::FrameDecoder;
    use ::mavlink::{MavHeader, MavlinkVersion};
    use std::sync::Arc;

    /// A fake autopilot on a plain socket: answers COMMAND_LONGs as told.
    fn fake_autopilot() -> std::net::UdpSocket {
        let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        s
    }

    fn next_command(s: &std::net::UdpSocket) -> (COMMAND_LONG_DATA, std::net::SocketAddr) {
        let mut buf = [0u8; 512];
        loop {
            let (n, from) = s.recv_from(&mut buf).expect("a datagram from the client");
            let mut d = FrameDecoder::new();
            d.push(&buf[..n]);
            while let Some(f) = d.next_frame() {
                if let MavMessage::COMMAND_LONG(c) = f.message {
                    return (c, from);
                }
            }
        }
    }

    fn ack(s: &std::net::UdpSocket, to: std::net::SocketAddr, command: MavCmd, result: MavResult) {
        let msg = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            target_system: 1,
            target_component: 191,
            ..Default::default()
        });
        let raw = encode(
            MavlinkVersion::V2,
            MavHeader {
                sequence: 0,
                system_id: 1,
                component_id: 1,
            },
            &msg,
        );
        s.send_to(&raw, to).unwrap();
    }

    /// A client of system 1 sending to the fake autopilot `ap`.
    async fn client_of(ap: &std::net::UdpSocket, command_timeout: Duration, command_attempts: u32) -> Arc<MavClient> {
        let cfg = ClientConfig {
            url: crate::link::LinkUrl::UdpOut(ap.local_addr().unwrap()),
            system_id: Some(1),
            component_id: 1,
            own_component_id: 191,
            heartbeat_period: Duration::from_secs(10),
            command_timeout,
            command_attempts,
            in_progress_timeout: Duration::from_secs(2),
        };
        Arc::new(MavClient::connect(cfg, Arc::new(|_| {})).await.unwrap())
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn commands_resend_with_confirmation_wait_out_in_progress_and_report_refusal() {
        let ap = fake_autopilot();
        let client = client_of(&ap, Duration::from_millis(200), 4).await;
        let cmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        // 1: no answer to the first two sends, ACCEPTED to the third.
        let c = client.clone();
        let t = tokio::spawn(async move { c.command(cmd, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await });
        let ap = tokio::task::spawn_blocking(move || {
            let mut seen = Vec::new();
            let mut from = None;
            for _ in 0..3 {
                let (c, f) = next_command(&ap);
                seen.push(c.confirmation);
                from = Some(f);
            }
            ack(&ap, from.unwrap(), cmd, MavResult::MAV_RESULT_ACCEPTED);
            (ap, seen)
        })
        .await
        .unwrap();
        let (ap, seen) = ap;
        t.await.unwrap().expect("accepted on the third send");
        assert_eq!(seen, vec![0, 1, 2]);
        // 2: IN_PROGRESS then ACCEPTED after 0.6 s: no resend meanwhile.
        let c = client.clone();
        let t0 = Instant::now();
        let t = tokio::spawn(async move { c.command(cmd, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await });
        let ap = tokio::task::spawn_blocking(move || {
            let (c, from) = next_command(&ap);
            assert_eq!(c.confirmation, 0);
            ack(&ap, from, cmd, MavResult::MAV_RESULT_IN_PROGRESS);
            ap.set_read_timeout(Some(Duration::from_millis(600))).unwrap();
            let mut buf = [0u8; 512];
            assert!(ap.recv_from(&mut buf).is_err(), "resent during IN_PROGRESS");
            ack(&ap, from, cmd, MavResult::MAV_RESULT_ACCEPTED);
            ap.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
            ap
        })
        .await
        .unwrap();
        t.await.unwrap().expect("accepted after IN_PROGRESS");
        assert!(t0.elapsed() >= Duration::from_millis(600));
        // 3: DENIED is an error naming the command and the result.
        let c = client.clone();
        let t = tokio::spawn(async move { c.command(cmd, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await });
        let ap = tokio::task::spawn_blocking(move || {
            let (_, from) = next_command(&ap);
            ack(&ap, from, cmd, MavResult::MAV_RESULT_DENIED);
            ap
        })
        .await
        .unwrap();
        let e = t.await.unwrap().unwrap_err().to_string();
        assert!(e.contains("ARM_DISARM") && e.contains("DENIED"), "{e}");
        // 4: silence: NoAnswer after all the attempts.
        let e = client.command(cmd, [0.0; 7]).await.unwrap_err();
        assert!(matches!(e, BackendError::NoAnswer { attempts: 4, .. }), "{e}");
        drop(ap);
    }

    fn send_frame(s: &std::net::UdpSocket, to: std::net::SocketAddr, msg: &MavMessage) {
        let header = MavHeader {
            sequence: 0,
            system_id: 1,
            component_id: 1,
        };
        s.send_to(&encode(MavlinkVersion::V2, header, msg), to).unwrap();
    }

    fn statustext(text: &str) -> MavMessage {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_CRITICAL,
            text: text.into(),
            ..Default::default()
        })
    }

    fn event(id: u32, log_levels: u8) -> MavMessage {
        MavMessage::EVENT(EVENT_DATA {
            id,
            log_levels,
            ..Default::default()
        })
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_refusal_says_whether_the_vehicle_is_only_not_ready_yet_and_why() {
        let ap = fake_autopilot();
        let client = client_of(&ap, Duration::from_millis(300), 2).await;
        let cmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        let arm = |c: Arc<MavClient>| tokio::spawn(async move { c.command(cmd, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await });
        // PX4 right after boot: TEMPORARILY_REJECTED with its STATUSTEXT.
        let t = arm(client.clone());
        let (ap, from) = tokio::task::spawn_blocking(move || {
            let (_, from) = next_command(&ap);
            let text = "Arming denied: Resolve system health failures first";
            send_frame(&ap, from, &statustext(text));
            ack(&ap, from, cmd, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
            (ap, from)
        })
        .await
        .unwrap();
        match t.await.unwrap() {
            Err(BackendError::Refused { not_ready, result, .. }) => {
                assert!(not_ready, "{result}");
                assert!(result.contains("Resolve system health failures"), "{result}");
            }
            other => panic!("{other:?}"),
        }
        // PX4's failing check, reported as an error-level event a second
        // before the command, explains the next refusal; a notice does not.
        send_frame(&ap, from, &event(0x01fd_f2ed, 3));
        send_frame(&ap, from, &event(0x0105_c2d9, 6));
        tokio::time::sleep(Duration::from_millis(300)).await;
        let t = arm(client.clone());
        let ap = tokio::task::spawn_blocking(move || {
            let (_, from) = next_command(&ap);
            ack(&ap, from, cmd, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
            ap
        })
        .await
        .unwrap();
        let e = t.await.unwrap().unwrap_err().to_string();
        assert!(e.contains("Heading estimate not stable"), "{e}");
        assert!(!e.contains("No valid mission"), "{e}");
        // ArduPilot: FAILED with a "PreArm:" text is not ready yet; DENIED is final.
        for (result, text, want) in [
            (MavResult::MAV_RESULT_FAILED, "PreArm: Gyros inconsistent", true),
            (MavResult::MAV_RESULT_DENIED, "", false),
        ] {
            let t = arm(client.clone());
            let ap2 = ap.try_clone().unwrap();
            tokio::task::spawn_blocking(move || {
                let (_, from) = next_command(&ap2);
                if !text.is_empty() {
                    send_frame(&ap2, from, &statustext(text));
                }
                ack(&ap2, from, cmd, result);
            })
            .await
            .unwrap();
            match t.await.unwrap() {
                Err(BackendError::Refused { not_ready, result: r, .. }) => assert_eq!(not_ready, want, "{r}"),
                other => panic!("{other:?}"),
            }
        }
    }
}
