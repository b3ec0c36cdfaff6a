//! Every Rust path the documentation names exists: a doc that names `runtime::watch` or
//! `common::judge::judge` fails here when the module or the item moves, instead of misleading a
//! reader. A path is checked when it is in backticks and starts with one of our crates.

use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ sits in the workspace root")
}

/// Our crates by the name a Rust path uses, with their folders.
const CRATES: [(&str, &str); 9] = [
    ("wire", "wire"),
    ("common", "common"),
    ("runtime", "runtime"),
    ("transports", "transports"),
    ("plant_proc", "plant-proc"),
    ("ctrl_proc", "ctrl-proc"),
    ("esc_bridge", "esc-bridge"),
    ("live", "live"),
    ("bench", "bench"),
];

fn docs() -> Vec<PathBuf> {
    let r = root();
    let mut v: Vec<PathBuf> =
        ["README.md", "ARCHITECTURE.md", "PROTOCOL.md", "esc-bridge/README.md", "python/README.md"]
            .iter()
            .map(|p| r.join(p))
            .collect();
    for e in std::fs::read_dir(r.join("docs")).expect("docs/").flatten() {
        if e.path().extension().is_some_and(|x| x == "md") {
            v.push(e.path());
        }
    }
    v
}

/// The file of module `m` (segments after the crate) of the crate in `dir`, if there is one.
fn module_file(dir: &Path, m: &[&str]) -> Option<PathBuf> {
    let src = dir.join("src");
    if m.is_empty() {
        return Some(src.join("lib.rs"));
    }
    let base = m.iter().fold(src, |p, s| p.join(s));
    [base.with_extension("rs"), base.join("mod.rs")].into_iter().find(|p| p.is_file())
}

/// Whether `name` is declared in `text`: an item, a re-export, a variant, a field or a method.
fn declares(text: &str, name: &str) -> bool {
    let word = |i: usize| {
        let before = text[..i].chars().next_back().is_none_or(|c| !(c.is_alphanumeric() || c == '_'));
        let after = text[i + name.len()..].chars().next().is_none_or(|c| !(c.is_alphanumeric() || c == '_'));
        before && after
    };
    text.match_indices(name).any(|(i, _)| {
        if !word(i) {
            return false;
        }
        let line_start = text[..i].rfind('\n').map_or(0, |n| n + 1);
        let line = text[line_start..].lines().next().unwrap_or("").trim_start();
        let next = text[i + name.len()..].trim_start().chars().next();
        // `fn name`, `struct name`, … ; a `use` line naming it; a variant or field (`name,` `name(`
        // `name {` `name:` at the start of its line).
        let item = ["fn ", "struct ", "enum ", "trait ", "type ", "const ", "static ", "mod ", "macro_rules! "]
            .iter()
            .any(|k| text[..i].ends_with(k));
        let reexport = line.starts_with("pub use ");
        let member = line.starts_with(name) || line.starts_with(&format!("pub {name}"));
        item || reexport || (member && matches!(next, Some(',' | '(' | '{' | ':')))
    })
}

/// Checks one path (`krate::a::b::Item::method`): the longest prefix of modules, then the item in
/// the last module's file, then each member anywhere in that file.
fn check(path: &str) -> Result<(), String> {
    let segs: Vec<&str> = path.split("::").collect();
    let dir = CRATES.iter().find(|(n, _)| *n == segs[0]).map(|(_, d)| root().join(d)).ok_or("not ours")?;
    let rest: Vec<&str> = segs[1..].iter().map(|s| s.trim_end_matches("()")).collect();
    // A crate of ours re-exported whole (`common::wire` is the `wire` crate): check it there.
    if let (Some(first), Ok(lib)) = (rest.first(), std::fs::read_to_string(dir.join("src/lib.rs"))) {
        if CRATES.iter().any(|(n, _)| n == first) && lib.contains(&format!("pub use {first};")) {
            return check(&rest.join("::"));
        }
    }
    let mut depth = 0;
    while depth < rest.len() && module_file(&dir, &rest[..=depth]).is_some() {
        depth += 1;
    }
    if depth == rest.len() {
        return Ok(()); // a module
    }
    let file = module_file(&dir, &rest[..depth]).ok_or_else(|| format!("no module file for {path}"))?;
    let text = std::fs::read_to_string(&file).map_err(|e| format!("{}: {e}", file.display()))?;
    for name in &rest[depth..] {
        if !declares(&text, name) {
            return Err(format!(
                "`{name}` is not declared in {}",
                file.strip_prefix(root()).unwrap_or(&file).display()
            ));
        }
    }
    Ok(())
}

/// The paths in backticks of one document, braces expanded (`a::{B, C}` is `a::B` and `a::C`).
fn paths_in(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for span in text.split('`').skip(1).step_by(2) {
        let mut rest = span;
        while let Some(start) = CRATES.iter().filter_map(|(n, _)| rest.find(&format!("{n}::"))).min() {
            let before = rest[..start].chars().next_back();
            let tail = &rest[start..];
            let end = tail
                .find(|c: char| {
                    !(c.is_alphanumeric() || c == '_' || c == ':' || c == '{' || c == '}' || c == ',' || c == ' ')
                })
                .unwrap_or(tail.len());
            let candidate = tail[..end].trim_end_matches([':', ' ', ',']);
            rest = &tail[end.max(1)..];
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue; // part of another path (`foo_common::`, `x::common::`)
            }
            match candidate.split_once("::{") {
                Some((head, list)) => {
                    let list = list.split('}').next().unwrap_or("");
                    out.extend(list.split(',').map(|i| format!("{head}::{}", i.trim())).filter(|p| !p.ends_with("::")));
                }
                None => out.push(candidate.split(' ').next().unwrap_or("").to_string()),
            }
        }
    }
    out
}

#[test]
fn every_rust_path_a_doc_names_exists() {
    let mut checked = 0;
    let mut wrong = Vec::new();
    for doc in docs() {
        let text = std::fs::read_to_string(&doc).unwrap_or_else(|e| panic!("{}: {e}", doc.display()));
        for p in paths_in(&text) {
            checked += 1;
            if let Err(why) = check(&p) {
                wrong.push(format!("{}: `{p}`: {why}", doc.strip_prefix(root()).unwrap_or(&doc).display()));
            }
        }
    }
    assert!(wrong.is_empty(), "the docs name Rust paths that do not exist:\n{}", wrong.join("\n"));
    assert!(checked >= 10, "only {checked} paths found: the scan is broken");
}

#[test]
fn the_checker_refuses_a_path_that_does_not_exist() {
    assert!(check("runtime::watch").is_ok());
    assert!(check("common::wire::Sample").is_ok(), "the wire crate, re-exported");
    assert!(check("common::wire::NoSuchMessage").is_err());
    assert!(check("common::judge::judge").is_ok());
    assert!(check("runtime::link::Link").is_ok());
    assert!(check("common::transport::PlantLink").is_err(), "moved to transports::iox");
    assert!(check("runtime::clock_master::NoSuchThing").is_err());
    assert_eq!(
        paths_in("see `runtime::link::{Link, PlantEnd}` and `common::Config`"),
        ["runtime::link::Link", "runtime::link::PlantEnd", "common::Config"]
    );
}
