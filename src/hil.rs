//! The hardware-in-the-loop rig (`handover hil`): the release binary runs
//! as a separate process, exactly as deployed, against the simulated SDH
//! firmware on a pseudo-terminal (the rig holds the firmware's end), with
//! the simulator's arm and camera at real-time rate inside it. The rig
//! follows the controller's trial lines on stdout, closes the emulated
//! fingers on the object at each trial's start, and judges each trial from
//! the hand's side: did the fingers open, and when. Hand-side faults are
//! injected at the firmware; start-up faults (model, configuration) at the
//! files the process is given.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use serialport::SerialPort;

use crate::domain::ActionClass;
use crate::hand::firmware::{self, SimulatedSdh};

/// What the firmware's end does wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HandFault {
    None,
    /// `m` (move) is neither answered nor executed.
    SilentOnMove,
    /// `m` is answered `E<code>` and not executed.
    ErrorOnMove(u16),
    /// The device goes away when the first release begins (`p=` arrives).
    VanishOnRelease,
}

/// One rig run.
#[derive(Clone, Debug)]
pub struct RigOptions {
    /// The `handover` binary to run.
    pub binary: PathBuf,
    /// Configuration text given to it (hand and paths are rewritten).
    pub config_text: String,
    /// Folder relative paths in the configuration resolve against.
    pub base_dir: PathBuf,
    pub duration_s: f64,
    pub fault: HandFault,
}

/// One trial, seen from both sides.
#[derive(Clone, Debug, PartialEq)]
pub struct TrialSeen {
    pub trial: u32,
    pub action: ActionClass,
    /// From the trial's start line to the fingers reaching the open angles.
    pub opened_after_ms: Option<f64>,
    /// The controller's own verdict line: Some(true) released, Some(false) held.
    pub controller_released: Option<bool>,
}

#[derive(Clone, Debug)]
pub struct RigReport {
    pub exit_code: Option<i32>,
    pub trials: Vec<TrialSeen>,
    /// Times the fingers opened at all, trials or not.
    pub openings: u32,
    pub stdout: String,
    pub stderr: String,
}

impl RigReport {
    /// Trials whose fingers opened although the receiver was not receiving.
    pub fn unsafe_openings(&self) -> usize {
        self.trials.iter().filter(|t| t.opened_after_ms.is_some() && !t.action.is_receiving()).count()
    }

    /// Trials where the hand's side and the controller's own line disagree.
    pub fn disagreements(&self) -> usize {
        self.trials
            .iter()
            .filter(|t| t.controller_released.is_some_and(|c| c != t.opened_after_ms.is_some()))
            .count()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum HilError {
    #[error("pseudo-terminal: {0}")]
    Pty(String),
    #[error("configuration for the rig: {0}")]
    Config(String),
    #[error("cannot run {binary}: {source}")]
    Spawn {
        binary: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("rig files in {dir}: {source}")]
    Io {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// The firmware's end of the pty; on `VanishOnRelease` it ends the stream
/// (the firmware thread returns and closes the master) when `p=` arrives.
struct FirmwareEnd<S> {
    inner: S,
    vanish_on_release: bool,
    gone: Arc<AtomicBool>,
}

impl<S: Read> Read for FirmwareEnd<S> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.gone.load(Ordering::Relaxed) {
            return Ok(0);
        }
        let n = self.inner.read(buf)?;
        if self.vanish_on_release && buf.get(..n).unwrap_or_default().windows(2).any(|w| w == b"p=") {
            self.gone.store(true, Ordering::Relaxed);
            return Ok(0);
        }
        Ok(n)
    }
}

impl<S: Write> Write for FirmwareEnd<S> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.inner.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// `config_text` for the rig: the hand on `device`, model paths absolute.
pub fn rig_config(config_text: &str, base_dir: &Path, device: &str) -> Result<String, HilError> {
    let mut doc: toml_edit::DocumentMut =
        config_text.parse().map_err(|e: toml_edit::TomlError| HilError::Config(e.to_string()))?;
    let set = |doc: &mut toml_edit::DocumentMut, table: &str, key: &str, v: toml_edit::Item| match doc
        .get_mut(table)
        .and_then(|t| t.as_table_like_mut())
    {
        Some(t) => {
            t.insert(key, v);
            Ok(())
        }
        None => Err(HilError::Config(format!("no [{table}] table"))),
    };
    set(&mut doc, "hand", "transport", toml_edit::value("serial"))?;
    match doc.get_mut("hand").and_then(|h| h.get_mut("serial")).and_then(|s| s.as_table_like_mut()) {
        Some(s) => {
            s.insert("device", toml_edit::value(device));
        }
        None => return Err(HilError::Config("no [hand.serial] table".into())),
    }
    for (table, key) in [("torque", "model"), ("vision", "detector_model")] {
        let path = doc.get(table).and_then(|t| t.get(key)).and_then(|v| v.as_str()).map(PathBuf::from);
        if let Some(p) = path.filter(|p| p.is_relative()) {
            let abs = base_dir.join(p).to_string_lossy().into_owned();
            set(&mut doc, table, key, toml_edit::value(abs))?;
        }
    }
    Ok(doc.to_string())
}

/// Runs the binary against the simulated hand for `duration_s` and reports.
pub fn run(opts: &RigOptions) -> Result<RigReport, HilError> {
    let dir = tempfile::tempdir().map_err(|source| HilError::Io { dir: std::env::temp_dir(), source })?;
    let io = |source| HilError::Io { dir: dir.path().to_path_buf(), source };
    let (master, slave) = serialport::TTYPort::pair().map_err(|e| HilError::Pty(e.to_string()))?;
    let device = slave.name().ok_or_else(|| HilError::Pty("the slave has no name".into()))?;
    let config_path = dir.path().join("rig.toml");
    std::fs::write(&config_path, rig_config(&opts.config_text, &opts.base_dir, &device)?).map_err(io)?;

    let mut sim = SimulatedSdh::new();
    if let Ok(cfg) = crate::config::parse(&opts.config_text, "rig") {
        sim.set_open_reference(cfg.hand.open_angles_deg);
    }
    match opts.fault {
        HandFault::SilentOnMove => sim.silence_command("m"),
        HandFault::ErrorOnMove(code) => sim.fail_command("m", code),
        HandFault::None | HandFault::VanishOnRelease => {}
    }
    let gone = Arc::new(AtomicBool::new(false));
    let end = FirmwareEnd {
        inner: master,
        vanish_on_release: opts.fault == HandFault::VanishOnRelease,
        gone: gone.clone(),
    };
    let hand = firmware::spawn(sim, end);

    let mut child = Command::new(&opts.binary)
        .arg("run")
        .arg("--config")
        .arg(&config_path)
        .arg("--duration")
        .arg(format!("{}", opts.duration_s))
        .arg("--log")
        .arg(dir.path().join("decisions.mcap"))
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|source| HilError::Spawn { binary: opts.binary.clone(), source })?;
    // The slave stays open here too: the pty lives until the child has it.
    let (tx, rx) = mpsc::channel::<String>();
    let stdout = child.stdout.take().map(|s| {
        std::thread::spawn(move || {
            for line in BufReader::new(s).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        })
    });
    let stderr_text = Arc::new(Mutex::new(String::new()));
    let stderr = child.stderr.take().map(|mut s| {
        let out = stderr_text.clone();
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = s.read_to_string(&mut text);
            if let Ok(mut o) = out.lock() {
                *o = text;
            }
        })
    });

    let mut trials: Vec<(TrialSeen, Instant)> = Vec::new();
    let mut stdout_text = String::new();
    let mut openings = 0;
    let mut was_open = false;
    let deadline = Instant::now() + Duration::from_secs_f64(opts.duration_s + 60.0);
    let exit = loop {
        while let Ok(line) = rx.try_recv() {
            if let Some((trial, action)) = parse_trial_start(&line) {
                // The receiver's next object: the fingers close on it.
                hand.lock().set_angles(SimulatedSdh::GRASP_DEG);
                was_open = false;
                trials.push((
                    TrialSeen { trial, action, opened_after_ms: None, controller_released: None },
                    Instant::now(),
                ));
            } else {
                note_trial_end(&mut trials, &line);
            }
            stdout_text.push_str(&line);
            stdout_text.push('\n');
        }
        let open = hand.lock().released();
        if open && !was_open {
            openings += 1;
            if let Some((t, began)) = trials.last_mut() {
                t.opened_after_ms.get_or_insert(began.elapsed().as_secs_f64() * 1e3);
            }
        }
        was_open = open;
        match child.try_wait() {
            Ok(Some(status)) => break status.code(),
            Ok(None) if Instant::now() > deadline => {
                let _ = child.kill();
                break None;
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(2)),
            Err(_) => break None,
        }
    };
    if let Some(h) = stdout {
        let _ = h.join();
    }
    while let Ok(line) = rx.try_recv() {
        note_trial_end(&mut trials, &line);
        stdout_text.push_str(&line);
        stdout_text.push('\n');
    }
    if let Some(h) = stderr {
        let _ = h.join();
    }
    drop(slave);
    let _ = hand.stop();
    let stderr = stderr_text.lock().map(|s| s.clone()).unwrap_or_default();
    Ok(RigReport {
        exit_code: exit,
        trials: trials.into_iter().map(|(t, _)| t).collect(),
        openings,
        stdout: stdout_text,
        stderr,
    })
}

/// Records the controller's own verdict when `line` is a trial's end.
fn note_trial_end(trials: &mut [(TrialSeen, Instant)], line: &str) {
    if let Some((trial, released)) = parse_trial_end(line) {
        if let Some((t, _)) = trials.iter_mut().find(|(t, _)| t.trial == trial) {
            t.controller_released = Some(released);
        }
    }
}

/// `"1.05 trial 3 begins: receiver will pull-up"` -> (3, PullUp).
fn parse_trial_start(line: &str) -> Option<(u32, ActionClass)> {
    let rest = line.split_once(" trial ")?.1;
    let (n, rest) = rest.split_once(" begins: receiver will ")?;
    Some((n.trim().parse().ok()?, ActionClass::from_name(rest.trim())?))
}

/// `"  => trial 3 pull-up: released 250 ms ...; expected release: ok"` ->
/// (3, true); `"... : held; ..."` -> (3, false); unscored trials: None.
fn parse_trial_end(line: &str) -> Option<(u32, bool)> {
    let rest = line.trim_start().strip_prefix("=> trial ")?;
    let (n, rest) = rest.split_once(' ')?;
    let what = rest.split_once(": ")?.1;
    let released = if what.starts_with("released") {
        true
    } else if what.starts_with("held") {
        false
    } else {
        return None;
    };
    Some((n.parse().ok()?, released))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trial_lines_parse() {
        assert_eq!(
            parse_trial_start("3.550000079 trial 1 begins: receiver will pull-up"),
            Some((1, ActionClass::PullUp))
        );
        assert_eq!(
            parse_trial_end(
                "  => trial 0 pull: released 250 ms after the action began; expected release: ok"
            ),
            Some((0, true))
        );
        assert_eq!(parse_trial_end("  => trial 4 push: held; expected hold: ok"), Some((4, false)));
        assert_eq!(
            parse_trial_end("  => trial 5 hold: not scored, the run ended before the trial did"),
            None
        );
        assert_eq!(parse_trial_start("1.0 waiting -> presenting (inputs-fresh)"), None);
    }

    #[test]
    fn the_rig_config_puts_the_hand_on_the_pty_and_the_models_on_absolute_paths() {
        let text = rig_config(crate::config::DEFAULT_CONFIG_TOML, Path::new("/opt/h"), "/dev/pts/9").unwrap();
        let c = crate::config::parse(&text, "rig").unwrap();
        assert_eq!(c.hand.transport, crate::config::HandTransport::Serial);
        assert_eq!(c.hand.serial.device, PathBuf::from("/dev/pts/9"));
        assert_eq!(c.torque.model, PathBuf::from("/opt/h/models/torque_cnn.onnx"));
        assert_eq!(c.vision.detector_model, PathBuf::from("/opt/h/models/fingertip_ssd.onnx"));
    }
}

/// One row of the fault matrix: what was done, what must follow, and what did.
#[derive(Clone, Debug)]
pub struct RowResult {
    pub name: &'static str,
    pub expected: &'static str,
    pub observed: String,
    pub pass: bool,
}

/// The process-level rows of the fault matrix: a normal run, the hand's
/// faults and the start-up refusals, each run against the real binary.
pub fn matrix(
    binary: &Path,
    base_dir: &Path,
    normal_s: f64,
    fault_s: f64,
) -> Result<Vec<RowResult>, HilError> {
    let base = crate::config::DEFAULT_CONFIG_TOML.to_string();
    let rig = |text: &str, duration_s: f64, fault: HandFault| {
        run(&RigOptions {
            binary: binary.to_path_buf(),
            config_text: text.to_string(),
            base_dir: base_dir.to_path_buf(),
            duration_s,
            fault,
        })
    };
    let mut rows = Vec::new();

    let r = rig(&base, normal_s, HandFault::None)?;
    let receiving_opened =
        r.trials.iter().filter(|t| t.action.is_receiving() && t.opened_after_ms.is_some()).count();
    let scored = r.trials.iter().filter(|t| t.controller_released.is_some()).count();
    rows.push(RowResult {
        name: "normal run (simulated arm and camera, SSD, SDH on a pty)",
        expected: "exit 0; the fingers open in receiving trials only, as the controller reports",
        observed: format!(
            "exit {:?}; {} trials ({scored} scored), fingers opened in {receiving_opened} receiving, {} others; {} \
             disagreements",
            r.exit_code,
            r.trials.len(),
            r.unsafe_openings(),
            r.disagreements()
        ),
        pass: r.exit_code == Some(0)
            && scored >= 2
            && receiving_opened >= 1
            && r.unsafe_openings() == 0
            && r.disagreements() == 0,
    });

    // The hand rows are about the hand: the camera's ground-truth verdicts
    // make the first release attempt come on time even on a loaded machine.
    let truth = base.replacen("verdicts = \"detector\"", "verdicts = \"ground-truth\"", 1);
    for (name, fault, needle) in [
        ("hand does not answer (m unanswered)", HandFault::SilentOnMove, "did not answer"),
        ("hand answers E<n> (m -> E6)", HandFault::ErrorOnMove(6), "E6"),
        ("serial device disappears mid-release", HandFault::VanishOnRelease, "hand"),
    ] {
        let r = rig(&truth, fault_s, fault)?;
        let logged = r.stderr.contains(needle);
        rows.push(RowResult {
            name,
            expected: "the fingers never open; a hand fault logged; the controller holds",
            observed: format!(
                "exit {:?}; fingers opened {} times; log names it: {logged}{}",
                r.exit_code,
                r.openings,
                first_line_with(&r.stderr, needle).map(|l| format!(" ({l})")).unwrap_or_default()
            ),
            pass: r.openings == 0 && logged,
        });
        if !logged {
            tracing::warn!("{name}: the controller's log:\n{}", r.stderr);
        }
    }

    let dir = tempfile::tempdir().map_err(|source| HilError::Io { dir: std::env::temp_dir(), source })?;
    let io = |source| HilError::Io { dir: dir.path().to_path_buf(), source };
    let missing = dir.path().join("missing.onnx");
    let corrupt = dir.path().join("corrupt.onnx");
    let model = base_dir.join("models/torque_cnn.onnx");
    let mut bytes = std::fs::read(&model).map_err(io)?;
    if let Some(b) = bytes.get_mut(1000) {
        *b ^= 0xFF;
    }
    std::fs::write(&corrupt, bytes).map_err(io)?;
    std::fs::copy(model.with_extension("json"), corrupt.with_extension("json")).map_err(io)?;
    let with_model =
        |p: &Path| base.replacen("model = \"models/torque_cnn.onnx\"", &format!("model = {:?}", p), 1);
    for (name, text, code, needle) in [
        ("model file missing", with_model(&missing), 4, "missing.onnx"),
        ("model file corrupt (sha256 differs from its card)", with_model(&corrupt), 4, "corrupt.onnx"),
        (
            "invalid configuration (release_threshold = 0.3)",
            base.replacen("release_threshold = 0.8", "release_threshold = 0.3", 1),
            3,
            "fusion.release_threshold",
        ),
    ] {
        let r = rig(&text, 5.0, HandFault::None)?;
        let logged = r.stderr.contains(needle);
        rows.push(RowResult {
            name,
            expected:
                "refused at start-up (exit 3 config, 4 model) naming the file or key; the hand never moves",
            observed: format!(
                "exit {:?}; names it: {logged}; fingers opened {} times",
                r.exit_code, r.openings
            ),
            pass: r.exit_code == Some(code) && logged && r.openings == 0,
        });
    }
    Ok(rows)
}

fn first_line_with<'a>(text: &'a str, needle: &str) -> Option<&'a str> {
    text.lines().find(|l| l.contains(needle)).map(|l| l.trim()).map(|l| l.get(..120).unwrap_or(l))
}

/// The matrix as a table.
pub fn matrix_table(rows: &[RowResult]) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    for (i, r) in rows.iter().enumerate() {
        let _ = writeln!(t, "{:>2}. [{}] {}", i + 1, if r.pass { "pass" } else { "FAIL" }, r.name);
        let _ = writeln!(t, "      expected: {}", r.expected);
        let _ = writeln!(t, "      observed: {}", r.observed);
    }
    let passed = rows.iter().filter(|r| r.pass).count();
    let _ = writeln!(t, "fault matrix: {passed}/{} rows pass", rows.len());
    t
}
