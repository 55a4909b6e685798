//! `handover`: command line and glue. Everything else lives in the library.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};

use handover::app::{self, exit, AppError};
use handover::config;
use handover::dump::log::DecisionLog;
use handover::runtime::decisions::{Decision, TrialTracker};
use handover::runtime::lockstep::Lockstep;

/// Real-time robot-to-human object handover controller (Kinova Gen3 + Schunk SDH).
///
/// Exit codes: 0 ok; 1 runtime failure; 2 bad command line; 3 invalid
/// configuration; 4 model missing, malformed or mismatched; 5 hand error;
/// 6 dump or log unreadable, malformed or unwritable.
#[derive(Parser)]
#[command(name = "handover", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the controller: sources -> torque CNN + vision -> fusion FSM -> hand.
    ///
    /// Without --config it runs the embedded default: the simulated arm and
    /// camera and the dry-run `log` hand (no hardware, no network). Prints
    /// every decision and each trial's outcome; stops on Ctrl-C / SIGTERM
    /// (the hand is left holding) or after --duration.
    Run {
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Stop after this many seconds.
        #[arg(long, short, value_parser = parse_seconds)]
        duration: Option<Duration>,
        /// Decision log (MCAP) to write (default: runtime.decision_log).
        #[arg(long)]
        log: Option<PathBuf>,
        /// Inject a sensor fault (simulated and scripted sources only; for
        /// the fault matrix and lab drills): KIND@AT+FOR in seconds of the
        /// controller's clock, e.g. torque-freeze@1.2+1.5. KIND: torque-stop,
        /// torque-freeze, torque-nan, torque-range, torque-backwards,
        /// camera-freeze, camera-drop, depth-invalid, clock-drift. Repeatable.
        #[arg(long, value_name = "KIND@AT+FOR")]
        inject: Vec<handover::sources::inject::Injection>,
    },
    /// Evaluate a dump with trial annotations, as the paper's Tables II and III.
    ///
    /// Replays every trial in each mode, scores it by Table I, prints the
    /// tables (with unsafe, missed and late releases and the release latency)
    /// and writes DIR/summary.json (byte-identical for the same dump) and
    /// DIR/report.html (self-contained, with plots).
    Eval {
        /// The dump to evaluate (e.g. from `handover sim session`).
        dump: PathBuf,
        /// Modes to replay, comma-separated: fusion, torque, vision.
        #[arg(long, value_delimiter = ',', default_value = "fusion,torque,vision")]
        modes: Vec<EvalMode>,
        /// Folder for summary.json and report.html.
        #[arg(long, short, default_value = "eval")]
        out: PathBuf,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
    /// Replay a dump (MCAP, ROS 2 messages) through the controller.
    ///
    /// Time comes from the dump's log time; as fast as it goes unless
    /// --realtime. The same dump replayed twice gives byte-identical decision
    /// logs. Torques are read from the configured topics.joint_states, trials
    /// from topics.trial. Exit 6 when the dump is unreadable or malformed.
    Replay {
        /// The dump to replay.
        dump: PathBuf,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Pace the replay at the recorded rate.
        #[arg(long)]
        realtime: bool,
        /// Decision log to write (default: DUMP with .decisions.mcap).
        #[arg(long)]
        log: Option<PathBuf>,
    },
    /// Fit a still, loaded arm's joint torques to the Gen3 model: both
    /// torque signs, the payload and each joint's residual, and whether the
    /// controller's calibration check (torque.sign, torque.offsets_nm,
    /// [torque.calibration]) accepts them. From a dump or live (the
    /// configured source) for --seconds. Exit 6 when no still stretch is
    /// found or the dump is unreadable.
    Calibrate {
        /// A dump of the still arm (joint states with positions).
        dump: Option<PathBuf>,
        /// Read the configured torque source instead of a dump.
        #[arg(long)]
        live: bool,
        /// How much of the stream to use (s).
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
    /// Record the configured sources into a dump (MCAP, ROS 2 messages).
    ///
    /// lz4 chunks, flushed at least once a second: a recorder that is killed
    /// leaves a file readable up to its last flush. With sources.kind =
    /// "ros2" the arm's and camera's topics are recorded as received (every
    /// message, its CDR bytes), and --prompt runs a data-collection session:
    /// the receiver is told which action to perform next and when, and each
    /// trial's annotation is written as it starts. The session ends after its
    /// last trial (or q, Ctrl-C, --duration).
    Record {
        /// The dump to write.
        #[arg(long, short)]
        out: PathBuf,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Stop after this many seconds (default: until Ctrl-C / SIGTERM).
        #[arg(long, short, value_parser = parse_seconds)]
        duration: Option<Duration>,
        /// Prompt the receiver through these actions (comma-separated, or
        /// "all" for the paper's six), one trial each per repeat. ros2 source only.
        #[arg(long, value_parser = parse_actions)]
        prompt: Option<ActionList>,
        /// Blocks of the prompted actions.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1000), requires = "prompt")]
        repeats: u32,
        /// Shuffle each block of actions with this seed (default: the given order).
        #[arg(long, requires = "prompt")]
        shuffle: Option<u64>,
        /// Who receives (written into every trial annotation).
        #[arg(long, default_value = "subject", requires = "prompt")]
        subject: String,
        /// Seconds from the object being presented to the go prompt.
        #[arg(long, default_value = "1", value_parser = parse_span, requires = "prompt")]
        approach_s: Duration,
        /// Seconds the receiver acts.
        #[arg(long, default_value = "3", value_parser = parse_span, requires = "prompt")]
        action_s: Duration,
        /// Start each trial by itself this many seconds after the last one
        /// (default: when the operator presses Enter).
        #[arg(long, value_parser = parse_span, requires = "prompt")]
        auto: Option<Duration>,
    },
    /// Pre-label a folder of images for labelImg: Pascal VOC XML beside each
    /// (thumb_tip, finger_tip, object), fingertips from the hand-landmark
    /// model ([vision.landmarks]; training/landmarks/setup.sh makes it).
    ///
    /// An existing XML is kept unless --force. Exit 4 without the model.
    Label {
        /// Folder of PNG or JPEG images.
        images: PathBuf,
        /// Replace XML files that exist (a person's corrections are lost).
        #[arg(long)]
        force: bool,
        /// Look at the whole image, not the crop around
        /// vision.landmarks.object_box (no object label then).
        #[arg(long)]
        whole: bool,
        /// Turn the images counter-clockwise by this (0, 90, 180, 270) so
        /// that the fingers point up (default: vision.landmarks.rotation_deg).
        #[arg(long, value_parser = ["0", "90", "180", "270"])]
        rotation: Option<String>,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
    /// The physics simulator (Gen3 statics, human receivers).
    #[command(subcommand)]
    Sim(SimCommand),
    /// Measurements of the controller itself.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The hardware-in-the-loop fault matrix: this binary run as a separate
    /// process against the simulated SDH firmware on a pseudo-terminal (the
    /// simulator's arm and camera at real time inside it), judged from the
    /// hand's side; one row per injected fault, pass/fail. Exit 1 if a row fails.
    Hil {
        /// Seconds of the normal run.
        #[arg(long, default_value_t = 12.0)]
        normal_s: f64,
        /// Seconds of each hand-fault run.
        #[arg(long, default_value_t = 6.0)]
        fault_s: f64,
    },
    /// Validate a configuration file and print the effective configuration.
    ///
    /// Exits 3 with `file:line:column: key: problem` when the file is invalid.
    CheckConfig {
        /// File to check (default: the embedded config.toml).
        path: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Torque sample -> release bytes on the wire: the runtime's threads with
    /// the configured torque CNN, FSM and SDH driver, the hand on a
    /// pseudo-terminal against the simulated SDH firmware, fed by the
    /// simulator's pull, pull-up and hold trials. Prints p50/p99/p99.9/max of
    /// the release latency and the 40 Hz cycle's jitter; --json writes them.
    Latency {
        /// Torque cycles run faster than real time (release latencies).
        #[arg(long, default_value_t = 10_000)]
        cycles: u64,
        /// How much faster than real time those cycles run.
        #[arg(long, default_value_t = 20.0)]
        speedup: f64,
        /// Torque cycles at the real rate (the cycle's jitter); 0 skips them.
        #[arg(long, default_value_t = 400)]
        realtime_cycles: u64,
        /// Write the figures as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum SimCommand {
    /// Write a simulated session as a dump: every subject of a group performs
    /// every action `--repeats` times; joint torques from the arm model, trial
    /// annotations, and the ground-truth grasp state on topics.vision_verdicts.
    Session {
        /// Which subjects: `evaluation` (30, for the tables) or `collection` (10, for training).
        #[arg(long, value_parser = ["evaluation", "collection"], default_value = "evaluation")]
        subjects: String,
        /// Trials per subject and action.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
        repeats: u32,
        /// Seed of the trial order and the sensor noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The dump to write.
        #[arg(long, short)]
        out: PathBuf,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Also render the eye-in-hand camera: rgb8 colour and 16UC1 depth
        /// at the vision rate on topics.color / topics.depth, and a
        /// CameraInfo on topics.camera_info (size from [camera]).
        #[arg(long)]
        frames: bool,
        /// Only the session's first N trials (a short dump for tests and
        /// demos; 3.5 s a trial).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        trials: Option<u32>,
        /// Where the arm presents and what it holds: fixed (the paper's home
        /// pose, object.mass_kg), training (the training ranges), shifted
        /// (every factor outside them; src/sim/world.rs).
        #[arg(long, value_parser = ["fixed", "training", "shifted"], default_value = "fixed")]
        world: String,
        /// Short for --world shifted: an evaluation outside every training range.
        #[arg(long, conflicts_with = "world")]
        shifted: bool,
    },
    /// Render image training sets: images/NAME.png (RGB), images/NAME.xml
    /// (Pascal VOC as labelImg writes it: thumb_tip, finger_tip, object),
    /// depth/NAME.png (16-bit, mm) and index.csv (trial, action, grasp,
    /// object kind, fingertip points in the camera frame).
    Images {
        /// Which subjects (the image set trains the detector: collection).
        #[arg(long, value_parser = ["evaluation", "collection"], default_value = "collection")]
        subjects: String,
        /// Trials per subject and action.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
        repeats: u32,
        /// Keep every K-th frame of the session at the vision rate.
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=100_000))]
        every: u64,
        /// Seed of the trial order, objects, hands and looks.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// A small set for a person to look at (6 frames: every action,
        /// each object kind twice) plus contact-sheet.png with the boxes drawn.
        #[arg(long)]
        sample: bool,
        /// Write into a folder that is not empty.
        #[arg(long)]
        force: bool,
        /// Folder to write into.
        #[arg(long, short)]
        out: PathBuf,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
    /// Write labelled torque windows for training: one window per trial inside
    /// the action (the paper's) plus context windows through each trial
    /// (windows.npy, float32 [N, 7, window] in N·m; labels.csv).
    Windows {
        /// Which subjects (the paper trains on the 10 collection subjects).
        #[arg(long, value_parser = ["evaluation", "collection"], default_value = "collection")]
        subjects: String,
        /// Trials per subject and action (the paper: 30).
        #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=1000))]
        repeats: u32,
        /// Seed of the trial order, noise and window placement.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Folder to write into.
        #[arg(long, short)]
        out: PathBuf,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// The world the windows come from (see `sim session --world`).
        #[arg(long, value_parser = ["fixed", "training", "shifted"], default_value = "training")]
        world: String,
        /// Restrict the training world to one side of a factor (for
        /// leave-factor-out evaluations): poses-left, poses-right, light,
        /// heavy, clean-sensor, rough-sensor.
        #[arg(long, value_parser = ["poses-left", "poses-right", "light", "heavy", "clean-sensor", "rough-sensor"])]
        only: Option<String>,
        /// Raw joint torques instead of the features (torque::features).
        #[arg(long)]
        raw: bool,
    },
}

/// A `--world` (and `--only`) as the simulator's world.
fn world(name: &str, only: Option<&str>, object_mass_kg: f64) -> handover::sim::world::World {
    use handover::sim::world::{Factor, World};
    match name {
        "training" => World::Training { only: only.and_then(Factor::from_name) },
        "shifted" => World::Shifted,
        _ => World::Fixed { object_mass_kg },
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum EvalMode {
    Fusion,
    Torque,
    Vision,
}

impl From<EvalMode> for handover::config::FusionMode {
    fn from(m: EvalMode) -> Self {
        match m {
            EvalMode::Fusion => Self::Fusion,
            EvalMode::Torque => Self::TorqueOnly,
            EvalMode::Vision => Self::VisionOnly,
        }
    }
}

/// `eval` replays each trial three times: its per-command dry-run hand
/// lines would drown the tables, so it logs warnings only unless RUST_LOG says.
/// The log filter without RUST_LOG. RustDDS logs its discovery chatter at
/// info and warn, many lines a second; the ros2 source reports what matters
/// itself (its errors come back as errors), so the DDS crates are quiet.
fn default_log_level(command: &Command) -> &'static str {
    match command {
        Command::Eval { .. } | Command::Bench(_) | Command::Hil { .. } => {
            "warn,rustdds=off,ros2_client=error"
        }
        _ => "info,rustdds=off,ros2_client=error",
    }
}

fn parse_seconds(s: &str) -> Result<Duration, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?} is not a number of seconds: {e}"))?;
    if !(v > 0.0 && v <= 7.0 * 86_400.0) {
        return Err(format!("{v} s is outside (0, 604800]"));
    }
    Ok(Duration::from_secs_f64(v))
}

/// Seconds in [0, 600], zero allowed (a pause, not a run time).
fn parse_span(s: &str) -> Result<Duration, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?} is not a number of seconds: {e}"))?;
    if !(0.0..=600.0).contains(&v) {
        return Err(format!("{v} s is outside [0, 600]"));
    }
    Ok(Duration::from_secs_f64(v))
}

/// Receiver actions from the command line.
#[derive(Clone, Debug)]
struct ActionList(Vec<handover::domain::ActionClass>);

fn parse_actions(s: &str) -> Result<ActionList, String> {
    use handover::domain::ActionClass;
    if s == "all" {
        return Ok(ActionList(ActionClass::ALL.to_vec()));
    }
    let actions = s
        .split(',')
        .map(|a| {
            ActionClass::from_name(a.trim()).ok_or_else(|| {
                let names: Vec<_> = ActionClass::ALL.iter().map(|c| c.name()).collect();
                format!("{a:?} is not an action ({} or all)", names.join(", "))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(ActionList(actions))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Logs go to stderr through a non-blocking writer: a real-time thread
    // that logs never waits on the terminal. Decisions go to stdout.
    let (writer, _guard) = tracing_appender::non_blocking(std::io::stderr());
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_log_level(&cli.command))),
        )
        .with_writer(writer)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .init();

    let result = match cli.command {
        Command::CheckConfig { path } => check_config(path),
        Command::Run { config, duration, log, inject } => run(config, duration, log, &inject),
        Command::Eval { dump, modes, out, config } => eval(config, dump, &modes, out),
        Command::Replay { dump, config, realtime, log } => replay(config, dump, realtime, log),
        Command::Calibrate { dump, live, seconds, config } => calibrate(config, dump, live, seconds),
        Command::Record {
            out,
            config,
            duration,
            prompt,
            repeats,
            shuffle,
            subject,
            approach_s,
            action_s,
            auto,
        } => {
            let protocol = prompt.map(|ActionList(actions)| handover::dump::prompts::Protocol {
                actions,
                repeats,
                shuffle_seed: shuffle,
                subject,
                approach: approach_s,
                action: action_s,
                auto_gap: auto,
            });
            record(config, out, duration, protocol)
        }
        Command::Sim(SimCommand::Session {
            subjects,
            repeats,
            seed,
            out,
            config,
            frames,
            trials,
            world,
            shifted,
        }) => {
            let world = if shifted { "shifted".to_string() } else { world };
            sim_session(config, &subjects, repeats, seed, out, frames, trials, &world)
        }
        Command::Sim(SimCommand::Images { subjects, repeats, every, seed, sample, force, out, config }) => {
            sim_images(config, &subjects, ImageArgs { repeats, every, seed, sample, force }, out)
        }
        Command::Sim(SimCommand::Windows { subjects, repeats, seed, out, config, world, only, raw }) => {
            sim_windows(config, &subjects, repeats, seed, out, (&world, only.as_deref(), raw))
        }
        Command::Hil { normal_s, fault_s } => hil(normal_s, fault_s),
        Command::Label { images, force, whole, rotation, config } => {
            label(config, images, force, whole, rotation.and_then(|r| r.parse().ok()))
        }
        Command::Bench(BenchCommand::Latency { cycles, speedup, realtime_cycles, json, config }) => {
            let opts = handover::latency::LatencyOptions { cycles, speedup, realtime_cycles };
            bench_latency(config, &opts, json)
        }
    };
    match result {
        Ok(()) => ExitCode::from(exit::OK as u8),
        Err(e) => {
            eprintln!("error: {e}");
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                eprintln!("  caused by: {s}");
                source = s.source();
            }
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

fn check_config(path: Option<PathBuf>) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    println!("# {}: valid", loaded.source_name);
    print!("{}", config::to_toml(&loaded.config));
    Ok(())
}

/// SIGINT/SIGTERM set the returned flag; a second signal ends the process.
/// With a duration, the flag is also set when it has passed.
fn stop_flag(duration: Option<Duration>) -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register_conditional_shutdown(signal, 130, stop.clone());
        let _ = signal_hook::flag::register(signal, stop.clone());
    }
    if let Some(d) = duration {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let end = Instant::now() + d;
            while !stop.load(Ordering::Relaxed) && Instant::now() < end {
                std::thread::sleep(Duration::from_millis(20));
            }
            stop.store(true, Ordering::Relaxed);
        });
    }
    stop
}

/// Prints decisions and trial outcomes, and writes the decision log.
struct Printer {
    print_verdicts: bool,
    tracker: TrialTracker,
    log: Option<DecisionLog>,
    log_error: Option<String>,
    /// The cause of the last fault line printed: a fault renewed with the
    /// same cause (bad data streaming in at 40 Hz) is logged, not printed.
    printed_fault: Option<handover::fusion::Cause>,
}

impl Printer {
    fn new(print_verdicts: bool, log: DecisionLog) -> Self {
        Printer {
            print_verdicts,
            tracker: TrialTracker::default(),
            log: Some(log),
            log_error: None,
            printed_fault: None,
        }
    }

    fn worth_printing(&mut self, d: &Decision) -> bool {
        use handover::fusion::State;
        match d {
            _ if self.print_verdicts => true,
            Decision::Transition(t) if t.to == State::Fault => {
                let repeat = t.from == State::Fault && self.printed_fault == Some(t.cause);
                self.printed_fault = Some(t.cause);
                !repeat
            }
            Decision::Transition(_) => {
                self.printed_fault = None;
                true
            }
            d => !d.is_verdict(),
        }
    }

    fn decision(&mut self, d: &Decision) {
        if let Some(log) = &mut self.log {
            if let Err(e) = log.record(d) {
                // Keep deciding; the log is lost from here on, and says so.
                tracing::error!("decision log: {e}; no further records are written");
                self.log_error = Some(e.to_string());
                self.log = None;
            }
        }
        // Verdicts too: they tell the tracker how far the data reached.
        let closed = self.tracker.observe(d);
        // A closed or failing stdout must not take the controller down:
        // write errors are ignored (println! would panic on a broken pipe).
        let mut out = std::io::stdout().lock();
        if self.worth_printing(d) {
            let _ = writeln!(out, "{}", d.line());
        }
        if let Some(outcome) = closed {
            let _ = writeln!(out, "  => {}", outcome.line());
        }
    }

    /// Closes the last trial and the log; prints the summary line.
    fn finish(
        &mut self,
        counts: &str,
        end_of_data: Option<handover::time::Timestamp>,
    ) -> Result<(), AppError> {
        let last = match end_of_data {
            Some(t) => self.tracker.finish_at(t),
            None => self.tracker.finish(),
        };
        if let Some(outcome) = last {
            println!("  => {}", outcome.line());
        }
        let scored = self.tracker.scored().count();
        let ok = self.tracker.scored().filter(|o| o.success()).count();
        let early = self.tracker.scored().filter(|o| o.early).count();
        println!("handover: {scored} trials scored, {ok} as expected, {early} early releases; {counts}");
        if let Some(e) = &self.log_error {
            eprintln!("warning: the decision log stopped early: {e}");
        }
        if let Some(log) = self.log.take() {
            log.finish()?;
        }
        Ok(())
    }
}

fn counts(r: &handover::runtime::RunReport) -> String {
    format!(
        "{} releases, {} faults; {} torque samples ({} rejected), {} torque verdicts, {} vision verdicts, \
         {} events dropped",
        r.releases,
        r.faults,
        r.torque_samples,
        r.torque_rejected,
        r.torque_verdicts,
        r.vision_verdicts,
        r.dropped_events
    )
}

fn eval(path: Option<PathBuf>, dump: PathBuf, modes: &[EvalMode], out: PathBuf) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let modes: Vec<_> = modes.iter().map(|&m| m.into()).collect();
    let t0 = Instant::now();
    // Fail on a bad model before the first replay.
    drop(app::load_classifier(&loaded)?);
    let bar = progress_bar(modes.len() as u64, "evaluating", "modes");
    bar.tick();
    let parts = || {
        Ok::<_, AppError>((
            app::load_classifier(&loaded)?,
            app::load_vision(&loaded)?,
            app::replay_hand(&loaded)?,
        ))
    };
    let evaluation =
        handover::eval::evaluate(&loaded.config, &dump, &modes, parts, |n| bar.set_position(n as u64));
    bar.finish_and_clear();
    let evaluation = evaluation?;
    let summary = evaluation.summary();
    print!("{}", summary.tables());
    let written = app::write_eval(&out, &evaluation, &summary)?;
    println!(
        "handover: evaluated {} trials x {} modes in {:.1} s; wrote {}",
        summary.trials,
        modes.len(),
        t0.elapsed().as_secs_f64(),
        written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    );
    Ok(())
}

fn replay(
    path: Option<PathBuf>,
    dump: PathBuf,
    realtime: bool,
    log: Option<PathBuf>,
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    let log_path = log.unwrap_or_else(|| dump.with_extension("decisions.mcap"));
    println!(
        "handover: replay {} ({}), mode {:?}, decision log {}",
        dump.display(),
        if realtime { "real time" } else { "as fast as possible" },
        c.runtime.mode,
        log_path.display()
    );
    let classifier = app::load_classifier(&loaded)?;
    let mut vision = app::load_vision(&loaded)?;
    let hand = app::replay_hand(&loaded)?;
    let printer =
        Arc::new(Mutex::new(Printer::new(c.runtime.print_verdicts, DecisionLog::create(&log_path)?)));
    let sink_printer = printer.clone();
    let make = |start| {
        let sink = Box::new(move |d: &Decision| {
            if let Ok(mut p) = sink_printer.lock() {
                p.decision(d);
            }
        });
        Lockstep::new(c, classifier, hand, start, sink)
    };
    let result = handover::dump::replay::replay(c, &dump, realtime, vision.as_mut(), make);
    let mut p = printer.lock().unwrap_or_else(|e| e.into_inner());
    match result {
        Ok(summary) => {
            let span = (summary.last_ns.saturating_sub(summary.first_ns)) as f64 * 1e-9;
            println!(
                "handover: replayed {} messages ({} joint states, {} to the ring, {} images, {} frame pairs \
                 through the detector, {} ignored) spanning {span:.1} s{}",
                summary.messages,
                summary.torque_messages,
                summary.torque_samples,
                summary.images,
                summary.frames_processed,
                summary.ignored,
                if summary.truncated.is_some() { "; the dump was truncated" } else { "" }
            );
            // The data covers up to the last message plus one sample period.
            let end = handover::time::Timestamp::from_nanos(summary.last_ns + c.torque.period_ns());
            p.finish(&counts(&summary.report), Some(end))
        }
        Err(e) => {
            // Keep what was decided so far: the log is closed properly.
            let _ = p.finish("replay stopped by the error below", None);
            Err(e.into())
        }
    }
}

fn calibrate(path: Option<PathBuf>, dump: Option<PathBuf>, live: bool, seconds: f64) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    if dump.is_some() == live {
        return Err(AppError::Usage("calibrate needs a DUMP or --live (one of them)".to_string()));
    }
    let samples = app::calibration_samples(&loaded, dump.as_deref(), seconds)?;
    let cfg = loaded.config.torque.features();
    let min = ((seconds * 0.5).min(2.0) * loaded.config.torque.rate_hz).ceil() as usize;
    let report = handover::torque::calibration::report(&cfg, &samples, min, samples.len())?;
    print!("{}", report.text(cfg.sign));
    Ok(())
}

fn group(name: &str) -> handover::sim::receiver::Group {
    use handover::sim::receiver::Group;
    if name == "collection" {
        Group::Collection
    } else {
        Group::Evaluation
    }
}

fn sim_windows(
    path: Option<PathBuf>,
    name: &str,
    repeats: u32,
    seed: u64,
    out: PathBuf,
    (world_name, only, raw): (&str, Option<&str>, bool),
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    let t0 = Instant::now();
    let subjects = handover::sim::receiver::Subject::group(group(name));
    let w = world(world_name, only, c.object.mass_kg);
    let session = handover::sim::session::Session::in_world(&subjects, repeats, w, seed)
        .map_err(handover::sim::SimError::from)?;
    let features = (!raw).then(|| c.torque.features());
    let cut = handover::sim::windows::cut(
        &session,
        c.torque.rate_hz,
        c.torque.window_len(),
        seed,
        features.as_ref(),
    )?;
    handover::sim::windows::write(&out, &cut.windows, c.torque.window_len()).map_err(|source| {
        AppError::Dump(handover::dump::file::DumpError::Io { file: out.clone(), source })
    })?;
    println!(
        "handover: {} labelled windows of {} ({} subjects x 6 actions x {repeats}, world {world_name}{}; {} trials \
         refused by the calibration check) into {} in {:.2} s",
        cut.windows.len(),
        if raw { "raw torques" } else { handover::torque::features::FEATURES },
        subjects.len(),
        only.map(|o| format!(" only {o}")).unwrap_or_default(),
        cut.refused_trials,
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Threads that render simulator frames (the output does not depend on it).
const RENDER_THREADS: usize = 2;

/// A progress bar on stderr (drawn only on a terminal): `what` counting `unit`s.
fn progress_bar(len: u64, what: &str, unit: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::with_draw_target(Some(len), indicatif::ProgressDrawTarget::stderr());
    if let Ok(style) = indicatif::ProgressStyle::with_template(&format!(
        "{what} {{bar:40}} {{pos}}/{{len}} {unit}, {{per_sec}}, eta {{eta}}"
    )) {
        bar.set_style(style);
    }
    bar
}

#[allow(clippy::too_many_arguments)] // the subcommand's flags, one each
fn sim_session(
    path: Option<PathBuf>,
    name: &str,
    repeats: u32,
    seed: u64,
    out: PathBuf,
    frames: bool,
    trials: Option<u32>,
    world_name: &str,
) -> Result<(), AppError> {
    use handover::sim::receiver::Subject;
    use handover::sim::render::scene::{ObjectChoice, Renderer};
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    let t0 = Instant::now();
    let subjects = Subject::group(group(name));
    let mut session = handover::sim::session::Session::in_world(
        &subjects,
        repeats,
        world(world_name, None, c.object.mass_kg),
        seed,
    )
    .map_err(handover::sim::SimError::from)?;
    if let Some(n) = trials {
        session.trials.truncate(n as usize);
    }
    let camera = handover::sim::render::Camera::from_config(&c.camera);
    let renderer = Renderer::new(camera, seed, ObjectChoice::PerTrial, c.object.mass_kg);
    let dump_frames =
        frames.then_some(handover::sim::DumpFrames { renderer: &renderer, threads: RENDER_THREADS });
    let bar = frames.then(|| {
        progress_bar((session.duration_s() * c.vision.rate_hz).ceil() as u64, "rendering", "frames")
    });
    // A fixed log-time origin keeps the dump byte-identical for a seed.
    let s = handover::sim::write_session_dump_with(
        c,
        &session,
        &out,
        1_700_000_000_000_000_000,
        dump_frames,
        |n| {
            if let Some(b) = &bar {
                b.set_position(n);
            }
        },
    )?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let secs = t0.elapsed().as_secs_f64();
    let rendered = if frames {
        format!(
            ", {} {}x{} frames ({:.1} frames/s)",
            s.frames,
            camera.color.width,
            camera.color.height,
            s.frames as f64 / secs.max(1e-9)
        )
    } else {
        String::new()
    };
    let plan = format!("{} subjects x 6 actions x {repeats}", subjects.len());
    let plan = match trials {
        Some(n) => format!("the first {n} of {plan}"),
        None => plan,
    };
    println!(
        "handover: simulated {plan} = {} trials ({:.0} s of data, {} joint states{rendered}) into {} in {secs:.2} s",
        s.trials,
        session.duration_s(),
        s.joint_states,
        out.display(),
    );
    Ok(())
}

struct ImageArgs {
    repeats: u32,
    every: u64,
    seed: u64,
    sample: bool,
    force: bool,
}

fn sim_images(path: Option<PathBuf>, name: &str, a: ImageArgs, out: PathBuf) -> Result<(), AppError> {
    use handover::sim::images;
    use handover::sim::receiver::Subject;
    use handover::sim::render::scene::{ObjectChoice, Renderer};
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    let sim_err = |e: images::ImagesError| AppError::from(handover::sim::SimError::from(e));
    images::check_out_dir(&out, a.force).map_err(sim_err)?;
    let t0 = Instant::now();
    let subjects = Subject::group(group(name));
    let session = handover::sim::session::Session::new(&subjects, a.repeats, c.object.mass_kg, a.seed)
        .map_err(handover::sim::SimError::from)?;
    let camera = handover::sim::render::Camera::from_config(&c.camera);
    let renderer = Renderer::new(camera, a.seed, ObjectChoice::PerTrial, c.object.mass_kg);
    let (frames, kinds) = if a.sample {
        let (f, k) = images::sample_frames(&session, c.vision.rate_hz);
        (f, Some(k))
    } else {
        (images::session_frames(&session, c.vision.rate_hz, a.every), None)
    };
    let bar = progress_bar(frames.len() as u64, "rendering", "frames");
    let mut sheet = Vec::new();
    let summary = images::write_set(
        &out,
        &renderer,
        &frames,
        kinds.as_deref(),
        RENDER_THREADS,
        |n| bar.set_position(n as u64),
        |f, gt| {
            if a.sample {
                sheet.push((f.clone(), gt.clone()));
            }
        },
    )
    .map_err(sim_err)?;
    bar.finish_and_clear();
    if let Some((w, h, rgb)) = images::contact_sheet(&sheet, 3) {
        let file = out.join("contact-sheet.png");
        let png = images::png_rgb(w, h, &rgb)
            .map_err(|message| sim_err(images::ImagesError::Png { path: file.clone(), message }))?;
        std::fs::write(&file, png)
            .map_err(|source| sim_err(images::ImagesError::Io { path: file.clone(), source }))?;
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "handover: {} frames ({} boxes, {:.1} MB) into {} in {secs:.2} s ({:.1} frames/s)",
        summary.frames,
        summary.boxes,
        summary.bytes as f64 / 1e6,
        out.display(),
        summary.frames as f64 / secs.max(1e-9)
    );
    Ok(())
}

fn record(
    path: Option<PathBuf>,
    out: PathBuf,
    duration: Option<Duration>,
    protocol: Option<handover::dump::prompts::Protocol>,
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    if loaded.config.sources.kind == config::SourceKind::Ros2 {
        return record_ros2(&loaded, out, duration, protocol);
    }
    if protocol.is_some() {
        return Err(AppError::Usage(format!(
            "--prompt is for a live receiver: it needs sources.kind = \"ros2\" ({} has {:?})",
            loaded.source_name, loaded.config.sources.kind
        )));
    }
    println!("handover: recording {:?} sources into {}", loaded.config.sources.kind, out.display());
    let stop = stop_flag(duration);
    let (clock, torque, vision) = app::live_sources(&loaded)?;
    let to_log = handover::dump::record::unix_log_time(clock.as_ref());
    let s = handover::dump::record::record(&loaded.config, &out, torque, vision, to_log, stop)?;
    println!(
        "handover: recorded {} joint states, {} trial annotations, {} vision verdicts",
        s.joint_states, s.trials, s.vision
    );
    Ok(())
}

/// The arm's and camera's topics as received, with the receiver's prompts.
fn record_ros2(
    loaded: &config::LoadedConfig,
    out: PathBuf,
    duration: Option<Duration>,
    protocol: Option<handover::dump::prompts::Protocol>,
) -> Result<(), AppError> {
    use handover::dump::prompts::{Key, PromptSession};
    use handover::time::Clock;
    let c = &loaded.config;
    let clock: Arc<dyn Clock> = Arc::new(handover::time::SystemClock::new());
    let mut taps = handover::sources::ros2::Ros2Taps::open(c, clock.clone())?;
    let to_log = handover::dump::record::unix_log_time(clock.as_ref());
    let stop = stop_flag(duration);
    println!(
        "handover: recording ROS 2 topics (DDS domain {}) into {}",
        c.sources.ros2.domain_id,
        out.display()
    );
    let mut show = |e: &handover::dump::prompts::Event| {
        let mut o = std::io::stdout().lock();
        let _ = writeln!(o, "{e}");
        let _ = o.flush();
    };
    let prompting = protocol.map(|p| {
        let auto = p.auto_gap.is_some();
        let (session, first) = PromptSession::new(p, to_log(clock.now()));
        first.iter().for_each(&mut show);
        let (tx, keys) = crossbeam_channel::unbounded();
        // The operator's lines; the end of input stops a session run by
        // hand after its trial (not one that runs by itself).
        std::thread::spawn(move || {
            for line in std::io::stdin().lines() {
                let Ok(line) = line else { break };
                match Key::parse(&line) {
                    Some(k) if tx.send(k).is_err() => return,
                    Some(_) => {}
                    None => eprintln!("keys: Enter (start), s (skip), q (quit)"),
                }
            }
            if !auto {
                let _ = tx.send(Key::Quit);
            }
        });
        (session, keys)
    });
    let mut show_later = show;
    let prompting = prompting.map(|(session, keys)| handover::dump::live::Prompting {
        session,
        keys,
        show: &mut show_later,
    });
    let s = handover::dump::live::record_live(
        c,
        &out,
        &mut taps,
        clock.as_ref(),
        to_log.as_ref(),
        prompting,
        &stop,
    )?;
    for t in &s.topics {
        println!(
            "handover: {}: {} received from {} writer(s) at {:.1}/s, {} written, {} rejected, {} lost",
            t.topic, t.received, t.writers, t.rate_hz, t.written, t.rejected, t.lost
        );
    }
    println!(
        "handover: {} prompted trial annotations, {} foreign ones ignored",
        s.prompted_trials, s.foreign_trials_ignored
    );
    Ok(())
}

fn label(
    path: Option<PathBuf>,
    dir: PathBuf,
    force: bool,
    whole: bool,
    rotation: Option<u32>,
) -> Result<(), AppError> {
    let mut loaded = config::load(path.as_deref())?;
    if let Some(deg) = rotation {
        loaded.config.vision.landmarks.rotation_deg = deg;
    }
    let total = handover::vision::label::images_in(&dir)?.len();
    let bar = progress_bar(total as u64, "labelling", "images");
    let opts = handover::vision::label::LabelOptions { force, whole };
    let t0 = Instant::now();
    let s = handover::vision::label::label_dir(&loaded.config, &loaded.base_dir, &dir, opts, |done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    println!(
        "handover: {} images in {}: {} XML written ({} without a hand), {} kept (--force replaces them) in {:.1} s",
        s.images,
        dir.display(),
        s.written,
        s.no_hand,
        s.kept,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn run(
    path: Option<PathBuf>,
    duration: Option<Duration>,
    log: Option<PathBuf>,
    inject: &[handover::sources::inject::Injection],
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    println!(
        "handover: config {}, mode {:?}, source {:?}, hand {:?}, model {}",
        loaded.source_name,
        c.runtime.mode,
        c.sources.kind,
        c.hand.transport,
        loaded.resolve(&c.torque.model).display()
    );

    app::check_injections(c, inject)?;
    let stop = stop_flag(duration);
    let log_path = log.unwrap_or_else(|| loaded.resolve(&c.runtime.decision_log));
    let printer =
        Arc::new(Mutex::new(Printer::new(c.runtime.print_verdicts, DecisionLog::create(&log_path)?)));
    let sink_printer = printer.clone();
    let sink = Box::new(move |d: &Decision| {
        if let Ok(mut p) = sink_printer.lock() {
            p.decision(d);
        }
    });
    let parts = app::live_parts(&loaded, inject, || app::connect_hand(&loaded), sink)?;
    let report = handover::runtime::run(c, parts, stop)?;
    let mut p = printer.lock().unwrap_or_else(|e| e.into_inner());
    p.finish(&counts(&report), None)?;
    Ok(())
}

fn bench_latency(
    path: Option<PathBuf>,
    opts: &handover::latency::LatencyOptions,
    json: Option<PathBuf>,
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let report = handover::latency::run(&loaded, opts)?;
    print!("{}", handover::latency::table(&report));
    if let Some(path) = json {
        let mut text = serde_json::to_string_pretty(&report).unwrap_or_default();
        text.push('\n');
        std::fs::write(&path, text).map_err(|source| {
            AppError::Dump(handover::dump::file::DumpError::Io { file: path.clone(), source })
        })?;
    }
    Ok(())
}

fn hil(normal_s: f64, fault_s: f64) -> Result<(), AppError> {
    let binary = std::env::current_exe()
        .map_err(|source| AppError::Hil(handover::hil::HilError::Io { dir: PathBuf::from("."), source }))?;
    let base = std::env::current_dir()
        .map_err(|source| AppError::Hil(handover::hil::HilError::Io { dir: PathBuf::from("."), source }))?;
    let rows = handover::hil::matrix(&binary, &base, normal_s, fault_s)?;
    print!("{}", handover::hil::matrix_table(&rows));
    let failed = rows.iter().filter(|r| !r.pass && r.skipped.is_none()).count();
    if failed == 0 {
        Ok(())
    } else {
        Err(AppError::HilFailed(failed))
    }
}
