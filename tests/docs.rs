//! The documentation's commands are checked, as issue 33 asks:
//!
//! - every `handover ...` command that README.md or a guide in docs/ shows,
//!   in a shell block or inline in the text and tables, parses against the
//!   command line (a renamed or removed flag fails here, with file:line);
//! - every ```sh block is run, in a scratch folder beside the repository's
//!   files with the tested binary as `handover` on PATH, unless its first
//!   line says why not: `# not run by tests: WHY`, or `# run by FILE...`
//!   where FILE is the test or CI script that runs the same commands.
//!
//! In a run block `cargo run --release --locked -- ARGS` is `handover ARGS`
//! (the same command on the tested build) and `cargo test --locked` is left
//! out: it is this suite.

mod common;

use clap::Parser;
use handover::commands::cli::Cli;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// A fenced block or an inline code span, where it is.
struct Snippet {
    file: String,
    line: usize,
    info: String,
    text: String,
}

/// README.md and every guide in docs/.
fn documents() -> Vec<PathBuf> {
    let mut files = vec![common::root().join("README.md")];
    let mut guides: Vec<PathBuf> = std::fs::read_dir(common::root().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    guides.sort();
    files.extend(guides);
    files
}

/// Fenced blocks (with their info string) and inline code spans.
fn snippets(path: &Path) -> (Vec<Snippet>, Vec<Snippet>) {
    let name = path.strip_prefix(common::root()).unwrap().display().to_string();
    let text = std::fs::read_to_string(path).unwrap();
    let (mut blocks, mut spans) = (Vec::new(), Vec::new());
    let mut open: Option<Snippet> = None;
    for (i, line) in text.lines().enumerate() {
        if let Some(rest) = line.strip_prefix("```") {
            match open.take() {
                Some(b) => blocks.push(b),
                None => {
                    open = Some(Snippet {
                        file: name.clone(),
                        line: i + 1,
                        info: rest.trim().into(),
                        text: String::new(),
                    })
                }
            }
            continue;
        }
        if let Some(b) = &mut open {
            b.text.push_str(line);
            b.text.push('\n');
            continue;
        }
        // Inline spans: text between pairs of backticks on one line.
        for (k, span) in line.split('`').enumerate() {
            if k % 2 == 1 {
                spans.push(Snippet {
                    file: name.clone(),
                    line: i + 1,
                    info: String::new(),
                    text: span.into(),
                });
            }
        }
    }
    assert!(open.is_none(), "{name}: a code block is never closed");
    (blocks, spans)
}

/// The block's commands, each with the index of its first line:
/// continuation lines joined, comments dropped.
fn commands(block: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut first = 0;
    for (i, line) in block.lines().enumerate() {
        if cur.is_empty() {
            first = i;
        }
        let (body, continued) = match line.trim_end().strip_suffix('\\') {
            Some(b) => (b, true),
            None => (line, false),
        };
        cur.push_str(body);
        cur.push(' ');
        if !continued {
            let c = cur.trim().to_string();
            if !c.is_empty() && !c.starts_with('#') {
                out.push((first, c));
            }
            cur.clear();
        }
    }
    out
}

/// Each `handover` invocation in a command line: its arguments. Words after
/// `#` are a comment; `&&`, `;` and pipes separate commands; redirections
/// end one. A command is `handover` or a path to it as its first word,
/// after `sudo [-u USER]`, or `cargo run --release --locked -- ARGS`.
/// `None`: the line does not split into words (an unbalanced quote).
fn invocations(command: &str) -> Option<Vec<Vec<String>>> {
    let words = shlex::split(command)?;
    let words: Vec<String> = words.into_iter().take_while(|w| !w.starts_with('#')).collect();
    let mut out = Vec::new();
    for part in words.split(|w| ["&&", "||", ";", "|"].contains(&w.as_str())) {
        let mut part: &[String] = part;
        if let Some(end) = part.iter().position(|w| w.starts_with('>') || w.starts_with('<')) {
            part = &part[..end];
        }
        if part.first().is_some_and(|w| w == "sudo") {
            part = &part[1..];
            if part.first().is_some_and(|w| w == "-u") {
                part = part.get(2..).unwrap_or(&[]);
            }
        }
        let is_cargo_run = part.len() > 4
            && part[..4].iter().map(String::as_str).eq(["cargo", "run", "--release", "--locked"]);
        let args: Vec<String> = match part.first() {
            Some(w) if w == "handover" || w.ends_with("/handover") => part[1..].to_vec(),
            Some(_) if is_cargo_run => {
                part.iter().skip_while(|w| w.as_str() != "--").skip(1).cloned().collect()
            }
            _ => continue,
        };
        out.push(args);
    }
    Some(out)
}

/// Whether clap's answer is a success: help and version are; for an inline
/// mention in the text (`handover eval`, `--config` with its value in the
/// prose after it) so is a missing argument or value.
fn parses(args: &[String], mention: bool) -> Result<(), clap::Error> {
    use clap::error::ErrorKind;
    let argv: Vec<String> = std::iter::once("handover".to_string()).chain(args.iter().cloned()).collect();
    let answer = |argv: &[String]| match Cli::try_parse_from(argv) {
        Ok(_) => Ok(()),
        Err(e) => match e.kind() {
            ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => Ok(()),
            ErrorKind::MissingRequiredArgument | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
                if mention =>
            {
                Ok(())
            }
            _ => Err(e),
        },
    };
    match answer(&argv) {
        // A mention ending in a flag whose value the prose gives ("--config
        // with my.toml"): the flag is checked with a value of its own.
        Err(e) if mention && argv.last().is_some_and(|w| w.starts_with('-') && w.len() > 1) => {
            let with_value: Vec<String> = argv.iter().cloned().chain(["1".to_string()]).collect();
            answer(&with_value).map_err(|_| e)
        }
        other => other,
    }
}

/// A synopsis, not a command: the commands table's `[--flag X]`, `a\|b`, `...`.
fn is_synopsis(span: &str) -> bool {
    span.contains('[') || span.contains('|') || span.contains("...")
}

#[test]
fn every_handover_command_in_the_docs_parses() {
    let mut checked = 0;
    let mut failures = Vec::new();
    for path in documents() {
        let (blocks, spans) = snippets(&path);
        let mut candidates: Vec<(String, usize, String, bool)> = Vec::new();
        for b in blocks.iter().filter(|b| b.info == "sh") {
            for (k, c) in commands(&b.text) {
                candidates.push((b.file.clone(), b.line + 1 + k, c, false));
            }
        }
        for s in spans.iter().filter(|s| s.text.starts_with("handover ") && !is_synopsis(&s.text)) {
            candidates.push((s.file.clone(), s.line, s.text.clone(), true));
        }
        for (file, line, c, mention) in candidates {
            // Placeholders (DUMP, FILE) parse as positionals; what is checked
            // is the subcommand and every flag's name and value.
            let Some(found) = invocations(&c) else {
                failures.push(format!("{file}:{line}: `{c}` does not split into shell words"));
                continue;
            };
            for args in found {
                match parses(&args, mention) {
                    Ok(()) => checked += 1,
                    Err(e) => failures.push(format!("{file}:{line}: `{c}`\n{}", e.render())),
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} command(s) in the docs do not parse:\n{}",
        failures.len(),
        failures.join("\n")
    );
    // The docs show far more than this; fewer means the scan broke.
    assert!(checked >= 60, "only {checked} handover commands found in README.md and docs/");
    println!("{checked} handover commands in README.md and docs/ parse");
}

/// A scratch folder that looks like the repository root (each top-level
/// entry linked, so relative paths such as models/ and config.toml resolve)
/// but keeps what a block writes to itself.
fn scratch_root() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(common::root()).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name();
        if name == "target" || name == ".git" {
            continue;
        }
        std::os::unix::fs::symlink(entry.path(), dir.path().join(&name)).unwrap();
    }
    let bin = dir.path().join(".bin");
    std::fs::create_dir(&bin).unwrap();
    std::os::unix::fs::symlink(env!("CARGO_BIN_EXE_handover"), bin.join("handover")).unwrap();
    dir
}

/// The block as the test runs it (see the module's comment).
fn runnable(block: &str) -> String {
    let mut script = String::from("set -euo pipefail\n");
    for line in block.lines() {
        let t = line.trim_start();
        if t.starts_with("cargo test --locked") {
            continue;
        }
        script.push_str(&line.replacen("cargo run --release --locked --", "handover", 1));
        script.push('\n');
    }
    script
}

/// Longest a block may run: the docs' run blocks are short on purpose.
const BLOCK_TIMEOUT: Duration = Duration::from_secs(300);

#[test]
fn every_shell_block_in_the_docs_runs_or_says_why_not() {
    let (mut ran, mut marked) = (Vec::new(), Vec::new());
    let mut failures = Vec::new();
    for path in documents() {
        let (blocks, _) = snippets(&path);
        for b in blocks.iter().filter(|b| b.info == "sh") {
            let at = format!("{}:{}", b.file, b.line);
            let first = b.text.lines().next().unwrap_or("").trim();
            if let Some(why) = first.strip_prefix("# not run by tests:") {
                assert!(!why.trim().is_empty(), "{at}: `not run by tests` without a reason");
                marked.push(format!("{at}: not run:{why}"));
                continue;
            }
            if let Some(rest) = first.strip_prefix("# run by ") {
                let file = rest.split([':', ' ', ',']).next().unwrap_or("");
                let runner = common::root().join(file);
                assert!(runner.is_file(), "{at}: says it is run by {file}, which does not exist");
                marked.push(format!("{at}: run by {file}"));
                continue;
            }
            let dir = scratch_root();
            let path_var =
                format!("{}:{}", dir.path().join(".bin").display(), std::env::var("PATH").unwrap());
            let t0 = Instant::now();
            let mut child = Command::new("bash")
                .arg("-c")
                .arg(runnable(&b.text))
                .current_dir(dir.path())
                .env("PATH", path_var)
                .env("RUST_LOG", "warn")
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap();
            let status = loop {
                if let Some(s) = child.try_wait().unwrap() {
                    break Some(s);
                }
                if t0.elapsed() > BLOCK_TIMEOUT {
                    child.kill().unwrap();
                    break None;
                }
                std::thread::sleep(Duration::from_millis(100));
            };
            let out = child.wait_with_output().unwrap();
            let secs = t0.elapsed().as_secs_f64();
            match status {
                Some(s) if s.success() => ran.push(format!("{at}: ran in {secs:.1} s")),
                _ => {
                    let tail = |b: &[u8]| {
                        let t = common::text(b);
                        t.lines()
                            .rev()
                            .take(15)
                            .collect::<Vec<_>>()
                            .into_iter()
                            .rev()
                            .collect::<Vec<_>>()
                            .join("\n")
                    };
                    failures.push(format!(
                        "{at}: {} after {secs:.1} s\n--- stdout\n{}\n--- stderr\n{}",
                        status.map_or("timed out".to_string(), |s| s.to_string()),
                        tail(&out.stdout),
                        tail(&out.stderr)
                    ));
                }
            }
        }
    }
    println!("{}", ran.iter().chain(&marked).cloned().collect::<Vec<_>>().join("\n"));
    assert!(
        failures.is_empty(),
        "{} shell block(s) in the docs failed:\n{}",
        failures.len(),
        failures.join("\n\n")
    );
    // The front door's own blocks run: the fresh-machine commands and the tour.
    assert!(ran.iter().filter(|r| r.starts_with("README.md:")).count() >= 2, "{ran:?}");
}
