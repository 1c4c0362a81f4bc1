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

/// `xi.json`: `{"xi": [8 floats]}`, written atomically (a temporary file
/// in the same directory, synced, then renamed over the old one), so a
/// crash leaves the old file or the new one, never half of either.
pub fn write_xi(path: &Path, xi: &[f64; 8]) -> io::Result<()> {
    use std::io::Write;
    let text = serde_json::json!({ "xi": xi }).to_string();
    let tmp = path.with_extension("json.tmp");
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.write_all(b"\n")?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}

/// Read `xi.json` written by [`write_xi`].
pub fn read_xi(path: &Path) -> io::Result<[f64; 8]> {
    #[derive(serde::Deserialize)]
    struct XiFile {
        xi: [f64; 8],
    }
    let text = std::fs::read_to_string(path)?;
    let f: XiFile = serde_json::from_str(&text).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
    Ok(f.xi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xi_json_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("xi.json");
        let xi = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8];
        write_xi(&p, &xi).unwrap();
        assert_eq!(read_xi(&p).unwrap(), xi);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with("{\"xi\":["), "{text}");
        std::fs::write(&p, "{\"xi\": [1, 2]}").unwrap();
        assert!(read_xi(&p).is_err());
    }
}
