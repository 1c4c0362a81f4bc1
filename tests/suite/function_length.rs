//! No function in `src/` is longer than `MAX_LINES` lines, counted from its
//! `fn` line to its closing brace. A long function fails here with its file,
//! line, name and length; run with `-- --nocapture` to see the ten longest
//! (the function-length listing):
//!
//! ```text
//! cargo test --release --test suite function_length -- --nocapture
//! ```
//!
//! The scan is textual, as in `layering.rs`: comments, strings and
//! character literals are blanked first (a `{` in a message or a doc is no
//! brace), then each `fn` item's body is found by brace matching. A nested
//! `fn` is listed on its own and also counts in the body around it.

use super::source_text::{blank_literals, sources};
use std::path::Path;

/// The longest body a function may have, in lines.
const MAX_LINES: usize = 120;

/// One function found in a source: where its `fn` is, its name, its length
/// in lines (the `fn` line through the line of the closing brace).
#[derive(Debug, Clone, PartialEq, Eq)]
struct Func {
    line: usize,
    name: String,
    lines: usize,
}

/// Every `fn` item with a body in `source`, in order of its `fn` line.
fn functions(source: &str) -> Vec<Func> {
    let code: Vec<char> = blank_literals(source).chars().collect();
    // The line of each character, so a position converts to a line at once.
    let mut line_at = Vec::with_capacity(code.len() + 1);
    let mut line = 1;
    for ch in &code {
        line_at.push(line);
        if *ch == '\n' {
            line += 1;
        }
    }
    line_at.push(line);
    let is_ident = |ch: char| ch.is_alphanumeric() || ch == '_';
    let mut found = Vec::new();
    let mut i = 0;
    while i < code.len() {
        if !is_ident(code[i]) {
            i += 1;
            continue;
        }
        let start = i;
        while i < code.len() && is_ident(code[i]) {
            i += 1;
        }
        // `$` before the word: a macro's metavariable, not the keyword.
        let word: String = code[start..i].iter().collect();
        if word != "fn" || (start > 0 && code[start - 1] == '$') {
            continue;
        }
        if let Some(f) = function_at(&code, &line_at, start, i) {
            found.push(f);
        }
    }
    found
}

/// The function whose `fn` keyword spans `code[fn_at..after]`, if a name
/// follows it (a `fn(u8) -> u8` type has none) and it has a body (a trait
/// method's declaration ends in `;`).
fn function_at(code: &[char], line_at: &[usize], fn_at: usize, after: usize) -> Option<Func> {
    let mut k = after;
    while k < code.len() && code[k].is_whitespace() {
        k += 1;
    }
    let name_start = k;
    while k < code.len() && (code[k].is_alphanumeric() || code[k] == '_' || (k == name_start && code[k] == '$')) {
        k += 1;
    }
    if k == name_start || code[name_start].is_ascii_digit() {
        return None;
    }
    let name: String = code[name_start..k].iter().collect();
    // The signature: parentheses and brackets may hold `;` (`[u8; 4]`), so
    // the body's `{` or the declaration's `;` is the first at depth 0.
    let mut depth = 0i64;
    let open = loop {
        match code.get(k)? {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ';' if depth == 0 => return None,
            '{' if depth == 0 => break k,
            _ => {}
        }
        k += 1;
    };
    let mut braces = 0i64;
    let close = (open..code.len()).find(|&j| {
        match code[j] {
            '{' => braces += 1,
            '}' => braces -= 1,
            _ => {}
        }
        braces == 0
    })?;
    Some(Func {
        line: line_at[fn_at],
        name,
        lines: line_at[close] - line_at[fn_at] + 1,
    })
}

#[test]
fn no_function_in_src_is_over_the_limit() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    sources(&root.join("src"), &mut files);
    let mut all: Vec<(String, Func)> = Vec::new();
    for f in &files {
        let rel = f.strip_prefix(root).expect("under the crate").display().to_string();
        let source = std::fs::read_to_string(f).unwrap_or_else(|e| panic!("read {}: {e}", f.display()));
        all.extend(functions(&source).into_iter().map(|func| (rel.clone(), func)));
    }
    // The scan saw the tree (thousands of functions), not an empty directory.
    assert!(all.len() > 1000, "only {} functions found under src/", all.len());
    all.sort_by(|a, b| b.1.lines.cmp(&a.1.lines).then_with(|| a.0.cmp(&b.0)).then(a.1.line.cmp(&b.1.line)));
    let show = |(path, f): &(String, Func)| format!("{path}:{} {} {} lines", f.line, f.name, f.lines);
    println!("the ten longest functions of {} in src/:", all.len());
    for entry in all.iter().take(10) {
        println!("  {}", show(entry));
    }
    let long: Vec<String> = all.iter().filter(|(_, f)| f.lines > MAX_LINES).map(show).collect();
    assert!(
        long.is_empty(),
        "{} functions over {MAX_LINES} lines (split them into a function per step):\n  {}",
        long.len(),
        long.join("\n  ")
    );
}

// The scanner itself.

fn found(source: &str) -> Vec<(usize, String, usize)> {
    functions(source).into_iter().map(|f| (f.line, f.name, f.lines)).collect()
}

#[test]
fn the_scanner_matches_nested_braces_and_closures() {
    let src = concat!(
        "fn outer(x: u8) -> u8 {\n", // 1
        "    let f = |y: u8| { y + 1 };\n",
        "    if x > 0 {\n",
        "        match x { 1 => { 2 } _ => 3 }\n",
        "    } else { 0 }\n",
        "}\n", // 6
        "fn one_line() {}\n",
    );
    assert_eq!(found(src), [(1, "outer".into(), 6), (7, "one_line".into(), 1)]);
}

#[test]
fn the_scanner_ignores_braces_in_strings_chars_and_comments() {
    let src = concat!(
        "fn f() -> String {\n",
        "    let a = \"{{ not a brace\";\n",
        "    let b = r#\"} \"# ;\n",
        "    let c = '{';\n",
        "    // } a comment\n",
        "    /* } } */\n",
        "    format!(\"{a}{b}{c}\")\n",
        "}\n",
        "fn g<'a>(s: &'a str) -> &'a str { s }\n",
    );
    assert_eq!(found(src), [(1, "f".into(), 8), (9, "g".into(), 1)]);
}

#[test]
fn the_scanner_reads_impls_traits_and_fn_types() {
    let src = concat!(
        "trait T {\n",
        "    fn declared(&self, buf: [u8; 4]) -> u8;\n",
        "    fn provided(&self) -> u8 {\n",
        "        1\n",
        "    }\n",
        "}\n",
        "impl S {\n",
        "    pub fn method(&self, cb: fn(u8) -> u8) -> u8\n",
        "    where\n",
        "        Self: Sized,\n",
        "    {\n",
        "        fn inner() {}\n",
        "        cb(0)\n",
        "    }\n",
        "}\n",
        "type F = fn(u8);\n",
    );
    assert_eq!(
        found(src),
        [(3, "provided".into(), 3), (8, "method".into(), 7), (12, "inner".into(), 1)]
    );
}

#[test]
fn a_function_over_the_limit_is_counted_from_fn_to_its_brace() {
    let body: String = (0..MAX_LINES).map(|i| format!("    let _x{i} = {i};\n")).collect();
    let src = format!("/// doc\n#[inline]\nfn long() {{\n{body}}}\n");
    let f = functions(&src);
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!((f[0].line, f[0].lines), (3, MAX_LINES + 2));
    assert!(f[0].lines > MAX_LINES);
}
