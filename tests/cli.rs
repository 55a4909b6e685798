//! The binary as an operator uses it: exit codes, messages, a short run.

mod common;
use common::{handover, root, text};

use std::path::{Path, PathBuf};
use std::process::Command;

/// The default config with one line replaced, written to a temp file.
fn variant(dir: &tempfile::TempDir, from: &str, to: &str) -> PathBuf {
    variants(dir, &[(from, to)])
}

/// The default config with each `(from, to)` replaced once, in a temp file.
fn variants(dir: &tempfile::TempDir, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(root().join("config.toml")).unwrap();
    for (from, to) in edits {
        assert_eq!(text.matches(from).count(), 1, "{from}");
        text = text.replacen(from, to, 1);
    }
    let path = dir.path().join("handover.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// `handover run --config CONFIG --duration SECONDS`, its log in `dir`.
fn run_config(dir: &tempfile::TempDir, config: &Path, seconds: &str) -> std::process::Output {
    let log = dir.path().join("log.mcap");
    handover(&[
        "run",
        "--config",
        config.to_str().unwrap(),
        "--duration",
        seconds,
        "--log",
        log.to_str().unwrap(),
    ])
}

fn line_of(path: &Path, needle: &str) -> usize {
    let t = std::fs::read_to_string(path).unwrap();
    t.lines().position(|l| l.contains(needle)).unwrap() + 1
}

#[test]
fn check_config_accepts_the_default_and_prints_it() {
    let out = handover(&["check-config", "config.toml"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.contains("config.toml: valid"), "{stdout}");
    assert!(stdout.contains("release_threshold = 0.55"), "{stdout}");
    let out = handover(&["check-config"]);
    assert_eq!(out.status.code(), Some(0));
}

#[test]
fn check_config_names_file_key_and_line_of_a_misspelt_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = variant(&dir, "sync_tolerance_ms = 100", "sync_tolerence_ms = 100");
    let out = handover(&["check-config", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3));
    let err = text(&out.stderr);
    let line = line_of(&path, "sync_tolerence_ms");
    assert!(err.contains(&format!("{}:{line}:1: fusion.sync_tolerence_ms", path.display())), "{err}");
    assert!(err.contains("unknown field"), "{err}");
}

#[test]
fn check_config_names_file_key_and_line_of_an_out_of_range_value() {
    let dir = tempfile::tempdir().unwrap();
    let path = variant(&dir, "torque_stale_ms = 100", "torque_stale_ms = 5");
    let out = handover(&["check-config", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3));
    let err = text(&out.stderr);
    let line = line_of(&path, "torque_stale_ms = 5");
    assert!(
        err.contains(&format!(
            "{}:{line}:19: fusion.torque_stale_ms: 5 is out of range 10..=2000",
            path.display()
        )),
        "{err}"
    );
}

#[test]
fn missing_config_file_is_a_config_error() {
    let out = handover(&["run", "--config", "/nonexistent/handover.toml", "--duration", "1"]);
    assert_eq!(out.status.code(), Some(3));
    assert!(text(&out.stderr).contains("/nonexistent/handover.toml: cannot read"));
}

#[test]
fn mismatched_model_is_refused_at_start_up() {
    let dir = tempfile::tempdir().unwrap();
    let model = root().join("tests/fixtures/torque_window20.onnx");
    let path =
        variant(&dir, "model = \"models/torque_cnn.onnx\"", &format!("model = \"{}\"", model.display()));
    let out = run_config(&dir, &path, "1");
    assert_eq!(out.status.code(), Some(4), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(err.contains("torque_window20") && err.contains("model refused"), "{err}");
    assert!(err.contains("[1, 7, 20]") && err.contains("[1, 7, 40]"), "{err}");
    assert!(!text(&out.stdout).contains("command"), "no decision may be made");
}

#[test]
fn a_fault_injection_the_sources_cannot_apply_is_a_usage_error() {
    let out = handover(&["run", "--inject", "torque-melt@1+1", "--duration", "1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("unknown fault \"torque-melt\""), "{}", text(&out.stderr));
    let dir = tempfile::tempdir().unwrap();
    let truth = variant(&dir, "verdicts = \"detector\"", "verdicts = \"ground-truth\"");
    let log = dir.path().join("log.mcap");
    let out = handover(&[
        "run",
        "--config",
        truth.to_str().unwrap(),
        "--inject",
        "camera-freeze@1+1",
        "--log",
        log.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("needs vision.verdicts = \"detector\""), "{}", text(&out.stderr));
    assert!(!log.exists(), "refused before anything was written");
}

/// `--version` names the shipped models by the sha256 their cards give
/// (baked in by build.rs); `-V` is the short form.
#[test]
fn version_names_the_shipped_models_hashes() {
    let out = handover(&["--version"]);
    assert_eq!(out.status.code(), Some(0));
    let long = text(&out.stdout);
    assert!(long.starts_with(&format!("handover {}", env!("CARGO_PKG_VERSION"))), "{long}");
    for card in ["torque_cnn", "fingertip_ssd", "torque_fixture"] {
        let path = root().join(format!("models/{card}.json"));
        let parsed: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let sha = parsed["sha256"].as_str().unwrap();
        assert!(long.contains(&format!("{card}.onnx sha256 {sha}")), "{card}: {long}");
    }
    let short = text(&handover(&["-V"]).stdout);
    assert_eq!(short.trim(), format!("handover {}", env!("CARGO_PKG_VERSION")));
}

/// Completion scripts and the man page come from the same clap definitions
/// as the parser: every subcommand appears in them.
#[test]
fn completions_and_man_page_list_every_subcommand() {
    let bash = handover(&["completions", "bash"]);
    assert_eq!(bash.status.code(), Some(0), "{}", text(&bash.stderr));
    let man = handover(&["man"]);
    assert_eq!(man.status.code(), Some(0), "{}", text(&man.stderr));
    // roff escapes every hyphen.
    let (bash, man) = (text(&bash.stdout), text(&man.stdout).replace("\\-", "-"));
    assert!(bash.contains("_handover()") && bash.contains("complete -F _handover"), "{bash}");
    assert!(man.contains(".TH handover 1"), "{}", &man[..man.len().min(400)]);
    for sub in ["run", "replay", "eval", "record", "check-config", "sim", "hil", "bench", "completions"] {
        assert!(bash.contains(sub), "bash completion lacks {sub}");
        assert!(man.contains(sub), "man page lacks {sub}");
    }
    let zsh = handover(&["completions", "zsh"]);
    assert!(text(&zsh.stdout).starts_with("#compdef handover"), "{}", text(&zsh.stdout));
    assert_eq!(
        handover(&["completions", "tcsh"]).status.code(),
        Some(2),
        "an unknown shell is a usage error"
    );
    // --out writes a page per subcommand, the ones the top page refers to.
    let dir = tempfile::tempdir().unwrap();
    let out = handover(&["man", "--out", dir.path().to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    for page in ["handover.1", "handover-run.1", "handover-sim-session.1", "handover-check-config.1"] {
        let text = std::fs::read_to_string(dir.path().join(page)).unwrap_or_else(|e| panic!("{page}: {e}"));
        assert!(text.contains(".TH "), "{page}");
    }
    let out = handover(&["man", "--out", "/nonexistent/dir"]);
    assert_eq!(out.status.code(), Some(6));
    assert!(text(&out.stderr).contains("/nonexistent/dir: cannot write"), "{}", text(&out.stderr));
}

#[test]
fn bad_duration_is_a_usage_error() {
    let out = handover(&["run", "--duration", "-3"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn every_subcommand_has_help() {
    for args in [
        vec!["--help"],
        vec!["run", "--help"],
        vec!["replay", "--help"],
        vec!["record", "--help"],
        vec!["check-config", "--help"],
        vec!["sim", "session", "--help"],
        vec!["sim", "judge", "--help"],
        vec!["completions", "--help"],
        vec!["man", "--help"],
    ] {
        let out = handover(&args);
        assert_eq!(out.status.code(), Some(0), "{args:?}");
        assert!(text(&out.stdout).contains("Usage"), "{args:?}");
    }
    assert!(text(&handover(&["--help"]).stdout).contains("Exit codes"));
}

#[test]
fn run_on_the_embedded_default_prints_decisions_and_exits_zero() {
    // The default: the simulator's evaluation subjects, the trained CNN.
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("decisions.mcap");
    let out = handover(&["run", "--duration", "5", "--log", log.to_str().unwrap()]);
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", text(&out.stderr));
    assert!(stdout.contains("source Sim") && stdout.contains("trial 0 begins"), "{stdout}");
    assert!(stdout.contains("waiting -> presenting"), "torques and vision flow: {stdout}");
    // Trial 0 (3.5 s) is complete and scored, and scored right.
    let trial0 = stdout.lines().find(|l| l.contains("trial 0 ") && l.contains("expected")).expect(&stdout);
    assert!(trial0.ends_with(": ok"), "{stdout}");
    // Every release command has an outcome: done, or (decided just before
    // the run stopped, on a loaded machine) not sent and logged as failed.
    let releases = stdout.matches("command RELEASE").count();
    let outcomes =
        stdout.matches("hand RELEASE done").count() + stdout.matches("hand RELEASE FAILED").count();
    assert_eq!(releases, outcomes, "{stdout}");
    // The decision log was written and closed.
    let reader = handover::dump::file::DumpReader::open(&log).unwrap();
    let n = reader
        .messages()
        .unwrap()
        .filter(|m| m.as_ref().is_ok_and(|m| m.topic() == "/handover/decision"))
        .count();
    assert!(n >= 5, "{n} decision records");
}

#[test]
fn run_on_the_scripted_source_releases_a_pull_and_holds_a_push() {
    let dir = tempfile::tempdir().unwrap();
    let path = common::scripted_config(dir.path());
    let out = run_config(&dir, &path, "5");
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", text(&out.stderr));
    // The script starts with pull, then push: the first is released, the second held.
    assert!(stdout.contains("trial 0 begins: receiver will pull"), "{stdout}");
    assert!(stdout.contains("contact -> releasing (release-confirmed)"), "{stdout}");
    assert!(stdout.contains("command RELEASE"), "{stdout}");
    assert!(stdout.contains("hand RELEASE done"), "{stdout}");
    assert!(stdout.contains("trial 0 pull: released"), "{stdout}");
    // The push trial ends at 5.05 s, just after the run: held, never scored as released.
    assert!(
        stdout.contains("trial 1 push: held; expected hold: ok")
            || stdout.contains("trial 1 push: not scored"),
        "{stdout}"
    );
    assert_eq!(stdout.matches("command RELEASE").count(), 1, "{stdout}");
}

#[test]
fn sigterm_stops_the_run_cleanly_with_the_hand_holding() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("decisions.mcap");
    let child = Command::new(env!("CARGO_BIN_EXE_handover"))
        .args(["run", "--log", log.to_str().unwrap()])
        .current_dir(root())
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Stop during the first trial's approach, before any release.
    std::thread::sleep(std::time::Duration::from_millis(700));
    let killed = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    assert!(stdout.contains("handover: 0 trials scored"), "summary printed: {stdout}");
    let trial0 = stdout.lines().find(|l| l.contains("trial 0 ") && l.contains("not scored"));
    assert!(trial0.is_some(), "{stdout}");
    assert!(!stdout.contains("command"), "no command on shutdown: {stdout}");
}

#[test]
fn sim_session_writes_a_replayable_dump() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("collection.mcap");
    let out = handover(&["sim", "session", "--subjects", "collection", "--out", dump.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("10 subjects x 6 actions x 1 = 60 trials"), "{}", text(&out.stdout));
    let log = dir.path().join("log.mcap");
    let out = handover(&["replay", dump.to_str().unwrap(), "--log", log.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("60 trials scored"), "{}", text(&out.stdout));
    let human = text(&out.stdout);

    // The same replay with JSON decisions: stdout holds nothing but events,
    // and they say what the text said, trial by trial.
    let out =
        handover(&["replay", dump.to_str().unwrap(), "--log", log.to_str().unwrap(), "--output", "json"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let events: Vec<serde_json::Value> = text(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    assert!(events.iter().all(|e| e["event"].is_string()), "every line is an event");
    let summary = events.last().unwrap();
    assert_eq!(
        (summary["event"].as_str(), summary["scored"].as_u64()),
        (Some("summary"), Some(60)),
        "{summary}"
    );
    let outcomes: Vec<(u64, bool)> = events
        .iter()
        .filter(|e| e["event"] == "outcome")
        .map(|e| (e["trial"].as_u64().unwrap(), e["released"].as_bool().unwrap()))
        .collect();
    let from_text: Vec<(u64, bool)> = human
        .lines()
        .filter_map(|l| l.trim_start().strip_prefix("=> trial "))
        .map(|l| {
            let (n, rest) = l.split_once(' ').unwrap();
            (n.parse().unwrap(), rest.split_once(": ").unwrap().1.starts_with("released"))
        })
        .collect();
    assert_eq!(outcomes.len(), 60);
    assert_eq!(outcomes, from_text);
    assert_eq!(
        events.iter().filter(|e| e["event"] == "command" && e["command"] == "RELEASE").count(),
        human.matches("command RELEASE").count()
    );
}

#[test]
fn the_second_depth_sensor_changes_depth_only() {
    // The sample set (six frames) with each depth sensor: the same colour
    // and labels; flying pixels move depth pixels in every frame, and the
    // default renders the committed sample (docs/sim-samples) bit for bit.
    let dir = tempfile::tempdir().unwrap();
    let render = |name: &str, extra: &[&str]| {
        let out_dir = dir.path().join(name);
        let mut args = vec!["sim", "images", "--sample", "--out", out_dir.to_str().unwrap()];
        args.extend_from_slice(extra);
        let out = handover(&args);
        assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
        out_dir
    };
    let default = render("dropouts", &[]);
    let flying = render("flying", &["--depth-sensor", "flying-pixels"]);
    let read = |d: &Path, f: &str| std::fs::read(d.join(f)).unwrap();
    assert_eq!(read(&default, "index.csv"), read(&flying, "index.csv"));
    let mut names: Vec<_> =
        std::fs::read_dir(default.join("depth")).unwrap().map(|e| e.unwrap().file_name()).collect();
    names.sort();
    assert_eq!(names.len(), 6);
    let committed = root().join("docs/sim-samples");
    for n in &names {
        let n = n.to_str().unwrap();
        assert_eq!(
            read(&default, &format!("images/{n}")),
            read(&flying, &format!("images/{n}")),
            "{n}: colour"
        );
        assert_ne!(read(&default, &format!("depth/{n}")), read(&flying, &format!("depth/{n}")), "{n}: depth");
        for f in [format!("images/{n}"), format!("depth/{n}")] {
            assert!(read(&default, &f) == read(&committed, &f), "{f} differs from docs/sim-samples");
        }
    }
}

#[test]
fn sim_images_without_the_object_keeps_the_hands_and_labels_no_object() {
    let dir = tempfile::tempdir().unwrap();
    let render = |name: &str, extra: &[&str]| {
        let out_dir = dir.path().join(name);
        let mut args = vec!["sim", "images", "--sample", "--scene", "--out", out_dir.to_str().unwrap()];
        args.extend_from_slice(extra);
        let out = handover(&args);
        assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
        out_dir
    };
    let (with, without) = (render("with", &[]), render("without", &["--without-object"]));
    let xmls = |d: &Path| -> Vec<String> {
        let mut names: Vec<_> = std::fs::read_dir(d.join("images"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "xml"))
            .collect();
        names.sort();
        names.iter().map(|p| std::fs::read_to_string(p).unwrap()).collect()
    };
    let count = |xml: &str, class: &str| xml.matches(&format!("<name>{class}</name>")).count();
    let (a, b) = (xmls(&with), xmls(&without));
    assert_eq!((a.len(), b.len()), (6, 6));
    for (a, b) in a.iter().zip(&b) {
        assert_eq!((count(a, "object"), count(b, "object")), (1, 0), "{b}");
        // The hand is the same hand: its tips, no longer hidden behind the object, only gain boxes.
        let tips = |x: &str| count(x, "thumb_tip") + count(x, "finger_tip");
        assert!(tips(b) >= tips(a), "{a}\n{b}");
    }
    assert!(b.iter().map(|x| count(x, "thumb_tip") + count(x, "finger_tip")).sum::<usize>() >= 12);
    let index = std::fs::read_to_string(without.join("index.csv")).unwrap();
    let objects: Vec<&str> = index.lines().skip(1).map(|l| l.split(',').nth(6).unwrap()).collect();
    assert_eq!(objects, ["none"; 6]);
    let scene = std::fs::read_to_string(without.join("scene.jsonl")).unwrap();
    for line in scene.lines().skip(1) {
        let f: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(f["truth"]["object"], "none");
        assert!(f["solids"].as_array().unwrap().iter().all(|s| s["label"] != 1), "no solid is the object");
    }
}

#[test]
fn sim_windows_writes_labelled_training_windows() {
    let dir = tempfile::tempdir().unwrap();
    let out = handover(&["sim", "windows", "--repeats", "1", "--out", dir.path().to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let labels = std::fs::read_to_string(dir.path().join("labels.csv")).unwrap();
    let windows = labels.lines().count() - 1;
    assert!(text(&out.stdout).contains(&format!("{windows} labelled windows")), "{}", text(&out.stdout));
    assert_eq!(labels.lines().filter(|l| l.contains(",paper,")).count(), 60, "one per trial");
    let npy = std::fs::metadata(dir.path().join("windows.npy")).unwrap().len();
    assert!(npy > (windows * 7 * 40 * 4) as u64, "{npy} bytes");
}

/// `sim session --only` draws the training world's trials from one side of a
/// factor (the leave-factor-out sessions, docs/torque.md): every object of
/// `--only heavy` weighs 0.9 kg or more, as the trial annotations say; the
/// restriction asks for the training world and says so otherwise.
#[test]
fn sim_session_only_draws_one_side_of_a_factor() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("heavy.mcap");
    let d = dump.to_str().unwrap();
    let out = handover(&["sim", "session", "--subjects", "collection", "--only", "heavy", "--out", d]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stdout));
    assert!(text(&out.stderr).contains("--world training"), "{}", text(&out.stderr));
    assert!(!dump.exists(), "nothing written on a refused command line");
    let out = handover(&[
        "sim",
        "session",
        "--subjects",
        "collection",
        "--world",
        "training",
        "--only",
        "heavy",
        "--out",
        d,
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let eval = dir.path().join("eval");
    let out = handover(&["eval", d, "--modes", "torque", "--out", eval.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eval.join("summary.json")).unwrap()).unwrap();
    let mass_bins: Vec<(String, u64)> = summary["table_iv"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|b| b["group"].as_str().unwrap() == "receiving, object mass")
        .map(|b| (b["bin"].as_str().unwrap().to_string(), b["trials"].as_u64().unwrap()))
        .collect();
    assert_eq!(mass_bins, vec![(">= 0.7 kg".to_string(), 30)], "every receiving trial's object is heavy");
}

/// The second torque sensor model (gain errors, a lagging filter, a coarser
/// grid) makes another dump of the same session, and the controller still
/// releases no trial that asks for a hold and misses at most a few that ask
/// for a release (ground-truth grasp verdicts: the torque branch decides).
#[test]
fn the_second_torque_sensor_changes_the_torques_and_the_rule_holds_on_it() {
    let dir = tempfile::tempdir().unwrap();
    let session = |name: &str, extra: &[&str]| {
        let dump = dir.path().join(name);
        let mut args = vec!["sim", "session", "--subjects", "collection", "--out", dump.to_str().unwrap()];
        args.extend_from_slice(extra);
        let out = handover(&args);
        assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
        dump
    };
    let standard = session("standard.mcap", &[]);
    let filtered = session("filtered.mcap", &["--torque-sensor", "filtered"]);
    assert_ne!(std::fs::read(&standard).unwrap(), std::fs::read(&filtered).unwrap());
    let truth = variant(&dir, "verdicts = \"detector\"", "verdicts = \"ground-truth\"");
    let text_of = |p: &Path| std::fs::read_to_string(p).unwrap();
    // Model paths resolve against the configuration's folder: point them home.
    let config = text_of(&truth).replace("\"models/", &format!("\"{}/models/", root().display()));
    std::fs::write(&truth, config).unwrap();
    let out_dir = dir.path().join("eval");
    let out = handover(&[
        "eval",
        filtered.to_str().unwrap(),
        "--config",
        truth.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let summary: serde_json::Value = serde_json::from_str(&text_of(&out_dir.join("summary.json"))).unwrap();
    for mode in ["fusion", "torque-only"] {
        let trials = summary["per_trial"].as_array().unwrap();
        let unsafe_n = trials.iter().filter(|t| t["modes"][mode]["unsafe_release"] == true).count();
        let ok = trials.iter().filter(|t| t["modes"][mode]["success"] == true).count();
        assert_eq!(unsafe_n, 0, "{mode}");
        assert!(ok >= 57, "{mode}: {ok} of {}", trials.len());
    }
}

#[test]
fn eval_prints_the_tables_and_writes_the_same_summary_twice() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("collection.mcap");
    let out = handover(&["sim", "session", "--subjects", "collection", "--out", dump.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    for d in [&a, &b] {
        let out = handover(&["eval", dump.to_str().unwrap(), "--out", d.to_str().unwrap()]);
        let stdout = text(&out.stdout);
        assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", text(&out.stderr));
        assert!(stdout.contains("Table II") && stdout.contains("Table III"), "{stdout}");
        assert!(
            stdout.contains("vision-only") && stdout.contains("evaluated 60 trials x 3 modes"),
            "{stdout}"
        );
    }
    let (sa, sb) =
        (std::fs::read(a.join("summary.json")).unwrap(), std::fs::read(b.join("summary.json")).unwrap());
    assert_eq!(sa, sb, "summary.json is byte-identical on the same dump");
    let html = std::fs::read_to_string(a.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("Table III"));
    // Only the fusion mode, and a dump without trials is refused (exit 6).
    let out = handover(&["eval", dump.to_str().unwrap(), "--modes", "fusion", "--out", a.to_str().unwrap()]);
    assert!(!text(&out.stdout).contains("vision-only"), "{}", text(&out.stdout));
    let empty = dir.path().join("empty.mcap");
    handover::dump::file::DumpWriter::create(&empty, std::time::Duration::from_secs(1))
        .unwrap()
        .finish()
        .unwrap();
    let out = handover(&["eval", empty.to_str().unwrap(), "--out", b.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(6), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("no trial annotations"), "{}", text(&out.stderr));
}

/// `handover record` on the ros2 source with STDIN as the operator's keys.
/// No publisher: the prompts and their annotations are what is checked.
fn record_prompted(
    dir: &tempfile::TempDir,
    domain: &str,
    args: &[&str],
    keys: &str,
) -> (std::process::Output, PathBuf) {
    use std::io::Write;
    let config = variants(dir, &[("\nkind = \"sim\"\n", "\nkind = \"ros2\"\n"), ("domain_id = 0\n", domain)]);
    let out = dir.path().join("session.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_handover"))
        .args([
            "record",
            "--config",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--duration",
            "30",
        ])
        .args(args)
        .current_dir(root())
        .env("RUST_LOG", "warn")
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    for line in keys.lines() {
        writeln!(stdin, "{line}").unwrap();
        std::thread::sleep(std::time::Duration::from_millis(400));
    }
    drop(stdin);
    (child.wait_with_output().unwrap(), out)
}

fn annotations(dump: &Path) -> Vec<handover::msgs::trial::TrialAnnotation> {
    use handover::msgs::ros2::{RosMessage, StringMsg};
    let reader = handover::dump::file::DumpReader::open(dump).unwrap();
    reader
        .messages()
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.topic() == "/handover/trial")
        .map(|m| serde_json::from_str(&StringMsg::decode(&m.data).unwrap().data).unwrap())
        .collect()
}

#[test]
fn record_prompts_the_receiver_and_writes_each_trials_annotation() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "--prompt",
        "pull,push,hold",
        "--subject",
        "s07",
        "--auto",
        "0.2",
        "--approach-s",
        "0.2",
        "--action-s",
        "0.4",
    ];
    let (out, dump) = record_prompted(&dir, "domain_id = 93\n", &args, "");
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", text(&out.stderr));
    // The prompts, in order, and the session ends by itself.
    let order =
        ["next action PULL", "PULL NOW", "next action PUSH", "PUSH NOW", "next action HOLD", "HOLD NOW"];
    let mut at = 0;
    for p in order {
        at += stdout[at..].find(p).unwrap_or_else(|| panic!("no {p:?} after byte {at}:\n{stdout}"));
    }
    assert!(stdout.contains("session over: 3 trials recorded, 0 skipped, 0 not reached"), "{stdout}");
    let a = annotations(&dump);
    let actions: Vec<_> = a.iter().map(|a| (a.trial, a.action.name(), a.subject.as_str())).collect();
    assert_eq!(actions, [(0, "pull", "s07"), (1, "push", "s07"), (2, "hold", "s07")]);
    for t in &a {
        assert!(t.to_marker().is_ok(), "{t:?}");
        assert_eq!(t.action_start_ns - t.start_ns, 200_000_000);
        assert_eq!(t.end_ns - t.action_start_ns, 400_000_000);
    }
    assert!(a[1].start_ns >= a[0].end_ns + 200_000_000, "the gap between trials");
}

#[test]
fn record_by_hand_takes_enter_skip_and_quit() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["--prompt", "bump,no-action,pull-up", "--approach-s", "0", "--action-s", "0.2"];
    // Skip the bump, present for the no-action, quit before the pull-up.
    let (out, dump) = record_prompted(&dir, "domain_id = 94\n", &args, "s\n\nq");
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", text(&out.stderr));
    assert!(stdout.contains("trial 0 (bump): skipped"), "{stdout}");
    assert!(stdout.contains("session over: 1 trials recorded, 1 skipped, 1 not reached"), "{stdout}");
    let a = annotations(&dump);
    assert_eq!(a.len(), 1);
    assert_eq!((a[0].trial, a[0].action.name()), (1, "no-action"));
    assert_eq!(a[0].expected, handover::msgs::trial::Expected::Hold);
}

#[test]
fn prompts_need_a_live_source() {
    let dir = tempfile::tempdir().unwrap();
    let out = handover(&["record", "--out", dir.path().join("x.mcap").to_str().unwrap(), "--prompt", "pull"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("--prompt is for a live receiver: it needs sources.kind = \"ros2\""));
    let out = handover(&["record", "--out", "x.mcap", "--prompt", "pull,wave"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("\"wave\" is not an action"), "{}", text(&out.stderr));
}

/// `handover sim kortex`: the stand-in arm serves, says where and what, and
/// refuses a fault it does not know.
#[test]
fn sim_kortex_serves_for_its_duration_and_names_a_bad_fault() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("pw"), "bench\n").unwrap();
    let config = variant(&dir, "password_file = \"\"", "password_file = \"pw\"");
    let cfg = config.to_str().unwrap();
    let any = ["--tcp", "127.0.0.1:0", "--udp", "127.0.0.1:0"];
    let out = common::handover(&[&["sim", "kortex", "-c", cfg, "--duration", "0.5"][..], &any].concat());
    let stdout = common::text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}{}", common::text(&out.stderr));
    assert!(stdout.contains("Kortex base emulator on TCP 127.0.0.1:"), "{stdout}");
    assert!(stdout.contains("served 0 feedbacks"), "{stdout}");
    assert!(!stdout.contains("bench"), "no password shown: {stdout}");
    let args = [&["sim", "kortex", "-c", cfg, "--duration", "0.5", "--fault", "drop=2"][..], &any].concat();
    let out = common::handover(&args);
    let stderr = common::text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("drop=2") && stderr.contains("0..=1"), "{stderr}");
}

/// A dump of `seconds` of a still arm at `q_deg` holding `mass_kg`, joint 3
/// (the Gen3's at 180 degrees at home) flipping between +pi and -pi sample
/// by sample in its noise, as a Kortex arm's wrapped angles do.
fn still_arm_dump(path: &Path, q_deg: [f64; 7], mass_kg: f64) {
    use handover::arm::{wrap_pi, Gen3, Payload};
    use handover::dump::file::{DumpWriter, Encoding};
    use handover::msgs::ros2::{Header, JointState, RosMessage, Time};
    let q = q_deg.map(f64::to_radians);
    let object = Payload { mass_kg, com_ee: nalgebra::Vector3::new(0.0, 0.0, 0.12) };
    let g = Gen3::urdf().gravity_torques(&q, &[Payload::SDH, object]).unwrap();
    let mut w = DumpWriter::create(path, std::time::Duration::from_secs(1)).unwrap();
    let ch = w.channel("/joint_states", JointState::NAME, JointState::SCHEMA, Encoding::Ros2).unwrap();
    for k in 0..400u64 {
        let ns = 1_000_000_000 + 25_000_000 * k;
        let mut qk = q;
        qk[2] += if k % 2 == 0 { 0.002 } else { -0.002 };
        let msg = JointState {
            header: Header { stamp: Time::from_nanos(ns as i64).unwrap(), frame_id: String::new() },
            name: (1..=7).map(|j| format!("joint_{j}")).collect(),
            position: qk.map(wrap_pi).to_vec(),
            velocity: vec![],
            // Kinova reports the holding torque reversed (torque.sign = -1).
            effort: (0..7).map(|j| -g[j] + 0.03 * ((k * 7 + j as u64) as f64).sin()).collect(),
        };
        let mut bytes = vec![];
        msg.encode_into(&mut bytes).unwrap();
        w.write(ch, ns, &bytes).unwrap();
    }
    w.finish().unwrap();
}

/// `handover calibrate` on a dump whose joint 3 sits at +-pi gives the pose
/// and payload it gives at 179 degrees: the still run averages the short
/// way round (a plain mean put joint 3 near 0 and fitted half a turn away).
#[test]
fn calibrate_at_plus_minus_pi_gives_the_pose_and_payload_of_179_degrees() {
    let dir = tempfile::tempdir().unwrap();
    let calibrated = |joint3_deg: f64| {
        let dump = dir.path().join(format!("still-{joint3_deg}.mcap"));
        still_arm_dump(&dump, [0.0, 15.0, joint3_deg, 230.0, 0.0, 55.0, 90.0], 0.6);
        let out = handover(&["calibrate", dump.to_str().unwrap()]);
        let stdout = text(&out.stdout);
        assert_eq!(out.status.code(), Some(0), "{stdout}{}", text(&out.stderr));
        assert!(stdout.contains("check: ok"), "{stdout}");
        let field = |prefix: &str| stdout.lines().find_map(|l| l.strip_prefix(prefix)).unwrap().to_string();
        let pose: Vec<f64> = field("pose (deg):").split_whitespace().map(|v| v.parse().unwrap()).collect();
        let payload: f64 =
            field("sign -1 (as configured): payload ").split_whitespace().next().unwrap().parse().unwrap();
        (pose, payload, stdout)
    };
    let (pose_pi, payload_pi, text_pi) = calibrated(180.0);
    let (pose_179, payload_179, _) = calibrated(179.0);
    assert!((payload_pi - 0.6).abs() < 0.02 && (payload_179 - 0.6).abs() < 0.02, "{text_pi}");
    assert!((payload_pi - payload_179).abs() < 0.02, "{payload_pi} vs {payload_179}");
    assert!((pose_pi[2].abs() - 180.0).abs() < 0.01, "joint 3 at {} deg: {text_pi}", pose_pi[2]);
    for j in [0, 1, 3, 4, 5, 6] {
        assert!((pose_pi[j] - pose_179[j]).abs() < 0.01, "joint {}: {pose_pi:?} vs {pose_179:?}", j + 1);
    }
    assert!(text_pi.contains("still stretch: 400 samples"), "{text_pi}");
}

/// `handover sim score` on the committed sets of both renderers: one row
/// a set with its frame count, and the shipped SSD finds the grasp on the
/// ray caster's own frames; a folder without index.csv is refused (exit 6)
/// naming the file.
#[test]
fn sim_score_scores_each_renderers_set() {
    let ray = root().join("docs/sim-samples");
    let cycles = root().join("docs/blender-samples/cycles");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("scores.json");
    let out = handover(&[
        "sim",
        "score",
        ray.to_str().unwrap(),
        cycles.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}{}", text(&out.stderr));
    assert!(stdout.contains("| set | frames | grasped | AP@0.5 thumb"), "{stdout}");
    let scores: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(scores[0]["frames"], 6, "{scores}");
    assert_eq!(scores[1]["frames"], 3, "{scores}");
    for s in scores.as_array().unwrap() {
        for ap in s["ap50"].as_array().unwrap() {
            let ap = ap.as_f64().unwrap_or(f64::NAN);
            assert!(ap.is_nan() || (0.0..=1.0).contains(&ap), "{s}");
        }
    }
    assert!(scores[0]["grasp_recall"].as_f64().unwrap() > 0.5, "the ray caster's own frames: {scores}");
    let empty = tempfile::tempdir().unwrap();
    let out = handover(&["sim", "score", empty.path().to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(6), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("index.csv"), "{}", text(&out.stderr));
}
