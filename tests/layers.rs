//! The module layers of `docs/ARCHITECTURE.md`, enforced on the source: no module of the root
//! crate imports a module above it, and no command file of the CLI imports another (they share
//! `cli/args.rs` and `cli/mod.rs`). The check reads `src/` as text, skipping comment lines, and
//! has a control: a planner line that names `crate::analysis` is reported.

use std::path::Path;

/// The layers, lowest first; a module may import modules of lower layers only.
const LAYERS: &[&[&str]] = &[
    &["io", "env", "qp"],
    &["dataset", "nn"],
    &["vq", "graph", "diffusion", "rl"],
    &["planners", "locomotion"],
    &["certify"],
    &["eval"],
    &["analysis", "ablation"],
    &["report"],
    &["reproduce"],
    &["cli"],
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// `(module imported, line)` for every `crate::<module>` outside comments.
fn imports(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for line in text.lines() {
        let code = line.trim_start();
        if code.starts_with("//") {
            continue;
        }
        let code = code.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            let tail = &rest[i + "crate::".len()..];
            let name: String = tail
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            out.push((name, line.trim().to_string()));
            rest = tail;
        }
    }
    out
}

/// Violations of the layer rule in the file of `module` with content `text`.
fn violations(module: &str, text: &str) -> Vec<String> {
    let Some(own) = layer(module) else {
        return Vec::new();
    };
    imports(text)
        .into_iter()
        .filter(|(m, _)| m != module)
        .filter_map(|(m, line)| match layer(&m) {
            Some(l) if l >= own => Some(format!("{module} imports {m}: {line}")),
            _ => None,
        })
        .collect()
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn no_module_imports_a_module_above_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut bad = Vec::new();
    let mut modules_seen = std::collections::BTreeSet::new();
    for path in &files {
        let rel = path.strip_prefix(&src).unwrap();
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        assert!(
            layer(&module).is_some(),
            "module {module} is in no layer; add it to LAYERS and docs/ARCHITECTURE.md"
        );
        modules_seen.insert(module.clone());
        let text = std::fs::read_to_string(path).unwrap();
        bad.extend(violations(&module, &text));
    }
    assert!(
        bad.is_empty(),
        "imports against the layers:\n{}",
        bad.join("\n")
    );
    assert!(
        modules_seen.len() >= 14,
        "too few modules found: {modules_seen:?}"
    );
    // Control: the two arrows that used to run upward are reported.
    assert_eq!(
        violations(
            "planners",
            "use crate::analysis::{NormalProxy, RuptureRecorder};\n"
        )
        .len(),
        1
    );
    assert_eq!(
        violations(
            "planners",
            "    crate::eval::FreeSpace::new(&scene, 0.01)\n"
        )
        .len(),
        1
    );
    assert!(violations("planners", "// see crate::analysis\n").is_empty());
}

#[test]
fn no_command_file_imports_another() {
    let cli = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/cli");
    let mut files = Vec::new();
    rust_files(&cli, &mut files);
    let commands: Vec<String> = files
        .iter()
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .filter(|n| n != "mod" && n != "args")
        .collect();
    let offending = |own: &str, text: &str| -> Vec<String> {
        text.lines()
            .filter(|l| !l.trim_start().starts_with("//"))
            .filter_map(|l| {
                commands
                    .iter()
                    .filter(|c| c.as_str() != own)
                    .find(|c| l.contains(&format!("super::{c}::")))
                    .map(|c| format!("{own} uses {c}: {}", l.trim()))
            })
            .collect()
    };
    let mut bad = Vec::new();
    for path in &files {
        let own = path.file_stem().unwrap().to_string_lossy().into_owned();
        if own == "mod" {
            continue;
        }
        bad.extend(offending(&own, &std::fs::read_to_string(path).unwrap()));
    }
    assert!(
        bad.is_empty(),
        "command files importing each other:\n{}",
        bad.join("\n")
    );
    // Control: the import `analyze` once had of `plan` is reported.
    assert_eq!(
        offending(
            "analyze",
            "    for m in super::plan::method_list(&a.methods)? {\n"
        )
        .len(),
        1
    );
}
