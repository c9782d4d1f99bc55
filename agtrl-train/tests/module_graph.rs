//! agtrl-train's modules import one way: the graph of its top-level modules, built from the
//! `crate::<module>` and `super::` paths in `src/**/*.rs` (comments ignored, `src/bin`
//! excluded: the binary is not a module of the library), has no cycle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Every `.rs` file under `dir`, recursively, sorted.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("directory entry").path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The file's module path below the crate root: `src/run.rs` → `[run]`,
/// `src/vd/mod.rs` → `[vd]`, `src/vd/learner.rs` → `[vd, learner]`, `src/lib.rs` → `[]`.
fn module_path(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).expect("file under src");
    let mut parts: Vec<String> = rel
        .iter()
        .map(|c| c.to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().expect("file name");
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" && stem != "lib" {
        parts.push(stem.to_string());
    }
    parts
}

/// The source with `//` comments (line, doc) and `/* */` comments removed; string literals
/// are kept as they are (a `//` inside one is not a comment).
fn strip_comments(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    let (mut i, mut in_str) = (0, false);
    while i < b.len() {
        let c = b[i];
        if in_str {
            if c == b'\\' && i + 1 < b.len() {
                out.push_str(&text[i..i + 2]);
                i += 2;
                continue;
            }
            if c == b'"' {
                in_str = false;
            }
        } else if c == b'"' {
            in_str = true;
        } else if c == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
            continue;
        } else if c == b'/' && b.get(i + 1) == Some(&b'*') {
            i += 2;
            while i + 1 < b.len() && !(b[i] == b'*' && b[i + 1] == b'/') {
                i += 1;
            }
            i += 2;
            continue;
        }
        // Copy one whole UTF-8 character.
        let len = text[i..].chars().next().map_or(1, char::len_utf8);
        out.push_str(&text[i..i + len]);
        i += len;
    }
    out
}

fn ident_at(s: &str) -> &str {
    let end = s
        .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .unwrap_or(s.len());
    &s[..end]
}

/// The first path segments named after `crate::` / `super::`…: `crate::a::b` → `a`,
/// `crate::{a, b::c}` → `a`, `b`. For `super::`, `here` is the file's module path; the
/// result is the top-level module the path lands in.
fn referenced_modules(code: &str, here: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    let bytes = code.as_bytes();
    let mut i = 0;
    while i < code.len() {
        let rest = &code[i..];
        let preceded_by_ident =
            i > 0 && (bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
        let (base, after): (Vec<String>, &str) =
            if !preceded_by_ident && let Some(r) = rest.strip_prefix("crate::") {
                (Vec::new(), r)
            } else if !preceded_by_ident && rest.starts_with("super::") {
                let mut r = rest;
                let mut up = 0;
                while let Some(x) = r.strip_prefix("super::") {
                    r = x;
                    up += 1;
                }
                (here[..here.len().saturating_sub(up)].to_vec(), r)
            } else {
                i += rest.chars().next().map_or(1, char::len_utf8);
                continue;
            };
        let names: Vec<&str> = if let Some(group) = after.strip_prefix('{') {
            // Top-level items of a `{..}` group.
            let mut depth = 1;
            let mut names = vec![ident_at(group.trim_start())];
            for (k, ch) in group.char_indices() {
                match ch {
                    '{' => depth += 1,
                    '}' => {
                        depth -= 1;
                        if depth == 0 {
                            break;
                        }
                    }
                    ',' if depth == 1 => names.push(ident_at(group[k + 1..].trim_start())),
                    _ => {}
                }
            }
            names
        } else {
            vec![ident_at(after)]
        };
        for n in names {
            let top = match base.first() {
                Some(t) => t.clone(),
                None => n.to_string(),
            };
            if !top.is_empty() {
                out.push(top);
            }
        }
        i += rest.len() - after.len();
    }
    out
}

/// Module → the other top-level modules it refers to.
fn module_graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let files: Vec<PathBuf> = files
        .into_iter()
        .filter(|f| !f.starts_with(src.join("bin")))
        .collect();
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in &files {
        let path = module_path(&src, f);
        if let Some(top) = path.first() {
            graph.entry(top.clone()).or_default();
        }
    }
    let modules: BTreeSet<String> = graph.keys().cloned().collect();
    for f in &files {
        let path = module_path(&src, f);
        let Some(top) = path.first() else {
            continue; // lib.rs declares the modules.
        };
        let text = std::fs::read_to_string(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        for m in referenced_modules(&strip_comments(&text), &path) {
            if m != *top && modules.contains(&m) {
                graph.entry(top.clone()).or_default().insert(m);
            }
        }
    }
    graph
}

/// A cycle of `graph` (first module repeated at the end), if any.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(m.to_string(), 1);
        stack.push(m.to_string());
        for n in graph.get(m).into_iter().flatten() {
            match state.get(n.as_str()).copied().unwrap_or(0) {
                1 => {
                    let start = stack.iter().position(|s| s == n).expect("on the stack");
                    let mut cycle = stack[start..].to_vec();
                    cycle.push(n.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(n, graph, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(m.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in graph.keys() {
        if state.get(m.as_str()).copied().unwrap_or(0) == 0 {
            let mut stack = Vec::new();
            if let Some(c) = visit(m, graph, &mut state, &mut stack) {
                return Some(c);
            }
        }
    }
    None
}

fn edges(graph: &BTreeMap<String, BTreeSet<String>>) -> String {
    graph
        .iter()
        .map(|(m, deps)| {
            format!(
                "{m} -> {}",
                deps.iter().cloned().collect::<Vec<_>>().join(" ")
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn the_parser_sees_paths_and_groups() {
    let here = vec!["vd".to_string(), "learner".to_string()];
    let code = strip_comments(
        "use crate::{config::Algo, data::{Dims, to_vec}};\n\
         // use crate::cli::x;\n\
         /// [`crate::bc::warm_start`]\n\
         let s = \"// not a comment\"; let x = crate::run::files::MODEL;\n\
         use super::mixer::Src; use super::super::store::write_atomic; notcrate::plot::x;",
    );
    let mut got = referenced_modules(&code, &here);
    got.sort();
    assert_eq!(got, ["config", "data", "run", "store", "vd"]);
}

#[test]
fn the_module_graph_has_no_cycle() {
    let graph = module_graph();
    // The graph is really read: the learner seam uses the model and the run folder the seam.
    assert!(graph["training"].contains("model"), "{}", edges(&graph));
    assert!(graph["run"].contains("training"), "{}", edges(&graph));
    if let Some(cycle) = find_cycle(&graph) {
        panic!(
            "agtrl-train's modules import in a circle: {}\nthe graph:\n{}",
            cycle.join(" -> "),
            edges(&graph)
        );
    }
}

#[test]
fn config_is_a_leaf_and_the_cli_is_the_top() {
    let graph = module_graph();
    // `config` imports only modules that import nothing of this crate.
    for m in &graph["config"] {
        assert!(
            graph[m].is_empty(),
            "config imports {m}, which imports {:?}",
            graph[m]
        );
    }
    for (m, deps) in &graph {
        assert!(!deps.contains("cli"), "{m} imports cli");
    }
}

/// The module picture in the crate docs (`src/lib.rs`): each module's (line, position).
fn picture() -> BTreeMap<String, (usize, usize)> {
    let lib = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs"))
        .expect("src/lib.rs");
    let start = lib
        .find("# How the modules depend on each other")
        .expect("the crate docs have the module picture");
    let block = lib[start..]
        .split("//! ```text\n")
        .nth(1)
        .and_then(|b| b.split("//! ```\n").next())
        .expect("the picture is a text block");
    let mut rank = BTreeMap::new();
    for (line, text) in block.lines().enumerate() {
        let text = text.trim_start_matches("//!").trim();
        let names = text.split("  ").next().unwrap_or("");
        for (pos, name) in names.split(" · ").enumerate() {
            let prev = rank.insert(name.trim().to_string(), (line, pos));
            assert!(prev.is_none(), "{name} is twice in the picture");
        }
    }
    rank
}

#[test]
fn the_crate_docs_picture_is_true() {
    let graph = module_graph();
    let rank = picture();
    let drawn: BTreeSet<&String> = rank.keys().collect();
    let real: BTreeSet<&String> = graph.keys().collect();
    assert_eq!(drawn, real, "the picture's modules are the crate's");
    for (m, deps) in &graph {
        for d in deps {
            assert!(
                rank[d] > rank[m],
                "{m} imports {d}, which the picture in src/lib.rs draws above or left of it"
            );
        }
    }
}
