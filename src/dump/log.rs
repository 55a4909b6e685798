//! The decision log: an MCAP file written by every `run` and `replay`, for
//! Foxglove and for scripts. JSON channels with JSON schemas:
//!
//! * `/handover/decision`: one record per FSM step that changed something or
//!   carried a verdict: state, event, torque class probabilities, grasped,
//!   fingertips (box, 3D point), command, and the latency from the newest
//!   input to the decision.
//! * `/handover/state`: the FSM state (and fault) at every change, for a
//!   state timeline plot.
//! * `/handover/annotations`: `foxglove.ImageAnnotations` boxes around the
//!   detected fingertips, drawn over the colour image topic.
//! * `/handover/torque`: every torque verdict's class probabilities, for a
//!   plot beside the joint torques.
//!
//! The records are built from the decision stream alone (no wall clock), so
//! a replay writes the same bytes every time.

use std::path::Path;
use std::time::Duration;

use serde_json::json;

use crate::domain::{ActionClass, FingertipClass, TorqueVerdict, VisionVerdict};
use crate::dump::file::{DumpError, DumpWriter, Encoding};
use crate::fusion::State;
use crate::runtime::decisions::{command_name, Decision};
use crate::time::Timestamp;

pub const DECISION_TOPIC: &str = "/handover/decision";
pub const STATE_TOPIC: &str = "/handover/state";
pub const ANNOTATIONS_TOPIC: &str = "/handover/annotations";
pub const TORQUE_TOPIC: &str = "/handover/torque";

const TORQUE_SCHEMA: &str = r#"{"type":"object","title":"handover.TorqueVerdict","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"class":{"type":"string"},"probabilities":{"type":"object","description":"softmax per action class"}}}"#;

const DECISION_SCHEMA: &str = r#"{"type":"object","title":"handover.Decision","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"kind":{"type":"string","description":"trial | transition | command | hand | verdict | vision | stall"},
"state":{"type":"string"},"from":{"type":"string"},"cause":{"type":"string"},
"command":{"type":"string"},"ok":{"type":"boolean"},
"class":{"type":"string"},"probabilities":{"type":"object"},
"grasped":{"type":"boolean"},"fingertips":{"type":"array"},
"latency_ms":{"type":"number","description":"from the newest input's time to the decision"},
"trial":{"type":"integer"},"action":{"type":"string"}}}"#;

const STATE_SCHEMA: &str = r#"{"type":"object","title":"handover.State","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"state":{"type":"string"},"code":{"type":"integer","description":"0 waiting, 1 presenting, 2 contact, 3 releasing, 4 released, 5 fault"},
"fault":{"type":"string"}}}"#;

const ANNOTATIONS_SCHEMA: &str = r#"{"title":"foxglove.ImageAnnotations","type":"object","properties":{
"circles":{"type":"array"},"points":{"type":"array","items":{"type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0}}},
"type":{"type":"integer"},"points":{"type":"array","items":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"}}}},
"outline_color":{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}},
"outline_colors":{"type":"array"},"fill_color":{"type":"object"},"thickness":{"type":"number"}}}},
"texts":{"type":"array"}}}"#;

fn stamp(t: Timestamp) -> serde_json::Value {
    json!({ "sec": t.as_nanos() / 1_000_000_000, "nsec": t.as_nanos() % 1_000_000_000 })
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

fn probabilities(v: &TorqueVerdict) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for c in ActionClass::ALL {
        m.insert(c.name().to_string(), json!(f64::from(v.probability(c))));
    }
    serde_json::Value::Object(m)
}

/// Writes decision records to an MCAP log.
pub struct DecisionLog {
    writer: DumpWriter,
    decision: u16,
    state: u16,
    annotations: u16,
    torque_channel: u16,
    /// The newest torque and vision verdicts, for context and latency.
    torque: Option<TorqueVerdict>,
    vision: Option<VisionVerdict>,
    fsm_state: State,
}

impl DecisionLog {
    pub fn create(path: &Path) -> Result<Self, DumpError> {
        let mut writer = DumpWriter::create(path, Duration::from_secs(1))?;
        let decision =
            writer.channel(DECISION_TOPIC, "handover.Decision", DECISION_SCHEMA, Encoding::Json)?;
        let state = writer.channel(STATE_TOPIC, "handover.State", STATE_SCHEMA, Encoding::Json)?;
        let annotations = writer.channel(
            ANNOTATIONS_TOPIC,
            "foxglove.ImageAnnotations",
            ANNOTATIONS_SCHEMA,
            Encoding::Json,
        )?;
        let torque_channel =
            writer.channel(TORQUE_TOPIC, "handover.TorqueVerdict", TORQUE_SCHEMA, Encoding::Json)?;
        Ok(DecisionLog {
            writer,
            decision,
            state,
            annotations,
            torque_channel,
            torque: None,
            vision: None,
            fsm_state: State::Waiting,
        })
    }

    /// Latency from the newest input the FSM had to `at`.
    fn latency_ms(&self, at: Timestamp) -> Option<f64> {
        let newest = match (self.torque.map(|v| v.window_end), self.vision.map(|v| v.frame_time)) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        }?;
        Some(at.saturating_since(newest).as_secs_f64() * 1e3)
    }

    fn context(&self, at: Timestamp) -> serde_json::Value {
        let mut o = json!({ "timestamp": stamp(at), "state": self.fsm_state.name() });
        if let Some(v) = &self.torque {
            o["class"] = json!(v.class.name());
            o["probabilities"] = probabilities(v);
        }
        if let Some(v) = &self.vision {
            o["grasped"] = json!(v.grasped);
            let tips: Vec<_> = v
                .fingertips()
                .map(|f| {
                    json!({
                        "class": match f.class { FingertipClass::Thumb => "thumb", FingertipClass::Finger => "finger" },
                        "score": f.score,
                        "box": [f.bbox.x_min, f.bbox.y_min, f.bbox.x_max, f.bbox.y_max],
                        "position_m": f.position_m,
                    })
                })
                .collect();
            o["fingertips"] = json!(tips);
        }
        if let Some(l) = self.latency_ms(at) {
            o["latency_ms"] = json!(l);
        }
        o
    }

    fn put(&mut self, channel: u16, at: Timestamp, value: &serde_json::Value) -> Result<(), DumpError> {
        let bytes = serde_json::to_vec(value).unwrap_or_default();
        self.writer.write(channel, at.as_nanos(), &bytes)
    }

    /// Records the newest vision verdict (and its boxes) as context.
    fn vision(&mut self, v: &VisionVerdict) -> Result<(), DumpError> {
        self.vision = Some(*v);
        if v.fingertips().next().is_none() {
            return Ok(());
        }
        let points: Vec<_> = v
            .fingertips()
            .map(|f| {
                let b = f.bbox;
                let color = match f.class {
                    FingertipClass::Thumb => json!({"r": 1.0, "g": 0.6, "b": 0.0, "a": 1.0}),
                    FingertipClass::Finger => json!({"r": 0.0, "g": 0.8, "b": 1.0, "a": 1.0}),
                };
                json!({
                    "timestamp": stamp(v.frame_time),
                    "type": 2, // LINE_LOOP
                    "points": [{"x": b.x_min, "y": b.y_min}, {"x": b.x_max, "y": b.y_min},
                               {"x": b.x_max, "y": b.y_max}, {"x": b.x_min, "y": b.y_max}],
                    "outline_color": color, "outline_colors": [], "fill_color": {"r": 0, "g": 0, "b": 0, "a": 0},
                    "thickness": 2.0,
                })
            })
            .collect();
        let msg = json!({ "circles": [], "points": points, "texts": [] });
        self.put(self.annotations, v.frame_time, &msg)
    }

    /// Records one decision.
    pub fn record(&mut self, d: &Decision) -> Result<(), DumpError> {
        let (at, extra) = match d {
            Decision::Trial(m) => {
                (m.start, json!({ "kind": "trial", "trial": m.trial, "action": m.action.name() }))
            }
            Decision::Transition(t) => {
                self.fsm_state = t.to;
                let fault = match t.cause {
                    crate::fusion::Cause::Fault(r) => Some(r.name()),
                    _ => None,
                };
                let mut s =
                    json!({ "timestamp": stamp(t.at), "state": t.to.name(), "code": state_code(t.to) });
                if let Some(f) = fault {
                    s["fault"] = json!(f);
                }
                self.put(self.state, t.at, &s)?;
                (t.at, json!({ "kind": "transition", "from": t.from.name(), "cause": t.cause.to_string() }))
            }
            Decision::Command { at, command } => {
                (*at, json!({ "kind": "command", "command": command_name(*command) }))
            }
            Decision::HandResult { at, command, ok } => {
                (*at, json!({ "kind": "hand", "command": command_name(*command), "ok": ok }))
            }
            Decision::Verdict(v) => {
                self.torque = Some(*v);
                let msg = json!({ "timestamp": stamp(v.window_end), "class": v.class.name(), "probabilities": probabilities(v) });
                return self.put(self.torque_channel, v.window_end, &msg);
            }
            Decision::Vision(v) => return self.vision(v),
            Decision::Stalled { at, worker } => (*at, json!({ "kind": "stall", "cause": worker })),
        };
        let mut o = self.context(at);
        if let (Some(obj), Some(extra)) = (o.as_object_mut(), extra.as_object()) {
            for (k, v) in extra {
                obj.insert(k.clone(), v.clone());
            }
        }
        self.put(self.decision, at, &o)
    }

    pub fn finish(self) -> Result<(), DumpError> {
        self.writer.finish()
    }
}
