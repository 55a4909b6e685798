//! The crate's layers (ARCHITECTURE.md, "Layers"), enforced: every
//! `crate::` path in a module's non-test code must lead to a layer that
//! module may use. One crate keeps one build; this test is what a workspace's
//! crate boundaries would otherwise enforce.
//!
//! The imports that still run against the rule are listed in `KNOWN`, each
//! with what it should become. The list only shrinks: a new violation fails,
//! and so does a listed one that is gone (take it off the list). Nor may
//! modules import each other in a circle, within a layer or across.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Layer {
    /// Time, shared domain types, the FSM, the torque ring: nothing of ours.
    Core,
    /// The configuration, the arm and camera models, message definitions
    /// and their CDR, model files: below everything that does I/O.
    Base,
    /// The simulator: core and base only; a session is a timeline others write.
    Sim,
    /// The models (torque classifier and features, the vision stack).
    Models,
    /// Hand, sources, recording and replay.
    Io,
    /// Threads, stages, the lock-step driver.
    Runtime,
    /// Eval, hil, latency, label, calibrate, the command glue.
    Tools,
}

use Layer::*;

/// The layer of a module path (`torque::ring`, `dump`, ...): the longest
/// listed prefix wins.
fn layer_of(module: &str) -> Layer {
    const TABLE: &[(&str, Layer)] = &[
        ("time", Core),
        ("domain", Core),
        ("rng", Core),
        ("stats", Core),
        ("fusion", Core),
        ("torque::ring", Core),
        ("config", Base),
        ("arm", Base),
        ("camera", Base),
        ("model_file", Base),
        ("dataset", Base),
        ("voc", Base),
        ("dump::cdr", Base),
        ("dump::ros2", Base),
        ("dump::log_msgs", Base),
        ("dump::trial", Base),
        ("sim", Sim),
        ("torque", Models),
        ("vision", Models),
        ("torque::calibration", Tools),
        ("vision::label", Tools),
        ("hand", Io),
        ("sources", Io),
        ("dump", Io),
        ("runtime", Runtime),
        ("eval", Tools),
        ("hil", Tools),
        ("hand_judge", Tools),
        ("latency", Tools),
        ("training_windows", Tools),
        ("app", Tools),
        ("commands", Tools),
    ];
    TABLE
        .iter()
        .filter(|(prefix, _)| module == *prefix || module.starts_with(&format!("{prefix}::")))
        .max_by_key(|(prefix, _)| prefix.len())
        .map(|&(_, layer)| layer)
        .unwrap_or_else(|| panic!("module {module} has no layer: add it to layers.rs and ARCHITECTURE.md"))
}

/// What a layer may use (besides itself).
fn may_use(from: Layer, to: Layer) -> bool {
    from == to
        || match from {
            Core => false,
            Base => to == Core,
            Sim => matches!(to, Core | Base),
            Models => matches!(to, Core | Base),
            Io => matches!(to, Core | Base | Sim | Models),
            Runtime => matches!(to, Core | Base | Models | Io),
            Tools => true,
        }
}

/// Imports against the rule still in the code: (from module, to module, what it should become).
const KNOWN: &[(&str, &str, &str)] = &[];

/// The module path of a source file: `src/runtime/replay.rs` -> `runtime::replay`.
fn module_of(file: &Path, src: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    let parts: Vec<&str> = parts.iter().map(String::as_str).filter(|p| *p != "mod").collect();
    parts.join("::")
}

/// The code of a file without its `#[cfg(test)] mod tests` and comments.
fn non_test_code(text: &str) -> String {
    let end = text.find("#[cfg(test)]\nmod tests").unwrap_or(text.len());
    text[..end].lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n")
}

/// The module paths a piece of code names after `crate::`, to two segments
/// (`crate::torque::ring::X` -> `torque::ring`; `crate::{a, b::c}` -> `a`, `b::c`).
fn crate_paths(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            for item in group[..end].split(',') {
                out.extend(two_segments(item.trim()));
            }
        } else {
            out.extend(two_segments(rest));
        }
    }
    out
}

fn two_segments(path: &str) -> Option<String> {
    let ident =
        |s: &str| s.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect::<String>();
    let first = ident(path);
    if first.is_empty() || first.chars().next().is_some_and(|c| c.is_ascii_uppercase()) {
        return None;
    }
    let after = &path[first.len()..];
    match after.strip_prefix("::").map(ident) {
        // A lower-case second segment is a module (or a function: harmless,
        // the prefix table resolves it to its module's layer).
        Some(second) if second.chars().next().is_some_and(|c| c.is_ascii_lowercase()) => {
            Some(format!("{first}::{second}"))
        }
        _ => Some(first),
    }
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

/// Every library module (file) and the `crate::` paths its non-test code names.
fn library_modules() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = vec![];
    rust_files(&src, &mut files);
    let mut out = BTreeMap::new();
    for file in &files {
        let module = module_of(file, &src);
        // Test modules, the binary and the crate root may use anything.
        if module == "main" || module == "lib" || module.ends_with("tests") || module.contains("::tests::") {
            continue;
        }
        let code = non_test_code(&std::fs::read_to_string(file).unwrap());
        out.insert(module, crate_paths(&code));
    }
    out
}

#[test]
fn every_import_goes_to_a_layer_its_module_may_use() {
    let mut found = BTreeSet::new();
    for (module, paths) in &library_modules() {
        let from = layer_of(module);
        for path in paths.iter().cloned() {
            let to = layer_of(&path);
            if !may_use(from, to) {
                found.insert((module.clone(), path));
            }
        }
    }
    let known: BTreeSet<(String, String)> =
        KNOWN.iter().map(|(a, b, _)| (a.to_string(), b.to_string())).collect();
    let new: Vec<_> = found.difference(&known).collect();
    let gone: Vec<_> = known.difference(&found).collect();
    assert!(
        new.is_empty(),
        "imports against the layers (ARCHITECTURE.md, \"Layers\"): {new:?}; a module's layer may use only the \
         layers below it that may_use lists"
    );
    assert!(gone.is_empty(), "fixed, so take these off KNOWN: {gone:?}");
}

/// The module a path names: its longest prefix that is a module file.
fn resolve<'a>(path: &str, modules: &'a BTreeMap<String, BTreeSet<String>>) -> Option<&'a str> {
    let mut segments: Vec<&str> = path.split("::").collect();
    while !segments.is_empty() {
        if let Some((name, _)) = modules.get_key_value(&segments.join("::")) {
            return Some(name);
        }
        segments.pop();
    }
    None
}

#[test]
fn no_modules_import_each_other_in_a_circle() {
    let modules = library_modules();
    let edges: BTreeMap<&str, BTreeSet<&str>> = modules
        .iter()
        .map(|(m, paths)| {
            let to = paths.iter().filter_map(|p| resolve(p, &modules)).filter(|t| t != m).collect();
            (m.as_str(), to)
        })
        .collect();
    // A module is on a circle if it can reach itself: a walk from each.
    let mut circles = BTreeSet::new();
    for &start in edges.keys() {
        let mut seen = BTreeSet::new();
        let mut stack: Vec<&str> = edges[start].iter().copied().collect();
        while let Some(m) = stack.pop() {
            if m == start {
                circles.insert(start);
                break;
            }
            if seen.insert(m) {
                stack.extend(edges.get(m).into_iter().flatten().copied());
            }
        }
    }
    assert!(circles.is_empty(), "modules on an import circle: {circles:?}");
}

#[test]
fn the_scanner_sees_grouped_and_nested_paths() {
    let code = "use crate::{time::Timestamp, torque::ring::Ring, domain};\nlet x = crate::sim::render::Camera::new();";
    let paths: Vec<String> = crate_paths(code).into_iter().collect();
    assert_eq!(paths, ["domain", "sim::render", "time", "torque::ring"].map(String::from).to_vec());
    assert_eq!(layer_of("torque::ring"), Core);
    assert_eq!(layer_of("torque::classifier"), Models);
    assert_eq!(layer_of("dump::ros2"), Base);
    assert!(!may_use(Core, Base) && !may_use(Sim, Io) && may_use(Io, Sim) && !may_use(Models, Io));
    let stripped = non_test_code("use crate::a;\n// crate::b\n#[cfg(test)]\nmod tests {\nuse crate::c;\n}");
    assert_eq!(crate_paths(&stripped).into_iter().collect::<Vec<_>>(), ["a".to_string()]);
}
