//! The layers of `src/` hold: every `crate::...` path (in `use` or inline)
//! and every `super::...` that climbs out of a top-level module, in every
//! source file, names only its own module or one of a lower layer. A
//! wrong-way import fails here with its file, line and the rule it breaks.
//!
//! The scan is textual: comments, strings and character literals are
//! blanked first (a doc link or a message naming `crate::web` is not an
//! import), then paths are read from the tokens, so a `use crate::{...}`
//! group over several lines counts each module it names.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The layers, lowest first (README, "Layout"). A module may use itself and
/// the layers below its own, never a layer above nor a peer in its own
/// layer (peers are independent of each other).
const LAYERS: &[&[&str]] = &[
    // The pure bottom: frames, model, laws, estimators, trajectories, plant,
    // autopilot models; no I/O, no clock.
    &["core"],
    // Wire codecs (MAVLink, AR.Drone, PX4 events, values in words); pure.
    &["codec"],
    // The wall or simulated clock; worker threads for batches of work.
    &["clock", "pool"],
    // Transports by URL.
    &["link"],
    // Config files and their limits.
    &["config"],
    // Run records: log.csv, summary.json, the tlog, timing.
    &["log"],
    // The SITL vehicles.
    &["sitl"],
    // The vehicle interface over MAVLink or AT/navdata.
    &["backend"],
    // The flight: tick, failsafes, missions, ground stations.
    &["bridge"],
    // The web view (implements the bridge's display hook).
    &["web"],
    &["doctor"],
    &["bench", "sim"],
    &["sweep", "plot"],
    // The command line.
    &["cli"],
];

/// Pairs the order allows but the layout does not: (user, used, why).
const KEPT_APART: &[(&str, &str, &str)] = &[
    (
        "doctor",
        "sitl",
        "the doctor checks real autopilots; what it shares with the SITL lives in codec",
    ),
    ("web", "sitl", "the view shows any flight; the CLI feeds it a SITL's truth"),
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn order_text() -> String {
    LAYERS.iter().map(|l| l.join(" | ")).collect::<Vec<_>>().join(" < ")
}

/// One module path out of a source file: the top-level module named and where.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Use {
    line: usize,
    target: String,
}

/// `text` with comments, string and character literals replaced by spaces
/// (newlines kept, so lines still count).
fn blank_literals(text: &str) -> String {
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
        let at = |k: usize| rest.get(k).copied().unwrap_or('\0');
        // Line comment (doc comments too).
        if at(0) == '/' && at(1) == '/' {
            let end = rest.iter().position(|ch| *ch == '\n').unwrap_or(rest.len());
            blank(&mut out, &rest[..end]);
            i += end;
            continue;
        }
        // Block comment, nested.
        if at(0) == '/' && at(1) == '*' {
            let (mut depth, mut k) = (0usize, 0usize);
            while k < rest.len() {
                if rest[k] == '/' && rest.get(k + 1) == Some(&'*') {
                    depth += 1;
                    k += 2;
                } else if rest[k] == '*' && rest.get(k + 1) == Some(&'/') {
                    depth -= 1;
                    k += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    k += 1;
                }
            }
            blank(&mut out, &rest[..k.min(rest.len())]);
            i += k.min(rest.len());
            continue;
        }
        let ident_before = i > 0 && (c[i - 1].is_alphanumeric() || c[i - 1] == '_');
        // Raw strings: r"..", r#".."#, br#".."#.
        let raw_start = match (at(0), at(1)) {
            ('r', '"' | '#') if !ident_before => Some(1),
            ('b', 'r') if !ident_before && matches!(at(2), '"' | '#') => Some(2),
            _ => None,
        };
        if let Some(skip) = raw_start {
            let hashes = rest[skip..].iter().take_while(|ch| **ch == '#').count();
            if at(skip + hashes) == '"' {
                let body = skip + hashes + 1;
                let mut k = body;
                while k < rest.len() {
                    if rest[k] == '"' && rest[k + 1..].iter().take(hashes).filter(|ch| **ch == '#').count() == hashes {
                        k += 1 + hashes;
                        break;
                    }
                    k += 1;
                }
                blank(&mut out, &rest[..k.min(rest.len())]);
                i += k.min(rest.len());
                continue;
            }
        }
        // Strings and byte strings with escapes.
        if at(0) == '"' || (at(0) == 'b' && at(1) == '"' && !ident_before) {
            let mut k = if at(0) == 'b' { 2 } else { 1 };
            while k < rest.len() && rest[k] != '"' {
                k += if rest[k] == '\\' { 2 } else { 1 };
            }
            let end = (k + 1).min(rest.len());
            blank(&mut out, &rest[..end]);
            i += end;
            continue;
        }
        // Character literals ('{', '\n', '\''); a lifetime or label keeps its quote.
        if at(0) == '\'' {
            let end = if at(1) == '\\' {
                rest[2..].iter().position(|ch| *ch == '\'').map(|p| p + 3)
            } else if at(2) == '\'' {
                Some(3)
            } else {
                None
            };
            if let Some(end) = end {
                blank(&mut out, &rest[..end.min(rest.len())]);
                i += end.min(rest.len());
                continue;
            }
        }
        out.push(c[i]);
        i += 1;
    }
    out
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Tok {
    Ident(String),
    Path,
    Open,
    Close,
    Comma,
    Other,
}

fn tokens(code: &str) -> Vec<(usize, Tok)> {
    let c: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let (mut i, mut line) = (0, 1);
    while i < c.len() {
        let ch = c[i];
        if ch == '\n' {
            line += 1;
            i += 1;
        } else if ch.is_whitespace() {
            i += 1;
        } else if ch.is_alphabetic() || ch == '_' || ch == '$' {
            let start = i;
            i += 1;
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            let word: String = c[start..i].iter().collect();
            out.push((line, Tok::Ident(word.trim_start_matches('$').to_string())));
        } else if ch == ':' && c.get(i + 1) == Some(&':') {
            out.push((line, Tok::Path));
            i += 2;
        } else {
            out.push((
                line,
                match ch {
                    '{' => Tok::Open,
                    '}' => Tok::Close,
                    ',' => Tok::Comma,
                    _ => Tok::Other,
                },
            ));
            i += 1;
        }
    }
    out
}

/// The first segment of each path a `{ ... }` group at `toks[open]` names
/// (with its line); nested groups belong to their own first segment.
fn group_heads(toks: &[(usize, Tok)], open: usize) -> Vec<(usize, String)> {
    let mut heads = Vec::new();
    let (mut depth, mut expect_head) = (0usize, true);
    for (line, t) in &toks[open..] {
        match t {
            Tok::Open => {
                depth += 1;
                expect_head = depth == 1;
            }
            Tok::Close => {
                depth -= 1;
                if depth == 0 {
                    break;
                }
            }
            Tok::Comma if depth == 1 => expect_head = true,
            Tok::Ident(w) if expect_head && depth == 1 => {
                heads.push((*line, w.clone()));
                expect_head = false;
            }
            _ => {}
        }
    }
    heads
}

/// The top-level modules the source of module `module` (its path from the
/// crate root, e.g. `["bridge", "events"]`) names through `crate::` or
/// through `super::` climbing to the root. Inline `mod x { ... }` blocks
/// deepen the path their `super`s start from.
fn uses(module: &[String], source: &str) -> Vec<Use> {
    let toks = tokens(&blank_literals(source));
    let mut found = Vec::new();
    // The current module path, and the brace depth at which each inline module opened.
    let mut path: Vec<String> = module.to_vec();
    let mut inline_opened_at: Vec<usize> = Vec::new();
    let mut depth = 0usize;
    let ident = |k: usize| match toks.get(k) {
        Some((_, Tok::Ident(w))) => Some(w.as_str()),
        _ => None,
    };
    let mut k = 0;
    while k < toks.len() {
        let (line, t) = &toks[k];
        match t {
            Tok::Open => depth += 1,
            Tok::Close => {
                if inline_opened_at.last() == Some(&depth) {
                    inline_opened_at.pop();
                    path.pop();
                }
                depth = depth.saturating_sub(1);
            }
            Tok::Ident(w) if w == "mod" => {
                if let (Some(name), Some((_, Tok::Open))) = (ident(k + 1), toks.get(k + 2)) {
                    path.push(name.to_string());
                    inline_opened_at.push(depth + 1);
                }
            }
            Tok::Ident(w) if (w == "crate" || w == "super") && !matches!(k.checked_sub(1).map(|p| &toks[p].1), Some(Tok::Path)) => {
                // Climb: `crate` goes to the root, each `super` one level up.
                let mut level: Option<usize> = if w == "crate" { Some(0) } else { path.len().checked_sub(1) };
                let mut j = k + 1;
                if !matches!(toks.get(j), Some((_, Tok::Path))) {
                    k += 1;
                    continue;
                }
                j += 1;
                while w == "super" && ident(j) == Some("super") && matches!(toks.get(j + 1), Some((_, Tok::Path))) {
                    level = level.and_then(|l| l.checked_sub(1));
                    j += 2;
                }
                match level {
                    // Still inside a top-level module: a path within it.
                    Some(l) if l > 0 => {}
                    Some(_) => match toks.get(j) {
                        Some((l, Tok::Ident(m))) if m != "self" => found.push(Use {
                            line: *l,
                            target: m.clone(),
                        }),
                        Some((_, Tok::Open)) => {
                            for (l, m) in group_heads(&toks, j) {
                                if m != "self" {
                                    found.push(Use { line: l, target: m });
                                }
                            }
                        }
                        _ => {}
                    },
                    // More `super`s than levels: the compiler refuses it.
                    None => found.push(Use {
                        line: *line,
                        target: "super beyond the crate root".into(),
                    }),
                }
                k = j;
                continue;
            }
            _ => {}
        }
        k += 1;
    }
    found
}

/// Every `.rs` file under `dir`.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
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

/// The module path of a file under `src/`: `bridge/events.rs` is
/// `bridge::events`, `bridge/mod.rs` is `bridge`.
fn module_of(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel.iter().map(|s| s.to_string_lossy().into_owned()).collect();
    let file = parts.pop().expect("a file name");
    let stem = file.trim_end_matches(".rs");
    if stem != "mod" && stem != "lib" {
        parts.push(stem.to_string());
    }
    parts
}

/// Each wrong-way use in `source` (a file of `module`), as a report line.
fn violations(display_path: &str, module: &[String], source: &str) -> Vec<String> {
    let Some(from) = module.first() else {
        // The crate root declares the modules; it sits above them all.
        return Vec::new();
    };
    let Some(from_layer) = layer_of(from) else {
        return vec![format!(
            "{display_path}: module `{from}` is in no layer: add it to LAYERS (and README's layout)"
        )];
    };
    let lines: Vec<&str> = source.lines().collect();
    uses(module, source)
        .into_iter()
        .filter(|u| &u.target != from)
        .filter_map(|u| {
            let text = lines.get(u.line - 1).map_or("", |l| l.trim());
            let apart = KEPT_APART.iter().find(|(user, used, _)| user == from && *used == u.target);
            let rule = match layer_of(&u.target) {
                _ if apart.is_some() => format!("`{from}` may not use `{}`: {}", u.target, apart.map_or("", |a| a.2)),
                Some(to) if to < from_layer => return None,
                Some(to) if to == from_layer => format!(
                    "`{from}` and `{}` are peers in layer {from_layer}: neither uses the other",
                    u.target
                ),
                Some(to) => format!(
                    "`{from}` (layer {from_layer}) may not use `{}` (layer {to}), a layer above it",
                    u.target
                ),
                None => format!("`{from}` uses `{}`, which is in no layer", u.target),
            };
            Some(format!("{display_path}:{}: {rule}: {text}", u.line))
        })
        .collect()
}

#[test]
fn no_module_imports_a_layer_above_its_own() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    let mut bad = Vec::new();
    let mut seen_modules = BTreeSet::new();
    let mut paths_read = 0;
    for f in &files {
        let rel = f.strip_prefix(&src).expect("under src");
        // The binary's root: `crate` there is the binary, which uses the library by name.
        if rel == Path::new("main.rs") {
            continue;
        }
        let module = module_of(rel);
        if let Some(top) = module.first() {
            seen_modules.insert(top.clone());
        }
        let source = std::fs::read_to_string(f).unwrap_or_else(|e| panic!("read {}: {e}", f.display()));
        paths_read += uses(&module, &source).len();
        bad.extend(violations(&format!("src/{}", rel.display()), &module, &source));
    }
    // The scan saw the tree (hundreds of crate paths), not an empty directory.
    assert!(paths_read > 300, "only {paths_read} crate paths found under {}", src.display());
    let declared: BTreeSet<String> = LAYERS.iter().flat_map(|l| l.iter().map(|m| m.to_string())).collect();
    for gone in declared.difference(&seen_modules) {
        bad.push(format!("LAYERS names `{gone}`, which src/ no longer has"));
    }
    assert!(
        bad.is_empty(),
        "wrong-way imports (a module uses only itself and the layers below it; lowest first: {}):\n  {}",
        order_text(),
        bad.join("\n  ")
    );
}

#[test]
fn the_order_keeps_the_rules_of_the_layout() {
    let at = |m: &str| layer_of(m).unwrap_or_else(|| panic!("{m} is in no layer"));
    let below = |low: &[&str], high: &[&str]| {
        for l in low {
            for h in high {
                assert!(at(l) < at(h), "{l} must sit below {h}: {}", order_text());
            }
        }
    };
    let everything: Vec<&str> = LAYERS.iter().flat_map(|l| l.iter().copied()).collect();
    // core and codec import nothing above them (codec may use core).
    below(&["core"], &everything[1..]);
    below(&["codec"], &everything[2..]);
    below(&["config", "link", "log"], &["bridge", "web", "doctor", "sitl", "backend"]);
    below(&["sitl"], &["backend", "bridge"]);
}

// The scanner itself: what it must see and what it must not.

fn targets(module: &[&str], source: &str) -> Vec<(usize, String)> {
    let module: Vec<String> = module.iter().map(|s| s.to_string()).collect();
    uses(&module, source).into_iter().map(|u| (u.line, u.target)).collect()
}

#[test]
fn the_scanner_reads_groups_over_lines_and_inline_paths() {
    let src = "use crate::{\n    config::Limits,\n    link::{LinkUrl, DEFAULT_BAUD},\n    self,\n};\nfn f() { crate::web::serve(); }\n";
    assert_eq!(
        targets(&["bridge"], src),
        [(2, "config".to_string()), (3, "link".to_string()), (6, "web".to_string())]
    );
}

#[test]
fn the_scanner_follows_super_out_of_a_module_and_not_within_it() {
    // From bridge/events.rs: one `super` stays in bridge, two climb to the root.
    let src = "use super::RunDir;\nuse super::super::web::LiveFeed;\nuse super::super::{doctor, core::frames};\n";
    assert_eq!(
        targets(&["bridge", "events"], src),
        [(2, "web".to_string()), (3, "doctor".to_string()), (3, "core".to_string())]
    );
    // From bridge/mod.rs a single `super` is the root already.
    assert_eq!(targets(&["bridge"], "use super::web::X;"), [(1, "web".to_string())]);
    // An inline test module is one level deeper.
    let src = "mod tests {\n    use super::super::Verdict;\n    use super::super::super::sitl::X;\n}\nuse super::web::Y;\n";
    assert_eq!(targets(&["doctor", "ardrone"], src), [(3, "sitl".to_string())]);
}

#[test]
fn the_scanner_skips_comments_strings_and_visibility() {
    let src = concat!(
        "//! See [`crate::web`] and crate::doctor.\n",
        "/* crate::sitl /* nested crate::bench */ crate::cli */\n",
        "const A: &str = \"crate::backend::x {\";\n",
        "const B: &str = r#\"crate::bridge\"#;\n",
        "const C: char = '{';\n",
        "pub(super) fn g<'a>(x: &'a str) -> &'a str { x }\n",
        "pub(crate) use crate::core::frames::Vec4;\n",
    );
    assert_eq!(targets(&["log", "timing"], src), [(7, "core".to_string())]);
}

#[test]
fn a_wrong_way_import_is_reported_with_file_line_and_rule() {
    let module = ["log".to_string(), "timing".to_string()];
    let v = violations(
        "src/log/timing.rs",
        &module,
        "use super::LatencyStats;\nuse crate::bridge::events::EventKind;\n",
    );
    assert_eq!(v.len(), 1, "{v:?}");
    assert!(
        v[0].starts_with("src/log/timing.rs:2: `log` (layer 5) may not use `bridge` (layer 8)"),
        "{}",
        v[0]
    );
    assert!(violations("src/log/timing.rs", &module, "use crate::codec::mavlink::Frame;\n").is_empty());
    let peers = violations("src/sim.rs", &["sim".to_string()], "use crate::bench::x;\n");
    assert!(peers[0].contains("peers"), "{peers:?}");
    let apart = violations(
        "src/doctor/probe.rs",
        &["doctor".to_string()],
        "use crate::sitl::mavlink::params::param_name;\n",
    );
    assert!(
        apart[0].starts_with("src/doctor/probe.rs:1: `doctor` may not use `sitl`: the doctor"),
        "{apart:?}"
    );
}
