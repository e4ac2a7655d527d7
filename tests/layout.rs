//! The code's layering, read from the source's own references: the
//! crate's top-level modules import only modules below them in
//! docs/ARCHITECTURE.md §2's order, and `src/results/` has no cycle among
//! its modules.

use std::collections::BTreeMap;

use crate::repo;

/// Each module of src/results and the sibling modules its code names
/// (`results::m`, `super::m`, `results::{m, ...}`).
fn results_graph() -> BTreeMap<String, Vec<String>> {
    let dir = repo().join("src/results");
    // A module is a file (m.rs) or a folder (m/mod.rs and its files).
    let mut modules: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter_map(|p| match p.extension() {
            Some(x) if x == "rs" => p.file_stem().map(|s| s.to_string_lossy().into_owned()),
            None if p.join("mod.rs").exists() => p.file_name().map(|s| s.to_string_lossy().into_owned()),
            _ => None,
        })
        .filter(|n| n != "mod")
        .collect();
    modules.sort();
    let mut graph = BTreeMap::new();
    for m in &modules {
        let code = library_code(&format!("results/{m}"));
        let mut uses: Vec<String> = modules
            .iter()
            .filter(|other| *other != m)
            .filter(|other| {
                let named = |prefix: &str| {
                    code.contains(&format!("{prefix}{other}::")) || code.contains(&format!("{prefix}{other};"))
                };
                let in_braces = code.match_indices("results::{").any(|(i, _)| {
                    let list = &code[i + 10..i + 10 + code[i + 10..].find('}').unwrap_or(0)];
                    list.split(',').any(|x| x.trim() == other.as_str())
                });
                // A folder's files name their siblings through `super::`,
                // which is not another results module.
                let folder = dir.join(m).is_dir();
                named("results::") || (!folder && named("super::")) || in_braces
            })
            .cloned()
            .collect();
        uses.sort();
        graph.insert(m.clone(), uses);
    }
    graph
}

#[test]
fn the_results_modules_have_no_cycle() {
    let graph = results_graph();
    for (m, uses) in [("finalize", "tally"), ("report", "plots"), ("plots", "calibrate")] {
        assert!(graph[m].contains(&uses.to_string()), "the reader sees {m} use {uses}: {graph:?}");
    }
    // Depth-first search for a back edge.
    fn visit(m: &str, g: &BTreeMap<String, Vec<String>>, path: &mut Vec<String>, done: &mut Vec<String>) {
        if done.iter().any(|d| d == m) {
            return;
        }
        if let Some(i) = path.iter().position(|p| p == m) {
            panic!("src/results has an import cycle: {} -> {m}", path[i..].join(" -> "));
        }
        path.push(m.to_string());
        for n in &g[m] {
            visit(n, g, path, done);
        }
        path.pop();
        done.push(m.to_string());
    }
    let mut done = Vec::new();
    for m in graph.keys() {
        visit(m, &graph, &mut Vec::new(), &mut done);
    }
    eprintln!("{graph:#?}");
}

/// The library code of a top-level module (its file, or every file of its
/// folder), without the tests inside it.
fn library_code(module: &str) -> String {
    let src = repo().join("src");
    let file = src.join(format!("{module}.rs"));
    let mut files = vec![];
    if file.exists() {
        files.push(file);
    }
    let mut dirs = vec![src.join(module)];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().map(|e| e.unwrap().path()) {
            if e.is_dir() {
                dirs.push(e);
            } else if e.extension().is_some_and(|x| x == "rs") {
                files.push(e);
            }
        }
    }
    assert!(!files.is_empty(), "src/{module} has no source");
    files
        .iter()
        .map(|f| std::fs::read_to_string(f).unwrap().split("#[cfg(test)]").next().unwrap().to_string())
        .collect()
}

#[test]
fn the_crate_imports_only_downward_in_the_documented_layers() {
    let doc = std::fs::read_to_string(repo().join("docs/ARCHITECTURE.md")).unwrap();
    let line =
        doc.lines().find_map(|l| l.strip_prefix("Layers, bottom up: ")).expect("ARCHITECTURE.md lists the layers");
    let layers: Vec<&str> = line.trim_end_matches('.').split(", ").collect();
    // Every top-level module of lib.rs is placed, and nothing else.
    let lib = std::fs::read_to_string(repo().join("src/lib.rs")).unwrap();
    let mut declared: Vec<&str> =
        lib.lines().filter_map(|l| l.strip_prefix("pub mod ")).map(|l| l.trim_end_matches(';')).collect();
    let mut placed = layers.clone();
    declared.sort();
    placed.sort();
    assert_eq!(declared, placed, "lib.rs's modules against ARCHITECTURE.md's layers");
    let mut edges = 0;
    for (i, m) in layers.iter().enumerate() {
        let code = library_code(m);
        for (j, other) in layers.iter().enumerate().filter(|&(j, _)| j != i) {
            let uses = code.contains(&format!("crate::{other}::")) || code.contains(&format!("crate::{other};"));
            assert!(!uses || j < i, "{m} imports {other}, which ARCHITECTURE.md places above it");
            edges += uses as usize;
        }
    }
    // The reader sees the edges there are (the runner uses the engine).
    assert!(library_code("runner").contains("crate::engine::") && edges > 20, "{edges} edges");
}
