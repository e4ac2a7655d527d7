//! The code's layering: `src/results/` has no cycle among its modules
//! (docs/ARCHITECTURE.md §2 draws the layers), read from the source's own
//! references to its sibling modules.

use std::collections::BTreeMap;

use crate::repo;

/// Each module of src/results and the sibling modules its code names
/// (`results::m`, `super::m`, `results::{m, ...}`).
fn results_graph() -> BTreeMap<String, Vec<String>> {
    let dir = repo().join("src/results");
    let mut modules: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter_map(|n| n.strip_suffix(".rs").map(String::from))
        .filter(|n| n != "mod")
        .collect();
    modules.sort();
    let mut graph = BTreeMap::new();
    for m in &modules {
        let text = std::fs::read_to_string(dir.join(format!("{m}.rs"))).unwrap();
        // Tests inside a module may reach anywhere; the layering is the library's.
        let code = text.split("#[cfg(test)]").next().unwrap();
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
                named("results::") || named("super::") || in_braces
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
