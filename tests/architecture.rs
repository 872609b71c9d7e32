//! ARCHITECTURE.md's module table against the code: every top-level module of `src/` has a
//! row, every row's "depends on" is exactly the set of modules its files name through
//! `crate::`, and every such edge points down to a lower layer (so the graph has no cycle and
//! the table reads top-down the way the data flows). The table is the map a new reader
//! trusts; this test is what keeps it from going stale again (it was wrong for 9 of 14 rows
//! before it existed).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One row of the table.
#[derive(Debug)]
struct Row {
    layer: u32,
    depends_on: BTreeSet<String>,
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The backticked names in a cell: "`record` (its error type), `sim`" → {record, sim}.
fn backticked(cell: &str) -> BTreeSet<String> {
    cell.split('`')
        .skip(1)
        .step_by(2)
        .map(|name| name.trim().to_string())
        .collect()
}

/// The module table: the rows of the first Markdown table whose header starts with
/// `| layer | module |`.
fn table(markdown: &str) -> BTreeMap<String, Row> {
    let mut rows = BTreeMap::new();
    let mut inside = false;
    for line in markdown.lines() {
        let line = line.trim();
        if line.starts_with("| layer | module |") {
            inside = true;
            continue;
        }
        if !inside {
            continue;
        }
        if !line.starts_with('|') {
            break;
        }
        if line.starts_with("|---") {
            continue;
        }
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        assert_eq!(
            cells.len(),
            4,
            "ARCHITECTURE.md: a module row has 4 cells: {line}"
        );
        let layer = cells[0]
            .parse()
            .unwrap_or_else(|_| panic!("ARCHITECTURE.md: layer {:?} is not a number", cells[0]));
        let module = backticked(cells[1]);
        assert_eq!(module.len(), 1, "ARCHITECTURE.md: one module per row: {line}");
        let module = module.into_iter().next().unwrap();
        let depends_on = if cells[3] == "the library" {
            BTreeSet::new()
        } else {
            backticked(cells[3])
        };
        let previous = rows.insert(module.clone(), Row { layer, depends_on });
        assert!(previous.is_none(), "ARCHITECTURE.md: two rows for `{module}`");
    }
    assert!(
        !rows.is_empty(),
        "ARCHITECTURE.md has no `| layer | module |` table"
    );
    rows
}

/// The top-level modules a Rust source names through `crate::`, in `use` items and in paths
/// (`crate::math::sin(x)`), with comments removed. `crate::Error` and `crate::Result` are the
/// `error` module's re-exports.
fn crate_edges(source: &str) -> BTreeSet<String> {
    let code: String = source
        .lines()
        .map(|line| match line.find("//") {
            // A `//` inside a string ("https://...") cuts the line short; no `crate::` path
            // follows one in this tree, and a missed edge would show as a table mismatch.
            Some(at) => &line[..at],
            None => line,
        })
        .collect::<Vec<_>>()
        .join("\n");
    let mut edges = BTreeSet::new();
    let mut rest = code.as_str();
    while let Some(at) = rest.find("crate::") {
        let before = rest[..at].chars().next_back();
        rest = &rest[at + "crate::".len()..];
        // `mm_crate::x` or `$crate::` are not this crate's paths.
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '$') {
            continue;
        }
        let mut add = |path: &str| {
            let name: String = path
                .trim_start()
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            match name.as_str() {
                "" | "self" => {}
                "Error" | "Result" => {
                    edges.insert("error".to_string());
                }
                _ => {
                    edges.insert(name);
                }
            }
        };
        if let Some(group) = rest.strip_prefix('{') {
            // `use crate::{a::b, c::{d, e}}`: the first segment of each top-level item.
            let mut depth = 0;
            let mut item_start = true;
            for (i, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => item_start = true,
                    c if item_start && !c.is_whitespace() => {
                        add(&group[i..]);
                        item_start = false;
                    }
                    _ => {}
                }
            }
        } else {
            add(rest);
        }
    }
    edges
}

fn rust_files(dir: &Path, files: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            rust_files(&path, files);
        } else if path.extension().is_some_and(|e| e == "rs") {
            files.push(path);
        }
    }
}

/// Each top-level module of `src/` (a `name.rs` or a `name/` directory, plus `wire`, which
/// lib.rs generates inline) and the other top-level modules its files name.
fn code_edges() -> BTreeMap<String, BTreeSet<String>> {
    let src = repo().join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut modules: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    modules.insert("wire".into(), BTreeSet::new());
    for file in files {
        let relative = file.strip_prefix(&src).unwrap();
        let first = relative.components().next().unwrap().as_os_str();
        let module = first.to_string_lossy().trim_end_matches(".rs").to_string();
        if module == "lib" || module == "bin" {
            continue;
        }
        let source = std::fs::read_to_string(&file).unwrap();
        let mut edges = crate_edges(&source);
        edges.remove(&module);
        modules.entry(module).or_default().extend(edges);
    }
    modules
}

#[test]
fn the_edge_reader_finds_use_groups_paths_and_ignores_comments() {
    let source = r#"
        use crate::{control::pid::Pid, fuzzy::{Engine, Term}, Error};
        use crate::model::arm;
        use super::sibling;
        // crate::commented_out::Thing
        fn f() -> crate::Result<()> { let x = crate::math::sin(1.0); Ok(()) } // crate::after
        macro_rules! m { () => { $crate::macro_path::x } }
        use other_crate::not_ours;
    "#;
    let expected: BTreeSet<String> = ["control", "error", "fuzzy", "math", "model"]
        .into_iter()
        .map(String::from)
        .collect();
    assert_eq!(crate_edges(source), expected);
}

#[test]
fn the_table_parser_reads_layers_modules_and_dependencies() {
    let markdown = "text\n\n| layer | module | job | depends on |\n|---|---|---|---|\n\
        | 0 | `math` | libm | — |\n\
        | 3 | `evolve` | GA | `format`, `record` (its error type) |\n\
        | 9 | `bin/*` | thin | the library |\n\nafter\n| 1 | `not` | a | row |\n";
    let rows = table(markdown);
    assert_eq!(rows.len(), 3);
    assert_eq!(rows["math"].layer, 0);
    assert!(rows["math"].depends_on.is_empty());
    assert_eq!(
        rows["evolve"].depends_on,
        ["format", "record"].into_iter().map(String::from).collect()
    );
    assert!(rows["bin/*"].depends_on.is_empty());
}

#[test]
fn the_module_table_matches_the_code_and_every_edge_points_down() {
    let markdown = std::fs::read_to_string(repo().join("ARCHITECTURE.md")).unwrap();
    let rows = table(&markdown);
    let code = code_edges();
    let mut problems = Vec::new();
    for (module, edges) in &code {
        let Some(row) = rows.get(module) else {
            problems.push(format!("`{module}` has no row (its code uses {})", list(edges)));
            continue;
        };
        let missing: BTreeSet<_> = edges.difference(&row.depends_on).cloned().collect();
        let extra: BTreeSet<_> = row.depends_on.difference(edges).cloned().collect();
        if !missing.is_empty() {
            problems.push(format!(
                "`{module}` uses {} but its row does not say so",
                list(&missing)
            ));
        }
        if !extra.is_empty() {
            problems.push(format!(
                "`{module}`'s row names {} but its code does not use them",
                list(&extra)
            ));
        }
        for dependency in edges {
            if let Some(target) = rows.get(dependency) {
                if target.layer >= row.layer {
                    problems.push(format!(
                        "`{module}` (layer {}) uses `{dependency}` (layer {}): an edge must point to a lower layer",
                        row.layer, target.layer
                    ));
                }
            }
        }
    }
    for module in rows.keys() {
        if module != "bin/*" && !code.contains_key(module) {
            problems.push(format!("the row `{module}` names no module in src/"));
        }
    }
    // The binaries sit above everything.
    if let Some(bin) = rows.get("bin/*") {
        for (module, row) in &rows {
            if module != "bin/*" && row.layer >= bin.layer {
                problems.push(format!("`{module}` is not below the binaries' layer"));
            }
        }
    } else {
        problems.push("the table has no `bin/*` row".into());
    }
    assert!(
        problems.is_empty(),
        "ARCHITECTURE.md's module table and src/ disagree:\n  {}",
        problems.join("\n  ")
    );
}

#[test]
fn lib_rs_declares_exactly_the_modules_in_the_table() {
    let markdown = std::fs::read_to_string(repo().join("ARCHITECTURE.md")).unwrap();
    let rows: BTreeSet<String> = table(&markdown).into_keys().filter(|m| m != "bin/*").collect();
    let lib = std::fs::read_to_string(repo().join("src/lib.rs")).unwrap();
    let declared: BTreeSet<String> = lib
        .lines()
        .filter_map(|line| {
            let line = line.trim();
            let rest = line
                .strip_prefix("pub mod ")
                .or_else(|| line.strip_prefix("pub(crate) mod "))
                .or_else(|| line.strip_prefix("mod "))?;
            Some(rest.trim_end_matches([';', '{', ' ']).to_string())
        })
        .collect();
    assert_eq!(declared, rows);
}

fn list(names: &BTreeSet<String>) -> String {
    names
        .iter()
        .map(|n| format!("`{n}`"))
        .collect::<Vec<_>>()
        .join(", ")
}
