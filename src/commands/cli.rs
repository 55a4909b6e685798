//! The command line: clap's definitions of every subcommand and its flags,
//! and [`dispatch`], which calls one function of [`super`] per command.
//! `main.rs` parses, sets up logging and maps errors to exit codes.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, Subcommand};

use super::output::OutputForm;
use crate::app::AppError;
use crate::config::{SimWorld, SubjectGroup};
use crate::domain::{ActionClass, FusionMode};
use crate::sim::render::scene::{DepthSensor, HandLook, Looks};
use crate::sim::world::Factor;

/// `handover --version`: the crate's version and the models shipped with
/// this build, each by the sha256 its card gives (build.rs).
pub const LONG_VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    "\nmodels shipped with this build:\n",
    include_str!(concat!(env!("OUT_DIR"), "/model_hashes.txt"))
);

/// Real-time robot-to-human object handover controller (Kinova Gen3 + Schunk SDH).
///
/// Exit codes: 0 ok; 1 runtime failure; 2 bad command line; 3 invalid
/// configuration; 4 model missing, malformed or mismatched; 5 hand error;
/// 6 dump or log unreadable, malformed or unwritable.
#[derive(Parser)]
#[command(name = "handover", version, long_version = LONG_VERSION, about, long_about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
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
        inject: Vec<crate::sources::inject::Injection>,
        /// Decisions on stdout as lines of text, or as one JSON object per
        /// line (for tools; the run's own lines then go to stderr).
        #[arg(long, value_enum, default_value = "human")]
        output: Output,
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
        modes: Vec<FusionMode>,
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
        /// Decisions on stdout as text or JSON lines (see `run --output`).
        #[arg(long, value_enum, default_value = "human")]
        output: Output,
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
        #[arg(long, value_enum)]
        rotation: Option<Rotation>,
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
        /// Rows run at once (each a real-time controller process, well
        /// under one core; 1 runs them one after another).
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u16).range(1..=16))]
        jobs: u16,
    },
    /// Print a shell completion script for this command line, e.g.
    /// `handover completions bash > /etc/bash_completion.d/handover`.
    Completions {
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
    /// Print the man page (roff) made from this command line, e.g.
    /// `handover man > handover.1; man ./handover.1`; with --out, write it
    /// and one page per subcommand (handover-run.1, ...) into DIR.
    Man {
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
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
pub enum BenchCommand {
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
pub enum SimCommand {
    /// Write a simulated session as a dump: every subject of a group performs
    /// every action `--repeats` times; joint torques from the arm model, trial
    /// annotations, and the ground-truth grasp state on topics.vision_verdicts.
    Session {
        /// Which subjects: `evaluation` (30, for the tables) or `collection` (10, for training).
        #[arg(long, value_enum, default_value = "evaluation")]
        subjects: SubjectGroup,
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
        #[arg(long, value_enum, default_value = "fixed")]
        world: SimWorld,
        /// Short for --world shifted: an evaluation outside every training range.
        #[arg(long, conflicts_with = "world")]
        shifted: bool,
        /// Restrict the training world to one side of a factor (with --world
        /// training): a session of the side a leave-factor-out model never saw.
        #[arg(long, value_enum)]
        only: Option<Factor>,
        /// The torque sensor model: standard (the assumed Gen3 sensor every
        /// model was trained on) or filtered (a second model for evaluations
        /// under shift: gain errors, a 40 ms filter read 15 ms late, 0.05 N·m
        /// resolution; src/sim/world.rs).
        #[arg(long, value_enum, default_value = "standard")]
        torque_sensor: crate::sim::world::TorqueSensor,
        /// The receivers' hands in the rendered frames (with --frames).
        #[arg(long, value_enum, default_value = "capsules")]
        hands: HandLook,
        /// How the rendered depth camera fails at occlusion borders (with --frames).
        #[arg(long, value_enum, default_value = "dropouts")]
        depth_sensor: DepthSensor,
        /// Also write DIR/scene.jsonl: the scene description of every camera
        /// frame of the session, which a second renderer draws
        /// (training/blender/render_scene.py; docs/scene-description.md).
        #[arg(long, value_name = "DIR")]
        scene: Option<PathBuf>,
        /// The camera frames from a second renderer's folder instead of the
        /// ray caster (images/, depth/ and index.csv, as
        /// training/blender/render_scene.py draws them from this session's
        /// --scene): same topics, CameraInfo and stamps. Each frame is checked
        /// against the session (trial, time, sizes).
        #[arg(long, value_name = "DIR", conflicts_with = "frames")]
        frames_from: Option<PathBuf>,
    },
    /// Render image training sets: images/NAME.png (RGB), images/NAME.xml
    /// (Pascal VOC as labelImg writes it: thumb_tip, finger_tip, object),
    /// depth/NAME.png (16-bit, mm) and index.csv (trial, action, grasp,
    /// object kind, fingertip points in the camera frame).
    Images {
        /// Which subjects (the image set trains the detector: collection).
        #[arg(long, value_enum, default_value = "collection")]
        subjects: SubjectGroup,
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
        /// The receivers' hands.
        #[arg(long, value_enum, default_value = "capsules")]
        hands: HandLook,
        /// How the rendered depth camera fails at occlusion borders.
        #[arg(long, value_enum, default_value = "dropouts")]
        depth_sensor: DepthSensor,
        /// Also write scene.jsonl: each frame's scene description, which a
        /// second renderer draws the same set from
        /// (training/blender/render_scene.py; docs/scene-description.md).
        #[arg(long)]
        scene: bool,
        /// Leave the object out of every frame: the same hands, poses,
        /// backdrops and light, no object box (frames that teach the
        /// detector an object box needs an object).
        #[arg(long)]
        without_object: bool,
        /// How much the world round the hand varies.
        #[arg(long, value_enum, default_value = "standard")]
        looks: Looks,
        /// Folder to write into.
        #[arg(long, short)]
        out: PathBuf,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
    /// Score the controller's vision path on image sets (as `sim images` or
    /// training/blender/render_scene.py write them: images/, depth/,
    /// index.csv): AP@0.5 per class, the share of grasped frames with the
    /// thumb and two finger tips found, and the grasp verdict's precision and
    /// recall against the ground truth. A Markdown table, one row a set.
    Score {
        /// Image set folders.
        #[arg(required = true)]
        sets: Vec<PathBuf>,
        /// Also write the scores as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
    /// MediaPipe as the judge of the rendered hands: its hand-landmark model
    /// ([vision.landmarks]; training/landmarks/setup.sh makes it) on the
    /// frames of a simulated session, cropped round the hand: the share of
    /// frames it sees a hand in (presence >= 0.5) and its fingertips' median
    /// pixel error against the ground truth, per action and skin tone.
    Judge {
        /// The receivers' hands.
        #[arg(long, value_enum, default_value = "mesh")]
        hands: HandLook,
        /// Which subjects.
        #[arg(long, value_enum, default_value = "evaluation")]
        subjects: SubjectGroup,
        /// Trials per subject and action.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
        repeats: u32,
        /// Seed of the trial order and the looks.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Judge every K-th frame at the vision rate.
        #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=100_000))]
        every: u64,
        /// Render the frames without the object: the same hands, poses,
        /// backdrops and light, nothing in front of the hand (realism
        /// apart from occlusion).
        #[arg(long)]
        without_object: bool,
        /// Write the figures as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write a contact sheet (PNG) of judged frames here: the true
        /// fingertips as crosses (thumb red, fingers green), MediaPipe's as
        /// rings (yellow: a hand seen; magenta: presence under 0.5).
        #[arg(long)]
        sheet: Option<PathBuf>,
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
    /// A stand-in Kinova base on this machine: the Kortex API's session (TCP)
    /// and BaseCyclic feedback (UDP), serving the configured simulated
    /// session's joint torques and angles from its first login, with faults
    /// on request. `run` with sources.kind = "kortex", sources.kortex.camera =
    /// "sim" and this address decides the simulator's trials over the wire.
    Kortex {
        /// TCP address of the session service.
        #[arg(long, default_value = "127.0.0.1:10000")]
        tcp: std::net::SocketAddr,
        /// UDP address of the feedback service.
        #[arg(long, default_value = "127.0.0.1:10001")]
        udp: std::net::SocketAddr,
        /// Serve this long (seconds), then stop; default: until interrupted.
        #[arg(long, value_parser = parse_seconds)]
        duration: Option<std::time::Duration>,
        /// A fault, repeatable: drop=P, duplicate=P, reorder=P, truncate=P,
        /// garbage=P (probabilities per reply), delay-ms=N, fault-bank=A..B,
        /// silence=A..B (seconds since the first login), session-expiry=S.
        #[arg(long = "fault", value_name = "FAULT")]
        faults: Vec<String>,
        /// Configuration file (default: the embedded config.toml): the user and
        /// password of [sources.kortex], the session of [sources.sim].
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
    /// Write labelled torque windows for training: one window per trial inside
    /// the action (the paper's) plus context windows through each trial
    /// (windows.npy, float32 [N, 7, window] in N·m; labels.csv).
    Windows {
        /// Which subjects (the paper trains on the 10 collection subjects).
        #[arg(long, value_enum, default_value = "collection")]
        subjects: SubjectGroup,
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
        #[arg(long, value_enum, default_value = "training")]
        world: SimWorld,
        /// Restrict the training world to one side of a factor (for
        /// leave-factor-out evaluations).
        #[arg(long, value_enum)]
        only: Option<Factor>,
        /// Raw joint torques instead of the features (torque::features).
        #[arg(long)]
        raw: bool,
    },
}

/// `--output`: the decision stream's form on stdout.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Output {
    Human,
    Json,
}

impl From<Output> for OutputForm {
    fn from(o: Output) -> Self {
        match o {
            Output::Human => Self::Human,
            Output::Json => Self::Json,
        }
    }
}

/// `eval` replays each trial three times: its per-command dry-run hand
/// lines would drown the tables, so it logs warnings only unless RUST_LOG says.
/// The log filter without RUST_LOG. RustDDS logs its discovery chatter at
/// info and warn, many lines a second; the ros2 source reports what matters
/// itself (its errors come back as errors), so the DDS crates are quiet.
impl Command {
    pub fn default_log_level(&self) -> &'static str {
        match self {
            Command::Eval { .. } | Command::Bench(_) | Command::Hil { .. } => {
                "warn,rustdds=off,ros2_client=error"
            }
            _ => "info,rustdds=off,ros2_client=error",
        }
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
pub struct ActionList(pub Vec<ActionClass>);

fn parse_actions(s: &str) -> Result<ActionList, String> {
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

/// `label --rotation`: counter-clockwise quarter turns.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Rotation {
    #[value(name = "0")]
    None,
    #[value(name = "90")]
    Quarter,
    #[value(name = "180")]
    Half,
    #[value(name = "270")]
    ThreeQuarters,
}

impl Rotation {
    pub fn degrees(self) -> u32 {
        match self {
            Rotation::None => 0,
            Rotation::Quarter => 90,
            Rotation::Half => 180,
            Rotation::ThreeQuarters => 270,
        }
    }
}

pub fn dispatch(command: Command) -> Result<(), AppError> {
    match command {
        Command::CheckConfig { path } => super::check_config(path),
        Command::Completions { shell } => {
            let mut cmd = <Cli as clap::CommandFactory>::command();
            let mut script = Vec::new();
            clap_complete::generate(shell, &mut cmd, "handover", &mut script);
            print!("{}", String::from_utf8_lossy(&script));
            Ok(())
        }
        Command::Man { out: None } => {
            let mut page = Vec::new();
            // Writing into memory cannot fail.
            let _ = clap_mangen::Man::new(<Cli as clap::CommandFactory>::command()).render(&mut page);
            print!("{}", String::from_utf8_lossy(&page));
            Ok(())
        }
        Command::Man { out: Some(dir) } => {
            let cmd = <Cli as clap::CommandFactory>::command();
            clap_mangen::generate_to(cmd, &dir)
                .map_err(|source| AppError::Write { path: dir.clone(), source })?;
            println!("handover: man pages written to {}", dir.display());
            Ok(())
        }
        Command::Run { config, duration, log, inject, output } => {
            super::run(config, duration, log, &inject, output.into())
        }
        Command::Eval { dump, modes, out, config } => super::eval(config, dump, &modes, out),
        Command::Replay { dump, config, realtime, log, output } => {
            super::replay(config, dump, realtime, log, output.into())
        }
        Command::Calibrate { dump, live, seconds, config } => super::calibrate(config, dump, live, seconds),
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
            let protocol = prompt.map(|ActionList(actions)| crate::dump::prompts::Protocol {
                actions,
                repeats,
                shuffle_seed: shuffle,
                subject,
                approach: approach_s,
                action: action_s,
                auto_gap: auto,
            });
            super::record(config, out, duration, protocol)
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
            only,
            torque_sensor,
            hands,
            depth_sensor,
            scene,
            frames_from,
        }) => {
            let world = if shifted { SimWorld::Shifted } else { world };
            let camera = super::SessionCamera { frames, hands, depth_sensor, scene, frames_from };
            super::sim_session(
                config,
                subjects,
                repeats,
                seed,
                out,
                trials,
                (world, only, torque_sensor),
                camera,
            )
        }
        Command::Sim(SimCommand::Images {
            subjects,
            repeats,
            every,
            seed,
            sample,
            force,
            hands,
            depth_sensor,
            scene,
            without_object,
            looks,
            out,
            config,
        }) => super::sim_images(
            config,
            subjects,
            super::ImageArgs {
                repeats,
                every,
                seed,
                sample,
                force,
                hands,
                depth_sensor,
                scene,
                without_object,
                looks,
            },
            out,
        ),
        Command::Sim(SimCommand::Judge {
            hands,
            subjects,
            repeats,
            seed,
            every,
            without_object,
            json,
            sheet,
            config,
        }) => {
            let frames = if sheet.is_some() { 6 } else { 0 };
            let options = crate::hand_judge::JudgeOptions {
                hands,
                subjects,
                repeats,
                seed,
                every,
                without_object,
                sheet: frames,
            };
            super::sim_judge(config, options, json, sheet)
        }
        Command::Sim(SimCommand::Score { sets, json, config }) => super::sim_score(config, &sets, json),
        Command::Sim(SimCommand::Kortex { tcp, udp, duration, faults, config }) => {
            super::sim_kortex(config, (tcp, udp), duration, &faults)
        }
        Command::Sim(SimCommand::Windows { subjects, repeats, seed, out, config, world, only, raw }) => {
            super::sim_windows(config, subjects, repeats, seed, out, (world, only, raw))
        }
        Command::Hil { normal_s, fault_s, jobs } => super::hil(normal_s, fault_s, usize::from(jobs)),
        Command::Label { images, force, whole, rotation, config } => {
            super::label(config, images, force, whole, rotation.map(Rotation::degrees))
        }
        Command::Bench(BenchCommand::Latency { cycles, speedup, realtime_cycles, json, config }) => {
            let opts = crate::latency::LatencyOptions { cycles, speedup, realtime_cycles };
            super::bench_latency(config, &opts, json)
        }
    }
}
