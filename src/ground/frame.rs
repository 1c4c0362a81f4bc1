//! A frame as the router takes it, whether our dialect decodes it or not.

use crate::codec::mavlink::{Frame, RawFrame};
use ::mavlink::dialects::common::MavMessage;
use ::mavlink::Message;

/// A frame as the router takes it: checked and decoded when our dialect
/// knows its id, else whole, by its header ([`RawFrame`]), as
/// mavlink-router forwards ids its tables lack.
// Known frames are the common case and move by value everywhere else too
// (a `Frame` through every receive path): boxing them would cost an
// allocation per frame to shrink the rare unknown ones.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum AnyFrame {
    Known(Frame),
    Unknown(RawFrame),
}

impl AnyFrame {
    pub fn raw(&self) -> &[u8] {
        match self {
            AnyFrame::Known(f) => &f.raw,
            AnyFrame::Unknown(f) => &f.raw,
        }
    }

    /// (system, component) of the sender.
    pub fn source(&self) -> (u8, u8) {
        let h = match self {
            AnyFrame::Known(f) => &f.header,
            AnyFrame::Unknown(f) => &f.header,
        };
        (h.system_id as u8, h.component_id)
    }

    pub fn msg_id(&self) -> u32 {
        match self {
            AnyFrame::Known(f) => f.message.message_id(),
            AnyFrame::Unknown(f) => f.msg_id,
        }
    }

    /// The command id of a COMMAND_LONG or COMMAND_INT (decoded or not:
    /// a command id outside the dialect is read from the payload).
    pub fn command_id(&self) -> Option<u16> {
        match self.message() {
            Some(MavMessage::COMMAND_LONG(c)) => Some(c.command as u16),
            Some(MavMessage::COMMAND_INT(c)) => Some(c.command as u16),
            Some(_) => None,
            None => crate::codec::mavlink::raw_command_id(self.msg_id(), self.raw()),
        }
    }

    /// The decoded message, when our dialect knows it.
    pub fn message(&self) -> Option<&MavMessage> {
        match self {
            AnyFrame::Known(f) => Some(&f.message),
            AnyFrame::Unknown(_) => None,
        }
    }

    /// Where it is addressed: the target fields of its definition when we
    /// decode it, else those at the dialect's target offsets (ardupilotmega
    /// included, `codec::targets`); a broadcast (`None`) when it has none.
    pub fn target(&self) -> Option<(u8, u8)> {
        match self {
            AnyFrame::Known(f) => crate::codec::targets::message_target(&f.message),
            AnyFrame::Unknown(f) => crate::codec::targets::raw_target(f.msg_id, &f.raw),
        }
    }
}
