//! A flight's run directory: which files it holds, created with their
//! first record, and `xi.json` (the estimate a flight hands to the next).

use super::RuntimeError;
use std::io;
use std::path::{Path, PathBuf};

/// The files a flight writes into its run directory.
pub const RUN_FILES: [&str; 5] = ["log.csv", "flight.tlog", "summary.json", "xi.json", "events.jsonl"];

/// A flight's output directory. Nothing is created until the flight has
/// something to write; a directory holding a previous run is refused
/// unless `overwrite`, and then that run's files are removed only when the
/// new flight writes its first file, so an aborted start destroys nothing.
#[derive(Debug)]
pub struct RunDir {
    path: PathBuf,
    overwrite: bool,
    cleared: std::sync::Mutex<bool>,
}

impl RunDir {
    pub fn new(path: &Path, overwrite: bool) -> Result<RunDir, RuntimeError> {
        let found: Vec<&str> = RUN_FILES.iter().copied().filter(|f| path.join(f).exists()).collect();
        if !found.is_empty() && !overwrite {
            return Err(RuntimeError::PreviousRun {
                path: path.to_path_buf(),
                found: found.join(", "),
            });
        }
        if path.exists() && !path.is_dir() {
            return Err(RuntimeError::Io {
                what: "use as a run directory",
                path: path.to_path_buf(),
                source: io::Error::new(io::ErrorKind::AlreadyExists, "not a directory"),
            });
        }
        Ok(RunDir {
            path: path.to_path_buf(),
            overwrite,
            cleared: std::sync::Mutex::new(false),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The path of `name`, with the directory created (and, the first time,
    /// a previous run's files removed when overwriting).
    pub fn file(&self, name: &str) -> io::Result<PathBuf> {
        let mut cleared = self.cleared.lock().unwrap_or_else(|p| p.into_inner());
        if !*cleared {
            std::fs::create_dir_all(&self.path)?;
            if self.overwrite {
                for f in RUN_FILES {
                    match std::fs::remove_file(self.path.join(f)) {
                        Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
                        _ => {}
                    }
                }
            }
            *cleared = true;
        }
        Ok(self.path.join(name))
    }
}

pub(super) fn io_err<'a>(what: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> RuntimeError + 'a {
    move |source| RuntimeError::Io {
        what,
        path: path.to_path_buf(),
        source,
    }
}

/// Whether a flight adapted: it logged mission steps and xi_hat moved
/// from where it started (every finite).
pub fn adapted(mission_rows: u64, xi_init: &[f64; 8], xi_final: &[f64; 8]) -> bool {
    mission_rows > 0 && xi_final.iter().all(|x| x.is_finite()) && xi_final != xi_init
}
