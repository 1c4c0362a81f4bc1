//! MAVLink telemetry logs (`.tlog`): big-endian microsecond timestamp + raw frame.
//!
//! The format ground stations (QGroundControl, MAVProxy) write and pymavlink
//! reads: for every frame, 8 bytes of microseconds since the Unix epoch
//! (big-endian `u64`), then the frame's bytes as they were on the wire.

use crate::codec::mavlink::{Frame, FrameDecoder};
use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

/// Microseconds since the Unix epoch, now.
pub fn unix_micros_now() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// Appends frames to a `.tlog` file (buffered; call [`TlogWriter::flush`]).
#[derive(Debug)]
pub struct TlogWriter {
    out: BufWriter<File>,
    frames: u64,
}

impl TlogWriter {
    pub fn create(path: &Path) -> io::Result<TlogWriter> {
        Ok(TlogWriter {
            out: BufWriter::with_capacity(64 * 1024, File::create(path)?),
            frames: 0,
        })
    }

    /// One record: `timestamp_us` then the raw frame.
    pub fn write(&mut self, timestamp_us: u64, raw_frame: &[u8]) -> io::Result<()> {
        self.out.write_all(&timestamp_us.to_be_bytes())?;
        self.out.write_all(raw_frame)?;
        self.frames += 1;
        Ok(())
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

/// Why a `.tlog` cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    #[error("read {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: io::Error,
    },
    #[error("tlog record at byte {offset}: {reason}")]
    Corrupt { offset: usize, reason: String },
}

/// Every record of a `.tlog`: `(timestamp_us, frame)`, in file order.
pub fn read_tlog(path: &Path) -> Result<Vec<(u64, Frame)>, TlogError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| TlogError::Io {
            path: path.display().to_string(),
            source,
        })?;
    parse_tlog(&bytes)
}

/// Parse `.tlog` bytes. Record by record (not a byte scan), so a timestamp
/// that happens to contain a start byte cannot be mistaken for a frame.
/// A truncated last record (a crash mid-write) is ignored.
pub fn parse_tlog(bytes: &[u8]) -> Result<Vec<(u64, Frame)>, TlogError> {
    let mut out = Vec::new();
    let mut at = 0;
    while at + 8 < bytes.len() {
        let ts = u64::from_be_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
        let f = at + 8;
        let len = match bytes[f] {
            0xFD if f + 3 <= bytes.len() => {
                let signed = bytes[f + 2] & 1 != 0;
                10 + bytes[f + 1] as usize + 2 + if signed { 13 } else { 0 }
            }
            0xFE if f + 2 <= bytes.len() => 6 + bytes[f + 1] as usize + 2,
            0xFD | 0xFE => break,
            b => {
                return Err(TlogError::Corrupt {
                    offset: f,
                    reason: format!("expected a frame start byte, found 0x{b:02X}"),
                })
            }
        };
        if f + len > bytes.len() {
            break;
        }
        let mut d = FrameDecoder::new();
        d.push(&bytes[f..f + len]);
        match d.next_frame() {
            Some(frame) => out.push((ts, frame)),
            None => {
                return Err(TlogError::Corrupt {
                    offset: f,
                    reason: format!("frame does not decode ({:?})", d.stats()),
                })
            }
        }
        at = f + len;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::mavlink::dialects::common::*;
    use ::mavlink::{MavHeader, MavlinkVersion};

    #[test]
    fn write_then_read_back_including_start_bytes_in_timestamps() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.tlog");
        let hb = crate::codec::mavlink::encode(
            MavlinkVersion::V2,
            MavHeader {
                sequence: 1,
                system_id: 1,
                component_id: 191,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        let v1 = crate::codec::mavlink::encode(
            MavlinkVersion::V1,
            MavHeader::default(),
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        let mut w = TlogWriter::create(&path).unwrap();
        // 0xFD and 0xFE inside the timestamp must not confuse the reader.
        w.write(0x00FD_FE00_0000_00FD, &hb).unwrap();
        w.write(2, &v1).unwrap();
        w.flush().unwrap();
        assert_eq!(w.frames(), 2);
        let recs = read_tlog(&path).unwrap();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[0].0, 0x00FD_FE00_0000_00FD);
        assert_eq!(recs[0].1.raw, hb);
        assert_eq!(recs[1].1.version, MavlinkVersion::V1);
        // A truncated tail is tolerated; garbage is not.
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(parse_tlog(&bytes[..bytes.len() - 3]).unwrap().len(), 1);
        let mut bad = bytes.clone();
        bad[8] = 0x00;
        assert!(parse_tlog(&bad).is_err());
    }
}
