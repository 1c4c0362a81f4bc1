//! Instance numbers: one per running firmware on a machine, held by a
//! lock on `DIR/N.lock` for as long as the process runs. The tests and
//! `quadapt sweep` take them from the same directory, so that nothing
//! started by either shares another's ports (PX4's 14540 + N and its
//! `px4-sock-N`, ArduCopter's 5760 + 10 N). The lock is the kernel's: a
//! process that dies, however it dies, frees its number.

use super::{io, FirmwareError};
use std::fs::File;
use std::path::Path;

/// The lowest instance taken: 0 is what a person starts by hand (PX4's
/// 14540, ArduCopter's 5760).
pub const FIRST_INSTANCE: u32 = 1;
/// The highest (20 firmware processes on one machine is already far more
/// than real time allows).
pub const LAST_INSTANCE: u32 = 19;

/// One instance number, held while this lives.
#[derive(Debug)]
pub struct InstanceLock {
    pub n: u32,
    _file: File,
}

impl InstanceLock {
    /// The lowest free number in `dir`.
    pub fn take(dir: &Path) -> Result<InstanceLock, FirmwareError> {
        std::fs::create_dir_all(dir).map_err(io(format!("create {}", dir.display())))?;
        for n in FIRST_INSTANCE..=LAST_INSTANCE {
            let path = dir.join(format!("{n}.lock"));
            let f = File::create(&path).map_err(io(format!("instance lock file {}", path.display())))?;
            if f.try_lock().is_ok() {
                return Ok(InstanceLock { n, _file: f });
            }
        }
        Err(FirmwareError::NoInstance(dir.to_path_buf()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_numbers_are_skipped_and_a_dropped_one_is_free_again() {
        let dir = tempfile::tempdir().unwrap();
        let a = InstanceLock::take(dir.path()).unwrap();
        let b = InstanceLock::take(dir.path()).unwrap();
        assert_eq!((a.n, b.n), (FIRST_INSTANCE, FIRST_INSTANCE + 1));
        drop(a);
        assert_eq!(InstanceLock::take(dir.path()).unwrap().n, FIRST_INSTANCE);
    }
}
