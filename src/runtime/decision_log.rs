//! The decision log: an MCAP file (ROS 2 profile) written by every `run`
//! and `replay`, for Foxglove, rosbags and scripts:
//!
//! * `/handover/decision` (`handover_msgs/msg/Decision`): one record per
//!   trial start, state change, hand command and hand result, with what the
//!   FSM knew: state, torque class probabilities, grasped, fingertips (box,
//!   3D point), and the latency from the newest input to the decision.
//! * `/handover/state` (`handover_msgs/msg/State`): the FSM state (code
//!   0..5) and fault at each change, for a state plot.
//! * `/handover/torque` (`handover_msgs/msg/TorqueVerdict`): every torque
//!   verdict's probabilities, to plot beside the joint torques.
//! * `/handover/annotations` (`foxglove_msgs/msg/ImageAnnotations`): boxes
//!   around detected fingertips, drawn over the colour image.
//!
//! Records are built from the decision stream alone (no wall clock), so a
//! replay writes the same bytes every time.

use std::path::Path;
use std::time::Duration;

use crate::domain::{ActionClass, FingertipClass, TorqueVerdict, VisionVerdict};
use crate::dump::file::{DumpError, DumpWriter, Encoding};
use crate::fusion::{Cause, State};
use crate::msgs::log_msgs::{
    Color, DecisionMsg, FingertipMsg, ImageAnnotationsMsg, PolygonMsg, StateMsg, TorqueVerdictMsg,
};
use crate::msgs::ros2::{RosMessage, Time};
use crate::runtime::decisions::{command_name, Decision};
use crate::time::Timestamp;

pub const DECISION_TOPIC: &str = "/handover/decision";
pub const STATE_TOPIC: &str = "/handover/state";
pub const TORQUE_TOPIC: &str = "/handover/torque";
pub const ANNOTATIONS_TOPIC: &str = "/handover/annotations";

fn stamp(t: Timestamp) -> Time {
    let ns = t.as_nanos();
    Time { sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX), nanosec: (ns % 1_000_000_000) as u32 }
}

fn state_code(s: State) -> u8 {
    match s {
        State::Waiting => 0,
        State::Presenting => 1,
        State::Contact => 2,
        State::Releasing => 3,
        State::Released => 4,
        State::Fault => 5,
    }
}

fn probabilities(v: &TorqueVerdict) -> [f32; 6] {
    std::array::from_fn(|i| v.probability(ActionClass::ALL[i]))
}

fn tip_kind(c: FingertipClass) -> &'static str {
    match c {
        FingertipClass::Thumb => "thumb",
        FingertipClass::Finger => "finger",
    }
}

/// Writes decision records to an MCAP log.
pub struct DecisionLog {
    writer: DumpWriter,
    decision: u16,
    state: u16,
    torque_channel: u16,
    annotations: u16,
    buf: Vec<u8>,
    /// What the FSM knew: the newest verdicts, its state, the trial.
    torque: Option<TorqueVerdict>,
    vision: Option<VisionVerdict>,
    fsm_state: State,
    trial: Option<(u32, ActionClass)>,
}

impl DecisionLog {
    pub fn create(path: &Path) -> Result<Self, DumpError> {
        let mut writer = DumpWriter::create(path, Duration::from_secs(1))?;
        let decision =
            writer.channel(DECISION_TOPIC, DecisionMsg::NAME, DecisionMsg::SCHEMA, Encoding::Ros2)?;
        let state = writer.channel(STATE_TOPIC, StateMsg::NAME, StateMsg::SCHEMA, Encoding::Ros2)?;
        let torque_channel =
            writer.channel(TORQUE_TOPIC, TorqueVerdictMsg::NAME, TorqueVerdictMsg::SCHEMA, Encoding::Ros2)?;
        let annotations = writer.channel(
            ANNOTATIONS_TOPIC,
            ImageAnnotationsMsg::NAME,
            ImageAnnotationsMsg::SCHEMA,
            Encoding::Ros2,
        )?;
        Ok(DecisionLog {
            writer,
            decision,
            state,
            torque_channel,
            annotations,
            buf: Vec::with_capacity(512),
            torque: None,
            vision: None,
            fsm_state: State::Waiting,
            trial: None,
        })
    }

    fn put<M: RosMessage>(&mut self, channel: u16, at: Timestamp, msg: &M) -> Result<(), DumpError> {
        self.buf.clear();
        msg.encode_into(&mut self.buf).map_err(|e| DumpError::Format {
            file: self.writer.path().to_path_buf(),
            message: format!("cannot encode a decision record: {e}"),
        })?;
        let buf = std::mem::take(&mut self.buf);
        let r = self.writer.write(channel, at.as_nanos(), &buf);
        self.buf = buf;
        r
    }

    /// A decision record with the FSM's context filled in.
    fn base(&self, at: Timestamp, kind: &str) -> DecisionMsg {
        let newest = match (self.torque.map(|v| v.window_end), self.vision.map(|v| v.frame_time)) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
        let mut m = DecisionMsg {
            stamp: stamp(at),
            kind: kind.to_string(),
            state: self.fsm_state.name().to_string(),
            trial: self.trial.map_or(-1, |(t, _)| i32::try_from(t).unwrap_or(i32::MAX)),
            action: self.trial.map_or(String::new(), |(_, a)| a.name().to_string()),
            latency_ms: newest.map_or(f64::NAN, |n| at.saturating_since(n).as_secs_f64() * 1e3),
            ..DecisionMsg::default()
        };
        if let Some(v) = &self.torque {
            m.torque_class = v.class.name().to_string();
            m.probabilities = probabilities(v);
        }
        if let Some(v) = &self.vision {
            m.has_vision = true;
            m.grasped = v.grasped;
            m.fingertips = v
                .fingertips()
                .map(|f| FingertipMsg {
                    kind: tip_kind(f.class).to_string(),
                    score: f.score,
                    bbox: [f.bbox.x_min, f.bbox.y_min, f.bbox.x_max, f.bbox.y_max],
                    has_position: f.position_m.is_some(),
                    position_m: f.position_m.unwrap_or_default(),
                })
                .collect();
        }
        m
    }

    fn vision(&mut self, v: &VisionVerdict) -> Result<(), DumpError> {
        self.vision = Some(*v);
        if v.fingertips().next().is_none() {
            return Ok(());
        }
        let polygons = v
            .fingertips()
            .map(|f| {
                let b = f.bbox;
                let (x0, y0, x1, y1) =
                    (f64::from(b.x_min), f64::from(b.y_min), f64::from(b.x_max), f64::from(b.y_max));
                let outline = match f.class {
                    FingertipClass::Thumb => Color { r: 1.0, g: 0.6, b: 0.0, a: 1.0 },
                    FingertipClass::Finger => Color { r: 0.0, g: 0.8, b: 1.0, a: 1.0 },
                };
                PolygonMsg {
                    stamp: stamp(v.frame_time),
                    points: vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1)],
                    outline,
                    thickness: 2.0,
                }
            })
            .collect();
        self.put(self.annotations, v.frame_time, &ImageAnnotationsMsg { polygons })
    }

    /// Records one entry of the decision stream.
    pub fn record(&mut self, d: &Decision) -> Result<(), DumpError> {
        let (at, msg) = match d {
            Decision::Verdict(v) => {
                self.torque = Some(*v);
                let msg = TorqueVerdictMsg {
                    stamp: stamp(v.window_end),
                    torque_class: v.class.name().to_string(),
                    probabilities: probabilities(v),
                };
                return self.put(self.torque_channel, v.window_end, &msg);
            }
            Decision::Vision(v) => return self.vision(v),
            Decision::Trial(m) => {
                self.trial = Some((m.trial, m.action));
                (m.start, self.base(m.start, "trial"))
            }
            Decision::Transition(t) => {
                self.fsm_state = t.to;
                let fault = match t.cause {
                    Cause::Fault(r) => r.name().to_string(),
                    _ => String::new(),
                };
                let s = StateMsg {
                    stamp: stamp(t.at),
                    state: t.to.name().to_string(),
                    code: state_code(t.to),
                    fault,
                };
                self.put(self.state, t.at, &s)?;
                let mut m = self.base(t.at, "transition");
                m.from_state = t.from.name().to_string();
                m.cause = t.cause.to_string();
                (t.at, m)
            }
            Decision::Command { at, command } => {
                let mut m = self.base(*at, "command");
                m.command = command_name(*command).to_string();
                (*at, m)
            }
            Decision::HandResult { at, command, ok } => {
                let mut m = self.base(*at, "hand");
                m.command = command_name(*command).to_string();
                m.ok = *ok;
                (*at, m)
            }
            Decision::Stalled { at, worker } => {
                let mut m = self.base(*at, "stall");
                m.cause = (*worker).to_string();
                (*at, m)
            }
        };
        self.put(self.decision, at, &msg)
    }

    pub fn finish(self) -> Result<(), DumpError> {
        self.writer.finish()
    }
}
