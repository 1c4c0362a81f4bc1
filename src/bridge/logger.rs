//! The logging thread: `log.csv` and `flight.tlog`, fed by a channel so
//! that no file write happens on the tick or in the receive path.

use super::display::{DisplaySlot, FlightDisplay};
use super::run_dir::{io_err, RunDir};
use super::RuntimeError;
use crate::backend::FrameTap;
use crate::log::tlog::{unix_micros_now, TlogWriter};
use crate::log::{CsvLog, LogRow};
use std::io;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How often the logger flushes `log.csv` and `flight.tlog` to the file
/// system: a crash or SIGKILL loses at most this much of a flight's logs
/// (plus the rows of the current 20 ms poll).
pub const FLUSH_INTERVAL: Duration = Duration::from_secs(1);

// Rows are nearly every message: boxing them would allocate on each step.
#[allow(clippy::large_enum_variant)]
pub(super) enum LogMsg {
    Frame(u64, Vec<u8>),
    Row(LogRow),
    Flush,
    Close,
}

/// The logging thread: `log.csv` and the `.tlog`, each created with its
/// first record, flushed every [`FLUSH_INTERVAL`], on request and at the end.
pub(super) struct Logger {
    tx: std::sync::mpsc::Sender<LogMsg>,
    thread: Option<std::thread::JoinHandle<io::Result<u64>>>,
}

/// A log file opened with its first record.
struct Lazy<W> {
    name: &'static str,
    open: fn(&Path) -> io::Result<W>,
    file: Option<W>,
}

impl<W> Lazy<W> {
    fn get(&mut self, dir: &RunDir) -> io::Result<&mut W> {
        if self.file.is_none() {
            let path = dir.file(self.name)?;
            self.file = Some((self.open)(&path).map_err(|e| io::Error::new(e.kind(), format!("create {}: {e}", path.display())))?);
        }
        Ok(self.file.as_mut().expect("just opened"))
    }
}

impl Logger {
    /// `live`: the flight's display, offered every row from this thread.
    pub(super) fn start(dir: Arc<RunDir>, live: DisplaySlot) -> Result<Logger, RuntimeError> {
        let mut csv = Lazy {
            name: "log.csv",
            open: CsvLog::create,
            file: None,
        };
        let mut tlog = Lazy {
            name: "flight.tlog",
            open: TlogWriter::create,
            file: None,
        };
        let spawn_path = dir.path().to_path_buf();
        let (tx, rx) = std::sync::mpsc::channel::<LogMsg>();
        let thread = std::thread::Builder::new()
            .name("flight-log".into())
            .spawn(move || -> io::Result<u64> {
                let mut first_error: Option<io::Error> = None;
                let mut keep = |r: io::Result<()>| {
                    if let Err(e) = r {
                        if first_error.is_none() {
                            tracing::error!(error = %e, "flight log write failed");
                            first_error = Some(e);
                        }
                    }
                };
                // Polled, not blocking: a sender never has to wake this
                // thread (a futex call per frame on the control path).
                let mut last_flush = Instant::now();
                let flush = |csv: &mut Lazy<CsvLog>, tlog: &mut Lazy<TlogWriter>| -> [io::Result<()>; 2] {
                    [
                        tlog.file.as_mut().map_or(Ok(()), |f| f.flush()),
                        csv.file.as_mut().map_or(Ok(()), |f| f.flush()),
                    ]
                };
                'run: loop {
                    std::thread::sleep(Duration::from_millis(20));
                    loop {
                        match rx.try_recv() {
                            Ok(LogMsg::Frame(ts, bytes)) => keep(tlog.get(&dir).and_then(|f| f.write(ts, &bytes))),
                            Ok(LogMsg::Row(r)) => {
                                live.offer_row(&r);
                                keep(csv.get(&dir).and_then(|f| f.write(&r)))
                            }
                            Ok(LogMsg::Flush) => flush(&mut csv, &mut tlog).into_iter().for_each(&mut keep),
                            Ok(LogMsg::Close) | Err(std::sync::mpsc::TryRecvError::Disconnected) => break 'run,
                            Err(std::sync::mpsc::TryRecvError::Empty) => break,
                        }
                    }
                    live.poll(Instant::now());
                    if last_flush.elapsed() >= FLUSH_INTERVAL {
                        last_flush = Instant::now();
                        flush(&mut csv, &mut tlog).into_iter().for_each(&mut keep);
                    }
                }
                flush(&mut csv, &mut tlog).into_iter().for_each(&mut keep);
                match first_error {
                    Some(e) => Err(e),
                    None => Ok(tlog.file.as_ref().map_or(0, |f| f.frames())),
                }
            })
            .map_err(io_err("spawn the log thread for", &spawn_path))?;
        Ok(Logger { tx, thread: Some(thread) })
    }

    pub(super) fn tap(&self) -> FrameTap {
        let tx = self.tx.clone();
        // After Close the thread is gone and late frames (a heartbeat in the
        // last instant) have nowhere to go; that is the end of the log.
        Arc::new(move |raw: &[u8]| {
            let _ = tx.send(LogMsg::Frame(unix_micros_now(), raw.to_vec()));
        })
    }

    pub(super) fn rows(&self) -> std::sync::mpsc::Sender<LogMsg> {
        self.tx.clone()
    }

    pub(super) fn flush(&self) {
        let _ = self.tx.send(LogMsg::Flush);
    }

    /// Flush and stop; returns the tlog's frame count or the first write error.
    pub(super) fn close(&mut self, dir: &Path) -> Result<u64, RuntimeError> {
        let _ = self.tx.send(LogMsg::Close);
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| RuntimeError::Io {
                    what: "log thread panicked writing",
                    path: dir.to_path_buf(),
                    source: io::Error::other("panic"),
                })?
                .map_err(io_err("write logs in", dir)),
            None => Ok(0),
        }
    }
}

impl Drop for Logger {
    fn drop(&mut self) {
        let _ = self.tx.send(LogMsg::Close);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
