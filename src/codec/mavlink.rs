//! MAVLink framing, apart from any transport: bytes in, checked messages out;
//! messages in, frames out. Pure (no I/O, no clock).
//!
//! Our own scanner (rather than the crate's reader) so that every rejected
//! byte is counted by cause: garbage between frames, bad CRC, unknown
//! message id, undecodable payload. Payload encoding and decoding are the
//! generated code of the `mavlink` crate (common dialect).

use ::mavlink::dialects::common::MavMessage;
use ::mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const V1_HEADER: usize = 6; // stx len seq sys comp msgid
const V2_HEADER: usize = 10; // stx len incompat compat seq sys comp msgid(3)
const CHECKSUM: usize = 2;
const SIGNATURE: usize = 13;
const IFLAG_SIGNED: u8 = 0x01;
/// Largest frame: v2 header + 255 payload + CRC + signature.
pub const MAX_FRAME: usize = V2_HEADER + 255 + CHECKSUM + SIGNATURE;

/// Counters of what the decoder accepted and refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct DecodeStats {
    pub frames: u64,
    pub garbage_bytes: u64,
    pub bad_crc: u64,
    pub unknown_message: u64,
    pub bad_payload: u64,
    /// Frames of unknown ids kept whole for a router ([`FrameDecoder::keep_unknown`]).
    pub unknown_kept: u64,
    /// Unknown commands or unknown-id frames not kept because nobody took
    /// the ones before ([`MAX_PENDING`] wait at most).
    pub pending_dropped: u64,
}

/// Unknown commands, and frames of unknown ids, a decoder holds until they
/// are taken; beyond, further ones are counted and dropped, so that memory
/// stays flat whatever a sender sends and whether or not anyone takes them.
pub const MAX_PENDING: usize = 64;

impl DecodeStats {
    /// Frames or bytes refused for any reason.
    pub fn rejected(&self) -> u64 {
        self.garbage_bytes + self.bad_crc + self.unknown_message + self.bad_payload
    }
}

/// One checked frame: header, decoded message, version and the raw bytes
/// (for telemetry logs).
#[derive(Debug, Clone)]
pub struct Frame {
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub message: MavMessage,
    pub raw: Vec<u8>,
}

/// A frame whose message id the dialect does not know (ArduPilot's
/// EKF_STATUS_REPORT, any other dialect's message), kept whole so that a
/// router can forward it by its header, as mavlink-router does. Its CRC
/// cannot be checked (the CRC extra comes with the message's definition).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawFrame {
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub msg_id: u32,
    pub raw: Vec<u8>,
}

/// A COMMAND_LONG or COMMAND_INT whose command id the dialect does not know.
/// The typed decoder cannot represent it, yet an autopilot must still answer
/// it (COMMAND_ACK UNSUPPORTED), so the decoder keeps its addressing here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownCommand {
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub command: u16,
    pub target_system: u8,
    pub target_component: u8,
}

const COMMAND_INT_ID: u32 = 75;
const COMMAND_LONG_ID: u32 = 76;
const COMMAND_ACK_ID: u32 = 77;

/// Incremental decoder for a byte stream (TCP, serial) or for datagrams
/// (call [`FrameDecoder::push`] with each datagram; a frame never spans
/// datagrams in MAVLink over UDP, so call [`FrameDecoder::clear`] between
/// datagrams if the peer is untrusted).
#[derive(Debug, Default)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    start: usize,
    stats: DecodeStats,
    unknown_commands: Vec<UnknownCommand>,
    keep_unknown: bool,
    unknown_frames: Vec<RawFrame>,
}

impl FrameDecoder {
    pub fn new() -> FrameDecoder {
        FrameDecoder::default()
    }

    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Move the commands with unknown ids seen so far into `out`.
    pub fn take_unknown_commands(&mut self, out: &mut Vec<UnknownCommand>) {
        out.append(&mut self.unknown_commands);
    }

    /// Keep frames of unknown message ids (see [`FrameDecoder::take_unknown_frames`])
    /// instead of skipping them. Without a CRC to check, such a frame is taken
    /// only when it ends where the bytes read so far end or where the next
    /// frame starts, so that a false start byte in a stream does not swallow
    /// the frames after it.
    pub fn keep_unknown(&mut self, keep: bool) {
        self.keep_unknown = keep;
    }

    /// Move the frames of unknown ids kept so far into `out` (in arrival order;
    /// each came after the checked frames returned before it was taken).
    pub fn take_unknown_frames(&mut self, out: &mut Vec<RawFrame>) {
        out.append(&mut self.unknown_frames);
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        } else if self.start > 4096 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Drop a partial frame left over (end of a datagram); its bytes count as garbage.
    pub fn clear(&mut self) {
        self.stats.garbage_bytes += (self.buf.len() - self.start) as u64;
        self.buf.clear();
        self.start = 0;
    }

    /// The next checked frame, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Frame> {
        loop {
            let pending = &self.buf[self.start..];
            let Some(stx_at) = pending.iter().position(|b| *b == STX_V1 || *b == STX_V2) else {
                self.stats.garbage_bytes += pending.len() as u64;
                self.start = self.buf.len();
                return None;
            };
            self.stats.garbage_bytes += stx_at as u64;
            self.start += stx_at;
            let pending = &self.buf[self.start..];
            let v2 = pending[0] == STX_V2;
            let header = if v2 { V2_HEADER } else { V1_HEADER };
            if pending.len() < header {
                return None;
            }
            let len = pending[1] as usize;
            let signed = v2 && pending[2] & IFLAG_SIGNED != 0;
            let total = header + len + CHECKSUM + if signed { SIGNATURE } else { 0 };
            if pending.len() < total {
                return None;
            }
            let msg_id = if v2 {
                u32::from_le_bytes([pending[7], pending[8], pending[9], 0])
            } else {
                pending[5] as u32
            };
            let crc_at = header + len;
            let crc = u16::from_le_bytes([pending[crc_at], pending[crc_at + 1]]);
            let known = MavMessage::default_message_from_id(msg_id).is_some();
            let extra = MavMessage::extra_crc(msg_id);
            let version = if v2 { MavlinkVersion::V2 } else { MavlinkVersion::V1 };
            let hdr = if v2 {
                MavHeader {
                    sequence: pending[4],
                    system_id: pending[5] as _,
                    component_id: pending[6],
                }
            } else {
                MavHeader {
                    sequence: pending[2],
                    system_id: pending[3] as _,
                    component_id: pending[4],
                }
            };
            if !known {
                let framed = pending.len() == total || matches!(pending[total], STX_V1 | STX_V2);
                if self.keep_unknown && framed {
                    if self.unknown_frames.len() < MAX_PENDING {
                        self.stats.unknown_kept += 1;
                        self.unknown_frames.push(RawFrame {
                            header: hdr,
                            version,
                            msg_id,
                            raw: pending[..total].to_vec(),
                        });
                    } else {
                        self.stats.pending_dropped += 1;
                    }
                    self.start += total;
                    continue;
                }
                // Without its CRC extra we cannot tell a frame of an unknown
                // message from a false start byte: count it, resynchronise.
                self.stats.unknown_message += 1;
                self.start += 1;
                continue;
            }
            if ::mavlink::calculate_crc(&pending[1..crc_at], extra) != crc {
                self.stats.bad_crc += 1;
                // Resynchronise on the next start byte after this one.
                self.start += 1;
                continue;
            }
            let payload = &pending[header..crc_at];
            let raw = pending[..total].to_vec();
            self.start += total;
            match MavMessage::parse(version, msg_id, payload) {
                Ok(message) => {
                    self.stats.frames += 1;
                    return Some(Frame {
                        header: hdr,
                        version,
                        message,
                        raw,
                    });
                }
                Err(_) => {
                    // A known id with a value outside the dialect (a command
                    // id, an enum value of another dialect): its CRC checked,
                    // kept whole for a router when asked, as an unknown id is.
                    if self.keep_unknown {
                        if self.unknown_frames.len() < MAX_PENDING {
                            self.stats.unknown_kept += 1;
                            self.unknown_frames.push(RawFrame {
                                header: hdr,
                                version,
                                msg_id,
                                raw: raw.clone(),
                            });
                        } else {
                            self.stats.pending_dropped += 1;
                        }
                    } else {
                        self.stats.bad_payload += 1;
                    }
                    if let Some(cmd) = unknown_command(msg_id, hdr, version, payload) {
                        if self.unknown_commands.len() < MAX_PENDING {
                            self.unknown_commands.push(cmd);
                        } else {
                            self.stats.pending_dropped += 1;
                        }
                    }
                    continue;
                }
            }
        }
    }
}

/// The payload of a whole frame (v1 or v2, without CRC and signature), by
/// its header alone; `None` when the bytes are not one frame.
pub fn raw_payload(raw: &[u8]) -> Option<&[u8]> {
    let header = match *raw.first()? {
        STX_V2 => V2_HEADER,
        STX_V1 => V1_HEADER,
        _ => return None,
    };
    let len = *raw.get(1)? as usize;
    raw.get(header..header + len)
}

/// The command id of a COMMAND_LONG or COMMAND_INT frame read from its
/// payload (any command id, in the dialect or not).
pub fn raw_command_id(msg_id: u32, raw: &[u8]) -> Option<u16> {
    if msg_id != COMMAND_LONG_ID && msg_id != COMMAND_INT_ID {
        return None;
    }
    let payload = raw_payload(raw)?;
    let at = |i: usize| payload.get(i).copied().unwrap_or(0);
    Some(u16::from_le_bytes([at(28), at(29)]))
}

/// The addressing of a COMMAND_LONG / COMMAND_INT that failed to decode
/// because its command id is outside the dialect. Wire layout (fields sorted
/// by size): COMMAND_LONG = 7 x f32, command u16 @28, target_system @30,
/// target_component @31; COMMAND_INT = 4 x f32, 2 x i32, f32, command u16 @28,
/// targets @30, @31. MAVLink 2 trims trailing zero bytes, so read as zero-padded.
fn unknown_command(msg_id: u32, header: MavHeader, version: MavlinkVersion, payload: &[u8]) -> Option<UnknownCommand> {
    if msg_id != COMMAND_LONG_ID && msg_id != COMMAND_INT_ID {
        return None;
    }
    let at = |i: usize| payload.get(i).copied().unwrap_or(0);
    let command = u16::from_le_bytes([at(28), at(29)]);
    let known = <::mavlink::dialects::common::MavCmd as ::num_traits::FromPrimitive>::from_u16(command).is_some();
    (!known).then_some(UnknownCommand {
        header,
        version,
        command,
        target_system: at(30),
        target_component: at(31),
    })
}

/// COMMAND_ACK for a command id the dialect has no name for (the typed
/// message cannot carry it): `result` is a MAV_RESULT value.
pub fn encode_unknown_command_ack(header: MavHeader, to: &UnknownCommand, result: u8, out: &mut Vec<u8>) {
    // Base fields: command u16, result u8; extensions: progress u8,
    // result_param2 i32, target_system u8, target_component u8.
    let mut payload = vec![0u8; 10];
    payload[..2].copy_from_slice(&to.command.to_le_bytes());
    payload[2] = result;
    payload[8] = to.header.system_id as u8;
    payload[9] = to.header.component_id;
    encode_raw_into(to.version, header, COMMAND_ACK_ID, &payload, out);
}

/// Frame `payload` of message `msg_id` by hand (MAVLink 1 carries only the base fields).
fn encode_raw_into(version: MavlinkVersion, header: MavHeader, msg_id: u32, payload: &[u8], out: &mut Vec<u8>) {
    out.clear();
    let extra = MavMessage::extra_crc(msg_id);
    match version {
        MavlinkVersion::V2 => {
            let mut len = payload.len();
            while len > 1 && payload[len - 1] == 0 {
                len -= 1;
            }
            let id = msg_id.to_le_bytes();
            out.extend_from_slice(&[
                STX_V2,
                len as u8,
                0,
                0,
                header.sequence,
                header.system_id as u8,
                header.component_id,
                id[0],
                id[1],
                id[2],
            ]);
            out.extend_from_slice(&payload[..len]);
        }
        MavlinkVersion::V1 => {
            let len = payload.len().min(3);
            out.extend_from_slice(&[
                STX_V1,
                len as u8,
                header.sequence,
                header.system_id as u8,
                header.component_id,
                msg_id as u8,
            ]);
            out.extend_from_slice(&payload[..len]);
        }
    }
    let crc = ::mavlink::calculate_crc(&out[1..], extra);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// Decode every frame of one datagram (partial frames at its end are garbage).
pub fn decode_datagram(decoder: &mut FrameDecoder, datagram: &[u8], out: &mut Vec<Frame>) {
    decoder.push(datagram);
    while let Some(f) = decoder.next_frame() {
        out.push(f);
    }
    decoder.clear();
}

/// Serialise `message` as one frame into `out` (replacing its contents).
pub fn encode_into(version: MavlinkVersion, header: MavHeader, message: &MavMessage, out: &mut Vec<u8>) {
    out.clear();
    match version {
        MavlinkVersion::V2 => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(header, message);
            out.extend_from_slice(raw.raw_bytes());
        }
        MavlinkVersion::V1 => {
            let mut raw = MAVLinkV1MessageRaw::new();
            raw.serialize_message(header, message);
            out.extend_from_slice(raw.raw_bytes());
        }
    }
}

/// COMMAND_LONG of `command` with its seven parameters, for `target`
/// (system, component); `confirmation` counts the resends (0 first).
pub fn command_long(command: ::mavlink::dialects::common::MavCmd, params: [f32; 7], target: (u8, u8), confirmation: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(::mavlink::dialects::common::COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command,
        target_system: target.0,
        target_component: target.1,
        confirmation,
    })
}

/// Our HEARTBEAT: an onboard controller (the companion computer), with no
/// autopilot of its own, active.
pub fn companion_heartbeat() -> MavMessage {
    use ::mavlink::dialects::common::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Serialise `message` as one frame.
pub fn encode(version: MavlinkVersion, header: MavHeader, message: &MavMessage) -> Vec<u8> {
    let mut out = Vec::with_capacity(64);
    encode_into(version, header, message, &mut out);
    out
}

/// The name in a PARAM_* message's 16-byte id (NUL-padded, maybe unterminated).
pub fn param_name(id: &[u8]) -> String {
    let end = id.iter().position(|b| *b == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::mavlink::dialects::common::*;

    #[test]
    fn param_names_stop_at_the_first_nul_or_fill_the_id() {
        let mut id = [0u8; 16];
        id[..13].copy_from_slice(b"COM_OF_LOSS_T");
        assert_eq!(param_name(&id), "COM_OF_LOSS_T");
        // A 16-character name has no terminator.
        assert_eq!(param_name(b"SYSID_MYGCS_ABCD"), "SYSID_MYGCS_ABCD");
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 6 << 16,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn header() -> MavHeader {
        MavHeader {
            sequence: 7,
            system_id: 1,
            component_id: 1,
        }
    }

    fn setpoint() -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            vx: 1.5,
            yaw_rate: -0.25,
            type_mask: PositionTargetTypemask::from_bits_truncate(0x05C7),
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        })
    }

    #[test]
    fn round_trip_v1_and_v2_at_every_chunk_size() {
        let mut stream = Vec::new();
        for v in [MavlinkVersion::V2, MavlinkVersion::V1] {
            stream.extend(encode(v, header(), &heartbeat()));
            stream.extend(encode(v, header(), &setpoint()));
        }
        for chunk in 1..=stream.len() {
            let mut d = FrameDecoder::new();
            let mut got = Vec::new();
            for c in stream.chunks(chunk) {
                d.push(c);
                while let Some(f) = d.next_frame() {
                    got.push(f);
                }
            }
            assert_eq!(got.len(), 4, "chunk {chunk}");
            assert_eq!(got[0].message, heartbeat());
            assert_eq!(got[1].message, setpoint());
            assert_eq!(got[2].version, MavlinkVersion::V1);
            assert_eq!(got[0].header, header());
            assert_eq!(d.stats().rejected(), 0);
            assert_eq!(got[1].raw, encode(MavlinkVersion::V2, header(), &setpoint()));
        }
    }

    #[test]
    fn garbage_bad_crc_and_unknown_ids_are_counted_and_skipped() {
        let mut stream = vec![0x00, 0x13, 0x37];
        let mut bad = encode(MavlinkVersion::V2, header(), &heartbeat());
        let n = bad.len();
        bad[n - 1] ^= 0xFF;
        stream.extend(&bad);
        // A well-formed v2 frame with an id no dialect here knows.
        stream.extend([STX_V2, 1, 0, 0, 0, 1, 1, 0xAA, 0xBB, 0x00, 0x42, 0x00, 0x00]);
        stream.extend(encode(MavlinkVersion::V2, header(), &setpoint()));
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        decode_datagram(&mut d, &stream, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].message, setpoint());
        let s = d.stats();
        assert_eq!(s.bad_crc, 1);
        assert_eq!(s.unknown_message, 1);
        assert!(s.garbage_bytes >= 3);
    }

    #[test]
    fn unknown_ids_are_kept_whole_for_a_router_when_asked() {
        // EKF_STATUS_REPORT (193, ardupilotmega): 22 payload bytes; the CRC
        // is whatever it is, the decoder cannot check it.
        let mut ekf = vec![STX_V2, 22, 0, 0, 9, 1, 1, 193, 0, 0];
        ekf.extend((0..22u8).map(|i| i.wrapping_mul(7)));
        ekf.extend([0x12, 0x34]);
        let mut stream = encode(MavlinkVersion::V2, header(), &heartbeat());
        stream.extend(&ekf);
        stream.extend(encode(MavlinkVersion::V2, header(), &setpoint()));
        for chunk in [1, 5, stream.len()] {
            let mut d = FrameDecoder::new();
            d.keep_unknown(true);
            let mut known = Vec::new();
            let mut raw = Vec::new();
            for c in stream.chunks(chunk) {
                d.push(c);
                while let Some(f) = d.next_frame() {
                    known.push(f.message);
                }
                d.take_unknown_frames(&mut raw);
            }
            assert_eq!(known, vec![heartbeat(), setpoint()], "chunk {chunk}");
            assert_eq!(raw.len(), 1, "chunk {chunk}");
            assert_eq!((raw[0].msg_id, raw[0].header.system_id, raw[0].header.sequence), (193, 1, 9));
            assert_eq!(raw[0].raw, ekf);
            assert_eq!((d.stats().unknown_kept, d.stats().rejected()), (1, 0));
        }
        // Not asked: skipped and counted, as before.
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        decode_datagram(&mut d, &stream, &mut out);
        let mut raw = Vec::new();
        d.take_unknown_frames(&mut raw);
        assert_eq!((out.len(), raw.len()), (2, 0));
        assert_eq!(d.stats().unknown_message, 1);
        // A false start byte inside garbage does not swallow the frame after it.
        let mut noisy = vec![STX_V2, 5, 0, 0, 0, 0, 0, 0xEE, 0xEE, 0xEE];
        noisy.extend(encode(MavlinkVersion::V2, header(), &heartbeat()));
        let mut d = FrameDecoder::new();
        d.keep_unknown(true);
        let mut out = Vec::new();
        decode_datagram(&mut d, &noisy, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].message, heartbeat());
    }

    #[test]
    fn a_flood_nobody_takes_leaves_the_decoder_bounded() {
        // COMMAND_LONG with a command id outside the dialect (42424) and a
        // frame of an id outside it, 100 000 each, none taken: the decoder
        // holds at most MAX_PENDING of each and counts the rest.
        let cmd = COMMAND_LONG_DATA {
            target_system: 1,
            ..Default::default()
        };
        let mut frame = encode(MavlinkVersion::V2, header(), &MavMessage::COMMAND_LONG(cmd));
        let payload_at = V2_HEADER;
        frame[payload_at + 28..payload_at + 30].copy_from_slice(&42424u16.to_le_bytes());
        let crc_at = frame.len() - 2;
        let crc = ::mavlink::calculate_crc(&frame[1..crc_at], MavMessage::extra_crc(76));
        frame[crc_at..].copy_from_slice(&crc.to_le_bytes());
        let unknown_id = vec![0xFD, 1, 0, 0, 0, 9, 9, 0x39, 0x30, 0, 7, 0, 0];
        let mut d = FrameDecoder::new();
        d.keep_unknown(true);
        let mut out = Vec::new();
        for _ in 0..100_000 {
            decode_datagram(&mut d, &frame, &mut out);
            decode_datagram(&mut d, &unknown_id, &mut out);
        }
        assert!(out.is_empty());
        assert_eq!(d.unknown_commands.len(), MAX_PENDING);
        assert_eq!(d.unknown_frames.len(), MAX_PENDING);
        // Kept for a router, the 42424 commands are frames too: 300 000 offered to the frame queue and the command queue.
        assert_eq!(d.stats().pending_dropped, 300_000 - 2 * MAX_PENDING as u64);
        assert!(d.buf.capacity() <= 2 * 4096 + 2 * MAX_FRAME, "{}", d.buf.capacity());
        // Taken, they make room again.
        let mut cmds = Vec::new();
        d.take_unknown_commands(&mut cmds);
        decode_datagram(&mut d, &frame, &mut out);
        assert_eq!((cmds.len(), d.unknown_commands.len()), (MAX_PENDING, 1));
    }

    #[test]
    fn a_known_id_that_does_not_decode_is_kept_whole_for_a_router() {
        // COMMAND_LONG with MAV_CMD_DO_START_MAG_CAL (42424, ardupilotmega):
        // its CRC is checked, the typed decoder cannot represent it.
        let cmd = COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            ..Default::default()
        };
        let mut frame = encode(MavlinkVersion::V2, header(), &MavMessage::COMMAND_LONG(cmd));
        frame[V2_HEADER + 28..V2_HEADER + 30].copy_from_slice(&42424u16.to_le_bytes());
        let crc_at = frame.len() - 2;
        let crc = ::mavlink::calculate_crc(&frame[1..crc_at], MavMessage::extra_crc(76));
        frame[crc_at..].copy_from_slice(&crc.to_le_bytes());
        let mut d = FrameDecoder::new();
        d.keep_unknown(true);
        let mut out = Vec::new();
        decode_datagram(&mut d, &frame, &mut out);
        let mut raw = Vec::new();
        d.take_unknown_frames(&mut raw);
        assert!(out.is_empty());
        assert_eq!(raw.len(), 1, "{:?}", d.stats());
        assert_eq!((raw[0].msg_id, &raw[0].raw), (76, &frame));
        assert_eq!(raw_command_id(76, &raw[0].raw), Some(42424));
        assert_eq!(crate::codec::targets::raw_target(76, &raw[0].raw), Some((1, 1)));
        // Without a router it is a bad payload, as before.
        let mut d = FrameDecoder::new();
        decode_datagram(&mut d, &frame, &mut out);
        assert_eq!(d.stats().bad_payload, 1);
    }

    #[test]
    fn unknown_command_ids_are_kept_and_can_be_acked() {
        // A COMMAND_LONG for command 42424, which no dialect here names.
        let mut payload = vec![0u8; 33];
        payload[28..30].copy_from_slice(&42424u16.to_le_bytes());
        payload[30] = 1;
        payload[31] = 1;
        let gcs = MavHeader {
            sequence: 3,
            system_id: 255,
            component_id: 190,
        };
        let mut frame = Vec::new();
        encode_raw_into(MavlinkVersion::V2, gcs, COMMAND_LONG_ID, &payload, &mut frame);
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        decode_datagram(&mut d, &frame, &mut out);
        assert!(out.is_empty());
        let mut cmds = Vec::new();
        d.take_unknown_commands(&mut cmds);
        assert_eq!(cmds.len(), 1);
        assert_eq!((cmds[0].command, cmds[0].target_system, cmds[0].target_component), (42424, 1, 1));
        assert_eq!(cmds[0].header, gcs);
        // Our raw ACK decodes as a COMMAND_ACK with the right result and target.
        let mut ack = Vec::new();
        encode_unknown_command_ack(header(), &cmds[0], 3, &mut ack);
        let mut d2 = FrameDecoder::new();
        d2.push(&ack);
        let f = d2.next_frame();
        // The typed decoder cannot name command 42424 either: it refuses the
        // payload, which proves the CRC and framing were right.
        assert!(f.is_none());
        assert_eq!(d2.stats().bad_payload, 1);
        assert_eq!(d2.stats().bad_crc, 0);
        // A known command id through the same path decodes fully.
        let known = UnknownCommand { command: 400, ..cmds[0] };
        encode_unknown_command_ack(header(), &known, 3, &mut ack);
        d2.push(&ack);
        match d2.next_frame().map(|f| f.message) {
            Some(MavMessage::COMMAND_ACK(a)) => {
                assert_eq!(a.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
                assert_eq!(a.result, MavResult::MAV_RESULT_UNSUPPORTED);
                assert_eq!((a.target_system, a.target_component), (255, 190));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut x: u64 = 0x9E3779B97F4A7C15;
        let mut d = FrameDecoder::new();
        for _ in 0..2000 {
            let mut chunk = Vec::new();
            for _ in 0..64 {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                chunk.push(if x.is_multiple_of(5) { STX_V2 } else { x as u8 });
            }
            d.push(&chunk);
            while d.next_frame().is_some() {}
        }
        assert!(d.stats().rejected() > 0);
    }
}
