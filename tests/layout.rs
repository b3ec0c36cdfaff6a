//! The layout of the workspace is what ARCHITECTURE.md says: for every crate of its code map, no
//! crate named in the "knows nothing about" column is among its dependencies, direct or through
//! another crate (as `cargo tree` resolves them from the committed `Cargo.lock`). And the wire,
//! the leaf, uses nothing of ours at all.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ sits in the workspace root")
}

/// What `krate` depends on, directly or through another crate, on this platform: the names
/// `cargo tree` gives for its normal (not dev, not build) dependencies, from the committed lock.
fn closure(krate: &str) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args(["tree", "--frozen", "-e", "normal", "--prefix", "none", "-p", krate])
        .current_dir(root())
        .output()
        .expect("cargo runs");
    assert!(out.status.success(), "cargo tree -p {krate}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .skip(1)
        .filter_map(|l| l.split(' ').next().map(str::to_string))
        .collect()
}

/// The workspace's crates of ours (not this test crate), each in the folder of its name: the
/// `members` of the root Cargo.toml, so a crate added there is checked here without an edit.
fn ours() -> Vec<String> {
    let toml = std::fs::read_to_string(root().join("Cargo.toml")).expect("Cargo.toml");
    let line = toml.lines().find(|l| l.trim_start().starts_with("members")).expect("Cargo.toml lists members");
    let members: Vec<String> =
        line.split('"').skip(1).step_by(2).filter(|m| *m != "tests").map(str::to_string).collect();
    assert!(members.len() >= 9, "members parsed from {line:?}: {members:?}");
    members
}

/// The code map's rows: crate → the crates it knows nothing about.
fn code_map() -> Vec<(String, Vec<String>)> {
    let text = std::fs::read_to_string(root().join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    let section = text.split("## Code map").nth(1).expect("ARCHITECTURE.md has a code map");
    let ticked = |cell: &str| -> Vec<String> { cell.split('`').skip(1).step_by(2).map(str::to_string).collect() };
    section
        .lines()
        .take_while(|l| !l.starts_with("## "))
        .filter(|l| l.starts_with("| `"))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').collect();
            let name = ticked(cells[1]).into_iter().next().expect("a row names its crate");
            (name, ticked(cells[cells.len() - 2]))
        })
        .collect()
}

#[test]
fn no_crate_depends_on_what_architecture_md_says_it_knows_nothing_about() {
    let rows = code_map();
    let names: Vec<&str> = rows.iter().map(|(n, _)| n.as_str()).collect();
    for c in &ours() {
        assert!(names.contains(&c.as_str()), "ARCHITECTURE.md's code map has no row for `{c}`: {names:?}");
    }
    let mut wrong = Vec::new();
    for (name, unknown) in &rows {
        if name == "integration" {
            continue; // the tests, not a layer
        }
        let deps = closure(name);
        for u in unknown {
            if deps.contains(u) {
                wrong.push(format!("{name} depends on {u}"));
            }
        }
    }
    assert!(wrong.is_empty(), "ARCHITECTURE.md's code map is not true: {wrong:?}");
    // The column is not empty where it matters: the contract knows no transport.
    let common = &rows.iter().find(|(n, _)| n == "common").expect("row").1;
    assert!(common.iter().any(|c| c == "iceoryx2") && common.iter().any(|c| c == "zenoh"), "{common:?}");
}

#[test]
fn the_wire_uses_nothing_of_ours() {
    let wire = closure("wire");
    let of_ours: Vec<String> = ours().into_iter().filter(|c| wire.contains(c)).collect();
    assert!(of_ours.is_empty(), "the wire depends on {of_ours:?}");
    // Inside the wire crate, no module of another crate is named either.
    let src = std::fs::read_to_string(root().join("wire/src/lib.rs")).expect("wire/src/lib.rs");
    for other in ["common::", "runtime::", "transports::", "crate::config"] {
        assert!(!src.contains(other), "wire/src/lib.rs names `{other}`");
    }
}

/// The module graph of one crate: each file under `src/` is a module; `crate::a::b` and `super::`
/// paths in it are its edges (to the longest module they name; the crate root is left out, it
/// only re-exports).
fn module_graph(krate: &str) -> BTreeMap<String, BTreeSet<String>> {
    let src = root().join(krate).join("src");
    let mut files = Vec::new();
    let mut todo = vec![src.clone()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).expect("src/ is readable").flatten() {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                files.push(p);
            }
        }
    }
    let module_of = |p: &Path| -> Option<String> {
        let rel = p.strip_prefix(&src).ok()?.with_extension("");
        let mut parts: Vec<String> = rel.iter().map(|s| s.to_string_lossy().into_owned()).collect();
        if parts.first().is_some_and(|f| f == "bin") || parts == ["lib"] || parts == ["main"] {
            return None;
        }
        if parts.last().is_some_and(|l| l == "mod") {
            parts.pop();
        }
        Some(parts.join("::"))
    };
    let modules: BTreeSet<String> = files.iter().filter_map(|f| module_of(f)).collect();
    let mut g = BTreeMap::new();
    for f in &files {
        let Some(m) = module_of(f) else { continue };
        let text = std::fs::read_to_string(f).expect("a source file is readable");
        // Code only: the part before a file's unit tests (they may use anything of the crate).
        // Comments are left out: an intra-doc link is not an import.
        let code: String = text
            .split("#[cfg(test)]\nmod tests")
            .next()
            .unwrap_or(&text)
            .lines()
            .filter(|l| !l.trim_start().starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        let code = code.as_str();
        let mut edges = BTreeSet::new();
        let parent: Vec<&str> = m.split("::").collect();
        for (prefix, base) in [("crate::", Vec::new()), ("super::", parent[..parent.len() - 1].to_vec())] {
            for hit in code.match_indices(prefix) {
                let rest = &code[hit.0 + prefix.len()..];
                let path: Vec<&str> = rest
                    .split(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                    .next()
                    .unwrap_or("")
                    .split("::")
                    .filter(|s| !s.is_empty())
                    .collect();
                let mut full: Vec<&str> = base.clone();
                let mut target = None;
                for seg in path {
                    full.push(seg);
                    let name = full.join("::");
                    if modules.contains(&name) {
                        target = Some(name);
                    } else {
                        break;
                    }
                }
                if let Some(t) = target {
                    if t != m && !m.starts_with(&format!("{t}::")) {
                        edges.insert(t);
                    }
                }
            }
        }
        g.insert(m, edges);
    }
    g
}

#[test]
fn no_module_of_ours_imports_a_circle() {
    let mut circles = Vec::new();
    for krate in &ours() {
        let krate = krate.as_str();
        let g = module_graph(krate);
        assert!(!g.is_empty() || krate == "wire", "{krate}: no modules found");
        // A circle: a module that reaches itself.
        for start in g.keys() {
            let mut seen = BTreeSet::new();
            let mut todo: Vec<(String, Vec<String>)> =
                g[start].iter().map(|n| (n.clone(), vec![start.clone(), n.clone()])).collect();
            while let Some((n, path)) = todo.pop() {
                if &n == start {
                    circles.push(format!("{krate}: {}", path.join(" → ")));
                    break;
                }
                if seen.insert(n.clone()) {
                    for next in g.get(&n).into_iter().flatten() {
                        let mut p = path.clone();
                        p.push(next.clone());
                        todo.push((next.clone(), p));
                    }
                }
            }
        }
    }
    assert!(circles.is_empty(), "import circles: {circles:#?}");
}
