//! The repository's top level is part of the contract: exactly the workspace
//! manifest, the three product crates, `tests/`, `benches/`, the README and changelog, the
//! study files and their results, plus CI, docs and examples. This test keeps stray
//! top-level files from creeping in.

use std::collections::BTreeSet;

#[test]
fn top_level_holds_exactly_the_agreed_entries() {
    let root = env!("CARGO_MANIFEST_DIR");
    let allowed: BTreeSet<&str> = [
        "Cargo.toml",
        "Cargo.lock",
        "agtrl-core",
        "agtrl-train",
        "agtrl-export",
        "tests",
        "benches",
        "README.md",
        "CHANGELOG.md",
        // experiment grids (`agtrl study`) and the results committed from them
        "studies",
        "results",
        // allowed extras: CI, docs, examples, licences, tool config
        ".ci",
        "docs",
        "examples",
        "LICENSE-MIT",
        "LICENSE-APACHE",
        "rustfmt.toml",
        "clippy.toml",
        // not tracked by git, but present in a working tree
        ".git",
        ".gitignore",
        "target",
        "runs",
    ]
    .into_iter()
    .collect();
    let mut unexpected = Vec::new();
    for entry in std::fs::read_dir(root).expect("read repo root") {
        let name = entry.expect("dir entry").file_name();
        let name = name.to_string_lossy().into_owned();
        if !allowed.contains(name.as_str()) {
            unexpected.push(name);
        }
    }
    assert!(
        unexpected.is_empty(),
        "unexpected top-level entries: {unexpected:?}"
    );
    for required in [
        "agtrl-core",
        "agtrl-train",
        "agtrl-export",
        "tests",
        "benches",
    ] {
        assert!(
            std::path::Path::new(root).join(required).is_dir(),
            "missing {required}/"
        );
    }
}
