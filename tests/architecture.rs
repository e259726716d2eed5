//! The shape of the code base, checked: no source file over 700 lines (test modules apart),
//! no function over 120 lines, and no import cycle between the library's modules
//! (docs/architecture.md shows the layers these checks keep).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const MAX_FILE_LINES: usize = 700;
const MAX_FN_LINES: usize = 120;

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("read src")
        .map(|e| e.expect("entry").path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// Whether a file is a test module (`tests.rs`, or a file under a `tests/` folder).
fn is_test_file(p: &Path) -> bool {
    p.file_name().is_some_and(|n| n == "tests.rs") || p.components().any(|c| c.as_os_str() == "tests")
}

/// The lines of a file before its `#[cfg(test)] mod tests { ... }` block, if it has one.
fn non_test_lines(text: &str) -> usize {
    let lines: Vec<&str> = text.lines().collect();
    for (i, l) in lines.iter().enumerate() {
        if l.trim() == "#[cfg(test)]"
            && lines
                .get(i + 1)
                .is_some_and(|n| n.trim_start().starts_with("mod tests {"))
        {
            return i;
        }
    }
    lines.len()
}

#[test]
fn no_source_file_is_over_700_lines_tests_apart() {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    let long: Vec<String> = files
        .iter()
        .filter(|p| !is_test_file(p))
        .filter_map(|p| {
            let n = non_test_lines(&std::fs::read_to_string(p).expect("read"));
            (n > MAX_FILE_LINES).then(|| format!("{}: {n} lines", p.display()))
        })
        .collect();
    assert!(
        long.is_empty(),
        "files over {MAX_FILE_LINES} lines:\n{}",
        long.join("\n")
    );
}

/// Every `fn` whose body runs from its signature to the closing brace at the same indent.
fn function_lengths(text: &str) -> Vec<(usize, usize, String)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let t = l.trim_start();
        let indent = &l[..l.len() - t.len()];
        let sig = t
            .strip_prefix("pub(crate) ")
            .or_else(|| t.strip_prefix("pub(super) "))
            .or_else(|| t.strip_prefix("pub "))
            .unwrap_or(t);
        let sig = sig.strip_prefix("const ").unwrap_or(sig);
        let sig = sig.strip_prefix("unsafe ").unwrap_or(sig);
        let Some(rest) = sig.strip_prefix("fn ") else { continue };
        let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        if t.ends_with(';') {
            continue; // a trait method without a body
        }
        let close = format!("{indent}}}");
        if let Some(end) = lines[i + 1..].iter().position(|x| *x == close) {
            out.push((i + 1, end + 2, name));
        }
    }
    out
}

#[test]
fn no_function_is_over_120_lines() {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    let mut long = Vec::new();
    for p in &files {
        let text = std::fs::read_to_string(p).expect("read");
        for (line, len, name) in function_lengths(&text) {
            if len > MAX_FN_LINES {
                long.push(format!("{}:{line} {name}: {len} lines", p.display()));
            }
        }
    }
    assert!(
        long.is_empty(),
        "functions over {MAX_FN_LINES} lines:\n{}",
        long.join("\n")
    );
}

/// The library module a file is: `src/a/b.rs` and `src/a/b/mod.rs` are `a::b`.
fn module_of(p: &Path) -> Option<String> {
    let rel = p.strip_prefix(src()).ok()?;
    let mut parts: Vec<String> = rel.iter().map(|c| c.to_string_lossy().into_owned()).collect();
    let last = parts.pop()?;
    let stem = last.strip_suffix(".rs")?;
    if stem != "mod" && stem != "lib" {
        parts.push(stem.to_string());
    }
    Some(parts.join("::"))
}

/// The modules a file refers to through `crate::` paths (test modules left out: they may
/// use anything), cut to the deepest module that exists.
fn references(text: &str, modules: &BTreeSet<String>) -> BTreeSet<String> {
    let body = &text[..text
        .lines()
        .take(non_test_lines(text))
        .map(|l| l.len() + 1)
        .sum::<usize>()
        .min(text.len())];
    let mut out = BTreeSet::new();
    let mut rest = body;
    while let Some(at) = rest.find("crate::") {
        rest = &rest[at + "crate::".len()..];
        let path: String = rest
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
            .collect();
        let segs: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
        for n in (1..=segs.len()).rev() {
            let m = segs[..n].join("::");
            if modules.contains(&m) {
                out.insert(m);
                break;
            }
        }
        // `use crate::a::{b, c::d}`: the braces name submodules of `a` too.
        if let Some(brace) = rest.strip_prefix(path.as_str()).and_then(|r| r.strip_prefix('{')) {
            let inner: String = brace.chars().take_while(|c| *c != '}').collect();
            for item in inner.split(',') {
                let item = item.trim();
                let head = item.split("::").next().unwrap_or("");
                let base = path.trim_end_matches(':');
                let m = format!("{base}::{head}");
                if modules.contains(&m) {
                    out.insert(m);
                }
            }
        }
    }
    out
}

#[test]
fn no_import_cycle_between_modules() {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    let files: Vec<PathBuf> = files
        .into_iter()
        .filter(|p| !is_test_file(p) && !p.ends_with("main.rs"))
        .collect();
    let modules: BTreeSet<String> = files
        .iter()
        .filter_map(|p| module_of(p))
        .filter(|m| !m.is_empty())
        .collect();
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for p in &files {
        let Some(m) = module_of(p).filter(|m| !m.is_empty()) else {
            continue;
        };
        let text = std::fs::read_to_string(p).expect("read");
        let refs = references(&text, &modules)
            .into_iter()
            // A module may use its own children and its parent's items (`super`-like
            // re-exports): only edges between modules that are not nested count.
            .filter(|r| !(r.starts_with(&format!("{m}::")) || m.starts_with(&format!("{r}::")) || *r == m))
            .collect();
        graph.insert(m, refs);
    }
    // Depth-first search for a back edge.
    fn visit(
        n: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(n.to_string(), 1);
        stack.push(n.to_string());
        for next in graph.get(n).into_iter().flatten() {
            match state.get(next.as_str()).copied().unwrap_or(0) {
                1 => {
                    let from = stack.iter().position(|s| s == next).unwrap_or(0);
                    let mut cycle = stack[from..].to_vec();
                    cycle.push(next.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(next, graph, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(n.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in graph.keys() {
        if state.get(n.as_str()).copied().unwrap_or(0) == 0 {
            let mut stack = Vec::new();
            if let Some(cycle) = visit(n, &graph, &mut state, &mut stack) {
                panic!("import cycle: {}", cycle.join(" -> "));
            }
        }
    }
}

#[test]
fn the_checks_see_what_they_check() {
    // The parsers above on a known text, so that a change to them cannot make the real
    // checks pass vacuously.
    let text = "fn a() {\n    x();\n}\n\npub fn b() {\n}\n#[cfg(test)]\nmod tests {\n}\n";
    let fns = function_lengths(text);
    assert_eq!(fns, vec![(1, 3, "a".into()), (5, 2, "b".into())]);
    assert_eq!(non_test_lines(text), 6);
    let modules: BTreeSet<String> = ["a", "a::b", "c"].iter().map(|s| s.to_string()).collect();
    let refs = references("use crate::a::{b::X, Y};\nuse crate::c::Z;\n", &modules);
    assert_eq!(refs, ["a", "a::b", "c"].iter().map(|s| s.to_string()).collect());
}
