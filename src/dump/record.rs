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
use crate::dump::file::{DumpError, DumpWriter, Encoding};
use crate::dump::ros2::{Header, JointState, RosMessage, StringMsg, Time};
use crate::dump::trial::{TrialAnnotation, VisionRecord};
use crate::sources::{TorqueItem, TorqueSource, VisionSource};
use crate::time::{Clock, Timestamp};

/// Counts of what was recorded.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordSummary {
    pub joint_states: u64,
    pub trials: u64,
    pub vision: u64,
}

#[allow(clippy::large_enum_variant)] // one per message on the recorder's own channel
enum Item {
    Torque(TorqueItem),
    Vision(crate::domain::VisionVerdict),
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
    let mut w = DumpWriter::create(out, Duration::from_secs(1))?;
    let t = &config.topics;
    let js_ch = w.channel(&t.joint_states, JointState::NAME, JointState::SCHEMA, Encoding::Ros2)?;
    let trial_ch = w.channel(&t.trial, StringMsg::NAME, StringMsg::SCHEMA, Encoding::Ros2)?;
    let vision_ch = w.channel(&t.vision_verdicts, StringMsg::NAME, StringMsg::SCHEMA, Encoding::Ros2)?;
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
            while let Some(v) = vision.next(&stop) {
                if tx.send(Item::Vision(v)).is_err() {
                    break;
                }
            }
        })
    };
    let mut summary = RecordSummary::default();
    let mut buf = Vec::with_capacity(256);
    let names: Vec<String> = config.torque.joint_names.to_vec();
    let result = (|| -> Result<(), DumpError> {
        loop {
            let item = match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(i) => i,
                Err(RecvTimeoutError::Timeout) if !stop.load(Ordering::Relaxed) => continue,
                Err(_) => break,
            };
            buf.clear();
            let encode_err = |e: crate::dump::cdr::CdrEncodeError| DumpError::Format {
                file: out.to_path_buf(),
                message: format!("cannot encode: {e}"),
            };
            match item {
                Item::Torque(TorqueItem::Sample(s)) => {
                    let ns = to_log_ns(s.time);
                    let msg = JointState {
                        header: Header { stamp: ros_time(ns), frame_id: String::new() },
                        name: names.clone(),
                        position: vec![],
                        velocity: vec![],
                        effort: s.torques_nm.to_vec(),
                    };
                    msg.encode_into(&mut buf).map_err(encode_err)?;
                    w.write(js_ch, ns, &buf)?;
                    summary.joint_states += 1;
                }
                Item::Torque(TorqueItem::Trial(m)) => {
                    let a = TrialAnnotation::from_marker(&m, "scripted", |t| to_log_ns(t));
                    let msg = StringMsg { data: serde_json::to_string(&a).unwrap_or_default() };
                    msg.encode_into(&mut buf).map_err(encode_err)?;
                    w.write(trial_ch, a.start_ns, &buf)?;
                    summary.trials += 1;
                }
                Item::Vision(v) => {
                    let r = VisionRecord::from_verdict(&v, |t| to_log_ns(t));
                    let msg = StringMsg { data: serde_json::to_string(&r).unwrap_or_default() };
                    msg.encode_into(&mut buf).map_err(encode_err)?;
                    w.write(vision_ch, r.frame_ns, &buf)?;
                    summary.vision += 1;
                }
            }
        }
        Ok(())
    })();
    stop.store(true, Ordering::Relaxed);
    drop(rx);
    let _ = torque_thread.join();
    let _ = vision_thread.join();
    // Whatever happened, close the file properly: what was written stays readable.
    let finished = w.finish();
    result?;
    finished?;
    Ok(summary)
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
    let images = frames != Frames::None;
    use crate::dump::ros2::Image;
    use crate::sources::scripted::{Pacer, ScriptedTorque, ScriptedVision};
    let origin = Timestamp::from_nanos(start_ns);
    let s = &config.sources.scripted;
    let torque_period = config.torque.period_ns();
    let vision_period = (1e9 / config.vision.rate_hz).round() as u64;
    let mut torque = ScriptedTorque::new(s, Pacer::unpaced(origin, torque_period), origin);
    let mut vision = ScriptedVision::new(s, Pacer::unpaced(origin, vision_period), origin);
    let never = AtomicBool::new(false);
    let end_ns = start_ns.saturating_add((seconds * 1e9) as u64);
    let mut w = DumpWriter::create(out, Duration::from_secs(1))?;
    let t = &config.topics;
    let js_ch = w.channel(&t.joint_states, JointState::NAME, JointState::SCHEMA, Encoding::Ros2)?;
    let trial_ch = w.channel(&t.trial, StringMsg::NAME, StringMsg::SCHEMA, Encoding::Ros2)?;
    let vision_ch = w.channel(&t.vision_verdicts, StringMsg::NAME, StringMsg::SCHEMA, Encoding::Ros2)?;
    let (color_ch, depth_ch) = if images {
        (
            Some(w.channel(&t.color, Image::NAME, Image::SCHEMA, Encoding::Ros2)?),
            Some(w.channel(&t.depth, Image::NAME, Image::SCHEMA, Encoding::Ros2)?),
        )
    } else {
        (None, None)
    };
    let scenes = [synthetic_frames(frames, 1), synthetic_frames(frames, 2)];
    let mut frame_index = 0usize;
    let mut summary = RecordSummary::default();
    let mut buf = Vec::with_capacity(300 * 300 * 3 + 256);
    let mut next_torque = torque.next(&never);
    let mut next_vision = vision.next(&never);
    let encode_err = |e: crate::dump::cdr::CdrEncodeError| DumpError::Format {
        file: out.to_path_buf(),
        message: format!("cannot encode: {e}"),
    };
    loop {
        let t_torque = match &next_torque {
            Some(TorqueItem::Sample(s)) => s.time.as_nanos(),
            Some(TorqueItem::Trial(m)) => m.start.as_nanos(),
            None => u64::MAX,
        };
        let t_vision = next_vision.as_ref().map_or(u64::MAX, |v| v.frame_time.as_nanos());
        if t_torque.min(t_vision) >= end_ns {
            break;
        }
        buf.clear();
        if t_torque <= t_vision {
            match next_torque.take() {
                Some(TorqueItem::Sample(s)) => {
                    let msg = JointState {
                        header: Header { stamp: ros_time(t_torque), frame_id: String::new() },
                        name: config.torque.joint_names.to_vec(),
                        position: vec![],
                        velocity: vec![],
                        effort: s.torques_nm.to_vec(),
                    };
                    msg.encode_into(&mut buf).map_err(encode_err)?;
                    w.write(js_ch, t_torque, &buf)?;
                    summary.joint_states += 1;
                }
                Some(TorqueItem::Trial(m)) => {
                    let a = TrialAnnotation::from_marker(&m, "scripted", |t| t.as_nanos());
                    let msg = StringMsg { data: serde_json::to_string(&a).unwrap_or_default() };
                    msg.encode_into(&mut buf).map_err(encode_err)?;
                    w.write(trial_ch, t_torque, &buf)?;
                    summary.trials += 1;
                }
                None => {}
            }
            next_torque = torque.next(&never);
        } else if let Some(v) = next_vision.take() {
            let r = VisionRecord::from_verdict(&v, |t| t.as_nanos());
            let msg = StringMsg { data: serde_json::to_string(&r).unwrap_or_default() };
            msg.encode_into(&mut buf).map_err(encode_err)?;
            w.write(vision_ch, t_vision, &buf)?;
            summary.vision += 1;
            if let (Some(c), Some(d)) = (color_ch, depth_ch) {
                let (side, rgb, depth) = &scenes[frame_index % 2];
                let side = *side;
                frame_index += 1;
                for (ch, encoding, data, bpp) in [(c, "rgb8", rgb, 3u32), (d, "16UC1", depth, 2u32)] {
                    buf.clear();
                    let img = Image {
                        header: Header { stamp: ros_time(t_vision), frame_id: "camera_color_frame".into() },
                        height: side,
                        width: side,
                        encoding,
                        is_bigendian: 0,
                        step: side * bpp,
                        data,
                    };
                    img.encode_into(&mut buf).map_err(encode_err)?;
                    w.write(ch, t_vision, &buf)?;
                }
            }
            next_vision = vision.next(&never);
        }
    }
    w.finish()?;
    Ok(summary)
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
