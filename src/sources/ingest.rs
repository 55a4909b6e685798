//! One ingest path for the live ROS 2 source (`sources/ros2.rs`) and for
//! replay (`runtime/replay.rs`): what a decoded message becomes, with the
//! same rules in both.
//!
//! - [`JointIngest`]: a JointState reduced to the model's rate by its stamp
//!   (`stamps::StampDecimator`), a stamp that goes back sent no later than
//!   the last sample (so the ring refuses it), the joints matched by name.
//! - [`CameraIngest`]: colour and depth images checked (encodings, little
//!   endian) and paired into one capture by `pairing::FramePairing`, the
//!   camera's CameraInfo turned into the pipeline's intrinsics, and each
//!   capture through the vision pipeline once.
//!
//! The callers differ only where their worlds do: which clock a message's
//! time is on (live: its stamp mapped onto the controller's clock; replay:
//! its log time), and what a bad message does (live: a fault and a log
//! line, the stream goes on; replay: the dump is malformed, an error naming
//! the message). `tests/dump.rs` feeds the same messages through both.

use crate::camera::Intrinsics;
use crate::domain::{TorqueSample, VisionVerdict, JOINTS};
use crate::msgs::ros2::{CameraInfo, Image, JointReading, JointState};
use crate::sources::pairing::{FramePairing, Half, Pairing};
use crate::sources::stamps::{StampDecimator, StampDecision};
use crate::time::Timestamp;
use crate::vision::{ColorEncoding, ColorFrame, DepthEncoding, DepthFrame, VisionPipeline};

/// Joint states into torque samples at the model's rate.
pub struct JointIngest {
    names: [String; JOINTS],
    decimator: StampDecimator,
    last_sent: Option<Timestamp>,
}

/// A joint state kept for the model: when, and its joints (or why they
/// could not be read: a bad sample, which the caller turns into a fault).
#[derive(Clone, Debug, PartialEq)]
pub struct JointIngested {
    pub time: Timestamp,
    pub reading: Result<JointReading, String>,
}

impl JointIngested {
    /// The sample for the ring; unreadable joints become NaN torques,
    /// which the intake refuses as bad data.
    pub fn sample(&self) -> TorqueSample {
        match &self.reading {
            Ok(r) => TorqueSample {
                time: self.time,
                torques_nm: r.torques_nm,
                positions_rad: r.positions_rad,
                tool_wrench: None,
            },
            Err(_) => TorqueSample {
                time: self.time,
                torques_nm: [f64::NAN; JOINTS],
                positions_rad: None,
                tool_wrench: None,
            },
        }
    }
}

impl JointIngest {
    pub fn new(names: [String; JOINTS], period_ns: u64) -> Self {
        JointIngest { names, decimator: StampDecimator::new(period_ns), last_sent: None }
    }

    /// `js` stamped `stamp_ns` (on any line; only differences count), at
    /// `time` on the caller's clock: `None` when it falls between the
    /// model's samples.
    pub fn offer(&mut self, js: &JointState, stamp_ns: u64, time: Timestamp) -> Option<JointIngested> {
        let time = match self.decimator.offer(stamp_ns) {
            StampDecision::Skip => return None,
            StampDecision::Take => time,
            StampDecision::Backwards => self.last_sent.map_or(time, |l| l.min(time)),
        };
        self.last_sent = Some(time);
        Some(JointIngested { time, reading: js.joints_by_name(&self.names) })
    }

    /// The last time handed on (a message that cannot be decoded at all is
    /// a bad sample at this time).
    pub fn last_sent(&self) -> Option<Timestamp> {
        self.last_sent
    }
}

/// One held image: its bytes (a buffer refilled, so that a long stream
/// does not allocate per frame) and what they hold.
struct Held<E> {
    data: Vec<u8>,
    meta: Option<HeldMeta<E>>,
}

impl<E> Held<E> {
    fn empty() -> Self {
        Held { data: Vec::new(), meta: None }
    }
}

#[derive(Clone, Copy)]
struct HeldMeta<E> {
    width: u32,
    height: u32,
    step: usize,
    encoding: E,
    /// The capture's time on the caller's clock, and when it arrived.
    frame_time: Timestamp,
    arrival: Timestamp,
}

/// Colour and depth images into vision verdicts, one per capture.
pub struct CameraIngest {
    pairing: FramePairing,
    color: Held<ColorEncoding>,
    depth: Held<DepthEncoding>,
    intrinsics: Option<Intrinsics>,
}

impl CameraIngest {
    /// `pair_tolerance_ns`: how far apart a capture's two stamps may lie.
    pub fn new(pair_tolerance_ns: u64) -> Self {
        CameraIngest {
            pairing: FramePairing::new(pair_tolerance_ns),
            color: Held::empty(),
            depth: Held::empty(),
            intrinsics: None,
        }
    }

    /// The camera's own intrinsics replace the configured ones; returns
    /// them when they changed (an unset CameraInfo changes nothing).
    pub fn camera_info(&mut self, info: &CameraInfo, pipeline: &mut VisionPipeline) -> Option<Intrinsics> {
        let k = info.intrinsics().filter(|&k| self.intrinsics != Some(k))?;
        pipeline.set_intrinsics(k);
        self.intrinsics = Some(k);
        Some(k)
    }

    /// Holds `img` as the newest image of its stream (`frame_time`: the
    /// capture on the caller's clock; `arrival`: when it came). Refuses an
    /// image the pipeline cannot read. Call [`resolve`](Self::resolve) to
    /// decide what to do with the halves held.
    pub fn hold(
        &mut self,
        half: Half,
        img: &Image<'_>,
        frame_time: Timestamp,
        arrival: Timestamp,
    ) -> Result<(), String> {
        img.validate().map_err(|e| format!("malformed Image: {e}"))?;
        if img.is_bigendian != 0 {
            return Err("big-endian images are not supported".to_string());
        }
        let (width, height, step) = (img.width, img.height, img.step as usize);
        match half {
            Half::Color => {
                let encoding = ColorEncoding::from_ros(img.encoding)
                    .ok_or_else(|| format!("colour encoding {:?} (rgb8 or bgr8)", img.encoding))?;
                refill(&mut self.color.data, img.data);
                self.color.meta = Some(HeldMeta { width, height, step, encoding, frame_time, arrival });
            }
            Half::Depth => {
                let encoding = DepthEncoding::from_ros(img.encoding)
                    .ok_or_else(|| format!("depth encoding {:?} (16UC1 or 32FC1)", img.encoding))?;
                refill(&mut self.depth.data, img.data);
                self.depth.meta = Some(HeldMeta { width, height, step, encoding, frame_time, arrival });
            }
        }
        self.pairing.hold(half, img.header.stamp.as_nanos());
        Ok(())
    }

    /// The verdict of the held pair when it is one capture (each capture
    /// once); `None` while a half is missing or after dropping a stale one.
    /// A frame the pipeline refuses gives an error and no verdict: vision
    /// goes stale and the FSM holds.
    pub fn resolve(&mut self, pipeline: &mut VisionPipeline) -> Option<Result<VisionVerdict, String>> {
        match self.pairing.resolve() {
            Pairing::Incomplete => return None,
            Pairing::Stale(Half::Color) => {
                self.color.meta = None;
                return None;
            }
            Pairing::Stale(Half::Depth) => {
                self.depth.meta = None;
                return None;
            }
            Pairing::Matched => {}
        }
        let (c, d) = (self.color.meta.take()?, self.depth.meta.take()?);
        let color = ColorFrame {
            width: c.width,
            height: c.height,
            step: c.step,
            encoding: c.encoding,
            data: &self.color.data,
        };
        let depth = DepthFrame {
            width: d.width,
            height: d.height,
            step: d.step,
            encoding: d.encoding,
            data: &self.depth.data,
        };
        Some(
            pipeline
                .process(&color, &depth, c.frame_time)
                .map(|v| v.received_at(c.arrival.max(d.arrival)))
                .map_err(|e| format!("vision stage: {e}")),
        )
    }
}

fn refill(buf: &mut Vec<u8>, bytes: &[u8]) {
    buf.clear();
    buf.extend_from_slice(bytes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::ros2::{Header, Time};

    fn joint_state(stamp_ns: i64, names: &[String; JOINTS]) -> JointState {
        JointState {
            header: Header { stamp: Time::from_nanos(stamp_ns).unwrap(), frame_id: String::new() },
            name: names.to_vec(),
            position: vec![0.1; JOINTS],
            velocity: vec![],
            effort: (0..JOINTS).map(|j| j as f64).collect(),
        }
    }

    #[test]
    fn joint_states_are_decimated_by_stamp_matched_by_name_and_never_go_back() {
        let names: [String; JOINTS] = std::array::from_fn(|j| format!("joint_{}", j + 1));
        let mut ingest = JointIngest::new(names.clone(), 25_000_000);
        let at = Timestamp::from_nanos;
        // A 1 kHz stream into a 40 Hz model: one in 25.
        let kept: Vec<_> = (0..100)
            .filter_map(|i| {
                ingest.offer(
                    &joint_state(i * 1_000_000, &names),
                    i as u64 * 1_000_000,
                    at(i as u64 * 1_000_000),
                )
            })
            .collect();
        assert_eq!(kept.len(), 4);
        assert_eq!(kept[1].time, at(25_000_000));
        assert_eq!(kept[0].sample().torques_nm[6], 6.0);
        // A stamp that goes back is sent no later than the last sample.
        let back = ingest.offer(&joint_state(10_000_000, &names), 10_000_000, at(200_000_000)).unwrap();
        assert_eq!(back.time, at(75_000_000));
        // Another arm's joints: a bad sample, NaN for the ring.
        let mut other = joint_state(300_000_000, &names);
        other.name[3] = "elbow".into();
        let bad = ingest.offer(&other, 300_000_000, at(300_000_000)).unwrap();
        assert!(bad.reading.is_err() && bad.sample().torques_nm.iter().all(|v| v.is_nan()));
    }
}
