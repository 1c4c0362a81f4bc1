//! `xi.json`: the adapted parameters a flight ends with, read back as the
//! next flight's start (`--xi-init`) or a ground station's saved copy.

use std::io;
use std::path::Path;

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
