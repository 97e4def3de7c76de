//! ARCHITECTURE.md's crate map is drawn from `cargo metadata`: this test fails when the map and
//! the workspace disagree (a crate added, moved or depending on another), and prints the map as it
//! should be. `ATI_UPDATE_ARCHITECTURE=1` rewrites it in place. Every crate also needs a row in the
//! file's "one job" table, and no row may name a crate that is gone.
//! Inside every crate, modules import each other in layers (no circle), and no source
//! line is wider than rustfmt's width.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

const BEGIN: &str = "<!-- crates:begin (generated from cargo metadata by tests/integration/architecture.rs) -->";
const END: &str = "<!-- crates:end -->";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Each workspace crate: (folder, the workspace crates it depends on directly, dev-dependencies aside).
fn workspace() -> BTreeMap<String, (String, BTreeSet<String>)> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let o = std::process::Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(root())
        .output()
        .expect("run cargo metadata");
    assert!(o.status.success(), "cargo metadata: {}", String::from_utf8_lossy(&o.stderr));
    let m: serde_json::Value = serde_json::from_slice(&o.stdout).expect("cargo metadata's JSON");
    let packages = m["packages"].as_array().expect("packages");
    let names: BTreeSet<String> = packages.iter().filter_map(|p| p["name"].as_str().map(str::to_string)).collect();
    let base = std::fs::canonicalize(root()).expect("the repository");
    packages
        .iter()
        .map(|p| {
            let name = p["name"].as_str().expect("a name").to_string();
            let manifest = PathBuf::from(p["manifest_path"].as_str().expect("a manifest"));
            let folder = manifest
                .parent()
                .and_then(|d| d.strip_prefix(&base).ok())
                .map(|d| d.display().to_string())
                .unwrap_or_default();
            let deps = p["dependencies"]
                .as_array()
                .expect("dependencies")
                .iter()
                .filter(|d| d["kind"].is_null())
                .filter_map(|d| d["name"].as_str())
                .filter(|d| names.contains(*d))
                .map(str::to_string)
                .collect();
            (name, (folder, deps))
        })
        .collect()
}

/// The map: crates by layer (the longest chain of workspace dependencies under them), then by name.
fn map(ws: &BTreeMap<String, (String, BTreeSet<String>)>) -> String {
    fn layer(c: &str, ws: &BTreeMap<String, (String, BTreeSet<String>)>, memo: &mut BTreeMap<String, usize>) -> usize {
        if let Some(&l) = memo.get(c) {
            return l;
        }
        let l = ws[c].1.iter().map(|d| layer(d, ws, memo) + 1).max().unwrap_or(0);
        memo.insert(c.to_string(), l);
        l
    }
    let mut memo = BTreeMap::new();
    let mut rows: Vec<(usize, &String)> = ws.keys().map(|c| (layer(c, ws, &mut memo), c)).collect();
    rows.sort();
    let (cw, fw) =
        (ws.keys().map(String::len).max().unwrap_or(0), ws.values().map(|(f, _)| f.len()).max().unwrap_or(0));
    let mut out = format!("```\n{:<6} {:<cw$} {:<fw$} depends on (workspace crates)\n", "layer", "crate", "folder");
    for (l, c) in rows {
        let (folder, deps) = &ws[c];
        let deps =
            if deps.is_empty() { "—".to_string() } else { deps.iter().cloned().collect::<Vec<_>>().join(", ") };
        out += &format!("{l:<6} {c:<cw$} {folder:<fw$} {deps}\n");
    }
    out + "```\n"
}

#[test]
fn the_crate_map_is_the_workspace() {
    let ws = workspace();
    let path = root().join("ARCHITECTURE.md");
    let doc = std::fs::read_to_string(&path).expect("ARCHITECTURE.md");
    let want = map(&ws);
    let (a, b) = (
        doc.find(BEGIN).expect("ARCHITECTURE.md has the crates:begin marker"),
        doc.find(END).expect("the crates:end marker"),
    );
    let have = doc[a + BEGIN.len()..b].trim_start_matches('\n');
    if have != want {
        if std::env::var_os("ATI_UPDATE_ARCHITECTURE").is_some() {
            let new = format!("{}{BEGIN}\n{want}{}", &doc[..a], &doc[b..]);
            std::fs::write(&path, new).expect("write ARCHITECTURE.md");
        } else {
            panic!(
                "ARCHITECTURE.md's crate map differs from the workspace; it should read (ATI_UPDATE_ARCHITECTURE=1 \
                    writes it):\n{want}"
            );
        }
    }
    // The "one job" table: a row per crate, none for a crate that is gone.
    let named: BTreeSet<String> = doc
        .lines()
        .filter(|l| l.starts_with("| `"))
        .flat_map(|l| {
            l.split('|').nth(1).unwrap_or("").split('`').skip(1).step_by(2).map(str::to_string).collect::<Vec<_>>()
        })
        .filter(|n| n.starts_with("ati") && !n.contains('/'))
        .collect();
    for c in ws.keys() {
        assert!(named.contains(c), "ARCHITECTURE.md's table has no row for `{c}`");
    }
    for n in &named {
        assert!(ws.contains_key(n), "ARCHITECTURE.md's table names `{n}`, which is not a workspace crate");
    }
}

/// Every `.rs` file of the repository (not build output, not the virtualenv).
fn sources(dir: &std::path::Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name();
        let skip = [".git", "target", ".venv", "node_modules", "out"];
        if p.is_dir() && !skip.iter().any(|s| name == *s) {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn no_source_line_is_wider_than_rustfmt_allows() {
    let root = root();
    let fmt = std::fs::read_to_string(root.join("rustfmt.toml")).unwrap();
    let width: usize = fmt
        .lines()
        .find_map(|l| l.strip_prefix("max_width = "))
        .and_then(|v| v.trim().parse().ok())
        .expect("rustfmt.toml sets max_width");
    let mut files = Vec::new();
    sources(&root, &mut files);
    assert!(files.len() > 100, "found only {} sources under {}", files.len(), root.display());
    let mut wide = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        for (i, line) in text.lines().enumerate() {
            let n = line.chars().count();
            if n > width {
                wide.push(format!("{}:{}: {n} characters", f.strip_prefix(&root).unwrap_or(f).display(), i + 1));
            }
        }
    }
    // rustfmt leaves string literals, macro bodies and comments as they are: they are kept to the width by hand.
    assert!(wide.is_empty(), "{} lines over {width} characters:\n{}", wide.len(), wide.join("\n"));
}

/// The top-level modules of a crate's `src` and, for each, the others its code names
/// (`crate::m`, comments aside). The crate root and the binary's own modules are left out.
fn module_graph(src: &std::path::Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut files = Vec::new();
    sources(src, &mut files);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in &files {
        let rel = f.strip_prefix(src).expect("a source under src");
        let top = rel
            .components()
            .next()
            .expect("a file name")
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if ["lib", "main", "cmd"].contains(&top.as_str()) {
            continue;
        }
        let text = std::fs::read_to_string(f).expect("a readable source");
        let deps = graph.entry(top.clone()).or_default();
        for line in text.lines() {
            let code = line.split("//").next().unwrap_or("");
            let mut rest = code;
            while let Some(i) = rest.find("crate::") {
                rest = &rest[i + "crate::".len()..];
                // `crate::m::…`, or each path of `crate::{a::…, b}`.
                let names: Vec<&str> = match rest.strip_prefix('{') {
                    Some(group) => group.split(['}', ',']).map(|p| p.trim()).collect(),
                    None => vec![rest],
                };
                for n in names {
                    let name: String = n.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                    if !name.is_empty() && name != top {
                        deps.insert(name);
                    }
                }
            }
        }
    }
    let modules: BTreeSet<String> = graph.keys().cloned().collect();
    for deps in graph.values_mut() {
        deps.retain(|d| modules.contains(d));
    }
    graph
}

/// A circle in `graph`, as the path that closes it, if there is one.
fn circle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn walk(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == m) {
            let mut c = path[i..].to_vec();
            c.push(m.to_string());
            return Some(c);
        }
        if done.contains(m) {
            return None;
        }
        path.push(m.to_string());
        for d in &graph[m] {
            if let Some(c) = walk(d, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(m.to_string());
        None
    }
    let mut done = BTreeSet::new();
    graph.keys().find_map(|m| walk(m, graph, &mut Vec::new(), &mut done))
}

#[test]
fn every_crates_modules_import_each_other_in_layers() {
    let root = root();
    let demo: BTreeMap<String, BTreeSet<String>> =
        [("a", "b"), ("b", "c"), ("c", "a")].iter().map(|(m, d)| (m.to_string(), [d.to_string()].into())).collect();
    assert_eq!(circle(&demo), Some(["a", "b", "c", "a"].map(String::from).to_vec()));
    let ws = workspace();
    let mut checked = 0;
    for (name, (dir, _)) in &ws {
        let src = root.join(dir).join("src");
        if !src.is_dir() {
            continue;
        }
        let graph = module_graph(&src);
        if name == "atid" {
            assert!(graph.contains_key("hub") && graph.contains_key("config"), "atid's modules not found: {graph:?}");
        }
        if let Some(c) = circle(&graph) {
            panic!("{name} ({dir}/src): modules import each other in a circle: {}", c.join(" → "));
        }
        checked += 1;
    }
    assert!(checked >= ws.len() / 2, "checked {checked} of {} crates", ws.len());
}
