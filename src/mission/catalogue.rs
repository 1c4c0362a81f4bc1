//! The missions a ground station can start, by index.

use crate::mission::Mission;
use std::path::{Path, PathBuf};

/// A mission a ground station can start.
#[derive(Debug, Clone)]
pub struct CatalogueEntry {
    pub name: String,
    pub mission: Mission,
}

/// The shipped missions, then every valid `*.toml` of `dir` (a file with
/// a shipped name replaces it), sorted by name: the index a start command
/// gives. Files that do not load are skipped with a warning.
pub fn mission_catalogue(dir: Option<&Path>) -> Vec<CatalogueEntry> {
    let mut out: Vec<CatalogueEntry> = Vec::new();
    for (file, text) in crate::mission::embedded::ALL {
        match Mission::parse(text, Path::new(file)) {
            Ok(m) => out.push(CatalogueEntry {
                name: m.name.clone(),
                mission: m,
            }),
            Err(e) => tracing::warn!("shipped mission {file}: {e}"),
        }
    }
    if let Some(dir) = dir {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        files.sort();
        for f in files.into_iter().filter(|f| f.extension().is_some_and(|e| e == "toml")) {
            match Mission::load(&f) {
                Ok(m) => {
                    out.retain(|e| e.name != m.name);
                    out.push(CatalogueEntry {
                        name: m.name.clone(),
                        mission: m,
                    });
                }
                Err(e) => tracing::warn!("mission {} not offered: {e}", f.display()),
            }
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    out
}
