//! The decision log's message types, as ROS 2 messages (CDR + `ros2msg`
//! schemas) so that rosbags, mcap-ros2 and Foxglove all read them:
//! `handover_msgs/msg/{Decision, State, TorqueVerdict}` and Foxglove's
//! `foxglove_msgs/msg/ImageAnnotations` (drawn over an image panel).

use crate::msgs::cdr::{CdrDecode, CdrEncode, CdrEncodeError, CdrError, CdrReader, CdrWriter};
use crate::msgs::ros2::{RosMessage, Time};

macro_rules! sep {
    ($name:literal) => {
        concat!(
            "================================================================================\nMSG: ",
            $name,
            "\n"
        )
    };
}

/// One detected fingertip in a decision record.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FingertipMsg {
    /// `thumb` or `finger`.
    pub kind: String,
    pub score: f32,
    /// x_min, y_min, x_max, y_max in image pixels.
    pub bbox: [f32; 4],
    pub has_position: bool,
    /// In the camera frame (m); zeros when `has_position` is false.
    pub position_m: [f64; 3],
}

impl CdrEncode for FingertipMsg {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.string(&self.kind, "Fingertip.kind")?;
        w.f32(self.score);
        for v in self.bbox {
            w.f32(v);
        }
        w.bool(self.has_position);
        w.f64_array(&self.position_m);
        Ok(())
    }
}

impl<'a> CdrDecode<'a> for FingertipMsg {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        let kind = r.string("Fingertip.kind")?.to_owned();
        let score = r.f32("Fingertip.score")?;
        let mut bbox = [0.0; 4];
        for b in &mut bbox {
            *b = r.f32("Fingertip.bbox")?;
        }
        Ok(FingertipMsg {
            kind,
            score,
            bbox,
            has_position: r.bool("Fingertip.has_position")?,
            position_m: r.f64_array("Fingertip.position_m")?,
        })
    }
}

/// One record of the decision stream, with what the FSM knew at the time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DecisionMsg {
    pub stamp: Time,
    /// trial | transition | command | hand | stall
    pub kind: String,
    /// The FSM state after this record.
    pub state: String,
    /// For a transition: the state left.
    pub from_state: String,
    /// Why (a transition's cause, a stalled thread's name).
    pub cause: String,
    /// RELEASE or HOLD, for command and hand records.
    pub command: String,
    /// For hand records: whether the hand confirmed.
    pub ok: bool,
    /// The trial (-1 before the first).
    pub trial: i32,
    pub action: String,
    /// The newest torque verdict ("" before the first).
    pub torque_class: String,
    /// pull, pull-up, push, bump, hold, no-action.
    pub probabilities: [f32; 6],
    pub has_vision: bool,
    pub grasped: bool,
    pub fingertips: Vec<FingertipMsg>,
    /// From the newest input's time to this record (ms); NaN before any input.
    pub latency_ms: f64,
}

impl CdrEncode for DecisionMsg {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.encode(&self.stamp)?;
        for (s, f) in [
            (&self.kind, "Decision.kind"),
            (&self.state, "Decision.state"),
            (&self.from_state, "Decision.from_state"),
            (&self.cause, "Decision.cause"),
            (&self.command, "Decision.command"),
        ] {
            w.string(s, f)?;
        }
        w.bool(self.ok);
        w.i32(self.trial);
        w.string(&self.action, "Decision.action")?;
        w.string(&self.torque_class, "Decision.torque_class")?;
        for p in self.probabilities {
            w.f32(p);
        }
        w.bool(self.has_vision);
        w.bool(self.grasped);
        let n = u32::try_from(self.fingertips.len())
            .map_err(|_| CdrEncodeError { field: "Decision.fingertips", len: self.fingertips.len() })?;
        w.u32(n);
        for f in &self.fingertips {
            w.encode(f)?;
        }
        w.f64(self.latency_ms);
        Ok(())
    }
}

impl<'a> CdrDecode<'a> for DecisionMsg {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        let stamp = r.decode()?;
        let kind = r.string("Decision.kind")?.to_owned();
        let state = r.string("Decision.state")?.to_owned();
        let from_state = r.string("Decision.from_state")?.to_owned();
        let cause = r.string("Decision.cause")?.to_owned();
        let command = r.string("Decision.command")?.to_owned();
        let ok = r.bool("Decision.ok")?;
        let trial = r.i32("Decision.trial")?;
        let action = r.string("Decision.action")?.to_owned();
        let torque_class = r.string("Decision.torque_class")?.to_owned();
        let mut probabilities = [0.0; 6];
        for p in &mut probabilities {
            *p = r.f32("Decision.probabilities")?;
        }
        let has_vision = r.bool("Decision.has_vision")?;
        let grasped = r.bool("Decision.grasped")?;
        // A fingertip is at least a string length, 5 floats and a bool.
        let n = r.sequence_len(29, "Decision.fingertips")?;
        let mut fingertips = Vec::with_capacity(n);
        for _ in 0..n {
            fingertips.push(r.decode()?);
        }
        let latency_ms = r.f64("Decision.latency_ms")?;
        Ok(DecisionMsg {
            stamp,
            kind,
            state,
            from_state,
            cause,
            command,
            ok,
            trial,
            action,
            torque_class,
            probabilities,
            has_vision,
            grasped,
            fingertips,
            latency_ms,
        })
    }
}

impl RosMessage for DecisionMsg {
    const NAME: &'static str = "handover_msgs/msg/Decision";
    const SCHEMA: &'static str = concat!(
        "builtin_interfaces/Time stamp\n",
        "string kind\nstring state\nstring from_state\nstring cause\nstring command\nbool ok\n",
        "int32 trial\nstring action\nstring torque_class\nfloat32[6] probabilities\n",
        "bool has_vision\nbool grasped\nhandover_msgs/Fingertip[] fingertips\nfloat64 latency_ms\n",
        sep!("builtin_interfaces/Time"),
        "int32 sec\nuint32 nanosec\n",
        sep!("handover_msgs/Fingertip"),
        "string kind\nfloat32 score\nfloat32[4] bbox\nbool has_position\nfloat64[3] position_m\n"
    );
}

/// The FSM state at each change.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StateMsg {
    pub stamp: Time,
    pub state: String,
    /// 0 waiting, 1 presenting, 2 contact, 3 releasing, 4 released, 5 fault.
    pub code: u8,
    pub fault: String,
}

impl CdrEncode for StateMsg {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.encode(&self.stamp)?;
        w.string(&self.state, "State.state")?;
        w.u8(self.code);
        w.string(&self.fault, "State.fault")
    }
}

impl<'a> CdrDecode<'a> for StateMsg {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(StateMsg {
            stamp: r.decode()?,
            state: r.string("State.state")?.to_owned(),
            code: r.u8("State.code")?,
            fault: r.string("State.fault")?.to_owned(),
        })
    }
}

impl RosMessage for StateMsg {
    const NAME: &'static str = "handover_msgs/msg/State";
    const SCHEMA: &'static str = concat!(
        "builtin_interfaces/Time stamp\nstring state\nuint8 code\nstring fault\n",
        sep!("builtin_interfaces/Time"),
        "int32 sec\nuint32 nanosec\n"
    );
}

/// Every torque verdict, for plotting the class probabilities.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TorqueVerdictMsg {
    pub stamp: Time,
    pub torque_class: String,
    /// pull, pull-up, push, bump, hold, no-action.
    pub probabilities: [f32; 6],
}

impl CdrEncode for TorqueVerdictMsg {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.encode(&self.stamp)?;
        w.string(&self.torque_class, "TorqueVerdict.torque_class")?;
        for p in self.probabilities {
            w.f32(p);
        }
        Ok(())
    }
}

impl<'a> CdrDecode<'a> for TorqueVerdictMsg {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        let stamp = r.decode()?;
        let torque_class = r.string("TorqueVerdict.torque_class")?.to_owned();
        let mut probabilities = [0.0; 6];
        for p in &mut probabilities {
            *p = r.f32("TorqueVerdict.probabilities")?;
        }
        Ok(TorqueVerdictMsg { stamp, torque_class, probabilities })
    }
}

impl RosMessage for TorqueVerdictMsg {
    const NAME: &'static str = "handover_msgs/msg/TorqueVerdict";
    const SCHEMA: &'static str = concat!(
        "builtin_interfaces/Time stamp\nstring torque_class\nfloat32[6] probabilities\n",
        sep!("builtin_interfaces/Time"),
        "int32 sec\nuint32 nanosec\n"
    );
}

/// An RGBA colour, components 0..1.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

/// A closed polygon (Foxglove's PointsAnnotation of type LINE_LOOP).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PolygonMsg {
    pub stamp: Time,
    pub points: Vec<(f64, f64)>,
    pub outline: Color,
    pub thickness: f64,
}

/// `foxglove_msgs/msg/ImageAnnotations` with only points annotations.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImageAnnotationsMsg {
    pub polygons: Vec<PolygonMsg>,
}

fn color(w: &mut CdrWriter<'_>, c: Color) {
    for v in [c.r, c.g, c.b, c.a] {
        w.f64(v);
    }
}

fn count(w: &mut CdrWriter<'_>, n: usize, field: &'static str) -> Result<(), CdrEncodeError> {
    w.u32(u32::try_from(n).map_err(|_| CdrEncodeError { field, len: n })?);
    Ok(())
}

impl CdrEncode for ImageAnnotationsMsg {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        count(w, 0, "ImageAnnotations.circles")?;
        count(w, self.polygons.len(), "ImageAnnotations.points")?;
        for p in &self.polygons {
            w.encode(&p.stamp)?;
            w.u8(2); // LINE_LOOP
            count(w, p.points.len(), "PointsAnnotation.points")?;
            for &(x, y) in &p.points {
                w.f64(x);
                w.f64(y);
            }
            color(w, p.outline);
            count(w, 0, "PointsAnnotation.outline_colors")?;
            color(w, Color::default());
            w.f64(p.thickness);
        }
        count(w, 0, "ImageAnnotations.texts")
    }
}

impl RosMessage for ImageAnnotationsMsg {
    const NAME: &'static str = "foxglove_msgs/msg/ImageAnnotations";
    const SCHEMA: &'static str = concat!(
        "foxglove_msgs/CircleAnnotation[] circles\nfoxglove_msgs/PointsAnnotation[] points\nfoxglove_msgs/TextAnnotation[] texts\n",
        sep!("foxglove_msgs/CircleAnnotation"),
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nfloat64 diameter\nfloat64 thickness\n",
        "foxglove_msgs/Color fill_color\nfoxglove_msgs/Color outline_color\n",
        sep!("builtin_interfaces/Time"),
        "int32 sec\nuint32 nanosec\n",
        sep!("foxglove_msgs/Point2"),
        "float64 x\nfloat64 y\n",
        sep!("foxglove_msgs/Color"),
        "float64 r\nfloat64 g\nfloat64 b\nfloat64 a\n",
        sep!("foxglove_msgs/PointsAnnotation"),
        "builtin_interfaces/Time timestamp\nuint8 UNKNOWN=0\nuint8 POINTS=1\nuint8 LINE_LOOP=2\nuint8 LINE_STRIP=3\n",
        "uint8 LINE_LIST=4\nuint8 type\nfoxglove_msgs/Point2[] points\nfoxglove_msgs/Color outline_color\n",
        "foxglove_msgs/Color[] outline_colors\nfoxglove_msgs/Color fill_color\nfloat64 thickness\n",
        sep!("foxglove_msgs/TextAnnotation"),
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nstring text\nfloat64 font_size\n",
        "foxglove_msgs/Color text_color\nfoxglove_msgs/Color background_color\n"
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decision_round_trips() {
        let d = DecisionMsg {
            stamp: Time { sec: 5, nanosec: 7 },
            kind: "command".into(),
            state: "releasing".into(),
            command: "RELEASE".into(),
            trial: 2,
            probabilities: [0.9, 0.02, 0.02, 0.02, 0.02, 0.02],
            has_vision: true,
            grasped: true,
            fingertips: vec![FingertipMsg {
                kind: "thumb".into(),
                score: 0.8,
                bbox: [1.0, 2.0, 3.0, 4.0],
                has_position: true,
                position_m: [0.1, 0.2, 0.3],
            }],
            latency_ms: 1.5,
            ..DecisionMsg::default()
        };
        let bytes = d.encode().unwrap();
        assert_eq!(DecisionMsg::decode(&bytes).unwrap(), d);
        let s = StateMsg {
            stamp: Time { sec: 1, nanosec: 2 },
            state: "fault".into(),
            code: 5,
            fault: "torque-stale".into(),
        };
        assert_eq!(StateMsg::decode(&s.encode().unwrap()).unwrap(), s);
    }

    #[test]
    fn schemas_list_each_dependency_once() {
        let sep = "=".repeat(80);
        for schema in
            [DecisionMsg::SCHEMA, StateMsg::SCHEMA, TorqueVerdictMsg::SCHEMA, ImageAnnotationsMsg::SCHEMA]
        {
            let deps: Vec<&str> = schema.lines().filter(|l| l.starts_with("MSG: ")).collect();
            let mut unique = deps.clone();
            unique.sort();
            unique.dedup();
            assert_eq!(deps.len(), unique.len(), "{schema}");
            assert_eq!(schema.matches(&sep).count(), deps.len());
        }
    }
}
