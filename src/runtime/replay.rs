//! `handover replay`: a dump through the lock-step runtime, with the clock
//! taken from log time. As fast as it goes, or paced (`--realtime`).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use crate::config::Config;
use crate::dump::file::{DumpError, DumpMessage, DumpReader};
use crate::fusion::FaultReason;
use crate::msgs::cdr::CdrDecode;
use crate::msgs::ros2::{
    CameraInfo, Image, JointState, RosMessage, StringMsg, MESSAGE_ENCODING, SCHEMA_ENCODING,
};
use crate::msgs::trial::{TrialAnnotation, VisionRecord};
use crate::runtime::lockstep::Lockstep;
use crate::runtime::RunReport;
use crate::sources::ingest::{CameraIngest, JointIngest};
use crate::sources::pairing::Half;
use crate::time::Timestamp;
use crate::vision::VisionPipeline;

/// What one replay went through.
#[derive(Debug, Default)]
pub struct ReplaySummary {
    pub report: RunReport,
    pub messages: u64,
    pub torque_messages: u64,
    /// Joint states kept for the ring: one per sample period of header
    /// stamps, as live (a 1 kHz recording replays at the model's rate).
    pub torque_samples: u64,
    pub images: u64,
    pub ignored: u64,
    /// Colour + depth pairs the detector turned into verdicts.
    pub frames_processed: u64,
    /// The file ended mid-chunk: everything before was replayed.
    pub truncated: Option<String>,
    pub first_ns: u64,
    pub last_ns: u64,
}

/// Which role a channel plays, decided once per channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    Torque,
    Image,
    CameraInfo,
    Trial,
    Vision,
    Ignored,
}

/// Maps the topics of a dump to what the controller reads, checking each
/// channel's encodings and schema once.
pub struct TopicMap<'c> {
    config: &'c Config,
    roles: BTreeMap<u16, Role>,
}

impl<'c> TopicMap<'c> {
    pub fn new(config: &'c Config) -> Self {
        TopicMap { config, roles: BTreeMap::new() }
    }

    fn role(&mut self, file: &Path, m: &DumpMessage) -> Result<Role, DumpError> {
        if let Some(&r) = self.roles.get(&m.channel.id) {
            return Ok(r);
        }
        let t = &self.config.topics;
        let topic = m.topic();
        let (role, schema) = if topic == t.joint_states {
            (Role::Torque, JointState::NAME)
        } else if topic == t.color || topic == t.depth {
            (Role::Image, Image::NAME)
        } else if topic == t.camera_info {
            (Role::CameraInfo, CameraInfo::NAME)
        } else if topic == t.trial {
            (Role::Trial, StringMsg::NAME)
        } else if topic == t.vision_verdicts {
            (Role::Vision, StringMsg::NAME)
        } else {
            self.roles.insert(m.channel.id, Role::Ignored);
            return Ok(Role::Ignored);
        };
        let channel_err = |message: String| DumpError::Channel {
            file: file.to_path_buf(),
            topic: topic.to_string(),
            message,
        };
        if m.channel.message_encoding != MESSAGE_ENCODING {
            return Err(channel_err(format!(
                "message encoding {:?}, expected {MESSAGE_ENCODING:?}",
                m.channel.message_encoding
            )));
        }
        let Some(s) = m.channel.schema.as_ref() else {
            return Err(channel_err(format!("no schema, expected {schema}")));
        };
        if s.encoding != SCHEMA_ENCODING || s.name != schema {
            return Err(channel_err(format!(
                "schema {:?} ({}), expected {schema:?} ({SCHEMA_ENCODING})",
                s.name, s.encoding
            )));
        }
        self.roles.insert(m.channel.id, role);
        Ok(role)
    }
}

/// Decodes a message of a known type, naming topic, index and offset on error.
fn decode<'a, T: RosMessage + CdrDecode<'a>>(file: &Path, m: &'a DumpMessage) -> Result<T, DumpError> {
    T::decode(&m.data).map_err(|e| message_err(file, m, e.to_string()))
}

fn message_err(file: &Path, m: &DumpMessage, message: String) -> DumpError {
    DumpError::Message { file: file.to_path_buf(), topic: m.topic().to_string(), index: m.index, message }
}

/// Replays `dump` through `step`, a fresh lock-step controller built by
/// `make` at the dump's first log time. Returns what was replayed; a
/// malformed message or channel ends the replay with its error (the
/// caller's decision sink has seen everything decided until then).
pub fn replay(
    config: &Config,
    dump: &Path,
    realtime: bool,
    mut vision: Option<&mut VisionPipeline>,
    make: impl FnOnce(Timestamp) -> Lockstep,
) -> Result<ReplaySummary, DumpError> {
    let reader = DumpReader::open(dump)?;
    let mut messages = reader.messages()?;
    let mut summary = ReplaySummary::default();
    let mut topics = TopicMap::new(config);
    let mut ctl: Option<Lockstep> = None;
    let mut make = Some(make);
    let wall_start = Instant::now();
    let mut images_noted = false;
    let mut camera = CameraIngest::new(config.sources.ros2.pair_tolerance_ms * 1_000_000);
    let mut joints = JointIngest::new(config.torque.joint_names.clone(), config.torque.period_ns());
    let result = (|| -> Result<(), DumpError> {
        for m in messages.by_ref() {
            let m = match m {
                Ok(m) => m,
                Err(e @ DumpError::Truncated { .. }) => {
                    tracing::warn!("{e}; replayed what was complete");
                    summary.truncated = Some(e.to_string());
                    break;
                }
                Err(e) => return Err(e),
            };
            summary.messages += 1;
            let at = Timestamp::from_nanos(m.log_time_ns);
            let c = match (&mut ctl, make.take()) {
                (Some(c), _) => c,
                (None, Some(f)) => {
                    summary.first_ns = m.log_time_ns;
                    ctl.insert(f(at))
                }
                (None, None) => unreachable!("the controller is made once"),
            };
            summary.last_ns = summary.last_ns.max(m.log_time_ns);
            if realtime {
                let due = wall_start + Duration::from_nanos(m.log_time_ns.saturating_sub(summary.first_ns));
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            match topics.role(dump, &m)? {
                Role::Torque => {
                    summary.torque_messages += 1;
                    let js: JointState = decode(dump, &m)?;
                    // A dump without stamps (all zero) is reduced by log time.
                    let stamp = match u64::try_from(js.header.stamp.as_nanos()) {
                        Ok(0) | Err(_) => m.log_time_ns,
                        Ok(ns) => ns,
                    };
                    // The live source's rules (`sources::ingest`), on log time.
                    let Some(kept) = joints.offer(&js, stamp, at) else { continue };
                    summary.torque_samples += 1;
                    match &kept.reading {
                        Ok(_) => c.torque(&kept.sample(), at),
                        Err(why) => {
                            // As live: a message without our joints is bad data.
                            tracing::error!("{}", message_err(dump, &m, why.clone()));
                            c.torque_fault(FaultReason::TorqueInvalid, at);
                        }
                    }
                }
                Role::Image => {
                    summary.images += 1;
                    let img: Image<'_> = decode(dump, &m)?;
                    img.validate().map_err(|e| message_err(dump, &m, e.to_string()))?;
                    match vision.as_deref_mut() {
                        Some(p) => {
                            // Paired as live (`sources::ingest`); the capture's
                            // time is the colour image's log time, the clock
                            // the replayed torque samples are on.
                            let half =
                                if m.topic() == config.topics.color { Half::Color } else { Half::Depth };
                            camera.hold(half, &img, at, at).map_err(|e| message_err(dump, &m, e))?;
                            match camera.resolve(p) {
                                Some(Ok(v)) => {
                                    summary.frames_processed += 1;
                                    c.vision(v, at);
                                }
                                // A frame the detector cannot use gives no verdict: the
                                // FSM sees vision go stale and holds, as live.
                                Some(Err(e)) => tracing::error!("{}", message_err(dump, &m, e)),
                                None => {}
                            }
                        }
                        None if !images_noted => {
                            images_noted = true;
                            tracing::info!(
                                "{}: camera images ignored (vision.verdicts = \"ground-truth\")",
                                m.topic()
                            );
                        }
                        None => {}
                    }
                }
                // The camera's own intrinsics replace the configured ones, as live.
                Role::CameraInfo => {
                    let info: CameraInfo = decode(dump, &m)?;
                    if let Some(p) = vision.as_deref_mut() {
                        camera.camera_info(&info, p);
                    }
                }
                Role::Trial => {
                    let s: StringMsg = decode(dump, &m)?;
                    let a = TrialAnnotation::from_json(&s.data).map_err(|e| message_err(dump, &m, e))?;
                    let marker = a.to_marker().map_err(|e| message_err(dump, &m, e))?;
                    c.trial(marker, at);
                }
                // The detector's own verdicts replace any recorded ones.
                Role::Vision if vision.is_some() => summary.ignored += 1,
                Role::Vision => {
                    let s: StringMsg = decode(dump, &m)?;
                    let r: VisionRecord = serde_json::from_str(&s.data)
                        .map_err(|e| message_err(dump, &m, format!("vision JSON: {e}")))?;
                    c.vision(r.to_verdict(), at);
                }
                Role::Ignored => summary.ignored += 1,
            }
        }
        Ok(())
    })();
    if summary.torque_messages == 0 && result.is_ok() {
        return Err(DumpError::MissingTopic {
            file: dump.to_path_buf(),
            topic: config.topics.joint_states.clone(),
        });
    }
    if vision.is_some() && summary.images == 0 && result.is_ok() {
        tracing::warn!(
            "{}: no camera images on {} / {}: the detector had nothing to see and the hand held; \
             vision.verdicts = \"ground-truth\" replays the recorded verdicts instead",
            dump.display(),
            config.topics.color,
            config.topics.depth
        );
    }
    if let Some(c) = ctl {
        summary.report = c.finish(Timestamp::from_nanos(summary.last_ns));
    }
    result.map(|()| summary)
}
