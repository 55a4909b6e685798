//! The configuration file: one TOML document, every key documented in the
//! embedded default (`config.toml` at the repository root).
//!
//! Loading is strict: unknown keys are rejected, every value is range-checked
//! and an error names the file, the key and its line:column, so a typo in a
//! safety threshold can never be silently ignored.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::domain::{ActionClass, JOINTS};

/// The embedded default configuration (the repository's `config.toml`).
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../config.toml");
/// How the embedded default is named in messages.
pub const DEFAULT_CONFIG_NAME: &str = "<embedded config.toml>";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub runtime: RuntimeConfig,
    pub sources: SourcesConfig,
    pub topics: TopicsConfig,
    pub torque: TorqueConfig,
    pub vision: VisionConfig,
    pub fusion: FusionConfig,
    pub hand: HandConfig,
    pub object: ObjectConfig,
    pub camera: CameraConfig,
    /// Optional: without it every thread runs with normal scheduling.
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

/// One thread's scheduling: a SCHED_FIFO priority (1..=99; 0 = the normal
/// scheduler) and the CPUs it may run on (empty = any).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThreadScheduling {
    #[serde(default)]
    pub priority: u8,
    #[serde(default)]
    pub cpus: Vec<usize>,
}

/// Real-time settings of the runtime's threads, applied by each thread to
/// itself when it starts (see `runtime::realtime`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// mlockall(MCL_CURRENT | MCL_FUTURE) at start-up: no page faults later.
    #[serde(default)]
    pub lock_memory: bool,
    /// Stack each thread touches at start so its pages are mapped (KiB).
    #[serde(default)]
    pub prefault_stack_kib: u32,
    /// A PM QoS request on the CPUs' wake-up latency (us) held for the run
    /// (`/dev/cpu_dma_latency`); absent: none.
    #[serde(default)]
    pub cpu_wakeup_latency_us: Option<u32>,
    #[serde(default)]
    pub torque_intake: ThreadScheduling,
    #[serde(default)]
    pub classifier: ThreadScheduling,
    #[serde(default)]
    pub camera: ThreadScheduling,
    #[serde(default)]
    pub fsm: ThreadScheduling,
    #[serde(default)]
    pub hand_writer: ThreadScheduling,
    #[serde(default)]
    pub decisions: ThreadScheduling,
}

impl RealtimeConfig {
    /// (key, settings) per runtime thread, in `Worker` order.
    pub fn threads(&self) -> [(&'static str, &ThreadScheduling); 6] {
        [
            ("torque_intake", &self.torque_intake),
            ("classifier", &self.classifier),
            ("camera", &self.camera),
            ("fsm", &self.fsm),
            ("hand_writer", &self.hand_writer),
            ("decisions", &self.decisions),
        ]
    }
}

pub use crate::domain::FusionMode;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuntimeConfig {
    pub mode: FusionMode,
    pub tick_ms: u64,
    pub heartbeat_timeout_ms: u64,
    pub print_verdicts: bool,
    pub decision_log: PathBuf,
    /// Classify each torque window on the intake thread (one hand-off fewer
    /// on the release path) rather than on a classifier thread of its own.
    pub classify_on_intake: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SourceKind {
    Scripted,
    Sim,
    /// The arm's and camera's ROS 2 topics over DDS (`[sources.ros2]`).
    Ros2,
    /// The arm over the Kortex API without ROS (`[sources.kortex]`), the
    /// camera as `sources.kortex.camera` says.
    Kortex,
}

/// Where the camera comes from beside a Kortex arm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KortexCamera {
    /// The camera's ROS 2 topics over DDS (`[topics]`, `[sources.ros2]`).
    #[default]
    Ros2,
    /// The simulator's camera and trials (`[sources.sim]`), its clock
    /// started when the arm's session opens: for a bench against the
    /// Kortex base emulator (`handover sim kortex`), which serves the same
    /// session's joints from then.
    Sim,
}

/// Which peers DDS discovery reaches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Discovery {
    /// Loopback only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST): the drivers
    /// run on this box; nothing is sent or advertised off it.
    Localhost,
    /// Every interface, multicast discovery (ROS 2's default SUBNET range).
    Network,
}

/// The ROS 2 distribution the drivers run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RosDistro {
    Humble,
    Jazzy,
}

/// The `ros2` source: DDS participant settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2SourceConfig {
    /// ROS_DOMAIN_ID of the drivers (0..=232).
    pub domain_id: u16,
    pub discovery: Discovery,
    pub distro: RosDistro,
    /// Colour and depth frames pair when their stamps differ by at most
    /// this (ms).
    pub pair_tolerance_ms: u64,
}

/// The arm's Kortex API, read directly (`sources::kortex`): where, as whom,
/// how fast. The password is never in the configuration: it is read from
/// `password_file` (its first line) or, when that is empty, from the
/// environment variable `password_env`, and never logged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KortexConfig {
    /// The arm's address (Kinova's default 192.168.1.10).
    pub address: String,
    pub tcp_port: u16,
    pub udp_port: u16,
    pub username: String,
    pub password_file: PathBuf,
    pub password_env: String,
    /// Feedback polls per second (40..=1000).
    pub rate_hz: f64,
    /// How long a poll waits for its feedback (ms, 1..=100).
    pub reply_timeout_ms: u64,
    /// TCP connect and session reply timeout (ms, 10..=10000).
    pub connect_timeout_ms: u64,
    /// The session's inactivity timeout given to the arm (ms, 100..=60000).
    pub session_timeout_ms: u64,
    /// `BaseFeedback.active_state` values that mean the arm is in fault
    /// (4, ARMSTATE_IN_FAULT in Kortex's public Base.proto: not confirmed on
    /// an arm here).
    pub fault_states: Vec<u32>,
    /// The camera beside the arm.
    pub camera: KortexCamera,
}

impl Default for KortexConfig {
    fn default() -> Self {
        KortexConfig {
            address: "192.168.1.10".into(),
            tcp_port: 10000,
            udp_port: 10001,
            username: "admin".into(),
            password_file: PathBuf::new(),
            password_env: "HANDOVER_KORTEX_PASSWORD".into(),
            rate_hz: 1000.0,
            reply_timeout_ms: 5,
            connect_timeout_ms: 1000,
            session_timeout_ms: 2000,
            fault_states: vec![4],
            camera: KortexCamera::Ros2,
        }
    }
}

/// Where vision verdicts come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VisionVerdicts {
    /// The SSD on camera frames (rendered by the simulator, or a dump's).
    Detector,
    /// The simulator's ground-truth grasp (a dump's recorded verdicts):
    /// no pixels, no detector; for testing the rest of the pipeline.
    GroundTruth,
}

/// The paper's two disjoint subject groups: one type for the configuration,
/// the command line (`--subjects`) and the simulator (`sim::receiver`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SubjectGroup {
    /// 30 subjects whose trials make the evaluation tables.
    Evaluation,
    /// 10 subjects whose trials train the models.
    Collection,
}

impl SubjectGroup {
    pub fn name(self) -> &'static str {
        match self {
            SubjectGroup::Evaluation => "evaluation",
            SubjectGroup::Collection => "collection",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSourceConfig {
    pub subjects: SubjectGroup,
    pub repeats: u32,
    pub seed: u64,
    /// Where the arm presents, which object, which sensor (`sim::world`).
    pub world: SimWorld,
}

/// The simulator's world (`sim::world::World`), as the configuration and
/// the command line (`--world`) name it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SimWorld {
    /// The paper's home pose, object.mass_kg.
    Fixed,
    /// The training ranges.
    Training,
    /// Every factor outside the training ranges.
    Shifted,
}

impl SimWorld {
    pub fn name(self) -> &'static str {
        match self {
            SimWorld::Fixed => "fixed",
            SimWorld::Training => "training",
            SimWorld::Shifted => "shifted",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourcesConfig {
    pub kind: SourceKind,
    pub scripted: ScriptedConfig,
    pub sim: SimSourceConfig,
    pub ros2: Ros2SourceConfig,
    /// Absent in older configurations: the defaults.
    #[serde(default)]
    pub kortex: KortexConfig,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptedConfig {
    pub seed: u64,
    pub actions: Vec<ActionClass>,
    pub approach_s: f64,
    pub action_s: f64,
    pub rest_s: f64,
    pub noise_nm: f64,
}

/// ROS 2 topic names of the sensor streams.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicsConfig {
    pub joint_states: String,
    pub color: String,
    pub depth: String,
    pub camera_info: String,
    pub trial: String,
    pub vision_verdicts: String,
}

impl TopicsConfig {
    /// (key, topic) pairs, for checks and listings.
    pub fn all(&self) -> [(&'static str, &str); 6] {
        [
            ("joint_states", &self.joint_states),
            ("color", &self.color),
            ("depth", &self.depth),
            ("camera_info", &self.camera_info),
            ("trial", &self.trial),
            ("vision_verdicts", &self.vision_verdicts),
        ]
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorqueConfig {
    pub joint_names: [String; JOINTS],
    pub rate_hz: f64,
    pub window_s: f64,
    pub stride: u32,
    pub max_gap_periods: f64,
    pub range_nm: [f64; JOINTS],
    /// This many consecutive samples with all seven torques identical are
    /// a frozen sensor stream (0 = no check).
    pub frozen_samples: u32,
    pub model: PathBuf,
    /// Measured torque = sign x the torque the actuator applies to hold.
    pub sign: f64,
    /// Per-joint sensor offsets subtracted first (N·m).
    pub offsets_nm: [f64; JOINTS],
    /// The receiver's grasp on the object, along the flange axis (m).
    pub grasp_point_m: f64,
    /// The presenting pose (deg) for joint states without `position`;
    /// empty: none (such states are refused).
    pub fixed_pose_deg: Vec<f64>,
    pub calibration: CalibrationConfig,
}

/// The still arm's check against the Gen3 model (`torque::features`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    pub baseline_s: f64,
    pub still_deg: f64,
    pub max_residual_nm: f64,
    pub max_payload_kg: f64,
    pub min_gravity_nm: f64,
}

impl TorqueConfig {
    // `features()` (the feature stage's settings) is defined beside them,
    // in torque/features.rs: the configuration does not depend on the models.

    /// Samples in one classifier window (window_s x rate_hz, rounded).
    pub fn window_len(&self) -> usize {
        (self.window_s * self.rate_hz).round() as usize
    }

    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    pub rate_hz: f64,
    /// Where the camera's verdicts come from.
    pub verdicts: VisionVerdicts,
    /// The SSD fingertip detector (`.onnx`, its card beside it as `.json`).
    pub detector_model: PathBuf,
    pub score_threshold: f32,
    pub nms_iou: f32,
    pub max_detections: u32,
    /// This many consecutive identical frames are a frozen camera (0 = no check).
    pub frozen_frames: u32,
    /// Which model finds the fingertips.
    pub detector: FingertipBackend,
    pub landmarks: LandmarksConfig,
}

impl VisionConfig {
    /// The camera's frame period at `rate_hz`, rounded to the nanosecond.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

/// What finds the fingertips in a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FingertipBackend {
    /// The project's SSD (trained on rendered hands): fingertips and object.
    Ssd,
    /// MediaPipe's hand-landmark model on a crop around the held object
    /// (`[vision.landmarks]`): real hands before any data is collected.
    Landmarks,
}

/// Where the `landmarks` backend finds the held object around which it
/// crops.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObjectFrom {
    /// The SSD's object box (`vision.detector_model`), frame by frame; a
    /// frame without one is "no object" (no grasp).
    #[default]
    Ssd,
    /// `object_box`, fixed: the fallback where the SSD does not know the
    /// lab's object yet. The object then always counts as seen.
    ObjectBox,
}

/// The `landmarks` backend.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandmarksConfig {
    /// hand_landmark_lite converted to ONNX (training/landmarks/setup.sh).
    pub model: PathBuf,
    /// Where the crop's object comes from. Configs older than the choice
    /// read as `ssd`.
    #[serde(default)]
    pub object_from: ObjectFrom,
    /// Where the held object sits in the colour image (pixels: x_min,
    /// y_min, x_max, y_max): fixed, as the object is in the gripper. Used
    /// with `object_from = "object-box"`, and by the labeller.
    pub object_box: [f32; 4],
    /// Side of the square crop the model sees, in object-box sizes (the
    /// box's larger side).
    pub crop_scale: f32,
    /// The crop is turned counter-clockwise by this (0, 90, 180, 270) so
    /// the receiver's fingers point up, as the model expects.
    pub rotation_deg: u32,
    /// Hand presence below this (0..1) is no hand.
    pub presence_threshold: f32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionConfig {
    pub release_threshold: f32,
    pub confirm_windows: u32,
    /// The log-odds (nats) a run of receiving verdicts must add up to.
    pub release_evidence: f32,
    pub confirm_frames: u32,
    pub sync_tolerance_ms: u64,
    pub torque_stale_ms: u64,
    pub vision_stale_ms: u64,
    pub startup_timeout_ms: u64,
    pub fault_recovery_ms: u64,
    pub release_ack_timeout_ms: u64,
    /// The physical check of a receiving torque verdict (N).
    pub min_receiver_force_n: f32,
    pub push_veto_n: f32,
    /// A receiving force must also be this many standard deviations of the
    /// still arm's force noise.
    pub force_noise_factor: f32,
    /// A hold's force floor as a share of the object's weight.
    pub min_hold_share: f32,
    /// A receiving force's least share of the receiver's recent peak.
    pub sustain_share: f32,
    /// The nats a verdict adds when the receiver carries a hold's load
    /// though the CNN reads no action (0: off).
    pub carried_load_nats: f32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HandTransport {
    /// No hand: each command's SDH bytes are encoded and logged (the
    /// embedded default). "log" is its older name.
    #[serde(alias = "log")]
    DryRun,
    Serial,
    Can,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandConfig {
    pub transport: HandTransport,
    pub open_angles_deg: [f64; JOINTS],
    pub velocity_deg_s: f64,
    pub reply_timeout_ms: u64,
    pub move_timeout_ms: u64,
    pub serial: SerialConfig,
    pub can: CanConfig,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialConfig {
    pub device: PathBuf,
    pub baud: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanConfig {
    pub interface: String,
    pub tx_id: u16,
    pub rx_id: u16,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectConfig {
    pub depth_extent_m: f64,
    pub plane_tolerance_m: f64,
    pub mass_kg: f64,
}

/// The simulator's rendered camera (`handover sim images`, `sim session
/// --frames`): sizes, pinhole intrinsics at a calibration size, depth range.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    pub calibration_width: u32,
    pub calibration_height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub depth_scale: f64,
    pub min_depth_m: f64,
    pub max_depth_m: f64,
}

/// A configuration file that cannot be used. Its `Display` is the one line
/// an operator needs: `file:line:column: key: what is wrong`.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}:{line}:{column}: {key}: {message}")]
    Invalid { file: String, key: String, line: usize, column: usize, message: String },
}

impl ConfigError {
    /// The dotted key the error is about (empty for a read error).
    pub fn key(&self) -> &str {
        match self {
            ConfigError::Read { .. } => "",
            ConfigError::Invalid { key, .. } => key,
        }
    }
}

/// A loaded, validated configuration and where it came from. Relative paths
/// in it are resolved against `base_dir`.
#[derive(Clone, Debug)]
pub struct LoadedConfig {
    pub config: Config,
    pub source_name: String,
    pub base_dir: PathBuf,
}

impl LoadedConfig {
    /// A path from the file, resolved against the file's folder.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }
}

/// Loads `path`, or the embedded default when `None` (its relative paths
/// then resolve against the current directory).
pub fn load(path: Option<&Path>) -> Result<LoadedConfig, ConfigError> {
    match path {
        None => {
            let config = parse(DEFAULT_CONFIG_TOML, DEFAULT_CONFIG_NAME)?;
            Ok(LoadedConfig {
                config,
                source_name: DEFAULT_CONFIG_NAME.to_string(),
                base_dir: PathBuf::from("."),
            })
        }
        Some(p) => {
            let name = p.display().to_string();
            let text = std::fs::read_to_string(p)
                .map_err(|source| ConfigError::Read { file: name.clone(), source })?;
            let config = parse(&text, &name)?;
            let base_dir = match p.parent() {
                Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
                _ => PathBuf::from("."),
            };
            Ok(LoadedConfig { config, source_name: name, base_dir })
        }
    }
}

/// Parses and validates one TOML document; `file` names it in errors.
pub fn parse(text: &str, file: &str) -> Result<Config, ConfigError> {
    let de = toml::Deserializer::new(text);
    let config: Config = serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        let (line, column) =
            inner.span().map(|s| line_column(text, s.start)).unwrap_or_else(|| locate(text, &key));
        ConfigError::Invalid {
            file: file.to_string(),
            key: if key == "." { String::new() } else { key },
            line,
            column,
            message: inner.message().to_string(),
        }
    })?;
    if let Some((key, message)) = validate(&config).into_iter().next() {
        let (line, column) = locate(text, &key);
        return Err(ConfigError::Invalid { file: file.to_string(), key, line, column, message });
    }
    Ok(config)
}

/// The effective configuration as TOML (for `check-config`).
pub fn to_toml(config: &Config) -> String {
    toml::to_string_pretty(config).unwrap_or_else(|e| format!("# cannot render: {e}\n"))
}

/// Every range violation as (dotted key, message), in file order.
pub fn validate(c: &Config) -> Vec<(String, String)> {
    let mut v = Checks::default();
    v.range_u64("runtime.tick_ms", c.runtime.tick_ms, 1, 100);
    v.range_u64("runtime.heartbeat_timeout_ms", c.runtime.heartbeat_timeout_ms, 50, 10_000);
    v.check("runtime.decision_log", !c.runtime.decision_log.as_os_str().is_empty(), "must name a file");
    let s = &c.sources.scripted;
    v.check("sources.scripted.actions", !s.actions.is_empty(), "must name at least one action");
    v.range_f64("sources.scripted.approach_s", s.approach_s, 0.0, 60.0);
    v.range_f64("sources.scripted.action_s", s.action_s, 0.1, 60.0);
    v.range_f64("sources.scripted.rest_s", s.rest_s, 0.0, 60.0);
    v.range_f64("sources.scripted.noise_nm", s.noise_nm, 0.0, 5.0);
    v.range_u64("sources.sim.repeats", u64::from(c.sources.sim.repeats), 1, 100);
    let r = &c.sources.ros2;
    // ROS 2's own limit: ports for higher domains overflow 65535.
    v.range_u64("sources.ros2.domain_id", u64::from(r.domain_id), 0, 232);
    v.range_u64("sources.ros2.pair_tolerance_ms", r.pair_tolerance_ms, 0, 100);
    let k = &c.sources.kortex;
    v.range_f64("sources.kortex.rate_hz", k.rate_hz, 40.0, 1000.0);
    v.range_u64("sources.kortex.reply_timeout_ms", k.reply_timeout_ms, 1, 100);
    v.range_u64("sources.kortex.connect_timeout_ms", k.connect_timeout_ms, 10, 10_000);
    v.range_u64("sources.kortex.session_timeout_ms", k.session_timeout_ms, 100, 60_000);
    v.check("sources.kortex.address", !k.address.trim().is_empty(), "must name the arm");
    let ros2_camera = c.sources.kind == SourceKind::Ros2
        || (c.sources.kind == SourceKind::Kortex && k.camera == KortexCamera::Ros2);
    if ros2_camera {
        // Live frames have no ground truth: the detector must look at them.
        v.check(
            "vision.verdicts",
            c.vision.verdicts == VisionVerdicts::Detector,
            "a ROS 2 camera needs \"detector\": live camera frames have no ground truth",
        );
    }

    let topics = c.topics.all();
    for (i, (key, topic)) in topics.iter().enumerate() {
        let well_formed = topic.starts_with('/') && topic.len() > 1 && !topic.contains(char::is_whitespace);
        v.check(
            &format!("topics.{key}"),
            well_formed,
            &format!("{topic:?} must be an absolute ROS topic name"),
        );
        let dup = topics[..i].iter().find(|(_, other)| other == topic);
        if let Some((other, _)) = dup {
            v.check(&format!("topics.{key}"), false, &format!("{topic:?} is already used by topics.{other}"));
        }
    }

    let t = &c.torque;
    for (j, name) in t.joint_names.iter().enumerate() {
        v.check(&format!("torque.joint_names[{j}]"), !name.trim().is_empty(), "must not be empty");
        if t.joint_names[..j].contains(name) {
            v.check(&format!("torque.joint_names[{j}]"), false, &format!("{name:?} appears twice"));
        }
    }
    v.range_f64("torque.rate_hz", t.rate_hz, 1.0, 1000.0);
    v.range_f64("torque.window_s", t.window_s, 0.05, 10.0);
    if t.rate_hz.is_finite() && t.window_s.is_finite() {
        let n = t.window_len();
        v.check(
            "torque.window_s",
            (3..=10_000).contains(&n),
            &format!("window_s x rate_hz = {n} samples; needs 3..=10000"),
        );
    }
    v.range_u64("torque.stride", u64::from(t.stride), 1, 1000);
    v.range_f64("torque.max_gap_periods", t.max_gap_periods, 1.0, 10.0);
    for (j, &r) in t.range_nm.iter().enumerate() {
        v.range_f64(&format!("torque.range_nm[{j}]"), r, 0.1, 500.0);
    }
    v.check(
        "torque.frozen_samples",
        t.frozen_samples == 0 || (2..=1000).contains(&t.frozen_samples),
        &format!("{} must be 0 (no check) or 2..=1000", t.frozen_samples),
    );
    v.check("torque.model", !t.model.as_os_str().is_empty(), "must name an .onnx file");
    v.check("torque.sign", t.sign == 1.0 || t.sign == -1.0, &format!("{} must be 1 or -1", t.sign));
    for (j, &o) in t.offsets_nm.iter().enumerate() {
        v.range_f64(&format!("torque.offsets_nm[{j}]"), o, -10.0, 10.0);
    }
    v.range_f64("torque.grasp_point_m", t.grasp_point_m, 0.0, 0.5);
    v.check(
        "torque.fixed_pose_deg",
        t.fixed_pose_deg.is_empty() || t.fixed_pose_deg.len() == JOINTS,
        &format!("needs {JOINTS} angles or none (has {})", t.fixed_pose_deg.len()),
    );
    for (j, &d) in t.fixed_pose_deg.iter().enumerate() {
        v.range_f64(&format!("torque.fixed_pose_deg[{j}]"), d, -720.0, 720.0);
    }
    let cal = &t.calibration;
    v.range_f64("torque.calibration.baseline_s", cal.baseline_s, 0.05, 5.0);
    v.range_f64("torque.calibration.still_deg", cal.still_deg, 0.01, 10.0);
    v.range_f64("torque.calibration.max_residual_nm", cal.max_residual_nm, 0.05, 20.0);
    v.range_f64("torque.calibration.max_payload_kg", cal.max_payload_kg, 0.1, 10.0);
    v.range_f64("torque.calibration.min_gravity_nm", cal.min_gravity_nm, 0.0, 50.0);

    let vi = &c.vision;
    v.range_f64("vision.rate_hz", vi.rate_hz, 1.0, 240.0);
    v.check("vision.detector_model", !vi.detector_model.as_os_str().is_empty(), "must name an .onnx file");
    // 0 would keep every anchor's every class: thousands of boxes a frame.
    let score = f64::from(vi.score_threshold);
    v.check("vision.score_threshold", score > 0.0 && score <= 1.0, &format!("{score} must be in (0, 1]"));
    let nms = f64::from(vi.nms_iou);
    v.check("vision.nms_iou", nms > 0.0 && nms <= 1.0, &format!("{nms} must be in (0, 1]"));
    v.range_u64("vision.max_detections", u64::from(vi.max_detections), 1, 100);
    v.check(
        "vision.frozen_frames",
        vi.frozen_frames == 0 || (2..=300).contains(&vi.frozen_frames),
        &format!("{} must be 0 (no check) or 2..=300", vi.frozen_frames),
    );
    let l = &vi.landmarks;
    v.check("vision.landmarks.model", !l.model.as_os_str().is_empty(), "must name an .onnx file");
    let [x0, y0, x1, y1] = l.object_box;
    v.check(
        "vision.landmarks.object_box",
        l.object_box.iter().all(|c| c.is_finite() && *c >= 0.0) && x1 > x0 && y1 > y0,
        &format!("{:?} must be [x_min, y_min, x_max, y_max], pixels, min < max", l.object_box),
    );
    v.range_f64("vision.landmarks.crop_scale", f64::from(l.crop_scale), 1.0, 10.0);
    v.check(
        "vision.landmarks.rotation_deg",
        [0, 90, 180, 270].contains(&l.rotation_deg),
        &format!("{} must be 0, 90, 180 or 270", l.rotation_deg),
    );
    let p = f64::from(l.presence_threshold);
    v.check("vision.landmarks.presence_threshold", p > 0.0 && p < 1.0, &format!("{p} must be in (0, 1)"));

    let f = &c.fusion;
    // Above 0.5 strictly: at 0.5 a tie between pull and push could pass.
    let thr = f64::from(f.release_threshold);
    v.check("fusion.release_threshold", thr > 0.5 && thr <= 1.0, &format!("{thr} must be in (0.5, 1]"));
    v.range_u64("fusion.confirm_windows", u64::from(f.confirm_windows), 1, 40);
    v.range_f64("fusion.release_evidence", f64::from(f.release_evidence), 0.0, 100.0);
    v.range_u64("fusion.confirm_frames", u64::from(f.confirm_frames), 1, 60);
    v.range_u64("fusion.sync_tolerance_ms", f.sync_tolerance_ms, 1, 1000);
    v.range_u64("fusion.torque_stale_ms", f.torque_stale_ms, 10, 2000);
    v.range_u64("fusion.vision_stale_ms", f.vision_stale_ms, 10, 2000);
    v.range_u64("fusion.startup_timeout_ms", f.startup_timeout_ms, 100, 120_000);
    v.range_u64("fusion.fault_recovery_ms", f.fault_recovery_ms, 0, 60_000);
    // Shorter than the stale limits, inputs from before a fault could still
    // count as fresh when it clears.
    let stale = f.torque_stale_ms.max(f.vision_stale_ms);
    v.check(
        "fusion.fault_recovery_ms",
        f.fault_recovery_ms >= stale,
        &format!("must be at least torque_stale_ms and vision_stale_ms ({stale} ms)"),
    );
    v.range_u64("fusion.release_ack_timeout_ms", f.release_ack_timeout_ms, 10, 30_000);
    if t.rate_hz.is_finite() && t.rate_hz > 0.0 {
        // A verdict must be able to stay fresh between two classifier runs.
        let hop_ms = 1000.0 * f64::from(t.stride) / t.rate_hz;
        v.check(
            "fusion.torque_stale_ms",
            f.torque_stale_ms as f64 > hop_ms,
            &format!("must exceed the classifier's hop of {hop_ms:.1} ms (stride / rate_hz)"),
        );
    }
    v.range_f64("fusion.min_receiver_force_n", f64::from(c.fusion.min_receiver_force_n), 0.0, 20.0);
    v.range_f64("fusion.push_veto_n", f64::from(c.fusion.push_veto_n), 0.1, 20.0);
    v.range_f64("fusion.force_noise_factor", f64::from(c.fusion.force_noise_factor), 0.0, 10.0);
    v.range_f64("fusion.min_hold_share", f64::from(c.fusion.min_hold_share), 0.0, 1.0);
    // 1 would refuse every force that is not a new peak.
    let sustain = f64::from(c.fusion.sustain_share);
    v.check("fusion.sustain_share", (0.0..1.0).contains(&sustain), &format!("{sustain} must be in [0, 1)"));
    // No more than one confident verdict adds (MAX_VERDICT_NATS).
    let max_nats = f64::from(crate::fusion::MAX_VERDICT_NATS);
    v.range_f64("fusion.carried_load_nats", f64::from(c.fusion.carried_load_nats), 0.0, max_nats);

    let h = &c.hand;
    // SDH axis ranges: 0 knuckle rotation 0..90, the finger joints -90..90.
    for (axis, &a) in h.open_angles_deg.iter().enumerate() {
        let (lo, hi) = if axis == 0 { (0.0, 90.0) } else { (-90.0, 90.0) };
        v.range_f64(&format!("hand.open_angles_deg[{axis}]"), a, lo, hi);
    }
    v.range_f64("hand.velocity_deg_s", h.velocity_deg_s, 1.0, 100.0);
    v.range_u64("hand.reply_timeout_ms", h.reply_timeout_ms, 10, 10_000);
    v.range_u64("hand.move_timeout_ms", h.move_timeout_ms, 10, 30_000);
    v.check(
        "hand.serial.baud",
        [9600, 19200, 38400, 57600, 115200].contains(&h.serial.baud),
        "must be one of 9600, 19200, 38400, 57600, 115200 (the SDH default is 115200)",
    );
    v.range_u64("hand.can.tx_id", u64::from(h.can.tx_id), 0, 0x7FF);
    v.range_u64("hand.can.rx_id", u64::from(h.can.rx_id), 0, 0x7FF);
    v.check("hand.can.rx_id", h.can.rx_id != h.can.tx_id, "must differ from hand.can.tx_id");

    let release_budget = h.move_timeout_ms.saturating_add(h.reply_timeout_ms.saturating_mul(3));
    v.check(
        "fusion.release_ack_timeout_ms",
        f.release_ack_timeout_ms > release_budget,
        &format!(
            "must exceed hand.move_timeout_ms + 3 x hand.reply_timeout_ms = {release_budget} ms, \
             or a slow but working release is declared failed"
        ),
    );

    let o = &c.object;
    v.range_f64("object.depth_extent_m", o.depth_extent_m, 0.005, 1.0);
    v.range_f64("object.plane_tolerance_m", o.plane_tolerance_m, 0.0, 0.1);
    v.range_f64("object.mass_kg", o.mass_kg, 0.0, 3.0);

    let cam = &c.camera;
    v.range_u64("camera.width", u64::from(cam.width), 16, 1920);
    v.range_u64("camera.height", u64::from(cam.height), 16, 1080);
    v.range_u64("camera.calibration_width", u64::from(cam.calibration_width), 16, 8192);
    v.range_u64("camera.calibration_height", u64::from(cam.calibration_height), 16, 8192);
    v.range_f64("camera.fx", cam.fx, 1.0, 100_000.0);
    v.range_f64("camera.fy", cam.fy, 1.0, 100_000.0);
    v.range_f64("camera.cx", cam.cx, 0.0, f64::from(cam.calibration_width));
    v.range_f64("camera.cy", cam.cy, 0.0, f64::from(cam.calibration_height));
    v.range_f64("camera.depth_scale", cam.depth_scale, 0.1, 1.0);
    v.range_f64("camera.min_depth_m", cam.min_depth_m, 0.0, 2.0);
    v.range_f64("camera.max_depth_m", cam.max_depth_m, 0.3, 20.0);
    v.check(
        "camera.max_depth_m",
        cam.max_depth_m > cam.min_depth_m,
        &format!("must exceed camera.min_depth_m ({})", cam.min_depth_m),
    );

    v.range_u64("realtime.prefault_stack_kib", u64::from(c.realtime.prefault_stack_kib), 0, 1024);
    if let Some(us) = c.realtime.cpu_wakeup_latency_us {
        v.range_u64("realtime.cpu_wakeup_latency_us", u64::from(us), 0, 1_000_000);
    }
    for (key, t) in c.realtime.threads() {
        v.range_u64(&format!("realtime.{key}.priority"), u64::from(t.priority), 0, 99);
        let too_big = t.cpus.iter().find(|&&cpu| cpu >= 1024);
        v.check(
            &format!("realtime.{key}.cpus"),
            too_big.is_none(),
            &format!("CPU {} is beyond 1023", too_big.copied().unwrap_or(0)),
        );
        let dup = t.cpus.iter().enumerate().find(|(i, cpu)| t.cpus[..*i].contains(cpu));
        v.check(
            &format!("realtime.{key}.cpus"),
            dup.is_none(),
            &format!("CPU {} is listed twice", dup.map_or(0, |(_, c)| *c)),
        );
    }
    v.0
}

#[derive(Default)]
struct Checks(Vec<(String, String)>);

impl Checks {
    fn check(&mut self, key: &str, ok: bool, message: &str) {
        if !ok {
            self.0.push((key.to_string(), message.to_string()));
        }
    }
    fn range_f64(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        // Written so that NaN fails the check.
        let ok = x >= lo && x <= hi;
        self.check(key, ok, &format!("{x} is out of range {lo}..={hi}"));
    }
    fn range_u64(&mut self, key: &str, x: u64, lo: u64, hi: u64) {
        self.check(key, (lo..=hi).contains(&x), &format!("{x} is out of range {lo}..={hi}"));
    }
}

/// 1-based line and column (in characters) of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..text.floor_char_boundary_compat(offset)];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, before[line_start..].chars().count() + 1)
}

trait FloorCharBoundary {
    fn floor_char_boundary_compat(&self, i: usize) -> usize;
}

impl FloorCharBoundary for str {
    fn floor_char_boundary_compat(&self, mut i: usize) -> usize {
        while i > 0 && !self.is_char_boundary(i) {
            i -= 1;
        }
        i
    }
}

/// Line and column of the value at a dotted key such as `hand.open_angles_deg[3]`:
/// the deepest part of the path that exists in the document (1:1 if none).
fn locate(text: &str, key: &str) -> (usize, usize) {
    let Ok(doc) = toml_edit::ImDocument::parse(text) else {
        return (1, 1);
    };
    let mut best: Option<usize> = None;
    let mut item: &toml_edit::Item = doc.as_item();
    for part in key.split('.').filter(|p| !p.is_empty()) {
        let (name, index) = match part.split_once('[') {
            Some((n, rest)) => (n, rest.trim_end_matches(']').parse::<usize>().ok()),
            None => (part, None),
        };
        let Some((k, next)) = item.as_table_like().and_then(|t| t.get_key_value(name)) else {
            break;
        };
        best = next.span().or_else(|| k.span()).map(|s| s.start).or(best);
        item = next;
        if let Some(i) = index {
            if let Some(elem) = item.as_array().and_then(|a| a.get(i)) {
                best = elem.span().map(|s| s.start).or(best);
            }
            break;
        }
    }
    best.map_or((1, 1), |o| line_column(text, o))
}

// The FSM's settings from a configuration: here, so that fusion/ needs
// nothing of config/.
impl crate::fusion::FsmConfig {
    /// The FSM settings of a configuration, in the given mode.
    pub fn new(mode: FusionMode, config: &Config) -> Self {
        let ms = |v: u64| crate::time::duration_nanos(std::time::Duration::from_millis(v));
        let f = &config.fusion;
        let t = &config.torque;
        crate::fusion::FsmConfig {
            mode,
            torque_window_ns: t.period_ns() * t.window_len().saturating_sub(1) as u64,
            torque_hop_ns: t.period_ns() * u64::from(t.stride),
            release_threshold: f.release_threshold,
            confirm_windows: f.confirm_windows.max(1),
            release_evidence: f.release_evidence,
            confirm_frames: f.confirm_frames.max(1),
            sync_tolerance_ns: ms(f.sync_tolerance_ms),
            torque_stale_ns: ms(f.torque_stale_ms),
            vision_stale_ns: ms(f.vision_stale_ms),
            startup_timeout_ns: ms(f.startup_timeout_ms),
            fault_recovery_ns: ms(f.fault_recovery_ms),
            release_ack_timeout_ns: ms(f.release_ack_timeout_ms),
            torque_baseline: false,
            min_receiver_force_n: f.min_receiver_force_n,
            push_veto_n: f.push_veto_n,
            force_noise_factor: f.force_noise_factor,
            min_hold_share: f.min_hold_share,
            sustain_share: f.sustain_share,
            carried_load_nats: f.carried_load_nats,
        }
    }

    /// [`new`](Self::new) for a torque model: one that reads the features
    /// rests on their baseline.
    pub fn for_model(mode: FusionMode, config: &Config, features: bool) -> Self {
        crate::fusion::FsmConfig { torque_baseline: features, ..Self::new(mode, config) }
    }
}

#[cfg(test)]
mod tests;
