//! The crate's layers (ARCHITECTURE.md, "Layers"), enforced: every path of
//! ours that a module's non-test code names must lead to a layer that module
//! may use, and to nothing an architecture invariant (`INVARIANTS`) refuses
//! it. One crate keeps one build; this test is what a workspace's crate
//! boundaries would otherwise enforce.
//!
//! A path of ours is one that starts with `crate::` (or `$crate::`),
//! `super::`, `self::`, the name of a module the file declares (`mod x;`
//! then `x::y`) or a name a `use` of ours brought in (`use crate::torque;`
//! then `torque::ring::Ring`); `use` groups are read to their leaves
//! (`use crate::{a::{b, c}, d}`), over any number of lines. Comments,
//! strings and `#[cfg(test)]` items are not code the library runs, and
//! `pub(crate)`, `pub(super)` and `pub(in crate::x)` are visibilities, not
//! imports.
//!
//! The imports that still run against the rules are listed in `KNOWN`, each
//! with what it should become. The list only shrinks: a new violation fails,
//! and so does a listed one that is gone (take it off the list). Nor may
//! modules import each other in a circle, within a layer or across (a
//! folder's `mod.rs` that re-exports its own files' items publishes them, it
//! does not import them); `KNOWN_CIRCLES` lists the imports that still close
//! one, the same way. The layer table here and ARCHITECTURE.md's are one
//! table: a module in one and not the other, or a module in either that has
//! no file, fails.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Layer {
    /// Time, shared domain types, the FSM, the torque ring: nothing outside
    /// core, and the FSM and the ring only `time` and `domain` (`INVARIANTS`).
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

const LAYERS: [(Layer, &str); 7] = [
    (Core, "core"),
    (Base, "base"),
    (Sim, "sim"),
    (Models, "models"),
    (Io, "io"),
    (Runtime, "runtime"),
    (Tools, "tools"),
];

/// Module path prefixes and their layers: the longest listed prefix of a
/// module wins. Each entry names a module file (`tables_name_modules_that_exist`)
/// and is in ARCHITECTURE.md's table (`the_table_is_the_one_in_architecture_md`).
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
    ("voc", Base),
    ("msgs", Base),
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
    ("image_score", Tools),
    ("latency", Tools),
    ("training_windows", Tools),
    ("app", Tools),
    ("commands", Tools),
];

/// `path` is `prefix` or inside it (`torque::ring::Ring` is in `torque::ring`
/// and in `torque`, not in `torque::r`).
fn within(path: &str, prefix: &str) -> bool {
    path == prefix || path.strip_prefix(prefix).is_some_and(|rest| rest.starts_with("::"))
}

/// The layer of a module path (`torque::ring`, `dump`, ...): the longest
/// listed prefix wins; `None` for a module the table does not place.
fn layer_of(module: &str) -> Option<Layer> {
    TABLE
        .iter()
        .filter(|(prefix, _)| within(module, prefix))
        .max_by_key(|(prefix, _)| prefix.len())
        .map(|&(_, layer)| layer)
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

/// An architecture invariant an import can break: the modules in `from`
/// (and their submodules) may name, besides themselves, only the modules in
/// `only` (when it is not empty), and never those in `never`.
struct Invariant {
    /// The words of ARCHITECTURE.md's "Layers" that make the promise
    /// (`every_invariant_is_a_promise_of_architecture_md`).
    promise: &'static str,
    from: &'static [&'static str],
    only: &'static [&'static str],
    never: &'static [&'static str],
}

const INVARIANTS: &[Invariant] = &[
    Invariant {
        promise:
            "The FSM (`fusion/`) and the torque ring use only `time` and `domain`: no configuration type, \
                  no I/O, no model.",
        from: &["fusion", "torque::ring"],
        only: &["time", "domain"],
        never: &[],
    },
    Invariant {
        // The whole simulator, not just `sim::render`: its modules hand out
        // the renderer's camera and geometry types.
        promise:
            "The live camera path (`vision/`, `sources/ros2.rs`) takes its geometry from `camera`, never \
                  from the simulator's renderer.",
        from: &["vision", "sources::ros2"],
        only: &[],
        never: &["sim"],
    },
    Invariant {
        promise:
            "`sources/` never imports `dump/` (which builds on it): both read the messages from `msgs/`.",
        from: &["sources"],
        only: &[],
        never: &["dump"],
    },
];

/// Why `module` may not name `target` (a module), or `None` if it may.
fn breach(module: &str, target: &str) -> Option<String> {
    if target == module {
        return None;
    }
    let (Some(from), Some(to)) = (layer_of(module), layer_of(target)) else {
        return Some(format!("{module} or {target} has no layer"));
    };
    if !may_use(from, to) {
        return Some(format!("layer {from:?} may not use layer {to:?}"));
    }
    for inv in INVARIANTS {
        let Some(own) = inv.from.iter().find(|f| within(module, f)) else { continue };
        if within(target, own) {
            continue;
        }
        let not_listed = !inv.only.is_empty() && !inv.only.iter().any(|o| within(target, o));
        if not_listed || inv.never.iter().any(|n| within(target, n)) {
            return Some(inv.promise.to_string());
        }
    }
    None
}

/// Imports against the rules still in the code: (from module, to module, what it should become).
const KNOWN: &[(&str, &str, &str)] = &[];

// ---------------------------------------------------------------------------
// The scanner
// ---------------------------------------------------------------------------

#[derive(Clone, Debug, PartialEq, Eq)]
enum Tok {
    Ident(String),
    /// `::`
    Sep,
    Punct(char),
    /// A string, character or number literal.
    Lit,
}

#[derive(Clone, Debug)]
struct Token {
    tok: Tok,
    line: usize,
}

/// Skips a quoted literal whose opening quote is at `i`; returns the index
/// after the closing quote.
fn skip_quoted(c: &[char], mut i: usize, quote: char, line: &mut usize) -> usize {
    i += 1;
    while i < c.len() && c[i] != quote {
        if c[i] == '\\' {
            i += 1;
        }
        if c.get(i) == Some(&'\n') {
            *line += 1;
        }
        i += 1;
    }
    i + 1
}

/// Rust tokens, enough to read paths: no comments, literals as `Lit`.
fn lex(code: &str) -> Vec<Token> {
    let c: Vec<char> = code.chars().collect();
    let at = |i: usize, s: &str| s.chars().enumerate().all(|(k, ch)| c.get(i + k) == Some(&ch));
    let ident_char = |ch: char| ch.is_alphanumeric() || ch == '_';
    let (mut i, mut line, mut out) = (0, 1, vec![]);
    while i < c.len() {
        let ch = c[i];
        let start_line = line;
        let tok = if ch == '\n' {
            line += 1;
            i += 1;
            None
        } else if ch.is_whitespace() {
            i += 1;
            None
        } else if at(i, "//") {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
            None
        } else if at(i, "/*") {
            let mut depth = 0;
            loop {
                if i >= c.len() {
                    break;
                } else if at(i, "/*") {
                    depth += 1;
                    i += 2;
                } else if at(i, "*/") {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    if c[i] == '\n' {
                        line += 1;
                    }
                    i += 1;
                }
            }
            None
        } else if ch == '"' {
            i = skip_quoted(&c, i, '"', &mut line);
            Some(Tok::Lit)
        } else if ch == '\'' {
            // A character literal ('a', '\n', '\u{..}') or a lifetime ('a).
            if c.get(i + 1) == Some(&'\\') || c.get(i + 2) == Some(&'\'') {
                i = skip_quoted(&c, i, '\'', &mut line);
                Some(Tok::Lit)
            } else {
                i += 1;
                Some(Tok::Punct('\''))
            }
        } else if ch.is_ascii_digit() {
            while i < c.len() && ident_char(c[i]) {
                i += 1;
            }
            Some(Tok::Lit)
        } else if ident_char(ch) {
            let start = i;
            while i < c.len() && ident_char(c[i]) {
                i += 1;
            }
            let word: String = c[start..i].iter().collect();
            let hashes = c[i..].iter().take_while(|&&h| h == '#').count();
            if matches!(word.as_str(), "r" | "br" | "cr") && c.get(i + hashes) == Some(&'"') {
                // A raw string: ends at a quote followed by as many hashes.
                let close: String = std::iter::once('"').chain(std::iter::repeat_n('#', hashes)).collect();
                i += hashes + 1;
                while i < c.len() && !at(i, &close) {
                    if c[i] == '\n' {
                        line += 1;
                    }
                    i += 1;
                }
                i += close.len();
                Some(Tok::Lit)
            } else if matches!(word.as_str(), "b" | "c") && c.get(i) == Some(&'"') {
                i = skip_quoted(&c, i, '"', &mut line);
                Some(Tok::Lit)
            } else if word == "b" && c.get(i) == Some(&'\'') {
                i = skip_quoted(&c, i, '\'', &mut line);
                Some(Tok::Lit)
            } else if word == "r" && hashes == 1 && c.get(i + 1).is_some_and(|&n| ident_char(n)) {
                // A raw identifier: r#type.
                let start = i + 1;
                i = start;
                while i < c.len() && ident_char(c[i]) {
                    i += 1;
                }
                Some(Tok::Ident(c[start..i].iter().collect()))
            } else {
                Some(Tok::Ident(word))
            }
        } else if at(i, "::") {
            i += 2;
            Some(Tok::Sep)
        } else {
            i += 1;
            Some(Tok::Punct(ch))
        };
        if let Some(tok) = tok {
            out.push(Token { tok, line: start_line });
        }
    }
    out
}

fn is_ident(t: Option<&Token>, word: &str) -> bool {
    matches!(t, Some(Token { tok: Tok::Ident(w), .. }) if w == word)
}

fn is_punct(t: Option<&Token>, p: char) -> bool {
    matches!(t, Some(Token { tok: Tok::Punct(q), .. }) if *q == p)
}

/// The index after the item that starts at `k` (its attributes included): at
/// a `;` or the end of a `{}` block outside any bracket.
fn item_end(t: &[Token], mut k: usize) -> usize {
    let mut depth = 0usize;
    while k < t.len() {
        match t[k].tok {
            Tok::Punct('(' | '[' | '{') => depth += 1,
            Tok::Punct(')' | ']') => depth = depth.saturating_sub(1),
            Tok::Punct('}') => {
                depth = depth.saturating_sub(1);
                if depth == 0 {
                    return k + 1;
                }
            }
            Tok::Punct(';') if depth == 0 => return k + 1,
            _ => {}
        }
        k += 1;
    }
    k
}

/// The tokens without the items marked `#[cfg(test)]`.
fn without_test_items(t: Vec<Token>) -> Vec<Token> {
    let test_attr = |k: usize| {
        let want = ["#", "[", "cfg", "(", "test", ")", "]"];
        want.iter().enumerate().all(|(n, w)| match t.get(k + n).map(|x| &x.tok) {
            Some(Tok::Punct(p)) => w.len() == 1 && w.starts_with(*p),
            Some(Tok::Ident(i)) => i == w,
            _ => false,
        })
    };
    let mut out = vec![];
    let mut k = 0;
    while k < t.len() {
        if test_attr(k) {
            k = item_end(&t, k + 7);
        } else {
            out.push(t[k].clone());
            k += 1;
        }
    }
    out
}

/// A path of ours that code names, made absolute (`torque::ring::Ring`),
/// with the line it is on.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Named {
    path: String,
    line: usize,
    /// Named in a `pub use` (or `pub(..) use`): published, perhaps not used.
    reexport: bool,
}

/// A path as written, to its end: segments, the name it binds (in a `use`),
/// the line of its last segment.
struct Leaf {
    segments: Vec<String>,
    binds: Option<String>,
    line: usize,
}

/// Reads the path (tree) that starts at `k` after `prefix`, pushing its
/// leaves; returns the index after it.
fn path_tree(t: &[Token], mut k: usize, mut prefix: Vec<String>, out: &mut Vec<Leaf>) -> usize {
    let mut line = 0;
    while let Some(Token { tok: Tok::Ident(w), line: l }) = t.get(k) {
        prefix.push(w.clone());
        line = *l;
        k += 1;
        if !matches!(t.get(k).map(|x| &x.tok), Some(Tok::Sep)) {
            break;
        }
        k += 1;
        if is_punct(t.get(k), '{') {
            k += 1;
            while k < t.len() && !is_punct(t.get(k), '}') {
                if is_punct(t.get(k), ',') {
                    k += 1;
                } else {
                    let before = k;
                    k = path_tree(t, k, prefix.clone(), out);
                    if k == before {
                        k += 1;
                    }
                }
            }
            return k + 1;
        }
        if is_punct(t.get(k), '*') {
            out.push(Leaf { segments: prefix, binds: None, line });
            return k + 1;
        }
    }
    if prefix.is_empty() {
        return k;
    }
    if prefix.len() > 1 && prefix.last().is_some_and(|s| s == "self") {
        prefix.pop();
    }
    let mut binds = prefix.last().cloned();
    if is_ident(t.get(k), "as") {
        binds = match t.get(k + 1) {
            Some(Token { tok: Tok::Ident(n), .. }) => Some(n.clone()),
            _ => None,
        };
        k += 2;
    }
    out.push(Leaf { segments: prefix, binds, line });
    k
}

/// The module paths of ours that a file's code names; `module` is the
/// file's module (`torque::features`; `torque` for `torque/mod.rs`).
fn named_paths(module: &str, code: &str) -> BTreeSet<Named> {
    let t = without_test_items(lex(code));
    let file_scope: Vec<String> = module.split("::").filter(|s| !s.is_empty()).map(String::from).collect();
    // The module (inline `mod x { .. }` included) each token is in, and the
    // modules each scope declares.
    let mut scopes: Vec<Vec<String>> = vec![file_scope];
    let mut scope_of = Vec::with_capacity(t.len());
    let mut children: BTreeMap<usize, BTreeSet<String>> = BTreeMap::new();
    let mut stack: Vec<(usize, usize)> = vec![]; // (scope, brace depth it opened at)
    let mut depth = 0usize;
    for k in 0..t.len() {
        let here = stack.last().map_or(0, |s| s.0);
        scope_of.push(here);
        if is_ident(t.get(k), "mod") {
            if let Some(Token { tok: Tok::Ident(name), .. }) = t.get(k + 1) {
                children.entry(here).or_default().insert(name.clone());
                if is_punct(t.get(k + 2), '{') {
                    let mut path = scopes[here].clone();
                    path.push(name.clone());
                    scopes.push(path);
                    stack.push((scopes.len() - 1, depth + 1));
                }
            }
        }
        match t[k].tok {
            Tok::Punct('{') => depth += 1,
            Tok::Punct('}') => {
                if stack.last().is_some_and(|&(_, d)| d == depth) {
                    stack.pop();
                }
                depth = depth.saturating_sub(1);
            }
            _ => {}
        }
    }
    let declared = |scope: usize, name: &str| children.get(&scope).is_some_and(|c| c.contains(name));
    // A path as written, made absolute: what its first segment stands for,
    // then the rest.
    let absolute = |scope: usize, segs: &[String], aliases: &BTreeMap<(usize, String), Vec<String>>| {
        let base = &scopes[scope];
        let first = segs[0].as_str();
        let ups = segs.iter().take_while(|s| *s == "super").count();
        let (mut out, rest) = match first {
            "crate" => (vec![], &segs[1..]),
            "self" => (base.clone(), &segs[1..]),
            "super" => (base[..base.len().saturating_sub(ups)].to_vec(), &segs[ups..]),
            _ if declared(scope, first) => (base.clone(), segs),
            _ => (aliases.get(&(scope, first.to_string()))?.clone(), &segs[1..]),
        };
        out.extend(rest.iter().cloned());
        Some(out)
    };
    let mut aliases: BTreeMap<(usize, String), Vec<String>> = BTreeMap::new();
    loop {
        let mut found = BTreeSet::new();
        let mut new_aliases = aliases.clone();
        for k in 0..t.len() {
            let Tok::Ident(w) = &t[k].tok else { continue };
            let prev = k.checked_sub(1).and_then(|p| t.get(p));
            let starts = matches!(t.get(k + 1).map(|x| &x.tok), Some(Tok::Sep))
                && !matches!(prev.map(|x| &x.tok), Some(Tok::Sep | Tok::Punct('.')));
            // `pub(in crate::x)` is a visibility.
            let visibility = is_ident(prev, "in") && k >= 2 && is_punct(t.get(k - 2), '(');
            let scope = scope_of[k];
            // A `use`d type (`Deliver::Skip`) names nothing its `use` did not.
            let module_alias =
                w.starts_with(|c: char| c.is_lowercase()) && aliases.contains_key(&(scope, w.clone()));
            let ours = matches!(w.as_str(), "crate" | "self" | "super") || declared(scope, w) || module_alias;
            if !starts || visibility || !ours {
                continue;
            }
            let in_use = is_ident(prev, "use");
            let before_use = k.checked_sub(2).and_then(|p| t.get(p));
            let reexport = in_use && (is_ident(before_use, "pub") || is_punct(before_use, ')'));
            let mut leaves = vec![];
            path_tree(&t, k, vec![], &mut leaves);
            for leaf in leaves {
                let Some(path) = absolute(scope, &leaf.segments, &aliases) else { continue };
                if path.is_empty() {
                    continue;
                }
                if in_use {
                    if let Some(name) = leaf.binds {
                        new_aliases.insert((scope, name), path.clone());
                    }
                }
                found.insert(Named { path: path.join("::"), line: leaf.line, reexport });
            }
        }
        if new_aliases == aliases {
            return found;
        }
        aliases = new_aliases;
    }
}

/// The module path of a source file: `src/runtime/replay.rs` -> `runtime::replay`.
fn module_of(file: &Path, src: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    let parts: Vec<&str> = parts.iter().map(String::as_str).filter(|p| *p != "mod").collect();
    parts.join("::")
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

struct Module {
    /// `src/...`, for messages.
    file: String,
    names: BTreeSet<Named>,
}

/// Every library module (file) and the paths of ours its non-test code names.
fn library_modules() -> BTreeMap<String, Module> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let src = root.join("src");
    let mut files = vec![];
    rust_files(&src, &mut files);
    let mut out = BTreeMap::new();
    for file in &files {
        let module = module_of(file, &src);
        // Test modules, the binary and the crate root may use anything.
        if module == "main" || module == "lib" || module.ends_with("tests") || module.contains("::tests::") {
            continue;
        }
        let text = std::fs::read_to_string(file).unwrap();
        let names = named_paths(&module, &text);
        let file = file.strip_prefix(root).unwrap().to_string_lossy().into_owned();
        out.insert(module, Module { file, names });
    }
    out
}

/// The module a path names: its longest prefix that is a module file.
fn resolve<'a, T>(path: &str, modules: &'a BTreeMap<String, T>) -> Option<&'a str> {
    let mut segments: Vec<&str> = path.split("::").collect();
    while !segments.is_empty() {
        if let Some((name, _)) = modules.get_key_value(&segments.join("::")) {
            return Some(name);
        }
        segments.pop();
    }
    None
}

/// What `module`'s `code` names against the rules: (target module, line, why).
fn breaches_in<T>(module: &str, code: &str, modules: &BTreeMap<String, T>) -> Vec<(String, usize, String)> {
    let mut out = vec![];
    for named in named_paths(module, code) {
        let target = resolve(&named.path, modules).unwrap_or(&named.path).to_string();
        if let Some(why) = breach(module, &target) {
            out.push((target, named.line, why));
        }
    }
    out
}

// ---------------------------------------------------------------------------
// The rules, on the code
// ---------------------------------------------------------------------------

#[test]
fn every_import_goes_to_a_layer_its_module_may_use() {
    let modules = library_modules();
    let mut found: BTreeMap<(String, String), Vec<String>> = BTreeMap::new();
    for (module, m) in &modules {
        for named in &m.names {
            let target = resolve(&named.path, &modules).unwrap_or(&named.path).to_string();
            if let Some(why) = breach(module, &target) {
                found
                    .entry((module.clone(), target))
                    .or_default()
                    .push(format!("{}:{} names {} ({why})", m.file, named.line, named.path));
            }
        }
    }
    let known: BTreeSet<(String, String)> =
        KNOWN.iter().map(|(a, b, _)| (a.to_string(), b.to_string())).collect();
    let new: Vec<_> = found.iter().filter(|(k, _)| !known.contains(*k)).flat_map(|(_, v)| v).collect();
    let gone: Vec<_> = known.iter().filter(|k| !found.contains_key(*k)).collect();
    assert!(
        new.is_empty(),
        "imports against the layers and invariants (ARCHITECTURE.md, \"Layers\"):\n{}",
        new.iter().map(|s| s.as_str()).collect::<Vec<_>>().join("\n")
    );
    assert!(gone.is_empty(), "fixed, so take these off KNOWN: {gone:?}");
}

#[test]
fn every_path_of_ours_names_a_module() {
    // A path the scanner cannot place is a path it misread.
    let modules = library_modules();
    let mut lost = vec![];
    for m in modules.values() {
        lost.extend(
            m.names
                .iter()
                .filter(|n| resolve(&n.path, &modules).is_none())
                .map(|n| format!("{}:{} {}", m.file, n.line, n.path)),
        );
    }
    assert!(lost.is_empty(), "paths that name no module: {lost:?}");
}

/// The modules each module imports. A folder module that re-exports its
/// own submodule's items (`pub use detector::SsdDetector;` in `vision/mod.rs`)
/// publishes a part of itself rather than importing it: that is no edge.
fn import_graph(modules: &BTreeMap<String, Module>) -> BTreeMap<&str, BTreeSet<&str>> {
    modules
        .iter()
        .map(|(m, module)| {
            let to = module
                .names
                .iter()
                .filter_map(|n| Some((n, resolve(&n.path, modules)?)))
                .filter(|&(n, t)| t != m && !(n.reexport && within(t, m)))
                .map(|(_, t)| t)
                .collect();
            (m.as_str(), to)
        })
        .collect()
}

/// `from` reaches `to` in the graph (or is it).
fn reaches(edges: &BTreeMap<&str, BTreeSet<&str>>, from: &str, to: &str) -> bool {
    let mut seen = BTreeSet::new();
    let mut stack = vec![from];
    while let Some(m) = stack.pop() {
        if m == to {
            return true;
        }
        if seen.insert(m) {
            stack.extend(edges.get(m).into_iter().flatten().copied());
        }
    }
    false
}

/// The modules on a circle: each that can reach itself.
fn circles<'a>(edges: &BTreeMap<&'a str, BTreeSet<&'a str>>) -> BTreeSet<&'a str> {
    edges.iter().filter(|(m, to)| to.iter().any(|t| reaches(edges, t, m))).map(|(m, _)| *m).collect()
}

/// Imports that still close a circle, each with what it should become: the
/// test leaves them out of the graph. Like `KNOWN`, the list only shrinks.
const KNOWN_CIRCLES: &[(&str, &str, &str)] = &[];

#[test]
fn no_modules_import_each_other_in_a_circle() {
    let modules = library_modules();
    let mut edges = import_graph(&modules);
    // A listed import that is no longer on a circle is fixed.
    let gone: Vec<_> = KNOWN_CIRCLES
        .iter()
        .filter(|(from, to, _)| {
            !(edges.get(from).is_some_and(|e| e.contains(to)) && reaches(&edges, to, from))
        })
        .collect();
    for (from, to, _) in KNOWN_CIRCLES {
        edges.entry(from).or_default().remove(to);
    }
    let on_circle = circles(&edges);
    // The first import (by line) of each edge on a circle.
    let mut imports: BTreeMap<(&str, &str), (usize, String)> = BTreeMap::new();
    for &m in &on_circle {
        for n in &modules[m].names {
            let Some(t) = resolve(&n.path, &modules) else { continue };
            if edges[m].contains(t) && reaches(&edges, t, m) {
                let at = (n.line, format!("{m} -> {t} ({}:{} {})", modules[m].file, n.line, n.path));
                let first = imports.entry((m, t)).or_insert(at.clone());
                if at.0 < first.0 {
                    *first = at;
                }
            }
        }
    }
    let imports: Vec<String> = imports.into_values().map(|(_, s)| s).collect();
    assert!(
        on_circle.is_empty(),
        "modules on an import circle: {on_circle:?}, through:\n{}",
        imports.join("\n")
    );
    assert!(gone.is_empty(), "no longer on a circle, so take these off KNOWN_CIRCLES: {gone:?}");
}

#[test]
fn the_circle_walk_finds_circles() {
    let modules: BTreeMap<String, Module> = [
        ("vision", "pub mod grasp;\npub use grasp::GraspStage;\npub struct DetClass;"),
        ("vision::grasp", "use super::DetClass;"),
        ("sim", "pub mod images;\nenum E { Images(images::ImagesError) }"),
        ("sim::images", "use crate::sim::subject_name;"),
        ("fusion", "use crate::domain::X;"),
        ("domain", "use crate::fusion::Y;"),
        ("time", ""),
    ]
    .into_iter()
    .map(|(m, code)| (m.to_string(), Module { file: String::new(), names: named_paths(m, code) }))
    .collect();
    let edges = import_graph(&modules);
    assert!(edges["vision"].is_empty(), "a re-export of its own part is no import");
    assert_eq!(circles(&edges), BTreeSet::from(["domain", "fusion", "sim", "sim::images"]));
}

// ---------------------------------------------------------------------------
// The tables, against the tree and ARCHITECTURE.md
// ---------------------------------------------------------------------------

#[test]
fn every_module_has_a_layer() {
    let without: Vec<String> = library_modules().into_keys().filter(|m| layer_of(m).is_none()).collect();
    assert!(
        without.is_empty(),
        "modules with no layer (add them to layers.rs and ARCHITECTURE.md): {without:?}"
    );
}

#[test]
fn tables_name_modules_that_exist() {
    let modules = library_modules();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let exists = |m: &str| modules.contains_key(m) || src.join(m.replace("::", "/")).is_dir();
    let mut named: Vec<&str> = TABLE.iter().map(|(m, _)| *m).collect();
    for inv in INVARIANTS {
        named.extend(inv.from.iter().chain(inv.only).chain(inv.never));
    }
    named.extend(KNOWN.iter().flat_map(|(a, b, _)| [*a, *b]));
    let missing: Vec<&str> = named.into_iter().filter(|m| !exists(m)).collect();
    assert!(missing.is_empty(), "named in layers.rs, but no module file or folder under src/: {missing:?}");
}

/// The "## Layers" section of ARCHITECTURE.md.
fn layers_section() -> String {
    let doc = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("ARCHITECTURE.md")).unwrap();
    let start = doc.find("\n## Layers\n").expect("ARCHITECTURE.md has a \"## Layers\" section");
    let rest = &doc[start + 1..];
    let end = rest[3..].find("\n## ").map_or(rest.len(), |e| e + 3);
    rest[..end].to_string()
}

/// Text without its parenthesised asides.
fn without_asides(s: &str) -> String {
    let mut depth = 0usize;
    s.chars()
        .filter(|&c| {
            match c {
                '(' => depth += 1,
                ')' => {
                    depth = depth.saturating_sub(1);
                    return false;
                }
                _ => {}
            }
            depth == 0
        })
        .collect()
}

/// The modules a table cell names in backticks (asides left out), groups
/// spread: "`msgs::{cdr, ros2}`" -> msgs::cdr, msgs::ros2.
fn cell_modules(cell: &str) -> Vec<String> {
    let mut out = vec![];
    for (n, quoted) in without_asides(cell).split('`').enumerate() {
        if n % 2 == 0 {
            continue;
        }
        match quoted.split_once("::{") {
            Some((head, group)) => {
                out.extend(group.trim_end_matches('}').split(',').map(|m| format!("{head}::{}", m.trim())))
            }
            None => out.push(quoted.to_string()),
        }
    }
    out
}

/// The layers a "may use" cell lists, before any aside or `;`.
fn cell_layers(cell: &str) -> BTreeSet<Layer> {
    let head = cell.split(['(', ';']).next().unwrap().trim();
    match head {
        "everything" => LAYERS.iter().map(|l| l.0).collect(),
        "nothing else" => BTreeSet::new(),
        _ => head
            .split(',')
            .map(|name| {
                let name = name.trim();
                LAYERS.iter().find(|l| l.1 == name).unwrap_or_else(|| panic!("no layer {name:?}")).0
            })
            .collect(),
    }
}

#[test]
fn the_table_is_the_one_in_architecture_md() {
    let section = layers_section();
    let mut doc_table = BTreeSet::new();
    let mut rows = 0;
    for line in section.lines().filter(|l| l.starts_with("| ") && !l.starts_with("| layer ")) {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        let (name, modules, uses) = (cells[1], cells[2], cells[3]);
        let layer = LAYERS.iter().find(|l| l.1 == name).unwrap_or_else(|| panic!("no layer {name:?}")).0;
        doc_table.extend(cell_modules(modules).into_iter().map(|m| (m, layer)));
        let allowed: BTreeSet<Layer> =
            LAYERS.iter().map(|l| l.0).filter(|&to| to != layer && may_use(layer, to)).collect();
        let listed: BTreeSet<Layer> = cell_layers(uses).into_iter().filter(|&l| l != layer).collect();
        assert_eq!(
            listed, allowed,
            "ARCHITECTURE.md's {name} row says it may use {uses:?}; may_use disagrees"
        );
        rows += 1;
    }
    assert_eq!(rows, LAYERS.len(), "ARCHITECTURE.md's table has a row for each layer");
    let ours: BTreeSet<(String, Layer)> = TABLE.iter().map(|&(m, l)| (m.to_string(), l)).collect();
    let only_doc: Vec<_> = doc_table.difference(&ours).collect();
    let only_here: Vec<_> = ours.difference(&doc_table).collect();
    assert!(
        only_doc.is_empty() && only_here.is_empty(),
        "the layer tables differ: only in ARCHITECTURE.md {only_doc:?}, only in layers.rs {only_here:?}"
    );
}

#[test]
fn every_invariant_is_a_promise_of_architecture_md() {
    let flat = |s: &str| s.split_whitespace().collect::<Vec<_>>().join(" ");
    let section = flat(&layers_section());
    for inv in INVARIANTS {
        let promise = flat(inv.promise);
        assert!(section.contains(&promise), "ARCHITECTURE.md, \"Layers\", no longer says: {promise}");
    }
}

// ---------------------------------------------------------------------------
// The scanner and the rules, on code made to break them
// ---------------------------------------------------------------------------

fn paths(module: &str, code: &str) -> Vec<String> {
    named_paths(module, code).into_iter().map(|n| n.path).collect::<BTreeSet<_>>().into_iter().collect()
}

#[test]
fn the_scanner_sees_grouped_and_nested_paths() {
    let code = "use crate::{time::Timestamp, torque::ring::Ring, domain};\nlet x = crate::sim::render::Camera::new();";
    assert_eq!(
        paths("app", code),
        ["domain", "sim::render::Camera::new", "time::Timestamp", "torque::ring::Ring"]
    );
    // Groups in groups, over lines, `self` in a group, renames and globs.
    let code = "use crate::{\n    a::{b, c::{self, D}},\n    d as e,\n    f::*,\n};";
    assert_eq!(paths("app", code), ["a::b", "a::c", "a::c::D", "d", "f"]);
    let code = "use crate::torque::{ring::Ring, features};";
    assert_eq!(paths("app", code), ["torque::features", "torque::ring::Ring"]);
    // The line of each leaf.
    let lines: Vec<(String, usize)> =
        named_paths("app", "use crate::{\n  a,\n  b::C,\n};").into_iter().map(|n| (n.path, n.line)).collect();
    assert_eq!(lines, [("a".to_string(), 2), ("b::C".to_string(), 3)]);
}

#[test]
fn the_scanner_resolves_super_self_children_and_aliases() {
    // `super` from a file module is its parent; from a mod.rs, the crate root.
    assert_eq!(paths("torque::features", "use super::ring::Ring;"), ["torque::ring::Ring"]);
    assert_eq!(paths("torque", "use super::config::Config;"), ["config::Config"]);
    assert_eq!(
        paths("torque::features", "let x = super::super::time::Timestamp::ZERO;"),
        ["time::Timestamp::ZERO"]
    );
    assert_eq!(
        paths("torque::features", "use super::{ring::{Ring, JOINTS}, classifier};"),
        ["torque::classifier", "torque::ring::JOINTS", "torque::ring::Ring"]
    );
    assert_eq!(paths("torque", "use self::ring::Ring;"), ["torque::ring::Ring"]);
    // A module the file declares, named without a prefix.
    assert_eq!(
        paths("torque", "pub mod calibration;\npub use calibration::fit;"),
        ["torque::calibration::fit"]
    );
    // A name a `use` of ours brought in, and one brought in through it.
    let code =
        "use crate::torque;\nuse torque::ring;\nfn f() { torque::calibration::fit(); ring::Ring::new(); }";
    assert_eq!(
        paths("vision", code),
        ["torque", "torque::calibration::fit", "torque::ring", "torque::ring::Ring::new"]
    );
    let code = "use crate::torque as t;\nfn f() { t::calibration::fit(); }";
    assert_eq!(paths("vision", code), ["torque", "torque::calibration::fit"]);
    // Inline modules: `super` inside one is the file's module.
    assert_eq!(
        paths("msgs::ros2", "pub mod encodings {\n use self::x::Y;\n}"),
        ["msgs::ros2::encodings::x::Y"]
    );
    assert_eq!(
        paths("msgs::ros2", "pub mod encodings {\n use super::Image;\n}\nuse super::cdr::X;"),
        ["msgs::cdr::X", "msgs::ros2::Image"]
    );
}

#[test]
fn the_scanner_skips_what_is_not_an_import() {
    let code = "pub(crate) struct A;\npub(super) fn b() {}\npub(in crate::x) fn c() {}\nimpl Self { fn d() -> Self::E {} }";
    assert!(paths("torque::features", code).is_empty(), "{:?}", paths("torque::features", code));
    let code = "// crate::a\n/// [`x`](super::b)\n/* crate::c /* nested */ crate::d */\nlet s = \"crate::e\";\n\
                let r = r#\"super::f\"#; let c = '\"'; fn g<'a>(x: &'a str) {}\nlet v = x.iter().collect::<Vec<_>>();";
    assert!(paths("torque::features", code).is_empty(), "{:?}", paths("torque::features", code));
    // Test items, inline or declared, but not `cfg(not(test))` ones.
    let code = "use crate::a;\n#[cfg(test)]\nmod tests {\n use crate::b;\n}\n#[cfg(test)]\nuse crate::c;\n\
                #[cfg(test)]\n#[allow(dead_code)]\nfn helper() { crate::d::f(); }\n#[cfg(not(test))]\nuse crate::e;";
    assert_eq!(paths("app", code), ["a", "e"]);
    // Macros that name `$crate::`.
    assert_eq!(
        paths("msgs::cdr", "macro_rules! m { () => { $crate::msgs::trial::T }; }"),
        ["msgs::trial::T"]
    );
}

#[test]
fn the_rules_find_what_breaks_them() {
    let modules = library_modules();
    let found = |module: &str, code: &str| -> Vec<(String, usize)> {
        breaches_in(module, code, &modules).into_iter().map(|(t, l, _)| (t, l)).collect()
    };
    // The FSM and the ring: only time and domain, though both are core.
    assert_eq!(found("fusion", "use crate::config::FsmConfig;"), [("config".to_string(), 1)]);
    assert_eq!(found("fusion", "use crate::{time::Timestamp,\n stats::mean};"), [("stats".to_string(), 2)]);
    assert_eq!(found("fusion", "use crate::torque::ring::TorqueRing;"), [("torque::ring".to_string(), 1)]);
    assert!(found("fusion", "use crate::{time::Timestamp, domain::HandCommand};").is_empty());
    // Sources read the messages from msgs/, never from dump/ (same layer,
    // but dump/ builds on sources/).
    assert_eq!(found("sources::ros2", "use crate::dump::file::DumpReader;"), [("dump::file".to_string(), 1)]);
    assert!(found("sources::ingest", "use crate::msgs::ros2::JointState;").is_empty());
    assert_eq!(
        found("torque::ring", "use super::classifier::Classifier;"),
        [("torque::classifier".to_string(), 1)]
    );
    assert_eq!(
        found("torque::ring", "use super::features::Features;"),
        [("torque::features".to_string(), 1)]
    );
    assert_eq!(found("torque::ring", "use crate::rng::SplitMix64;"), [("rng".to_string(), 1)]);
    assert!(found("torque::ring", "use crate::domain::JOINTS;\nuse crate::time::Timestamp;").is_empty());
    // Other core modules may use core.
    assert!(found("domain", "use crate::time::Timestamp;").is_empty());
    // The live camera path: no simulator.
    assert_eq!(found("sources::ros2", "use crate::sim::render::Camera;"), [("sim::render".to_string(), 1)]);
    assert_eq!(
        found("sources::ros2", "use crate::sim::session::Session;"),
        [("sim::session".to_string(), 1)]
    );
    assert!(found("sources::sim", "use crate::sim::render::Camera;").is_empty());
    assert_eq!(
        found("vision::grasp", "use crate::sim::render::Intrinsics;"),
        [("sim::render".to_string(), 1)]
    );
    // Layers, through `super` and declared children.
    assert_eq!(
        found("torque", "pub mod calibration;\npub use calibration::Fit;"),
        [("torque::calibration".to_string(), 2)]
    );
    assert_eq!(
        found("sim::session", "use super::super::dump::record::SessionWriter;"),
        [("dump::record".to_string(), 1)]
    );
    assert!(found("sim::session", "use crate::msgs::trial::TrialAnnotation;").is_empty());
    assert_eq!(layer_of("torque::ring"), Some(Core));
    assert_eq!(layer_of("torque::classifier"), Some(Models));
    assert_eq!(layer_of("msgs::ros2"), Some(Base));
    assert_eq!(layer_of("dumpling"), None);
    assert!(!may_use(Core, Base) && !may_use(Sim, Io) && may_use(Io, Sim) && !may_use(Models, Io));
}

#[test]
fn the_doc_readers_read_the_table() {
    assert_eq!(
        cell_modules("`config`, `model_file` (the one loader and `ModelError`), `msgs::{cdr, ros2}`"),
        ["config", "model_file", "msgs::cdr", "msgs::ros2"]
    );
    assert_eq!(cell_layers("core, base"), BTreeSet::from([Core, Base]));
    assert_eq!(cell_layers("nothing else (`fusion`: only `time`)"), BTreeSet::new());
    assert_eq!(cell_layers("everything").len(), LAYERS.len());
}
