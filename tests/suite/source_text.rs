//! Reading `src/` as text for the structure tests (`layering.rs`,
//! `function_length.rs`): every source file, and a source with its
//! comments, string and character literals blanked so that a brace or a
//! path inside them is not read as code.

use std::path::{Path, PathBuf};

/// `text` with comments, string and character literals replaced by spaces
/// (newlines kept, so lines still count).
pub(crate) fn blank_literals(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    let blank = |out: &mut String, from: &[char]| {
        for ch in from {
            out.push(if *ch == '\n' { '\n' } else { ' ' });
        }
    };
    while i < c.len() {
        let rest = &c[i..];
        let end = literal_end(rest, i > 0 && (c[i - 1].is_alphanumeric() || c[i - 1] == '_'));
        match end {
            Some(end) => {
                let end = end.min(rest.len());
                blank(&mut out, &rest[..end]);
                i += end;
            }
            None => {
                out.push(c[i]);
                i += 1;
            }
        }
    }
    out
}

/// If `rest` starts a comment or a literal, how many characters it spans.
/// `ident_before`: the previous character continues an identifier (so `r"`
/// in `bar"` is no raw string).
fn literal_end(rest: &[char], ident_before: bool) -> Option<usize> {
    let at = |k: usize| rest.get(k).copied().unwrap_or('\0');
    // Line comment (doc comments too).
    if at(0) == '/' && at(1) == '/' {
        return Some(rest.iter().position(|ch| *ch == '\n').unwrap_or(rest.len()));
    }
    // Block comment, nested.
    if at(0) == '/' && at(1) == '*' {
        let (mut depth, mut k) = (0usize, 0usize);
        while k < rest.len() {
            if rest[k] == '/' && at(k + 1) == '*' {
                depth += 1;
                k += 2;
            } else if rest[k] == '*' && at(k + 1) == '/' {
                depth -= 1;
                k += 2;
                if depth == 0 {
                    break;
                }
            } else {
                k += 1;
            }
        }
        return Some(k);
    }
    // Raw strings: r"..", r#".."#, br#".."#.
    let raw_start = match (at(0), at(1)) {
        ('r', '"' | '#') if !ident_before => Some(1),
        ('b', 'r') if !ident_before && matches!(at(2), '"' | '#') => Some(2),
        _ => None,
    };
    if let Some(skip) = raw_start {
        let hashes = rest[skip..].iter().take_while(|ch| **ch == '#').count();
        if at(skip + hashes) == '"' {
            let mut k = skip + hashes + 1;
            while k < rest.len() {
                if rest[k] == '"' && rest[k + 1..].iter().take(hashes).filter(|ch| **ch == '#').count() == hashes {
                    return Some(k + 1 + hashes);
                }
                k += 1;
            }
            return Some(k);
        }
    }
    // Strings and byte strings with escapes.
    if at(0) == '"' || (at(0) == 'b' && at(1) == '"' && !ident_before) {
        let mut k = if at(0) == 'b' { 2 } else { 1 };
        while k < rest.len() && rest[k] != '"' {
            k += if rest[k] == '\\' { 2 } else { 1 };
        }
        return Some(k + 1);
    }
    // Character literals ('{', '\n', '\''); a lifetime or label keeps its quote.
    if at(0) == '\'' {
        if at(1) == '\\' {
            return rest[2..].iter().position(|ch| *ch == '\'').map(|p| p + 3);
        }
        if at(2) == '\'' {
            return Some(3);
        }
    }
    None
}

/// Every `.rs` file under `dir`, sorted.
pub(crate) fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("read {}: {e}", dir.display()))
        .map(|e| e.expect("directory entry").path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}
