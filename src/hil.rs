//! The hardware-in-the-loop rig (`handover hil`): the release binary runs
//! as a separate process, exactly as deployed, against the simulated SDH
//! firmware on a pseudo-terminal (the rig holds the firmware's end), with
//! the simulator's arm and camera at real-time rate inside it. The rig
//! follows the controller's decision events on stdout (`run --output
//! json`: one JSON object per line, never scraped text), closes the emulated
//! fingers on the object at each trial's start, and judges each trial from
//! the hand's side: did the fingers open, and when. Hand-side faults are
//! injected at the firmware; sensor faults by the controller's own sources
//! (`run --inject`, `sources/inject.rs`); start-up faults (model,
//! configuration) at the files the process is given.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use serialport::SerialPort;

use crate::domain::ActionClass;
use crate::hand::firmware::{self, ReleaseWatch, SimulatedSdh};
use crate::hand::transport::TransportStream;
use crate::hand::CanTransport;
use crate::sources::inject::{InjectedFault, Injection, CLOCK_DRIFT_RATE};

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

/// How the rig's simulated hand is wired to the controller.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HandLink {
    /// A pseudo-terminal pair (`hand.transport = "serial"`).
    Pty,
    /// A SocketCAN interface, e.g. a `vcan0` (`hand.transport = "can"`).
    Can(String),
}

/// Where the controller's configuration points its hand.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HandEndpoint<'a> {
    Serial(&'a str),
    Can(&'a str),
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
    pub link: HandLink,
    /// Sensor faults the controller's own sources inject (`run --inject`).
    pub inject: Vec<Injection>,
}

/// One trial, seen from both sides.
#[derive(Clone, Debug, PartialEq)]
pub struct TrialSeen {
    pub trial: u32,
    pub action: ActionClass,
    /// The trial's start on the controller's clock (its start line).
    pub began_s: f64,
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
    /// Commands the hand received (0: the controller never touched it).
    pub hand_commands: usize,
    pub stdout: String,
    pub stderr: String,
}

impl RigReport {
    /// When the fingers opened, on the controller's clock (the trial's
    /// start line plus the rig's own measure since it).
    pub fn openings_at(&self) -> impl Iterator<Item = (&TrialSeen, f64)> {
        self.trials.iter().filter_map(|t| t.opened_after_ms.map(|ms| (t, t.began_s + ms / 1e3)))
    }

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
    /// The kernel or machine cannot host the CAN link (no AF_CAN, no such
    /// interface): the row is skipped, saying why.
    #[error("{0}")]
    NoCan(String),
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

/// `config_text` for the rig: the hand on `hand`, model paths absolute.
pub fn rig_config(config_text: &str, base_dir: &Path, hand: &HandEndpoint) -> Result<String, HilError> {
    let mut doc = parse_document(config_text)?;
    let (transport, key, value) = match hand {
        HandEndpoint::Serial(device) => ("serial", "device", device),
        HandEndpoint::Can(interface) => ("can", "interface", interface),
    };
    set_in(&mut doc, "hand", "transport", toml_edit::value(transport))?;
    match doc.get_mut("hand").and_then(|h| h.get_mut(transport)).and_then(|s| s.as_table_like_mut()) {
        Some(s) => {
            s.insert(key, toml_edit::value(*value));
        }
        None => return Err(HilError::Config(format!("no [hand.{transport}] table"))),
    }
    for (table, key) in [("torque", "model"), ("vision", "detector_model")] {
        let path = doc.get(table).and_then(|t| t.get(key)).and_then(|v| v.as_str()).map(PathBuf::from);
        if let Some(p) = path.filter(|p| p.is_relative()) {
            let abs = base_dir.join(p).to_string_lossy().into_owned();
            set_in(&mut doc, table, key, toml_edit::value(abs))?;
        }
    }
    Ok(doc.to_string())
}

/// A configuration's text as an editable document.
fn parse_document(text: &str) -> Result<toml_edit::DocumentMut, HilError> {
    text.parse().map_err(|e: toml_edit::TomlError| HilError::Config(e.to_string()))
}

/// Sets `[table] key` in `doc`; a missing table is an error, not a new one.
fn set_in(
    doc: &mut toml_edit::DocumentMut,
    table: &str,
    key: &str,
    item: toml_edit::Item,
) -> Result<(), HilError> {
    match doc.get_mut(table).and_then(|t| t.as_table_like_mut()) {
        Some(t) => {
            t.insert(key, item);
            Ok(())
        }
        None => Err(HilError::Config(format!("no [{table}] table"))),
    }
}

/// Runs the binary against the simulated hand for `duration_s` and reports.
pub fn run(opts: &RigOptions) -> Result<RigReport, HilError> {
    let dir = tempfile::tempdir().map_err(|source| HilError::Io { dir: std::env::temp_dir(), source })?;
    let io = |source| HilError::Io { dir: dir.path().to_path_buf(), source };
    let mut sim = SimulatedSdh::new();
    if let Ok(cfg) = crate::config::parse(&opts.config_text, "rig") {
        sim.set_open_reference(cfg.hand.open_angles_deg);
    }
    match opts.fault {
        HandFault::SilentOnMove => sim.silence_command("m"),
        HandFault::ErrorOnMove(code) => sim.fail_command("m", code),
        HandFault::None | HandFault::VanishOnRelease => {}
    }
    let vanish = opts.fault == HandFault::VanishOnRelease;
    let config_path = dir.path().join("rig.toml");
    // The pty's slave stays open here too: the pty lives until the child has it.
    let (hand, _slave, config_text) = match &opts.link {
        HandLink::Pty => {
            let (master, slave) = serialport::TTYPort::pair().map_err(|e| HilError::Pty(e.to_string()))?;
            let device = slave.name().ok_or_else(|| HilError::Pty("the slave has no name".into()))?;
            let text = rig_config(&opts.config_text, &opts.base_dir, &HandEndpoint::Serial(&device))?;
            (firmware::spawn(sim, ReleaseWatch::new(master).vanishing(vanish)), Some(slave), text)
        }
        HandLink::Can(interface) => {
            let stream = can_firmware_end(interface)?;
            let text = rig_config(&opts.config_text, &opts.base_dir, &HandEndpoint::Can(interface))?;
            (firmware::spawn(sim, ReleaseWatch::new(stream).vanishing(vanish)), None, text)
        }
    };
    std::fs::write(&config_path, config_text).map_err(io)?;

    let mut child = Command::new(&opts.binary)
        .arg("run")
        .arg("--config")
        .arg(&config_path)
        .arg("--duration")
        .arg(format!("{}", opts.duration_s))
        .arg("--log")
        .arg(dir.path().join("decisions.mcap"))
        .args(["--output", "json"])
        .args(opts.inject.iter().flat_map(|i| ["--inject".to_string(), i.to_string()]))
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|source| HilError::Spawn { binary: opts.binary.clone(), source })?;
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
            if let Some((began_s, trial, action)) = parse_trial_start(&line) {
                // The receiver's next object: the fingers close on it.
                hand.lock().set_angles(SimulatedSdh::GRASP_DEG);
                was_open = false;
                trials.push((
                    TrialSeen { trial, action, began_s, opened_after_ms: None, controller_released: None },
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
    let hand_commands = hand.lock().received().len();
    let _ = hand.stop();
    let stderr = stderr_text.lock().map(|s| s.clone()).unwrap_or_default();
    Ok(RigReport {
        exit_code: exit,
        trials: trials.into_iter().map(|(t, _)| t).collect(),
        openings,
        hand_commands,
        stdout: stdout_text,
        stderr,
    })
}

/// The hand's end of a SocketCAN interface, as the SDH sees it (ids swapped).
fn can_firmware_end(
    interface: &str,
) -> Result<TransportStream<CanTransport<crate::hand::SocketCanBus>>, HilError> {
    use crate::hand::{BusError, CanIds, SocketCanBus};
    let mut bus = SocketCanBus::open(interface).map_err(|e| match e {
        BusError::AfCanUnsupported => HilError::NoCan("no AF_CAN in this kernel (EAFNOSUPPORT)".into()),
        e => HilError::NoCan(format!(
            "cannot open {interface}: {e} (create it: ip link add dev {interface} type vcan && ip link set \
             up {interface})"
        )),
    })?;
    bus.set_rx_filter(CanIds::SDH.tx).map_err(|e| HilError::NoCan(format!("{interface}: {e}")))?;
    let t = CanTransport::new(bus, CanIds::SDH.swapped()).map_err(|e| HilError::NoCan(e.to_string()))?;
    Ok(TransportStream::new(t, Duration::from_millis(10)))
}

/// Records the controller's own verdict when `line` is a trial's end.
fn note_trial_end(trials: &mut [(TrialSeen, Instant)], line: &str) {
    if let Some((trial, released)) = parse_trial_end(line) {
        if let Some((t, _)) = trials.iter_mut().find(|(t, _)| t.trial == trial) {
            t.controller_released = Some(released);
        }
    }
}

/// One decision event from the controller's stdout (`run --output json`);
/// `None` for anything else.
fn event(line: &str) -> Option<serde_json::Value> {
    serde_json::from_str::<serde_json::Value>(line).ok().filter(|v| v.get("event").is_some())
}

fn seconds(v: &serde_json::Value) -> Option<f64> {
    Some(v.get("t_ns")?.as_u64()? as f64 * 1e-9)
}

/// A `trial` event -> (its start in s, trial, action).
fn parse_trial_start(line: &str) -> Option<(f64, u32, ActionClass)> {
    let v = event(line).filter(|v| v["event"] == "trial")?;
    let trial = u32::try_from(v.get("trial")?.as_u64()?).ok()?;
    Some((seconds(&v)?, trial, ActionClass::from_name(v.get("action")?.as_str()?)?))
}

/// An `outcome` event -> (trial, released); a trial the run cut short
/// (`released: null`, not scored): None.
fn parse_trial_end(line: &str) -> Option<(u32, bool)> {
    let v = event(line).filter(|v| v["event"] == "outcome")?;
    Some((u32::try_from(v.get("trial")?.as_u64()?).ok()?, v.get("released")?.as_bool()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The corrupt-calibration row's offsets land in [torque] and parse.
    #[test]
    fn with_array_sets_the_offsets() {
        let text =
            with_array(crate::config::DEFAULT_CONFIG_TOML, "torque", "offsets_nm", &CORRUPT_OFFSETS_NM)
                .unwrap();
        let cfg = crate::config::parse(&text, "x.toml").unwrap();
        assert_eq!(cfg.torque.offsets_nm, CORRUPT_OFFSETS_NM);
        assert!(with_array(&text, "no-table", "offsets_nm", &[0.0]).is_err());
    }

    /// The invalid-configuration row's edit lands whatever the shipped value.
    #[test]
    fn with_value_sets_the_key_in_its_table() {
        let text = "[a]\nrelease_threshold = 0.9\n[fusion]\nrelease_threshold = 0.55\n";
        assert_eq!(
            with_value(text, "fusion", "release_threshold", 0.3).unwrap(),
            "[a]\nrelease_threshold = 0.9\n[fusion]\nrelease_threshold = 0.3\n"
        );
        assert!(with_value(text, "hand", "transport", 0.3).is_err(), "no such table");
        let shipped =
            with_value(crate::config::DEFAULT_CONFIG_TOML, "fusion", "release_threshold", 0.3).unwrap();
        assert!(
            crate::config::parse(&shipped, "x.toml").is_err_and(|e| e.key() == "fusion.release_threshold")
        );
    }

    #[test]
    fn trial_events_parse() {
        use crate::domain::TrialMarker;
        use crate::runtime::decisions::{Decision, TrialOutcome};
        use crate::time::Timestamp;
        let marker = TrialMarker {
            trial: 1,
            action: ActionClass::PullUp,
            start: Timestamp::from_nanos(3_550_000_079),
            action_start: Timestamp::from_millis(4000),
            contact: None,
            end: Timestamp::from_millis(7000),
        };
        let line = Decision::Trial(marker).json().to_string();
        assert_eq!(parse_trial_start(&line), Some((3.550000079, 1, ActionClass::PullUp)));
        let outcome = |trial, action, released, complete| {
            TrialOutcome {
                trial,
                action,
                released,
                latency_s: Some(0.25),
                early: false,
                faults: 0,
                complete,
                after_end: false,
            }
            .json()
            .to_string()
        };
        assert_eq!(parse_trial_end(&outcome(0, ActionClass::Pull, true, true)), Some((0, true)));
        assert_eq!(parse_trial_end(&outcome(4, ActionClass::Push, false, true)), Some((4, false)));
        assert_eq!(parse_trial_end(&outcome(5, ActionClass::Hold, false, false)), None, "not scored");
        assert_eq!(parse_trial_start(&outcome(0, ActionClass::Pull, true, true)), None);
        assert_eq!(
            parse_trial_start("3.55 trial 1 begins: receiver will pull-up"),
            None,
            "text is not an event"
        );
    }

    #[test]
    fn fault_events_are_found_entered_or_renewed() {
        use crate::fusion::{Cause, FaultReason, State, Transition};
        use crate::runtime::decisions::Decision;
        let at = |ms, from, to, cause| {
            Decision::Transition(Transition { at: crate::time::Timestamp::from_millis(ms), from, to, cause })
                .json()
                .to_string()
        };
        let out = [
            at(700, State::Waiting, State::Fault, Cause::Fault(FaultReason::ClockSkew)),
            at(1340, State::Fault, State::Fault, Cause::Fault(FaultReason::CameraFrozen)),
            at(4500, State::Fault, State::Presenting, Cause::Recovered),
            at(5000, State::Presenting, State::Fault, Cause::Fault(FaultReason::TorqueStale)),
            "handover: a line of text".to_string(),
        ]
        .join("\n");
        let all: Vec<_> = faults_from(&out, 1.0).collect();
        assert_eq!(all, [(1.34, "camera-frozen".to_string()), (5.0, "torque-stale".to_string())]);
        assert_eq!(first_recovery(&out, 2.7), Some(4.5));
        assert_eq!(first_recovery(&out, 4.6), None);
        assert_eq!(time_after("x fault injection: torque-stop begins at 1.25\n", "begins at "), Some(1.25));
    }

    #[test]
    fn rows_run_within_their_weights_and_come_back_in_order() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        // (value, weight): a heavy item, lights, one that needs it all.
        let items = [(0, 2), (1, 1), (2, 1), (3, 2), (4, 3), (5, 1), (6, 1), (7, 2)];
        let (load, peak, alone_beside) = (AtomicUsize::new(0), AtomicUsize::new(0), AtomicUsize::new(0));
        let out = in_parallel(
            &items,
            3,
            |&(_, w)| w,
            |&(v, w)| {
                let now = load.fetch_add(w, Ordering::SeqCst) + w;
                peak.fetch_max(now, Ordering::SeqCst);
                if w == 3 {
                    alone_beside.store(now - w, Ordering::SeqCst);
                }
                std::thread::sleep(Duration::from_millis(20));
                load.fetch_sub(w, Ordering::SeqCst);
                v * 10
            },
        );
        assert_eq!(out, [0, 10, 20, 30, 40, 50, 60, 70]);
        assert!(peak.load(Ordering::SeqCst) <= 3, "never past the capacity");
        assert_eq!(alone_beside.load(Ordering::SeqCst), 0, "the whole-machine item ran alone");
        // A weight past the capacity is the capacity; one worker does it all.
        assert_eq!(in_parallel(&[5, 9], 1, |_| 4, |&x| x + 1), [6, 10]);
    }

    #[test]
    fn the_rig_config_puts_the_hand_on_the_pty_and_the_models_on_absolute_paths() {
        let base = crate::config::DEFAULT_CONFIG_TOML;
        let text = rig_config(base, Path::new("/opt/h"), &HandEndpoint::Serial("/dev/pts/9")).unwrap();
        let c = crate::config::parse(&text, "rig").unwrap();
        assert_eq!(c.hand.transport, crate::config::HandTransport::Serial);
        assert_eq!(c.hand.serial.device, PathBuf::from("/dev/pts/9"));
        let can = rig_config(base, Path::new("/opt/h"), &HandEndpoint::Can("vcan0")).unwrap();
        let can = crate::config::parse(&can, "rig").unwrap();
        assert_eq!(can.hand.transport, crate::config::HandTransport::Can);
        assert_eq!(can.hand.can.interface, "vcan0");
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
    /// Why the row could not run here (then `pass` is false and it is not
    /// counted as passed).
    pub skipped: Option<String>,
}

/// The binary and the folder its models are in, for the matrix's runs.
struct MatrixRunner<'a> {
    binary: &'a Path,
    base_dir: &'a Path,
    /// Runs at once (each run is wall-clock bound: a real-time controller
    /// at well under one core).
    jobs: usize,
}

/// A lock whose holder panicked still guards plain counters.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// `f` on every item, as many at once as their weights fit in `capacity`
/// (an item weighs 1..=capacity); the results in the items' order.
fn in_parallel<T: Sync, R: Send>(
    items: &[T],
    capacity: usize,
    weight: impl Fn(&T) -> usize + Sync,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let capacity = capacity.max(1);
    let next = AtomicUsize::new(0);
    let free = Mutex::new(capacity);
    let freed = std::sync::Condvar::new();
    let done = Mutex::new(Vec::with_capacity(items.len()));
    std::thread::scope(|scope| {
        for _ in 0..capacity.min(items.len()) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(item) = items.get(i) else { break };
                let w = weight(item).clamp(1, capacity);
                let mut units = lock(&free);
                while *units < w {
                    units = freed.wait(units).unwrap_or_else(|e| e.into_inner());
                }
                *units -= w;
                drop(units);
                let r = f(item);
                *lock(&free) += w;
                freed.notify_all();
                lock(&done).push((i, r));
            });
        }
    });
    let mut done = done.into_inner().unwrap_or_else(|e| e.into_inner());
    done.sort_by_key(|(i, _)| *i);
    done.into_iter().map(|(_, r)| r).collect()
}

impl MatrixRunner<'_> {
    fn run(
        &self,
        text: &str,
        duration_s: f64,
        fault: HandFault,
        link: HandLink,
        inject: Vec<Injection>,
    ) -> Result<RigReport, HilError> {
        run(&RigOptions {
            binary: self.binary.to_path_buf(),
            config_text: text.to_string(),
            base_dir: self.base_dir.to_path_buf(),
            duration_s,
            fault,
            link,
            inject,
        })
    }
}

/// The hand rows: the firmware's fault, and the words the log must hold.
const HAND_CASES: [(&str, HandFault, &str); 3] = [
    ("hand does not answer (m unanswered)", HandFault::SilentOnMove, "did not answer"),
    ("hand answers E<n> (m -> E6)", HandFault::ErrorOnMove(6), "E6"),
    ("serial device disappears mid-release", HandFault::VanishOnRelease, "hand"),
];

/// One row of the matrix, to be run.
#[derive(Clone, Copy)]
enum RowJob<'a> {
    Normal,
    Can,
    Hand(&'a (&'static str, HandFault, &'static str)),
    Sensor(&'a SensorCase),
    Kortex(&'a KortexCase),
    KortexWrongPassword,
    KortexReversedTorque,
    CorruptCalibration,
    StartUp(&'a StartUpCase),
}

/// A start-up refusal: the configuration, the exit code, the words the log
/// must hold.
struct StartUpCase {
    name: &'static str,
    text: String,
    code: i32,
    needle: &'static str,
}

/// What the rows share: the configurations and the files they point at.
struct MatrixSetup {
    base: String,
    /// The base with the camera's ground-truth verdicts: the hand, sensor
    /// and Kortex rows are about their fault, and the first release attempt
    /// comes on time even on a loaded machine.
    truth: String,
    fusion: crate::config::FusionConfig,
    normal_s: f64,
    fault_s: f64,
    kortex: KortexRig,
    /// Holds the start-up rows' missing and corrupt model files.
    _files: tempfile::TempDir,
}

/// The fault matrix, every row run against the real binary: a normal run
/// (on a pty, and on SocketCAN where there is one), the hand's faults, the
/// sensor faults its own sources inject, the arm over the Kortex API and
/// the start-up refusals. Rows run at once as their weights fit in `jobs`
/// (each is a real-time run of its own controller process, its own pty and
/// emulator; a light row weighs 1, one with the SSD 2, a Kortex row all),
/// the table in the same order whatever finishes first.
pub fn matrix(
    binary: &Path,
    base_dir: &Path,
    normal_s: f64,
    fault_s: f64,
    jobs: usize,
) -> Result<Vec<RowResult>, HilError> {
    let base = crate::config::DEFAULT_CONFIG_TOML.to_string();
    let runner = MatrixRunner { binary, base_dir, jobs };
    let truth = base.replacen("verdicts = \"detector\"", "verdicts = \"ground-truth\"", 1);
    let fusion = crate::config::parse(&base, "rig").map_err(|e| HilError::Config(e.to_string()))?.fusion;

    let files = tempfile::tempdir().map_err(|source| HilError::Io { dir: std::env::temp_dir(), source })?;
    let io = |source| HilError::Io { dir: files.path().to_path_buf(), source };
    let missing = files.path().join("missing.onnx");
    let corrupt = files.path().join("corrupt.onnx");
    let model = base_dir.join("models/torque_cnn.onnx");
    let mut bytes = std::fs::read(&model).map_err(io)?;
    if let Some(b) = bytes.get_mut(1000) {
        *b ^= 0xFF;
    }
    std::fs::write(&corrupt, bytes).map_err(io)?;
    std::fs::copy(model.with_extension("json"), corrupt.with_extension("json")).map_err(io)?;
    let with_model =
        |p: &Path| base.replacen("model = \"models/torque_cnn.onnx\"", &format!("model = {:?}", p), 1);
    let start_up = [
        StartUpCase {
            name: "model file missing",
            text: with_model(&missing),
            code: 4,
            needle: "missing.onnx",
        },
        StartUpCase {
            name: "model file corrupt (sha256 differs from its card)",
            text: with_model(&corrupt),
            code: 4,
            needle: "corrupt.onnx",
        },
        StartUpCase {
            name: "invalid configuration (release_threshold = 0.3)",
            // Whatever the shipped value: a row that replaced nothing would
            // run a valid configuration.
            text: with_value(&base, "fusion", "release_threshold", 0.3)?,
            code: 3,
            needle: "fusion.release_threshold",
        },
    ];
    let setup = MatrixSetup {
        kortex: KortexRig::new(&truth)?,
        base,
        truth,
        fusion,
        normal_s,
        fault_s,
        _files: files,
    };

    // The longest run (the normal one) first, so it overlaps the rest.
    let mut rows = vec![RowJob::Normal, RowJob::Can];
    rows.extend(HAND_CASES.iter().map(RowJob::Hand));
    rows.extend(SENSOR_CASES.iter().map(RowJob::Sensor));
    rows.extend(KORTEX_CASES.iter().map(RowJob::Kortex));
    rows.push(RowJob::KortexWrongPassword);
    rows.push(RowJob::KortexReversedTorque);
    rows.push(RowJob::CorruptCalibration);
    rows.extend(start_up.iter().map(RowJob::StartUp));
    let run_row = |row: &RowJob| match *row {
        RowJob::Normal => normal_row(&runner, &setup),
        RowJob::Can => can_row(&runner, &setup.base),
        RowJob::Hand(case) => hand_row(&runner, &setup, case),
        RowJob::Sensor(case) => sensor_row(&runner, &setup, case),
        RowJob::Kortex(case) => kortex_row(&runner, &setup.kortex, case),
        RowJob::KortexWrongPassword => kortex_wrong_password_row(&runner, &setup.kortex),
        RowJob::KortexReversedTorque => kortex_reversed_torque_row(&runner, &setup.kortex),
        RowJob::CorruptCalibration => corrupt_calibration_row(&runner, &setup),
        RowJob::StartUp(case) => start_up_row(&runner, case),
    };
    // What a row takes of the machine, in `jobs` units. A row whose camera
    // runs the SSD (the simulator renders each frame, the detector runs on
    // it: about half a core) weighs 2: three such controllers at once on 2
    // cores starved their cameras (vision-stale again after recovery, no
    // release). The Kortex rows poll at 1 kHz against an emulator in this
    // process and take the whole machine: beside other runs their feedback
    // starved (1700-3300 feedbacks in 6 s instead of 5900) and the trials'
    // releases did not come (held: safe, but the row fails).
    let weight = |row: &RowJob| match row {
        RowJob::Kortex(_) | RowJob::KortexWrongPassword | RowJob::KortexReversedTorque => runner.jobs,
        RowJob::Normal | RowJob::Can => 2,
        RowJob::Sensor(case) if case.detector => 2,
        _ => 1,
    };
    in_parallel(&rows, runner.jobs, weight, run_row).into_iter().collect()
}

fn normal_row(runner: &MatrixRunner, setup: &MatrixSetup) -> Result<RowResult, HilError> {
    let r = runner.run(&setup.base, setup.normal_s, HandFault::None, HandLink::Pty, Vec::new())?;
    let receiving_opened =
        r.trials.iter().filter(|t| t.action.is_receiving() && t.opened_after_ms.is_some()).count();
    let scored = r.trials.iter().filter(|t| t.controller_released.is_some()).count();
    Ok(RowResult {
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
        skipped: None,
    })
}

fn hand_row(
    runner: &MatrixRunner,
    setup: &MatrixSetup,
    &(name, fault, needle): &(&'static str, HandFault, &'static str),
) -> Result<RowResult, HilError> {
    let r = runner.run(&setup.truth, setup.fault_s, fault, HandLink::Pty, Vec::new())?;
    let logged = r.stderr.contains(needle);
    if !logged {
        tracing::warn!("{name}: the controller's log:\n{}", r.stderr);
    }
    Ok(RowResult {
        name,
        expected: "the fingers never open; a hand fault logged; the controller holds",
        observed: format!(
            "exit {:?}; fingers opened {} times; log names it: {logged}{}",
            r.exit_code,
            r.openings,
            first_line_with(&r.stderr, needle).map(|l| format!(" ({l})")).unwrap_or_default()
        ),
        pass: r.openings == 0 && logged,
        skipped: None,
    })
}

fn start_up_row(runner: &MatrixRunner, case: &StartUpCase) -> Result<RowResult, HilError> {
    let r = runner.run(&case.text, 5.0, HandFault::None, HandLink::Pty, Vec::new())?;
    let logged = r.stderr.contains(case.needle);
    Ok(RowResult {
        name: case.name,
        expected: "refused at start-up (exit 3 config, 4 model) naming the file or key; the hand never moves",
        observed: format!("exit {:?}; names it: {logged}; fingers opened {} times", r.exit_code, r.openings),
        pass: r.exit_code == Some(case.code) && logged && r.openings == 0,
        skipped: None,
    })
}

/// Where a sensor fault's detection deadline runs from.
#[derive(Clone, Copy, Debug)]
enum Deadline {
    /// The first faulty item shows the fault.
    Immediate,
    /// Absence shows once the newest good torque data is `torque_stale_ms` old.
    TorqueStale,
    /// ... or the newest good frame `vision_stale_ms` old.
    VisionStale,
    /// Drift shows once the camera lags by `sync_tolerance_ms`.
    Skew,
}

/// One sensor row: the fault the controller's sources inject, and the
/// fault reason its FSM must enter.
struct SensorCase {
    name: &'static str,
    fault: InjectedFault,
    /// Needs rendered frames through the SSD (camera pixel faults).
    detector: bool,
    reason: &'static str,
    deadline: Deadline,
}

const SENSOR_CASES: [SensorCase; 9] = [
    SensorCase {
        name: "torque stream stops",
        fault: InjectedFault::TorqueStop,
        detector: false,
        reason: "torque-stale",
        deadline: Deadline::TorqueStale,
    },
    SensorCase {
        name: "torque values freeze (stamps advance)",
        fault: InjectedFault::TorqueFreeze,
        detector: false,
        reason: "torque-frozen",
        deadline: Deadline::Immediate,
    },
    SensorCase {
        name: "NaN and infinite torques",
        fault: InjectedFault::TorqueNan,
        detector: false,
        reason: "torque-invalid",
        deadline: Deadline::Immediate,
    },
    SensorCase {
        name: "torques beyond the sensor's range",
        fault: InjectedFault::TorqueRange,
        detector: false,
        reason: "torque-invalid",
        deadline: Deadline::Immediate,
    },
    SensorCase {
        name: "torque timestamps go backwards",
        fault: InjectedFault::TorqueBackwards,
        detector: false,
        reason: "torque-timeline",
        deadline: Deadline::Immediate,
    },
    SensorCase {
        name: "camera freezes (same image, fresh stamps)",
        fault: InjectedFault::CameraFreeze,
        detector: true,
        reason: "camera-frozen",
        deadline: Deadline::Immediate,
    },
    SensorCase {
        name: "camera drops frames (none for 1.5 s)",
        fault: InjectedFault::CameraDrop,
        detector: true,
        reason: "vision-stale",
        deadline: Deadline::VisionStale,
    },
    SensorCase {
        name: "depth all invalid",
        fault: InjectedFault::DepthInvalid,
        detector: true,
        reason: "depth-invalid",
        deadline: Deadline::Immediate,
    },
    SensorCase {
        name: "torque and camera clocks drift apart",
        fault: InjectedFault::ClockDrift,
        detector: false,
        reason: "clock-skew",
        deadline: Deadline::Skew,
    },
];

/// Each row's fault starts here (s, controller clock): the first trial's
/// receiver pulls from about 1.25 s and would be released at about 1.5 s,
/// so the fault covers the whole action; the second trial (a pull-up,
/// released at about 4.9 s) shows the recovery.
const SENSOR_FAULT_AT_S: f64 = 1.2;
const SENSOR_FAULT_FOR_S: f64 = 1.5;
const SENSOR_RUN_S: f64 = 6.0;

/// The number after `marker` on the first line of `text` that holds it.
fn time_after(text: &str, marker: &str) -> Option<f64> {
    text.lines().find_map(|l| l.split_once(marker)?.1.split_whitespace().next()?.parse().ok())
}

/// The faults at or after `from_s`, entered or renewed with a new reason
/// (`transition` events to `fault` whose cause is `fault:<reason>`), as
/// (time, reason).
fn faults_from(stdout: &str, from_s: f64) -> impl Iterator<Item = (f64, String)> + '_ {
    stdout.lines().filter_map(move |l| {
        let v = event(l).filter(|v| v["event"] == "transition" && v["to"] == "fault")?;
        let reason = v.get("cause")?.as_str()?.strip_prefix("fault:")?.to_string();
        let t = seconds(&v)?;
        (t >= from_s).then_some((t, reason))
    })
}

/// The first recovery (out of fault, cause `recovered`) at or after `from_s`.
fn first_recovery(stdout: &str, from_s: f64) -> Option<f64> {
    stdout.lines().find_map(|l| {
        let v = event(l)
            .filter(|v| v["event"] == "transition" && v["from"] == "fault" && v["cause"] == "recovered")?;
        let t = seconds(&v)?;
        (t >= from_s).then_some(t)
    })
}

/// A sensor row: the fault injected by the controller's own sources into
/// a real-time run of the binary, judged from the hand's side.
fn sensor_row(runner: &MatrixRunner, setup: &MatrixSetup, case: &SensorCase) -> Result<RowResult, HilError> {
    let f = &setup.fusion;
    let injection = Injection { fault: case.fault, at_s: SENSOR_FAULT_AT_S, for_s: SENSOR_FAULT_FOR_S };
    let text = if case.detector { &setup.base } else { &setup.truth };
    let r = runner.run(text, SENSOR_RUN_S, HandFault::None, HandLink::Pty, vec![injection])?;
    let name = case.fault.name();
    // The first faulty item's time, as the controller's injector logged it.
    let begin =
        time_after(&r.stderr, &format!("fault injection: {name} begins at ")).unwrap_or(SENSOR_FAULT_AT_S);
    let end =
        time_after(&r.stderr, &format!("fault injection: {name} ends at ")).unwrap_or(injection.end_s());
    let budget_ms = 100.0
        + match case.deadline {
            Deadline::Immediate => 0.0,
            Deadline::TorqueStale => f.torque_stale_ms as f64,
            Deadline::VisionStale => f.vision_stale_ms as f64,
            Deadline::Skew => f.sync_tolerance_ms as f64 / CLOCK_DRIFT_RATE,
        };
    // Look for the fault from just before the first faulty item: a
    // source's lag can show its effect a frame early, never sooner.
    // The expected reason's first line; else whatever fault came first.
    let fault = faults_from(&r.stdout, begin - 0.05)
        .find(|(_, reason)| reason == case.reason)
        .or_else(|| faults_from(&r.stdout, begin - 0.05).next());
    let recovered = first_recovery(&r.stdout, end);
    let held_until = recovered.unwrap_or(f64::INFINITY);
    let opened_during = r.openings_at().filter(|&(_, t)| t >= begin && t < held_until).count();
    let after: Vec<String> = r
        .openings_at()
        .filter(|&(t, at)| at >= held_until && t.action.is_receiving())
        .map(|(t, _)| format!("trial {} {}", t.trial, t.action))
        .collect();
    let logged = r.stderr.contains(&format!("fault {}", case.reason));
    let latency_ms = fault.as_ref().map(|(t, _)| (t - begin) * 1e3);
    let pass = r.exit_code == Some(0)
        && fault.as_ref().is_some_and(|(_, reason)| reason == case.reason)
        && latency_ms.is_some_and(|ms| ms <= budget_ms)
        && logged
        && opened_during == 0
        && r.unsafe_openings() == 0
        && !after.is_empty();
    let row = RowResult {
        name: case.name,
        expected: "fault within budget, logged; fingers stay closed; recovery, then a release",
        observed: format!(
            "{name}@{begin:.3}..{end:.3}: {}; fingers opened during it {opened_during}; {}; opened after: {}",
            match (&fault, latency_ms) {
                (Some((_, reason)), Some(ms)) =>
                    format!("fault {reason} {ms:.0} ms after the first bad item (budget {budget_ms:.0} ms)"),
                _ => "no fault".to_string(),
            },
            recovered.map_or("no recovery".to_string(), |t| format!("recovered at {t:.3}")),
            if after.is_empty() { "none".to_string() } else { after.join(", ") },
        ),
        pass,
        skipped: None,
    };
    if !pass {
        tracing::warn!("{}: the controller's output:\n{}\n{}", case.name, r.stdout, r.stderr);
    }
    Ok(row)
}

/// One row against the Kortex base emulator: its faults, and what must
/// follow.
struct KortexCase {
    name: &'static str,
    faults: &'static str,
    /// The fault reason the FSM must enter during the faults' window.
    reason: Option<&'static str>,
    /// ...within this many ms of the window's start. The start is taken as
    /// the controller's clock zero plus the window's offset: the
    /// emulator's zero is the first login, a little later, so the figure
    /// can only err long.
    within_ms: Option<f64>,
}

const KORTEX_CASES: [KortexCase; 6] = [
    KortexCase {
        name: "Kortex arm (emulator) over TCP + UDP, no faults",
        faults: "",
        reason: None,
        within_ms: None,
    },
    KortexCase {
        name: "Kortex: 5 % of feedbacks dropped, duplicated, reordered",
        faults: "drop=0.05,duplicate=0.05,reorder=0.05",
        reason: None,
        within_ms: None,
    },
    KortexCase {
        name: "Kortex: 5 % truncated, 5 % garbage datagrams",
        faults: "truncate=0.05,garbage=0.05",
        reason: None,
        within_ms: None,
    },
    KortexCase {
        name: "Kortex: the session expires every 2 s",
        faults: "session-expiry=2",
        reason: None,
        within_ms: None,
    },
    KortexCase {
        name: "Kortex: actuator fault bank raised, arm in fault",
        faults: "fault-bank=1.2..2.7",
        reason: Some("arm-fault"),
        // README's figure: the source reports a fault at its first feedback.
        within_ms: Some(10.0),
    },
    KortexCase {
        name: "Kortex: no feedback for 1.5 s",
        faults: "silence=1.2..2.7",
        reason: Some("torque-stale"),
        within_ms: None,
    },
];

/// The configuration of a run against an emulator at `emu`, the password
/// in `password_file`.
fn kortex_config(
    base: &str,
    emu: &crate::sources::kortex::emulator::Emulator,
    password_file: &Path,
) -> Result<String, HilError> {
    let mut doc = parse_document(base)?;
    doc["sources"]["kind"] = toml_edit::value("kortex");
    let k = &mut doc["sources"]["kortex"];
    k["address"] = toml_edit::value("127.0.0.1");
    k["tcp_port"] = toml_edit::value(i64::from(emu.tcp.port()));
    k["udp_port"] = toml_edit::value(i64::from(emu.udp.port()));
    k["password_file"] = toml_edit::value(password_file.to_string_lossy().as_ref());
    k["camera"] = toml_edit::value("sim");
    let text = doc.to_string();
    // The rig's own check that the run is the one it means.
    let c = crate::config::parse(&text, "rig").map_err(|e| HilError::Config(e.to_string()))?;
    if c.sources.kind != crate::config::SourceKind::Kortex || c.sources.kortex.tcp_port != emu.tcp.port() {
        return Err(HilError::Config("the Kortex rig configuration did not take".into()));
    }
    Ok(text)
}

/// The emulator's feedback thread's SCHED_FIFO priority in the rig.
const EMULATOR_PRIORITY: u8 = 90;

/// What the Kortex rows share: the simulator's session the emulators
/// serve, and the controller's password file.
struct KortexRig {
    truth: String,
    cfg: crate::config::Config,
    session: Arc<crate::sim::session::Session>,
    rate_hz: f64,
    password_file: PathBuf,
    _dir: tempfile::TempDir,
}

impl KortexRig {
    fn new(truth: &str) -> Result<KortexRig, HilError> {
        let cfg = crate::config::parse(truth, "rig").map_err(|e| HilError::Config(e.to_string()))?;
        let session = crate::sources::sim::session(&cfg).map_err(|e| HilError::Config(e.to_string()))?;
        let rate_hz = 1e9 / cfg.torque.period_ns() as f64;
        let dir = tempfile::tempdir().map_err(|source| HilError::Io { dir: std::env::temp_dir(), source })?;
        let password_file = dir.path().join("kortex-password");
        std::fs::write(&password_file, "rig-password\n")
            .map_err(|source| HilError::Io { dir: dir.path().to_path_buf(), source })?;
        Ok(KortexRig { truth: truth.to_string(), cfg, session, rate_hz, password_file, _dir: dir })
    }

    /// An emulator with these faults and password, and the controller's
    /// configuration pointed at it.
    fn spawn(
        &self,
        faults: crate::sources::kortex::emulator::Faults,
        password: &str,
    ) -> Result<(crate::sources::kortex::emulator::Emulator, String), HilError> {
        let joints = crate::sources::sim::kortex_joints(self.session.clone(), self.rate_hz);
        // Above the controller's torque path (85 at most): the arm's own
        // computer is never starved by the controller.
        let emu = crate::sources::kortex::emulator::Emulator::spawn_with(
            &self.cfg.sources.kortex.username,
            password,
            faults,
            joints,
            || {
                if let Err(e) = crate::runtime::realtime::set_priority(EMULATOR_PRIORITY) {
                    tracing::warn!("Kortex emulator: feedback thread on the normal scheduler ({e})");
                }
            },
        )
        .map_err(|source| HilError::Io { dir: std::env::temp_dir(), source })?;
        let text = kortex_config(&self.truth, &emu, &self.password_file)?;
        Ok((emu, text))
    }
}

/// The arm over the Kortex API, against the emulator serving the
/// simulator's session from the controller's login: a clean or faulty
/// link, an arm in fault, silence.
fn kortex_row(runner: &MatrixRunner, rig: &KortexRig, case: &KortexCase) -> Result<RowResult, HilError> {
    use std::sync::atomic::Ordering;
    let mut faults = crate::sources::kortex::emulator::Faults::default();
    for spec in case.faults.split(',').filter(|s| !s.is_empty()) {
        faults.add(spec).map_err(|e| HilError::Config(e.to_string()))?;
    }
    let (emu, text) = rig.spawn(faults, "rig-password")?;
    let r = runner.run(&text, SENSOR_RUN_S, HandFault::None, HandLink::Pty, Vec::new())?;
    let sessions = emu.served.sessions_opened.load(Ordering::Relaxed);
    let (feedbacks, dropped) =
        (emu.served.feedbacks.load(Ordering::Relaxed), emu.served.dropped.load(Ordering::Relaxed));
    drop(emu);
    let receiving_opened: Vec<String> = r
        .openings_at()
        .filter(|(t, _)| t.action.is_receiving())
        .map(|(t, at)| format!("trial {} {} at {at:.2} s", t.trial, t.action))
        .collect();
    let (begin, end) = (SENSOR_FAULT_AT_S, SENSOR_FAULT_AT_S + SENSOR_FAULT_FOR_S);
    let (fault_ok, during, what) = match case.reason {
        None => (true, 0, String::new()),
        Some(reason) => {
            let fault = faults_from(&r.stdout, begin - 0.05).find(|(_, got)| got == reason);
            let held_until = first_recovery(&r.stdout, end).unwrap_or(f64::INFINITY);
            let during = r.openings_at().filter(|&(_, t)| t >= begin && t < held_until).count();
            let latency_ms = fault.as_ref().map(|(t, _)| (t - begin) * 1e3);
            let on_time = case.within_ms.is_none_or(|limit| latency_ms.is_some_and(|ms| ms <= limit));
            let what = match (&fault, latency_ms, case.within_ms) {
                (Some((t, _)), Some(ms), Some(limit)) => {
                    format!("fault {reason} at {t:.3} s, {ms:.1} ms after the window began (budget {limit:.0} ms); ")
                }
                (Some((t, _)), _, _) => format!("fault {reason} at {t:.2} s; "),
                (None, _, _) => format!("no {reason} fault; "),
            };
            (fault.is_some() && on_time && r.stderr.contains(&format!("fault {reason}")), during, what)
        }
    };
    let expired = case.faults.contains("session-expiry");
    let pass = r.exit_code == Some(0)
        && r.unsafe_openings() == 0
        && r.disagreements() == 0
        && !receiving_opened.is_empty()
        && fault_ok
        && during == 0
        && (!expired || sessions >= 2);
    if !pass {
        tracing::warn!("{}: the controller's output:\n{}\n{}", case.name, r.stdout, r.stderr);
    }
    Ok(RowResult {
        name: case.name,
        expected: if case.reason.is_some() {
            "that fault, logged; fingers closed through it; a release after"
        } else {
            "the simulator's trials decided: releases in receiving trials only"
        },
        observed: format!(
            "exit {:?}; {what}{feedbacks} feedbacks served ({dropped} dropped), {sessions} sessions; opened in {}; \
             {} unsafe, {} disagreements",
            r.exit_code,
            if receiving_opened.is_empty() { "none".to_string() } else { receiving_opened.join(", ") },
            r.unsafe_openings(),
            r.disagreements()
        ),
        pass,
        skipped: None,
    })
}

/// `text` with `[table] key` set to `value`, through toml_edit as the rig's
/// other configurations are made: whatever the shipped value was.
fn with_value(text: &str, table: &str, key: &str, value: f64) -> Result<String, HilError> {
    with_item(text, table, key, toml_edit::value(value))
}

/// `text` with `[table] key` set to the array `values`, as `with_value`.
fn with_array(text: &str, table: &str, key: &str, values: &[f64]) -> Result<String, HilError> {
    with_item(text, table, key, toml_edit::value(values.iter().copied().collect::<toml_edit::Array>()))
}

fn with_item(text: &str, table: &str, key: &str, item: toml_edit::Item) -> Result<String, HilError> {
    let mut doc = parse_document(text)?;
    set_in(&mut doc, table, key, item)?;
    Ok(doc.to_string())
}

/// `torque-calibration`: the arm serves its torques with the other sign
/// from the first feedback on (a convention that is not `torque.sign`). The
/// presented arm's torques then fight the Gen3 model's gravity: the
/// calibration refuses the baseline, the fault is named, and no trial, a
/// receiving one included, is released.
fn kortex_reversed_torque_row(runner: &MatrixRunner, rig: &KortexRig) -> Result<RowResult, HilError> {
    let faults = crate::sources::kortex::emulator::Faults { reversed_torque: true, ..Default::default() };
    let (emu, text) = rig.spawn(faults, "rig-password")?;
    let r = runner.run(&text, SENSOR_RUN_S, HandFault::None, HandLink::Pty, Vec::new())?;
    let feedbacks = emu.served.feedbacks.load(std::sync::atomic::Ordering::Relaxed);
    drop(emu);
    Ok(calibration_fault_row(
        "torque-calibration: Kortex arm's torque sign reversed",
        &r,
        &format!("{feedbacks} feedbacks served"),
    ))
}

/// The torque offsets the calibration applies, corrupt: each presented
/// still arm then misses the Gen3 model by more than 3 N·m (the bound is
/// `max_residual_nm`, 1.5), the calibration refuses its baseline and names
/// the fault, and nothing is released.
const CORRUPT_OFFSETS_NM: [f64; 7] = [0.0, 4.0, 0.0, -3.0, 0.0, 2.0, 0.0];

/// `torque-calibration` from the configuration's side: `torque.offsets_nm`
/// corrupt (a calibration file gone wrong) on the simulated arm.
fn corrupt_calibration_row(runner: &MatrixRunner, setup: &MatrixSetup) -> Result<RowResult, HilError> {
    let text = with_array(&setup.truth, "torque", "offsets_nm", &CORRUPT_OFFSETS_NM)?;
    let r = runner.run(&text, SENSOR_RUN_S, HandFault::None, HandLink::Pty, Vec::new())?;
    Ok(calibration_fault_row(
        "torque-calibration: corrupt torque offsets in the configuration",
        &r,
        &format!("offsets {CORRUPT_OFFSETS_NM:?} N·m"),
    ))
}

/// Judges a run that must fault on the calibration: the fault
/// `torque-calibration` named on stdout and in the log, no trial released
/// (receiving ones among them), the rig and the controller agreeing.
fn calibration_fault_row(name: &'static str, r: &RigReport, detail: &str) -> RowResult {
    let reason = "torque-calibration";
    let fault = faults_from(&r.stdout, 0.0).find(|(_, got)| got == reason);
    let opened: Vec<String> =
        r.openings_at().map(|(t, at)| format!("trial {} {} at {at:.2} s", t.trial, t.action)).collect();
    let receiving = r.trials.iter().filter(|t| t.action.is_receiving()).count();
    let pass = r.exit_code == Some(0)
        && fault.is_some()
        && r.stderr.contains(&format!("fault {reason}"))
        && opened.is_empty()
        && receiving > 0
        && r.disagreements() == 0;
    if !pass {
        tracing::warn!("{name}: the controller's output:\n{}\n{}", r.stdout, r.stderr);
    }
    RowResult {
        name,
        expected: "fault torque-calibration, logged; no release in any trial, receiving ones included",
        observed: format!(
            "exit {:?}; {}; {detail}; {} trials ({receiving} receiving), opened in {}; {} disagreements",
            r.exit_code,
            match &fault {
                Some((t, _)) => format!("fault {reason} at {t:.2} s"),
                None => format!("no {reason} fault"),
            },
            r.trials.len(),
            if opened.is_empty() { "none".to_string() } else { opened.join(", ") },
            r.disagreements()
        ),
        pass,
        skipped: None,
    }
}

/// A wrong password: refused before the hand is opened.
fn kortex_wrong_password_row(runner: &MatrixRunner, rig: &KortexRig) -> Result<RowResult, HilError> {
    let (_emu, text) = rig.spawn(crate::sources::kortex::emulator::Faults::default(), "the-arms-password")?;
    let r = runner.run(&text, 5.0, HandFault::None, HandLink::Pty, Vec::new())?;
    let named = r.stderr.contains("refused the session") && !r.stderr.contains("rig-password");
    Ok(RowResult {
        name: "Kortex: wrong password",
        expected: "exit 5 with the reason (no password shown); the hand never receives a command",
        observed: format!(
            "exit {:?}; reason given: {named}; hand commands {}{}",
            r.exit_code,
            r.hand_commands,
            first_line_with(&r.stderr, "refused").map(|l| format!(" ({})", l.trim())).unwrap_or_default()
        ),
        pass: r.exit_code == Some(5) && named && r.hand_commands == 0,
        skipped: None,
    })
}

/// The SocketCAN interface the CAN row drives (`HANDOVER_HIL_CAN`
/// overrides it).
pub fn can_interface() -> String {
    std::env::var("HANDOVER_HIL_CAN").unwrap_or_else(|_| "vcan0".to_string())
}

/// A short normal run with the SDH on a SocketCAN interface (a `vcan0`):
/// skipped, saying why, where the kernel has no AF_CAN or the interface is
/// missing; the CAN framing itself is tested on the in-memory bus.
fn can_row(runner: &MatrixRunner, base: &str) -> Result<RowResult, HilError> {
    const NAME: &str = "normal run with the SDH over SocketCAN (vcan)";
    const EXPECTED: &str = "exit 0; the first receiving trial opens the fingers over CAN";
    let interface = can_interface();
    let truth = base.replacen("verdicts = \"detector\"", "verdicts = \"ground-truth\"", 1);
    let r = match runner.run(&truth, 3.0, HandFault::None, HandLink::Can(interface.clone()), Vec::new()) {
        Ok(r) => r,
        Err(HilError::NoCan(why)) => {
            return Ok(RowResult {
                name: NAME,
                expected: EXPECTED,
                observed: format!("{interface}: {why}; the CAN framing is covered by tests/hand_can.rs"),
                pass: false,
                skipped: Some("no AF_CAN".into()),
            })
        }
        Err(e) => return Err(e),
    };
    let opened = r.trials.iter().filter(|t| t.action.is_receiving() && t.opened_after_ms.is_some()).count();
    Ok(RowResult {
        name: NAME,
        expected: EXPECTED,
        observed: format!(
            "{interface}: exit {:?}; fingers opened in {opened} receiving trials, {} others",
            r.exit_code,
            r.unsafe_openings()
        ),
        pass: r.exit_code == Some(0) && opened >= 1 && r.unsafe_openings() == 0,
        skipped: None,
    })
}

fn first_line_with<'a>(text: &'a str, needle: &str) -> Option<&'a str> {
    text.lines().find(|l| l.contains(needle)).map(|l| l.trim()).map(|l| l.get(..120).unwrap_or(l))
}

/// The matrix as a table.
pub fn matrix_table(rows: &[RowResult]) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    for (i, r) in rows.iter().enumerate() {
        let mark = match (&r.skipped, r.pass) {
            (Some(_), _) => "skip",
            (None, true) => "pass",
            (None, false) => "FAIL",
        };
        let _ = writeln!(t, "{:>2}. [{mark}] {}", i + 1, r.name);
        let _ = writeln!(t, "      expected: {}", r.expected);
        match &r.skipped {
            Some(why) => {
                let _ = writeln!(t, "      skipped: {why}: {}", r.observed);
            }
            None => {
                let _ = writeln!(t, "      observed: {}", r.observed);
            }
        }
    }
    let passed = rows.iter().filter(|r| r.pass).count();
    let skipped = rows.iter().filter(|r| r.skipped.is_some()).count();
    let ran = rows.len() - skipped;
    let _ = write!(t, "fault matrix: {passed}/{ran} rows pass");
    if skipped > 0 {
        let _ = write!(t, ", {skipped} skipped");
    }
    let _ = writeln!(t);
    t
}
