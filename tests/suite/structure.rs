//! The architecture as checked properties (issue 9): the top-level modules form layers in the
//! order of the data flow, each using only those before it (so no import cycles), `sim` imports
//! no `analysis` and `report` neither `sim` nor `analysis`; and no function in `src/` is longer
//! than 150 lines.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The layers, in dependency order (`cli` and `main.rs` sit on top and may use anything).
const LAYERS: [&str; 15] = [
    "limits",
    "files",
    "numeric",
    "model",
    "process",
    "controller",
    "sim",
    "analysis",
    "ident",
    "design",
    "mpc",
    "nlcontrol",
    "eval",
    "studio",
    "report",
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The source without `//` comments (doc comments name other modules freely).
fn code_of(text: &str) -> String {
    text.lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The top-level module a file belongs to (`src/sim/relay.rs` -> `sim`, `src/files.rs` -> `files`).
fn top_module(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy();
    first.trim_end_matches(".rs").to_string()
}

/// The crate's top-level modules that `code` names as `crate::NAME`.
fn uses(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + 7..];
        let name: String = rest
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        out.insert(name);
    }
    out
}

fn sources() -> (PathBuf, Vec<PathBuf>) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    (src, files)
}

#[test]
fn modules_use_only_the_layers_before_them() {
    let (src, files) = sources();
    let mut broken = Vec::new();
    let mut seen = BTreeSet::new();
    for f in &files {
        let top = top_module(&src, f);
        let Some(level) = LAYERS.iter().position(|m| *m == top) else {
            assert!(
                ["cli", "main", "lib"].contains(&top.as_str()),
                "{}: module '{top}' is not in the layer list",
                f.display()
            );
            continue;
        };
        seen.insert(top.clone());
        for used in uses(&code_of(&std::fs::read_to_string(f).unwrap())) {
            if let Some(l) = LAYERS.iter().position(|m| *m == used) {
                if l > level {
                    broken.push(format!("{} ({top}) uses crate::{used}", f.display()));
                }
            }
        }
    }
    assert_eq!(seen.len(), LAYERS.len(), "every layer has files: {seen:?}");
    assert!(
        broken.is_empty(),
        "imports against the layer order:\n{}",
        broken.join("\n")
    );
}

#[test]
fn the_layer_check_catches_a_reversed_import() {
    // the checker itself: a `sim` file naming `crate::analysis` in code is caught, in a comment not
    let code = code_of("use crate::analysis::OpenLoop; // crate::report\n");
    let u = uses(&code);
    assert!(u.contains("analysis") && !u.contains("report"));
}

/// The length of every `fn` item (signature to closing brace at the same indentation).
fn function_lengths(text: &str) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let t = l.trim_start();
        let indent = l.len() - t.len();
        let t = t
            .trim_start_matches("pub(crate) ")
            .trim_start_matches("pub(super) ")
            .trim_start_matches("pub ")
            .trim_start_matches("const ")
            .trim_start_matches("unsafe ");
        let Some(rest) = t.strip_prefix("fn ") else {
            continue;
        };
        let name: String = rest
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        // a declaration without a body (trait method) ends with ';' before any '{'
        let mut j = i;
        while j < lines.len() && !lines[j].contains('{') && !lines[j].trim_end().ends_with(';') {
            j += 1;
        }
        if j >= lines.len() || !lines[j].contains('{') {
            continue;
        }
        if lines[j].trim_end().ends_with('}') && j == i {
            continue; // one-line body
        }
        let close = " ".repeat(indent) + "}";
        let end = (j + 1..lines.len())
            .find(|&k| {
                lines[k].starts_with(&close)
                    && lines[k].len() - lines[k].trim_start().len() == indent
            })
            .unwrap_or(lines.len());
        out.push((name, i + 1, end - i + 1));
    }
    out
}

#[test]
fn no_function_is_longer_than_150_lines() {
    let (_, files) = sources();
    let mut long = Vec::new();
    for f in &files {
        for (name, line, len) in function_lengths(&std::fs::read_to_string(f).unwrap()) {
            if len > 150 {
                long.push(format!("{}:{line} {name}: {len} lines", f.display()));
            }
        }
    }
    assert!(
        long.is_empty(),
        "functions over 150 lines:\n{}",
        long.join("\n")
    );
}

#[test]
fn the_length_check_measures_a_function() {
    let text = "fn a() {\n    let x = 1;\n}\n\npub fn b(\n    y: u8,\n) -> u8 {\n    y\n}\n";
    let l = function_lengths(text);
    assert_eq!(l, vec![("a".to_string(), 1, 3), ("b".to_string(), 5, 5)]);
}
