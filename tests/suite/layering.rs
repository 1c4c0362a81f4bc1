//! The layers of `src/` hold, at two depths:
//! - between top-level modules: every `crate::...` path (in `use` or
//!   inline), every `super::...` that climbs out of a top-level module and
//!   every path through an alias of the crate (`use crate as q`) names only
//!   its own module or one of a lower layer ([`LAYERS`]); an exported macro
//!   counts as a path to the module that defines it; a glob of the crate
//!   root (`use crate::*`) is refused, since it hides what a file uses;
//! - inside the modules with a layout of their own ([`SUBLAYERS`]): a
//!   file of one part names only its own part or a lower one.
//!
//! The runtime and the missions also name no wire type ([`NO_WIRE`]). A
//! wrong-way import fails here with its file, line and the rule it breaks;
//! `a_scratch_import_breaks_each_rule` shows each rule failing.
//!
//! The scan is textual: comments, strings and character literals are
//! blanked first (a doc link or a message naming `crate::web` is not an
//! import), then paths are read from the tokens, so a `use crate::{...}`
//! group over several lines counts each module it names.

use super::source_text::{blank_literals, sources};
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
    // Transports by URL; the real firmware as processes under instance
    // locks (I/O, below any config: the campaign and the tests say what to fly).
    &["link", "firmware"],
    // Config files and their limits.
    &["config"],
    // Run records: log.csv, summary.json, the tlog, xi.json, timing.
    &["log"],
    // Mission files, their segments, what may change a flight, its progress.
    &["mission"],
    // The SITL vehicles; the vehicle seam and its implementations. Peers:
    // neither the companion's backends nor the simulator lean on each other.
    &["sitl", "backend"],
    // The ground-station router (through the vehicle's raw frames).
    &["ground"],
    // The flight runtime; the preflight checks.
    &["bridge", "doctor"],
    // The web view (implements the bridge's display hook).
    &["web"],
    &["bench", "sim"],
    &["sweep", "plot"],
    // The command line.
    &["cli"],
];

/// Pairs the order allows but the layout does not: (user, used, why).
const KEPT_APART: &[(&str, &str, &str)] = &[
    ("web", "sitl", "the view shows any flight; the CLI feeds it a SITL's truth"),
    ("web", "ground", "the view reads the flight, not the ground-station router"),
];

/// The parts of a module with a layout of its own, lowest first, as
/// [`LAYERS`] orders the modules: a part may use its own and the lower
/// ones. `mod` is the module's own file (`ground/mod.rs`): its shared
/// definitions (error types, the seam's traits) sit at the bottom; it
/// declares and re-exports its parts by relative paths, which the
/// compiler's privacy rules check rather than this scan.
const SUBLAYERS: &[(&str, &[&[&str]])] = &[
    (
        "backend",
        // The seam (mod.rs) is what both vehicles implement.
        &[&["mod"], &["mavlink", "ardrone"]],
    ),
    (
        "ground",
        &[
            &["mod"],
            &["frame"],
            &["table", "allowlist", "signing", "counters"],
            &["udp", "tcp"],
            &["endpoints", "router"],
            &["outbox"],
            &["refusals", "flight"],
            &["commands"],
            &["forward", "telemetry"],
            &["station"],
        ],
    ),
    (
        "bridge",
        &[
            &["mod"],
            &["safety", "schedule", "settle", "signals", "events", "display", "run_dir"],
            &["logger"],
            &["tick"],
            &["sequencer"],
        ],
    ),
    ("mission", &[&["mod"], &["segments"], &["catalogue", "control", "progress"]]),
];

/// Modules that name no wire type: the runtime drives the vehicle traits.
const NO_WIRE: &[&str] = &["bridge", "mission"];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn order_text() -> String {
    LAYERS.iter().map(|l| l.join(" | ")).collect::<Vec<_>>().join(" < ")
}

/// One path out of a source file, from the crate root, and where: `target`
/// is the top-level module it names, `path` every segment read (the
/// top-level module first).
#[derive(Debug, Clone, PartialEq, Eq)]
struct Use {
    line: usize,
    target: String,
    path: Vec<String>,
    /// In an inline `mod tests { ... }`: a module's tests sit above its
    /// parts and may use any of them (not a layer above the module).
    in_tests: bool,
}

impl Use {
    fn new(line: usize, path: Vec<String>) -> Use {
        Use {
            line,
            target: path.first().cloned().unwrap_or_default(),
            path,
            in_tests: false,
        }
    }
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

/// The paths a `{ ... }` group at `toks[open]` names, each as its
/// segments up to the first that is not followed by `::` (nested groups
/// expand into their own paths), with the line of its first segment.
fn group_paths(toks: &[(usize, Tok)], open: usize) -> Vec<(usize, Vec<String>)> {
    let mut out = Vec::new();
    let mut k = open + 1;
    let mut current: Vec<String> = Vec::new();
    let mut line = 0;
    while k < toks.len() {
        match &toks[k].1 {
            Tok::Close => break,
            Tok::Comma if !current.is_empty() => out.push((line, std::mem::take(&mut current))),
            Tok::Ident(w) if w == "as" => {
                // `x as y`: the path is x; skip the alias.
                k += 1;
            }
            Tok::Ident(w) => {
                if current.is_empty() {
                    line = toks[k].0;
                }
                current.push(w.clone());
            }
            Tok::Open => {
                let prefix = std::mem::take(&mut current);
                for (l, rest) in group_paths(toks, k) {
                    let mut p = prefix.clone();
                    p.extend(rest);
                    out.push((if prefix.is_empty() { l } else { line }, p));
                }
                // Skip to the matching close.
                let mut depth = 0usize;
                while k < toks.len() {
                    match toks[k].1 {
                        Tok::Open => depth += 1,
                        Tok::Close => {
                            depth -= 1;
                            if depth == 0 {
                                break;
                            }
                        }
                        _ => {}
                    }
                    k += 1;
                }
            }
            _ => {}
        }
        k += 1;
    }
    if !current.is_empty() {
        out.push((line, current));
    }
    out
}

/// Read a path's segments from `toks[j]` on (after `crate::` or the
/// `super::`s): identifiers joined by `::`, and a trailing group expanded.
fn path_from(toks: &[(usize, Tok)], mut j: usize) -> Vec<(usize, Vec<String>)> {
    let mut segs: Vec<String> = Vec::new();
    let line = toks.get(j).map_or(0, |t| t.0);
    loop {
        match toks.get(j) {
            Some((_, Tok::Ident(w))) => {
                segs.push(w.clone());
                if matches!(toks.get(j + 1), Some((_, Tok::Path))) {
                    j += 2;
                    continue;
                }
                return vec![(line, segs)];
            }
            Some((_, Tok::Open)) => {
                return group_paths(toks, j)
                    .into_iter()
                    .map(|(l, rest)| {
                        let mut p = segs.clone();
                        p.extend(rest);
                        (if segs.is_empty() { l } else { line }, p)
                    })
                    .collect();
            }
            // `crate::*`: a glob.
            Some((_, Tok::Other)) if segs.is_empty() => return vec![(line, vec!["*".to_string()])],
            _ => return if segs.is_empty() { Vec::new() } else { vec![(line, segs)] },
        }
    }
}

/// Names the crate goes by in this source: `crate`, and every alias of
/// `use crate as q;` or `extern crate self as q;`.
fn crate_aliases(toks: &[(usize, Tok)]) -> Vec<String> {
    let mut names = vec!["crate".to_string()];
    let word = |k: usize| match toks.get(k) {
        Some((_, Tok::Ident(w))) => Some(w.as_str()),
        _ => None,
    };
    for k in 0..toks.len() {
        let alias = match (word(k), word(k + 1), word(k + 2), word(k + 3)) {
            (Some("use"), Some("crate"), Some("as"), Some(q)) => Some(q),
            (Some("crate"), Some("self"), Some("as"), Some(q)) if k > 0 && word(k - 1) == Some("extern") => Some(q),
            _ => None,
        };
        if let Some(q) = alias {
            names.push(q.to_string());
        }
    }
    names
}

/// The paths the source of module `module` (its path from the crate root,
/// e.g. `["bridge", "events"]`) names through `crate::` (or an alias of
/// the crate) or through `super::`, each resolved from the crate root.
/// Inline `mod x { ... }` blocks deepen the path their `super`s start from.
fn uses(module: &[String], source: &str) -> Vec<Use> {
    let toks = tokens(&blank_literals(source));
    let roots = crate_aliases(&toks);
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
            Tok::Ident(w)
                if (roots.contains(w) || w == "super")
                    && matches!(toks.get(k + 1), Some((_, Tok::Path)))
                    && !matches!(k.checked_sub(1).map(|p| &toks[p].1), Some(Tok::Path)) =>
            {
                // Climb: the crate goes to the root, each `super` one level up.
                let mut base: Option<Vec<String>> = if w == "super" {
                    path.len().checked_sub(1).map(|n| path[..n].to_vec())
                } else {
                    Some(Vec::new())
                };
                let mut j = k + 2;
                while w == "super" && ident(j) == Some("super") && matches!(toks.get(j + 1), Some((_, Tok::Path))) {
                    base = base.and_then(|b| b.len().checked_sub(1).map(|n| b[..n].to_vec()));
                    j += 2;
                }
                match base {
                    Some(base) => {
                        for (l, rest) in path_from(&toks, j) {
                            if rest.first().is_some_and(|r| r == "self") && rest.len() == 1 {
                                continue;
                            }
                            let mut full = base.clone();
                            full.extend(rest.into_iter().filter(|r| r != "self"));
                            if !full.is_empty() {
                                let in_tests = path.len() > module.len() && path[module.len()..].iter().any(|m| m == "tests");
                                found.push(Use {
                                    in_tests,
                                    ..Use::new(l, full)
                                });
                            }
                        }
                    }
                    // More `super`s than levels: the compiler refuses it.
                    None => found.push(Use::new(*line, vec!["super beyond the crate root".into()])),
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

/// Macros exported at the crate root (`#[macro_export] macro_rules! m`),
/// by name, in `source`.
fn exported_macros(source: &str) -> Vec<String> {
    let toks = tokens(&blank_literals(source));
    let mut out = Vec::new();
    let mut export_seen = false;
    for k in 0..toks.len() {
        match &toks[k].1 {
            Tok::Ident(w) if w == "macro_export" => export_seen = true,
            Tok::Ident(w) if w == "macro_rules" && export_seen => {
                if let Some((_, Tok::Ident(name))) = toks.get(k + 2) {
                    out.push(name.clone());
                }
                export_seen = false;
            }
            _ => {}
        }
    }
    out
}

/// Calls `name!` of any macro in `macros` in `source`, with their lines.
fn macro_calls(source: &str, macros: &[(String, String)]) -> Vec<(usize, String)> {
    let blanked = blank_literals(source);
    let mut out = Vec::new();
    for (i, line) in blanked.lines().enumerate() {
        for (name, module) in macros {
            let call = format!("{name}!");
            let mut from = 0;
            while let Some(at) = line[from..].find(&call) {
                let start = from + at;
                let before = line[..start].chars().last();
                if !before.is_some_and(|c| c.is_alphanumeric() || c == '_') && !line[..start].ends_with("macro_rules! ") {
                    out.push((i + 1, module.clone()));
                }
                from = start + call.len();
            }
        }
    }
    out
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

/// The layer of `part` inside `module`'s own layout, if it has one:
/// `Some(None)` when the module has a layout that lacks the part.
fn sublayer_of(module: &str, part: &str) -> Option<Option<usize>> {
    let (_, layers) = SUBLAYERS.iter().find(|(m, _)| *m == module)?;
    Some(layers.iter().position(|l| l.contains(&part)))
}

/// The part of `module`'s layout a path names: its second segment when
/// that is one of the parts, else an item of the module's own file.
fn part_named(module: &str, path: &[String]) -> String {
    let Some((_, layers)) = SUBLAYERS.iter().find(|(m, _)| *m == module) else {
        return "mod".into();
    };
    match path.get(1) {
        Some(p) if layers.iter().any(|l| l.contains(&p.as_str())) => p.clone(),
        _ => "mod".into(),
    }
}

/// The rule a use from part `from_part` of `top` to a path inside `top` breaks, if any.
fn inner_rule(top: &str, from_part: &str, path: &[String]) -> Option<String> {
    let to_part = part_named(top, path);
    if to_part == from_part {
        return None;
    }
    let from_layer = match sublayer_of(top, from_part)? {
        Some(l) => l,
        None => return Some(format!("`{top}::{from_part}` is in no part of SUBLAYERS: add it")),
    };
    match sublayer_of(top, &to_part).flatten() {
        Some(to) if to < from_layer => None,
        Some(to) if to == from_layer => Some(format!(
            "`{top}::{from_part}` and `{top}::{to_part}` are peers: neither uses the other"
        )),
        Some(to) => Some(format!(
            "`{top}::{from_part}` (part {from_layer}) may not use `{top}::{to_part}` (part {to}), a part above it"
        )),
        None => Some(format!("`{top}::{to_part}` is in no part of SUBLAYERS: add it")),
    }
}

/// The rule a use from top-level module `from` (in layer `from_layer`) to
/// another top-level module breaks, if any.
fn outer_rule(from: &str, from_layer: usize, target: &str) -> Option<String> {
    if let Some((_, _, why)) = KEPT_APART.iter().find(|(user, used, _)| *user == from && *used == target) {
        return Some(format!("`{from}` may not use `{target}`: {why}"));
    }
    if NO_WIRE.contains(&from) && target == "codec" {
        return Some(format!("`{from}` names no wire type, and `codec` holds them"));
    }
    match layer_of(target) {
        Some(to) if to < from_layer => None,
        Some(to) if to == from_layer => Some(format!(
            "`{from}` and `{target}` are peers in layer {from_layer}: neither uses the other"
        )),
        Some(to) => Some(format!(
            "`{from}` (layer {from_layer}) may not use `{target}` (layer {to}), a layer above it"
        )),
        None => Some(format!("`{from}` uses `{target}`, which is in no layer")),
    }
}

/// Lines of `source` that name the MAVLink crate or a module of that name
/// (`::mavlink::`, `mavlink::`, `backend::mavlink`): a wire type.
fn wire_names(source: &str) -> Vec<usize> {
    let toks = tokens(&blank_literals(source));
    toks.iter()
        .enumerate()
        .filter(|(k, (_, t))| matches!(t, Tok::Ident(w) if w == "mavlink") && matches!(toks.get(k + 1), Some((_, Tok::Path))))
        .map(|(_, (line, _))| *line)
        .collect()
}

/// Each wrong-way use in `source` (a file of `module`), as a report line;
/// `macros`: the crate's exported macros and the modules that define them.
fn violations(display_path: &str, module: &[String], source: &str, macros: &[(String, String)]) -> Vec<String> {
    let Some(from) = module.first() else {
        // The crate root declares the modules; it sits above them all.
        return Vec::new();
    };
    let Some(from_layer) = layer_of(from) else {
        return vec![format!(
            "{display_path}: module `{from}` is in no layer: add it to LAYERS (and README's layout)"
        )];
    };
    let from_part = module.get(1).map_or("mod", |p| p.as_str());
    let lines: Vec<&str> = source.lines().collect();
    let text = |line: usize| lines.get(line.wrapping_sub(1)).map_or("", |l| l.trim());
    let mut out = Vec::new();
    for u in uses(module, source) {
        let rule = if u.path == ["*"] {
            Some("a glob of the crate root hides which layers the file uses; name the modules".to_string())
        } else if &u.target == from {
            if u.in_tests {
                None
            } else {
                inner_rule(from, from_part, &u.path)
            }
        } else {
            outer_rule(from, from_layer, &u.target)
        };
        if let Some(rule) = rule {
            let report = format!("{display_path}:{}: {rule}: {}", u.line, text(u.line));
            // A group naming a module twice on a line is one wrong-way use.
            if !out.contains(&report) {
                out.push(report);
            }
        }
    }
    for (line, defined_in) in macro_calls(source, macros) {
        if &defined_in != from {
            if let Some(rule) = outer_rule(from, from_layer, &defined_in) {
                out.push(format!("{display_path}:{line}: {rule} (an exported macro): {}", text(line)));
            }
        }
    }
    if NO_WIRE.contains(&from.as_str()) {
        for line in wire_names(source) {
            out.push(format!(
                "{display_path}:{line}: `{from}` names no wire type (the runtime drives the vehicle traits of `backend`): {}",
                text(line)
            ));
        }
    }
    out
}

/// Every file under `src/` with its module path, but the binary's root.
fn modules(src: &Path) -> Vec<(PathBuf, Vec<String>, String)> {
    let mut files = Vec::new();
    sources(src, &mut files);
    files
        .into_iter()
        .filter_map(|f| {
            let rel = f.strip_prefix(src).expect("under src").to_path_buf();
            // The binary's root: `crate` there is the binary, which uses the library by name.
            if rel == Path::new("main.rs") {
                return None;
            }
            let source = std::fs::read_to_string(&f).unwrap_or_else(|e| panic!("read {}: {e}", f.display()));
            let module = module_of(&rel);
            Some((rel, module, source))
        })
        .collect()
}

#[test]
fn no_module_imports_a_layer_above_its_own() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let files = modules(&src);
    let macros: Vec<(String, String)> = files
        .iter()
        .flat_map(|(_, module, source)| {
            let top = module.first().cloned().unwrap_or_default();
            exported_macros(source).into_iter().map(move |m| (m, top.clone()))
        })
        .collect();
    let mut bad = Vec::new();
    let mut seen_modules = BTreeSet::new();
    let mut seen_parts = BTreeSet::new();
    let mut paths_read = 0;
    for (rel, module, source) in &files {
        if let Some(top) = module.first() {
            seen_modules.insert(top.clone());
            seen_parts.insert((top.clone(), module.get(1).cloned().unwrap_or_else(|| "mod".into())));
        }
        paths_read += uses(module, source).len();
        bad.extend(violations(&format!("src/{}", rel.display()), module, source, &macros));
    }
    // The scan saw the tree (hundreds of crate paths), not an empty directory.
    assert!(paths_read > 600, "only {paths_read} crate paths found under {}", src.display());
    let declared: BTreeSet<String> = LAYERS.iter().flat_map(|l| l.iter().map(|m| m.to_string())).collect();
    for gone in declared.difference(&seen_modules) {
        bad.push(format!("LAYERS names `{gone}`, which src/ no longer has"));
    }
    for (top, layers) in SUBLAYERS {
        for part in layers.iter().flat_map(|l| l.iter()) {
            if !seen_parts.contains(&(top.to_string(), part.to_string())) {
                bad.push(format!("SUBLAYERS names `{top}::{part}`, which src/ no longer has"));
            }
        }
    }
    for (top, part) in &seen_parts {
        if sublayer_of(top, part) == Some(None) {
            bad.push(format!("src/{top}/{part}: `{top}::{part}` is in no part of SUBLAYERS: add it"));
        }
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
    below(
        &["config", "link", "log"],
        &["bridge", "web", "doctor", "sitl", "backend", "ground", "mission"],
    );
    below(&["mission"], &["sitl", "backend", "ground", "bridge", "doctor"]);
    below(&["backend"], &["ground", "bridge"]);
    below(&["ground"], &["bridge"]);
    // The seam and the simulator are peers: neither leans on the other.
    assert_eq!(at("sitl"), at("backend"), "{}", order_text());
    // The preflight checks fly nothing: they sit beside the runtime, not on it.
    assert_eq!(at("doctor"), at("bridge"), "{}", order_text());
}

// The scanner itself: what it must see and what it must not.

/// The top-level modules other than its own that a source names, with lines.
fn targets(module: &[&str], source: &str) -> Vec<(usize, String)> {
    let module: Vec<String> = module.iter().map(|s| s.to_string()).collect();
    uses(&module, source)
        .into_iter()
        .filter(|u| u.target != module[0])
        .map(|u| (u.line, u.target))
        .fold(Vec::new(), |mut out, t| {
            // A group naming one module twice on a line names it once.
            if out.last() != Some(&t) {
                out.push(t);
            }
            out
        })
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

fn scratch(path: &str, source: &str) -> Vec<String> {
    let module = module_of(Path::new(path.trim_start_matches("src/")));
    violations(path, &module, source, &[("each".to_string(), "backend".to_string())])
}

#[test]
fn a_scratch_import_breaks_each_rule() {
    let one = |path: &str, source: &str, rule: &str| {
        let v = scratch(path, source);
        assert_eq!(v.len(), 1, "{path}: {source}: {v:?}");
        assert!(v[0].starts_with(&format!("{path}:")) && v[0].contains(rule), "{path}: {}", v[0]);
    };
    // A layer above.
    one(
        "src/log/timing.rs",
        "use super::LatencyStats;\nuse crate::bridge::events::EventKind;\n",
        "`log` (layer 5) may not use `bridge` (layer 9), a layer above it",
    );
    // Peers: the simulator and the seam, the runtime and the doctor, bench and sim.
    one(
        "src/backend/mavlink/px4.rs",
        "use crate::sitl::px4::Px4Mode;",
        "`backend` and `sitl` are peers",
    );
    one("src/sitl/px4.rs", "use crate::backend::Vehicle;", "`sitl` and `backend` are peers");
    one(
        "src/doctor/checks.rs",
        "use crate::bridge::Bridge;",
        "`doctor` and `bridge` are peers",
    );
    one("src/sim.rs", "use crate::bench::x;", "peers");
    // Kept apart although the order allows it.
    one("src/web/feed.rs", "use crate::sitl::SitlHandle;", "`web` may not use `sitl`");
    one("src/web/feed.rs", "use crate::ground::GroundStation;", "`web` may not use `ground`");
    // Inside a module's own layout: a part above, a peer part, a part in no layout.
    one(
        "src/ground/table.rs",
        "use super::station::GroundStation;",
        "`ground::table` (part 2) may not use `ground::station` (part 9), a part above it",
    );
    one(
        "src/ground/udp.rs",
        "use crate::ground::tcp::TcpEndpoint;",
        "`ground::udp` and `ground::tcp` are peers",
    );
    one("src/bridge/tick.rs", "use super::sequencer::Sequencer;", "a part above it");
    one(
        "src/backend/ardrone/vehicle.rs",
        "use crate::backend::mavlink::MavClient;",
        "`backend::ardrone` and `backend::mavlink` are peers",
    );
    one("src/mission/segments.rs", "use super::control::FlightControl;", "a part above it");
    one(
        "src/ground/scratch.rs",
        "use super::frame::AnyFrame;",
        "`ground::scratch` is in no part of SUBLAYERS",
    );
    // Through a group, a nested group, an alias of the crate, a glob, a macro.
    let group = scratch("src/core/frames.rs", "use crate::{config::Limits, link::{LinkUrl, X}};");
    assert_eq!(group.len(), 2, "{group:?}");
    assert!(
        group[0].contains("may not use `config`") && group[1].contains("may not use `link`"),
        "{group:?}"
    );
    one(
        "src/codec/words.rs",
        "use crate as q;\nfn f() { q::bridge::fly(); }",
        "may not use `bridge`",
    );
    one("src/config/mod.rs", "use crate::*;", "a glob of the crate root");
    one(
        "src/core/model.rs",
        "fn f() { each!(x); }",
        "`core` (layer 0) may not use `backend` (layer 7), a layer above it (an exported macro)",
    );
    // The runtime names no wire type.
    one(
        "src/bridge/tick.rs",
        "use ::mavlink::dialects::common::MavMessage;",
        "`bridge` names no wire type",
    );
    one(
        "src/mission/control.rs",
        "fn f(m: &crate::codec::ardrone::at::AtCommand) {}",
        "`mission` names no wire type, and `codec` holds them",
    );
    // And what is allowed stays allowed.
    assert!(scratch("src/log/timing.rs", "use crate::codec::mavlink::Frame;\n").is_empty());
    assert!(scratch(
        "src/ground/station.rs",
        "use super::outbox::Outbox;\nuse super::GcsError;\nuse crate::backend::Vehicle;"
    )
    .is_empty());
    assert!(scratch("src/bridge/sequencer.rs", "use super::tick::Tick;\nuse crate::ground::TapSlot;").is_empty());
    assert!(scratch("src/core/model.rs", "mod tests {\n    use super::*;\n}\n").is_empty());
    // A module's tests may use any of its parts, not a layer above it.
    assert!(scratch("src/ground/table.rs", "mod tests {\n    use crate::ground::station::X;\n}\n").is_empty());
    assert_eq!(
        scratch("src/ground/table.rs", "mod tests {\n    use crate::bridge::X;\n}\n").len(),
        1
    );
}

#[test]
fn the_scanner_reads_aliases_globs_and_exported_macros() {
    let src = "use crate as q;\nfn f() { q::web::serve(); crate::link::x(); }\n";
    assert_eq!(targets(&["bench"], src), [(2, "web".to_string()), (2, "link".to_string())]);
    let src = "extern crate self as me;\nuse me::{sitl, web::Y};\n";
    assert_eq!(targets(&["bench"], src), [(2, "sitl".to_string()), (2, "web".to_string())]);
    assert_eq!(uses(&["log".to_string()], "use crate::*;")[0].path, ["*"]);
    // Full paths inside a module: its parts are read too.
    let u = uses(
        &["ground".to_string(), "station".to_string()],
        "use super::{outbox::Outbox, router::{GcsRouter, AUTOPILOT}};",
    );
    let paths: Vec<String> = u.iter().map(|u| u.path.join("::")).collect();
    assert_eq!(
        paths,
        ["ground::outbox::Outbox", "ground::router::GcsRouter", "ground::router::AUTOPILOT"]
    );
    assert_eq!(
        exported_macros("#[macro_export]\nmacro_rules! each { () => {} }\nmacro_rules! local { () => {} }"),
        ["each"]
    );
    let calls = macro_calls(
        "fn f() { each!(a); my_each!(b); \"each!(c)\"; }",
        &[("each".into(), "backend".into())],
    );
    assert_eq!(calls, [(1, "backend".to_string())]);
}
