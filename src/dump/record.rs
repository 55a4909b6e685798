//! `handover record`: the configured sources into a dump, as a lab records
//! its sessions. Torques as sensor_msgs/msg/JointState, trial annotations
//! and (for the scripted camera, which has no pixels) grasp verdicts as
//! std_msgs/msg/String JSON. lz4 chunks, flushed at least once a second, so
//! a recorder that is killed loses at most the last second.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crossbeam_channel::{bounded, RecvTimeoutError};

use crate::config::Config;
use crate::domain::TorqueSample;
use crate::dump::file::{DumpError, DumpWriter, Encoding};
use crate::msgs::ros2::{Header, JointState, RosMessage, StringMsg, Time};
use crate::msgs::trial::{TrialAnnotation, VisionRecord};
use crate::sources::{next_torque_data, next_verdict, TorqueItem, TorqueSource, VisionItem, VisionSource};
use crate::time::{Clock, Timestamp};

/// Counts of what was recorded.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordSummary {
    pub joint_states: u64,
    pub trials: u64,
    pub vision: u64,
    /// Colour + depth frame pairs (each with a CameraInfo).
    pub frames: u64,
}

#[allow(clippy::large_enum_variant)] // one per message on the recorder's own channel
enum Item {
    Torque(TorqueItem),
    Vision(crate::domain::VisionVerdict),
}

/// A dump being written with the session topics: joint states, trial
/// annotations, recorded grasp verdicts and (optionally) camera images.
pub(crate) struct SessionWriter {
    w: DumpWriter,
    joint_states: u16,
    trial: u16,
    vision: u16,
    /// Colour, depth and camera-info channels, when frames are written.
    images: Option<(u16, u16, u16)>,
    names: Vec<String>,
    buf: Vec<u8>,
    summary: RecordSummary,
}

impl SessionWriter {
    pub(crate) fn create(config: &Config, out: &Path, images: bool) -> Result<Self, DumpError> {
        use crate::msgs::ros2::{CameraInfo, Image};
        let mut w = DumpWriter::create(out, Duration::from_secs(1))?;
        let t = &config.topics;
        let joint_states =
            w.channel(&t.joint_states, JointState::NAME, JointState::SCHEMA, Encoding::Ros2)?;
        let trial = w.channel(&t.trial, StringMsg::NAME, StringMsg::SCHEMA, Encoding::Ros2)?;
        let vision = w.channel(&t.vision_verdicts, StringMsg::NAME, StringMsg::SCHEMA, Encoding::Ros2)?;
        let images = if images {
            Some((
                w.channel(&t.color, Image::NAME, Image::SCHEMA, Encoding::Ros2)?,
                w.channel(&t.depth, Image::NAME, Image::SCHEMA, Encoding::Ros2)?,
                w.channel(&t.camera_info, CameraInfo::NAME, CameraInfo::SCHEMA, Encoding::Ros2)?,
            ))
        } else {
            None
        };
        Ok(SessionWriter {
            w,
            joint_states,
            trial,
            vision,
            images,
            names: config.torque.joint_names.to_vec(),
            buf: Vec::with_capacity(300 * 300 * 3 + 256),
            summary: RecordSummary::default(),
        })
    }

    fn put<M: RosMessage>(&mut self, channel: u16, ns: u64, msg: &M) -> Result<(), DumpError> {
        self.buf.clear();
        msg.encode_into(&mut self.buf).map_err(|e| DumpError::Format {
            file: self.w.path().to_path_buf(),
            message: format!("cannot encode: {e}"),
        })?;
        self.w.write(channel, ns, &self.buf)
    }

    /// One JointState: efforts and, where known, positions.
    pub(crate) fn torque(&mut self, ns: u64, sample: &TorqueSample) -> Result<(), DumpError> {
        let msg = JointState {
            header: Header { stamp: ros_time(ns), frame_id: String::new() },
            name: self.names.clone(),
            position: sample.positions_rad.map_or_else(Vec::new, |p| p.to_vec()),
            velocity: vec![],
            effort: sample.torques_nm.to_vec(),
        };
        self.put(self.joint_states, ns, &msg)?;
        self.summary.joint_states += 1;
        Ok(())
    }

    pub(crate) fn trial(&mut self, a: &TrialAnnotation) -> Result<(), DumpError> {
        let msg = StringMsg { data: serde_json::to_string(a).unwrap_or_default() };
        self.put(self.trial, a.start_ns, &msg)?;
        self.summary.trials += 1;
        Ok(())
    }

    pub(crate) fn vision(&mut self, r: &VisionRecord) -> Result<(), DumpError> {
        let msg = StringMsg { data: serde_json::to_string(r).unwrap_or_default() };
        self.put(self.vision, r.frame_ns, &msg)?;
        self.summary.vision += 1;
        Ok(())
    }

    /// One colour frame (rgb8) and one depth frame (16UC1 little-endian),
    /// each `(width, height, bytes)`; the sizes may differ (depth aligned to
    /// colour at another resolution).
    pub(crate) fn frames(
        &mut self,
        ns: u64,
        rgb: (u32, u32, &[u8]),
        depth: (u32, u32, &[u8]),
    ) -> Result<(), DumpError> {
        use crate::msgs::ros2::Image;
        let Some((color, depth_ch, _)) = self.images else { return Ok(()) };
        for (ch, encoding, (width, height, data), bpp) in
            [(color, "rgb8", rgb, 3u32), (depth_ch, "16UC1", depth, 2u32)]
        {
            let img = Image {
                header: Header { stamp: ros_time(ns), frame_id: "camera_color_frame".into() },
                height,
                width,
                encoding,
                is_bigendian: 0,
                step: width * bpp,
                data,
            };
            self.put(ch, ns, &img)?;
        }
        self.summary.frames += 1;
        Ok(())
    }

    /// The colour camera's calibration (pinhole, zero distortion), as a
    /// driver publishes it beside every frame.
    pub(crate) fn camera_info(
        &mut self,
        ns: u64,
        width: u32,
        height: u32,
        k: [f64; 9],
    ) -> Result<(), DumpError> {
        use crate::msgs::ros2::CameraInfo;
        let Some((_, _, info)) = self.images else { return Ok(()) };
        let msg = CameraInfo {
            header: Header { stamp: ros_time(ns), frame_id: "camera_color_frame".into() },
            height,
            width,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k,
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0],
            ..CameraInfo::default()
        };
        self.put(info, ns, &msg)
    }

    pub(crate) fn finish(self) -> Result<RecordSummary, DumpError> {
        self.w.finish()?;
        Ok(self.summary)
    }
}

/// Records until `stop` is set or the torque source ends. `to_log_ns` maps
/// the sources' clock to log time (Unix nanoseconds for a live recording).
pub fn record(
    config: &Config,
    out: &Path,
    mut torque: Box<dyn TorqueSource>,
    mut vision: Box<dyn VisionSource>,
    to_log_ns: Arc<dyn Fn(Timestamp) -> u64 + Send + Sync>,
    stop: Arc<AtomicBool>,
) -> Result<RecordSummary, DumpError> {
    let mut session = SessionWriter::create(config, out, false)?;
    let (tx, rx) = bounded::<Item>(1024);
    let torque_thread = {
        let (tx, stop) = (tx.clone(), stop.clone());
        std::thread::spawn(move || {
            while let Some(item) = torque.next(&stop) {
                if tx.send(Item::Torque(item)).is_err() {
                    break;
                }
            }
        })
    };
    let vision_thread = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            while let Some(item) = vision.next(&stop) {
                let VisionItem::Verdict(v) = item else { continue };
                if tx.send(Item::Vision(v)).is_err() {
                    break;
                }
            }
        })
    };
    let result = (|| -> Result<(), DumpError> {
        loop {
            let item = match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(i) => i,
                Err(RecvTimeoutError::Timeout) if !stop.load(Ordering::Relaxed) => continue,
                Err(_) => break,
            };
            match item {
                Item::Torque(TorqueItem::Sample(s)) => session.torque(to_log_ns(s.time), &s)?,
                Item::Torque(TorqueItem::Trial(m)) => {
                    session.trial(&TrialAnnotation::from_marker(&m, "scripted", |t| to_log_ns(t)))?
                }
                Item::Vision(v) => session.vision(&VisionRecord::from_verdict(&v, |t| to_log_ns(t)))?,
                Item::Torque(TorqueItem::Idle) => {}
                // Not recorded as a joint state: a replay would take it for data.
                Item::Torque(TorqueItem::ArmFault(_)) => {}
            }
        }
        Ok(())
    })();
    stop.store(true, Ordering::Relaxed);
    drop(rx);
    let _ = torque_thread.join();
    let _ = vision_thread.join();
    // Whatever happened, close the file properly: what was written stays readable.
    let finished = session.finish();
    result?;
    finished
}

fn ros_time(ns: u64) -> Time {
    Time::from_nanos(i64::try_from(ns).unwrap_or(i64::MAX)).unwrap_or_default()
}

/// Log time for live recordings: Unix nanoseconds, anchored once at start.
pub fn unix_log_time(clock: &dyn Clock) -> Arc<dyn Fn(Timestamp) -> u64 + Send + Sync> {
    let unix_now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0);
    let offset = unix_now.saturating_sub(clock.now().as_nanos());
    Arc::new(move |t: Timestamp| offset.saturating_add(t.as_nanos()))
}

/// Synthetic camera frames for [`write_scripted_dump`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Frames {
    /// No images: torques, trials and grasp verdicts only.
    None,
    /// A gradient scene (compresses well, small files).
    Gradient,
    /// Seeded noise, as incompressible as real camera data gets: the worst
    /// case for a decoding benchmark.
    Noise,
}

/// Writes the scripted sources' first `seconds` straight into a dump, in
/// log-time order, without pacing: the same bytes for the same config and
/// `start_ns`. For tests, benchmarks and examples; `frames` adds 300x300
/// rgb8 colour and 16UC1 depth frames with every vision verdict.
pub fn write_scripted_dump(
    config: &Config,
    out: &Path,
    seconds: f64,
    start_ns: u64,
    frames: Frames,
) -> Result<RecordSummary, DumpError> {
    use crate::sources::pacer::Pacer;
    use crate::sources::scripted::{ScriptedTorque, ScriptedVision};
    let origin = Timestamp::from_nanos(start_ns);
    let s = &config.sources.scripted;
    let torque_period = config.torque.period_ns();
    let vision_period = config.vision.period_ns();
    let mut torque = ScriptedTorque::new(s, Pacer::unpaced(origin, torque_period), origin);
    let mut vision = ScriptedVision::new(s, Pacer::unpaced(origin, vision_period), origin);
    let never = AtomicBool::new(false);
    let end_ns = start_ns.saturating_add((seconds * 1e9) as u64);
    let mut session = SessionWriter::create(config, out, frames != Frames::None)?;
    let scenes = [synthetic_frames(frames, 1), synthetic_frames(frames, 2)];
    let mut frame_index = 0usize;
    let mut next_torque = next_torque_data(&mut torque, &never);
    let mut next_vision = next_verdict(&mut vision, &never);
    loop {
        let t_torque = match &next_torque {
            Some(TorqueItem::Sample(s)) => s.time.as_nanos(),
            Some(TorqueItem::Trial(m)) => m.start.as_nanos(),
            Some(TorqueItem::Idle | TorqueItem::ArmFault(_)) | None => u64::MAX,
        };
        let t_vision = next_vision.as_ref().map_or(u64::MAX, |v| v.frame_time.as_nanos());
        if t_torque.min(t_vision) >= end_ns {
            break;
        }
        if t_torque <= t_vision {
            match next_torque.take() {
                Some(TorqueItem::Sample(s)) => session.torque(t_torque, &s)?,
                Some(TorqueItem::Trial(m)) => {
                    session.trial(&TrialAnnotation::from_marker(&m, "scripted", |t| t.as_nanos()))?
                }
                Some(TorqueItem::Idle | TorqueItem::ArmFault(_)) | None => {}
            }
            next_torque = next_torque_data(&mut torque, &never);
        } else if let Some(v) = next_vision.take() {
            session.vision(&VisionRecord::from_verdict(&v, |t| t.as_nanos()))?;
            let (side, rgb, depth) = &scenes[frame_index % 2];
            frame_index += 1;
            session.frames(t_vision, (*side, *side, rgb), (*side, *side, depth))?;
            next_vision = next_verdict(&mut vision, &never);
        }
    }
    session.finish()
}

/// A 300x300 test scene: a colour gradient (or noise) and a 0.4 m plane
/// with a closer square in depth (plus noise).
fn synthetic_frames(frames: Frames, seed: u64) -> (u32, Vec<u8>, Vec<u8>) {
    let side = 300u32;
    let n = (side * side) as usize;
    let mut rgb = Vec::with_capacity(n * 3);
    let mut depth = Vec::with_capacity(n * 2);
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut noise = move || {
        // xorshift64: cheap, seeded, incompressible enough for lz4.
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for y in 0..side {
        for x in 0..side {
            let near = (100..200).contains(&x) && (100..200).contains(&y);
            let mut mm: u16 = if near { 300 } else { 400 };
            if frames == Frames::Noise {
                let r = noise();
                rgb.extend_from_slice(&[r as u8, (r >> 8) as u8, (r >> 16) as u8]);
                mm += (r >> 24) as u16 % 16;
            } else {
                let g = ((x + y) % 256) as u8;
                rgb.extend_from_slice(&[g, g / 2, 255 - g]);
            }
            depth.extend_from_slice(&mm.to_le_bytes());
        }
    }
    (side, rgb, depth)
}
