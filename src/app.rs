//! Assembles a runtime from a configuration: the glue between config and
//! the stages, kept out of main.rs so tests and benches build the same thing.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use crate::config::{HandTransport, KortexCamera, LoadedConfig, SourceKind};
use crate::hand::{
    CanIds, CanTransport, DryRunHand, Hand, HandError, HandOptions, SdhHand, SerialTransport, SocketCanBus,
};
use crate::runtime::decisions::Decision;
use crate::runtime::Assembly;
use crate::sources::inject::{CameraInjector, InjectTorque, Injection, InjectionError};
use crate::sources::kortex::{KortexOptions, KortexTorque};
use crate::sources::pacer::Pacer;
use crate::sources::scripted::{ScriptedTorque, ScriptedVision};
use crate::sources::stamps::EpochMap;
use crate::time::{Clock, SystemClock, Timestamp};
use crate::torque::{ModelError, TorqueClassifier};

/// Why a run could not start or finish; each maps to an exit code.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("hand ({transport}): {source}")]
    Hand {
        transport: &'static str,
        #[source]
        source: HandError,
    },
    #[error(transparent)]
    Runtime(#[from] crate::runtime::RuntimeError),
    #[error(transparent)]
    Dump(#[from] crate::dump::file::DumpError),
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    #[error(transparent)]
    Eval(#[from] crate::eval::EvalError),
    #[error(transparent)]
    Vision(#[from] crate::vision::VisionError),
    #[error(transparent)]
    Latency(#[from] crate::latency::LatencyError),
    #[error(transparent)]
    Hil(#[from] crate::hil::HilError),
    #[error("{0} fault-matrix row(s) failed")]
    HilFailed(usize),
    #[error(transparent)]
    Injection(#[from] crate::sources::inject::InjectionError),
    #[error(transparent)]
    Ros2(#[from] crate::sources::ros2::Ros2Error),
    #[error("arm (Kortex): {0}")]
    Arm(#[from] crate::sources::kortex::client::KortexError),
    #[error(transparent)]
    Label(#[from] crate::vision::label::LabelError),
    #[error(transparent)]
    Calibration(#[from] crate::torque::calibration::CalibrationError),
    #[error(transparent)]
    Score(#[from] crate::image_score::ScoreError),
    /// Options that contradict each other or the configuration.
    #[error("{0}")]
    Usage(String),
    /// An output file (a man page) could not be written.
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Documented exit codes of the `handover` binary.
pub mod exit {
    /// The run or check finished.
    pub const OK: i32 = 0;
    /// A runtime failure (a thread panicked or could not start).
    pub const RUNTIME: i32 = 1;
    /// Bad command line (clap's own code).
    pub const USAGE: i32 = 2;
    /// The configuration file is missing or invalid.
    pub const CONFIG: i32 = 3;
    /// The model or its card is missing, malformed or does not match.
    pub const MODEL: i32 = 4;
    /// The hand could not be opened or did not answer, or the arm's Kortex
    /// session could not be opened (refused, unreachable).
    pub const HAND: i32 = 5;
    /// A dump or decision log could not be read or written.
    pub const DUMP: i32 = 6;
}

impl From<crate::dump::session::SessionDumpError> for AppError {
    fn from(e: crate::dump::session::SessionDumpError) -> Self {
        match e {
            crate::dump::session::SessionDumpError::Sim(e) => AppError::Sim(e),
            crate::dump::session::SessionDumpError::Dump(e) => AppError::Dump(e),
        }
    }
}

impl AppError {
    pub fn exit_code(&self) -> i32 {
        match self {
            AppError::Config(_) => exit::CONFIG,
            AppError::Model(_) => exit::MODEL,
            AppError::Hand { .. } => exit::HAND,
            AppError::Runtime(_) => exit::RUNTIME,
            AppError::Dump(_) | AppError::Sim(crate::sim::SimError::Images(_)) => exit::DUMP,
            AppError::Sim(crate::sim::SimError::Arm(_)) => exit::RUNTIME,
            AppError::Eval(_) => exit::DUMP,
            AppError::Vision(_) => exit::MODEL,
            AppError::Latency(crate::latency::LatencyError::Model(_)) => exit::MODEL,
            AppError::Latency(crate::latency::LatencyError::Options(_)) => exit::USAGE,
            AppError::Latency(
                crate::latency::LatencyError::Hand(_) | crate::latency::LatencyError::Pty(_),
            ) => exit::HAND,
            AppError::Latency(_) | AppError::Hil(_) | AppError::HilFailed(_) => exit::RUNTIME,
            AppError::Injection(_) | AppError::Usage(_) => exit::USAGE,
            AppError::Label(crate::vision::label::LabelError::Model(_)) => exit::MODEL,
            AppError::Label(_) => exit::DUMP,
            AppError::Ros2(_) => exit::RUNTIME,
            AppError::Arm(_) => exit::HAND,
            AppError::Calibration(_) => exit::DUMP,
            AppError::Score(crate::image_score::ScoreError::Vision(_)) => exit::MODEL,
            AppError::Score(_) => exit::DUMP,
            AppError::Write { .. } => exit::DUMP,
        }
    }
}

/// Writes `dir/summary.json` and `dir/report.html`; returns their paths.
pub fn write_eval(
    dir: &Path,
    evaluation: &crate::eval::Evaluation,
    summary: &crate::eval::Summary,
) -> Result<Vec<PathBuf>, AppError> {
    let io = |file: &Path| {
        let file = file.to_path_buf();
        move |source| AppError::Dump(crate::dump::file::DumpError::Io { file, source })
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let json = dir.join("summary.json");
    let mut text = serde_json::to_string_pretty(summary).unwrap_or_default();
    text.push('\n');
    std::fs::write(&json, text).map_err(io(&json))?;
    let html = dir.join("report.html");
    std::fs::write(&html, crate::eval::report::html(evaluation, summary)).map_err(io(&html))?;
    Ok(vec![json, html])
}

/// Opens and connects the configured hand.
pub fn connect_hand(loaded: &LoadedConfig) -> Result<Box<dyn Hand>, AppError> {
    let cfg = &loaded.config.hand;
    let options = HandOptions::from_config(cfg);
    let (name, result): (&'static str, Result<Box<dyn Hand>, HandError>) = match cfg.transport {
        HandTransport::DryRun => ("dry-run", DryRunHand::new(options).map(|h| Box::new(h) as Box<dyn Hand>)),
        HandTransport::Serial => {
            let device = loaded.resolve(&cfg.serial.device);
            let r = SerialTransport::open(&device.to_string_lossy(), cfg.serial.baud)
                .map_err(|e| HandError::from_transport(e, "open serial", Duration::ZERO))
                .and_then(|t| SdhHand::new(t, options))
                .map(|h| Box::new(h) as Box<dyn Hand>);
            ("serial", r)
        }
        HandTransport::Can => {
            let ids = CanIds { tx: cfg.can.tx_id, rx: cfg.can.rx_id };
            let r = SocketCanBus::open(&cfg.can.interface)
                .map_err(HandError::from)
                .and_then(|bus| {
                    CanTransport::new(bus, ids)
                        .map_err(|e| HandError::from_transport(e, "open CAN", Duration::ZERO))
                })
                .and_then(|t| SdhHand::new(t, options))
                .map(|h| Box::new(h) as Box<dyn Hand>);
            ("can", r)
        }
    };
    let mut hand = result.map_err(|source| AppError::Hand { transport: name, source })?;
    hand.connect().map_err(|source| AppError::Hand { transport: name, source })?;
    Ok(hand)
}

/// The SSD vision pipeline when `vision.verdicts = "detector"`; `None`
/// when verdicts are the ground truth (or a dump's recorded ones).
pub fn load_vision(loaded: &LoadedConfig) -> Result<Option<crate::vision::VisionPipeline>, AppError> {
    match loaded.config.vision.verdicts {
        crate::config::VisionVerdicts::GroundTruth => Ok(None),
        crate::config::VisionVerdicts::Detector => {
            Ok(Some(crate::vision::VisionPipeline::load(&loaded.config, &loaded.base_dir)?))
        }
    }
}

/// The hand of a replay: always the dry-run `log` hand. A recorded
/// session must never move a real hand.
pub fn replay_hand(loaded: &LoadedConfig) -> Result<Box<dyn Hand>, AppError> {
    let mut hand = DryRunHand::new(HandOptions::from_config(&loaded.config.hand))
        .map_err(|source| AppError::Hand { transport: "dry-run", source })?;
    hand.connect().map_err(|source| AppError::Hand { transport: "dry-run", source })?;
    Ok(Box::new(hand))
}

/// Up to `seconds` of joint states: from `dump` (by log time), or live from
/// the configured torque source.
pub fn calibration_samples(
    loaded: &LoadedConfig,
    dump: Option<&std::path::Path>,
    seconds: f64,
) -> Result<Vec<crate::domain::TorqueSample>, AppError> {
    use crate::domain::TorqueSample;
    use crate::msgs::ros2::{JointState, RosMessage};
    let c = &loaded.config;
    let max = (seconds * c.torque.rate_hz).ceil() as usize;
    let mut out = Vec::new();
    match dump {
        Some(path) => {
            let reader = crate::dump::file::DumpReader::open(path)?;
            for m in reader.messages()? {
                let m = match m {
                    Ok(m) => m,
                    Err(crate::dump::file::DumpError::Truncated { .. }) => break,
                    Err(e) => return Err(e.into()),
                };
                if m.topic() != c.topics.joint_states {
                    continue;
                }
                let bad = |why: String| crate::dump::file::DumpError::Message {
                    file: path.to_path_buf(),
                    topic: m.topic().to_string(),
                    index: m.index,
                    message: why,
                };
                let js = JointState::decode(&m.data).map_err(|e| bad(e.to_string()))?;
                let r = js.joints_by_name(&c.torque.joint_names).map_err(bad)?;
                let time = crate::time::Timestamp::from_nanos(m.log_time_ns);
                out.push(TorqueSample {
                    time,
                    torques_nm: r.torques_nm,
                    positions_rad: r.positions_rad,
                    tool_wrench: None,
                });
                // Ten seconds of a 1 kHz stream is plenty as well.
                if out.len() >= max.max(1) * 25 {
                    break;
                }
            }
            // Reduce a faster stream to the configured rate's worth of time.
            if let Some(first) = out.first().map(|s| s.time) {
                let end = first.saturating_add(std::time::Duration::from_secs_f64(seconds));
                out.retain(|s| s.time <= end);
            }
        }
        None => {
            let (_, mut torque, _) = live_sources(loaded, false)?;
            let stop = std::sync::atomic::AtomicBool::new(false);
            let start = std::time::Instant::now();
            while out.len() < max && start.elapsed().as_secs_f64() < seconds * 2.0 + 1.0 {
                match torque.next(&stop) {
                    Some(crate::sources::TorqueItem::Sample(s)) => out.push(s),
                    Some(_) => {}
                    None => break,
                }
            }
        }
    }
    Ok(out)
}

/// A clock and the torque and camera sources paced on it.
pub type LiveSources =
    (Arc<SystemClock>, Box<dyn crate::sources::TorqueSource>, Box<dyn crate::sources::VisionSource>);

/// The configured sources on the system clock, starting shortly from now.
/// `polled_rate`: a Kortex arm's every feedback, not reduced to the model's
/// rate (`record`: a replay reduces them by stamp as the live source does).
pub fn live_sources(loaded: &LoadedConfig, polled_rate: bool) -> Result<LiveSources, AppError> {
    let pipeline = load_vision(loaded)?;
    let clock = Arc::new(SystemClock::new());
    let arm = open_arm(loaded, &clock, polled_rate)?;
    live_sources_with(loaded, clock, arm, pipeline, &[])
}

/// `[sources.kortex]` with its password read; an error names the setting
/// and the configuration file.
pub fn kortex_options(loaded: &LoadedConfig) -> Result<KortexOptions, AppError> {
    KortexOptions::from_config(&loaded.config, &loaded.base_dir).map_err(|e| {
        AppError::Config(crate::config::ConfigError::Invalid {
            file: loaded.source_name.clone(),
            key: "sources.kortex".into(),
            line: 0,
            column: 0,
            message: e.to_string(),
        })
    })
}

/// With `sources.kind = "kortex"`, the arm's session, opened now: a refused
/// login is an error (exit 5) before the hand is touched.
fn open_arm(
    loaded: &LoadedConfig,
    clock: &Arc<SystemClock>,
    polled_rate: bool,
) -> Result<Option<KortexTorque>, AppError> {
    if loaded.config.sources.kind != SourceKind::Kortex {
        return Ok(None);
    }
    let mut options = kortex_options(loaded)?;
    if polled_rate {
        // A 1 ns "model period": every feedback is kept.
        options.model_period_ns = 1;
    }
    Ok(Some(KortexTorque::connect(options, clock.clone() as Arc<dyn Clock>)?))
}

/// Refuses injected faults the configured sources cannot apply: camera
/// faults need the simulator's camera, pixel faults its rendered frames.
pub fn check_injections(config: &crate::config::Config, faults: &[Injection]) -> Result<(), InjectionError> {
    for i in faults {
        let refuse =
            |message: &str| Err(InjectionError { spec: i.to_string(), message: message.to_string() });
        if !i.fault.is_torque() && config.sources.kind != SourceKind::Sim {
            return refuse("camera faults need sources.kind = \"sim\"");
        }
        if i.fault.needs_pixels() && config.vision.verdicts != crate::config::VisionVerdicts::Detector {
            return refuse("this fault acts on pixels: it needs vision.verdicts = \"detector\"");
        }
    }
    Ok(())
}

/// [`live_sources`] with the vision pipeline already loaded (`None`: the
/// ground-truth verdicts), the arm's session (Kortex) open, and the
/// injected faults applied.
fn live_sources_with(
    loaded: &LoadedConfig,
    clock: Arc<SystemClock>,
    arm: Option<KortexTorque>,
    pipeline: Option<crate::vision::VisionPipeline>,
    faults: &[Injection],
) -> Result<LiveSources, AppError> {
    check_injections(&loaded.config, faults)?;
    let (clock, torque, vision) = plain_sources(loaded, clock, arm, pipeline, faults)?;
    if faults.is_empty() {
        return Ok((clock, torque, vision));
    }
    let list: Vec<String> = faults.iter().map(|i| i.to_string()).collect();
    tracing::warn!("fault injection armed: {}", list.join(", "));
    Ok((clock, Box::new(InjectTorque::new(torque, faults)), vision))
}

/// The simulator's camera on `session` from `origin`: ground-truth verdicts,
/// or rendered frames through `pipeline`; camera faults injected.
fn sim_camera(
    config: &crate::config::Config,
    session: Arc<crate::sim::session::Session>,
    pacer: Pacer,
    origin: Timestamp,
    pipeline: Option<crate::vision::VisionPipeline>,
    faults: &[Injection],
) -> crate::sources::sim::SimVision {
    use crate::sources::sim::SimVision;
    let vision = match pipeline {
        None => SimVision::new(session, pacer, origin),
        Some(pipeline) => {
            use crate::sim::render::{scene::ObjectChoice, scene::Renderer, Camera};
            let camera = Camera::from_config(&config.camera);
            let seed = config.sources.sim.seed;
            let renderer = Renderer::new(camera, seed, ObjectChoice::PerTrial, config.object.mass_kg);
            SimVision::with_detector(session, pacer, origin, renderer, pipeline)
        }
    };
    match faults.iter().any(|i| !i.fault.is_torque()) {
        true => vision.with_faults(CameraInjector::new(faults)),
        false => vision,
    }
}

/// The ROS 2 camera needs the detector (validate() refuses otherwise); kept
/// as an error, not a panic.
fn ros2_pipeline(
    loaded: &LoadedConfig,
    pipeline: Option<crate::vision::VisionPipeline>,
) -> Result<crate::vision::VisionPipeline, AppError> {
    Ok(pipeline.ok_or_else(|| crate::config::ConfigError::Invalid {
        file: loaded.source_name.clone(),
        key: "vision.verdicts".into(),
        line: 0,
        column: 0,
        message: "a ROS 2 camera needs \"detector\"".into(),
    })?)
}

/// ROS time is the Unix epoch; the controller's clock starts at zero.
fn ros_epoch(clock: &SystemClock) -> EpochMap {
    let epoch_now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128);
    EpochMap::new(epoch_now - clock.now().as_nanos() as i128)
}

fn plain_sources(
    loaded: &LoadedConfig,
    clock: Arc<SystemClock>,
    arm: Option<KortexTorque>,
    pipeline: Option<crate::vision::VisionPipeline>,
    faults: &[Injection],
) -> Result<LiveSources, AppError> {
    let config = &loaded.config;
    // Stream time zero a little after start-up, so the first sample is not late.
    let origin = clock.now().saturating_add(Duration::from_millis(50));
    let tp = Pacer::realtime(clock.clone(), origin, config.torque.period_ns());
    let vp = Pacer::realtime(clock.clone(), origin, config.vision.period_ns());
    match config.sources.kind {
        SourceKind::Scripted => {
            let s = &config.sources.scripted;
            Ok((
                clock,
                Box::new(ScriptedTorque::new(s, tp, origin)),
                Box::new(ScriptedVision::new(s, vp, origin)),
            ))
        }
        SourceKind::Sim => {
            use crate::sources::sim::{session, SimTorque};
            let session = session(config).map_err(crate::sim::SimError::from)?;
            let vision = sim_camera(config, session.clone(), vp, origin, pipeline, faults);
            Ok((clock, Box::new(SimTorque::new(session, tp, origin)), Box::new(vision)))
        }
        SourceKind::Ros2 => {
            let pipeline = ros2_pipeline(loaded, pipeline)?;
            let epoch = ros_epoch(&clock);
            let (torque, vision) =
                crate::sources::ros2::sources(config, clock.clone() as Arc<dyn Clock>, epoch, pipeline)?;
            Ok((clock, Box::new(torque), Box::new(vision)))
        }
        SourceKind::Kortex => {
            // Both callers open the arm first (before the hand).
            let arm =
                arm.ok_or_else(|| AppError::Usage("sources.kind = \"kortex\": no arm session".into()))?;
            match config.sources.kortex.camera {
                KortexCamera::Sim => {
                    use crate::sources::sim::{session, WithTrialMarks};
                    // The simulator's clock starts when the arm's session
                    // opened, as the emulator's did.
                    let origin = arm.opened_at().unwrap_or_else(|| clock.now());
                    let vp = Pacer::realtime(clock.clone(), origin, config.vision.period_ns());
                    let session = session(config).map_err(crate::sim::SimError::from)?;
                    let vision = sim_camera(config, session.clone(), vp, origin, pipeline, faults);
                    Ok((clock, Box::new(WithTrialMarks::new(arm, session, origin)), Box::new(vision)))
                }
                KortexCamera::Ros2 => {
                    let pipeline = ros2_pipeline(loaded, pipeline)?;
                    let epoch = ros_epoch(&clock);
                    // The camera's topics; the joints come from the arm.
                    let (_joints, vision) = crate::sources::ros2::sources(
                        config,
                        clock.clone() as Arc<dyn Clock>,
                        epoch,
                        pipeline,
                    )?;
                    Ok((clock, Box::new(arm), Box::new(vision)))
                }
            }
        }
    }
}

/// Builds the runtime's parts for a live (system clock) run: the models
/// first, then the hand (`connect`), then the sources, so that a model that
/// is refused never touches the hand and the sources' clock starts last.
pub fn live_parts(
    loaded: &LoadedConfig,
    faults: &[Injection],
    connect: impl FnOnce() -> Result<Box<dyn Hand>, AppError>,
    on_decision: Box<dyn FnMut(&Decision) + Send>,
) -> Result<Assembly, AppError> {
    check_injections(&loaded.config, faults)?;
    let classifier = TorqueClassifier::load_configured(loaded)?;
    let pipeline = load_vision(loaded)?;
    // The arm before the hand: a refused login leaves the hand untouched.
    let clock = Arc::new(SystemClock::new());
    let arm = open_arm(loaded, &clock, false)?;
    let hand = connect()?;
    let (clock, torque, vision) = live_sources_with(loaded, clock, arm, pipeline, faults)?;
    let notify = crate::runtime::service::Notifier::from_env();
    Ok(Assembly { clock: clock as Arc<dyn Clock>, torque, vision, classifier, hand, on_decision, notify })
}
