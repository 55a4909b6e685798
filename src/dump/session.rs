//! A simulated session written as a dump: joint states at the configured
//! rate, trial annotations, the ground-truth grasp state and, optionally,
//! the rendered frames. The simulator makes the timeline; this writes it.

use std::path::Path;

use crate::config::Config;
use crate::domain::TorqueSample;
use crate::dump::file::DumpError;
use crate::dump::record::{RecordSummary, SessionWriter};
use crate::msgs::trial::{Expected, TrialAnnotation, VisionRecord};
use crate::sim::images::{FrameRef, RenderedSet};
use crate::sim::receiver::subject_name;
use crate::sim::render::scene::Renderer;
use crate::sim::render::Camera;
use crate::sim::session::Session;
use crate::sim::{images, SimError};
use crate::time::Timestamp;

/// Why a session could not be written: the simulator or the file.
#[derive(Debug, thiserror::Error)]
pub enum SessionDumpError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Dump(#[from] DumpError),
}

impl From<crate::arm::ArmError> for SessionDumpError {
    fn from(e: crate::arm::ArmError) -> Self {
        SessionDumpError::Sim(e.into())
    }
}

/// Writes a session as a dump: joint states at the configured rate, trial
/// annotations (subject `evaluation-07` etc.) and the ground-truth grasp
/// state at the vision rate. Log time starts at `start_ns`.
pub fn write_session_dump(
    config: &Config,
    session: &Session,
    out: &Path,
    start_ns: u64,
) -> Result<RecordSummary, SessionDumpError> {
    write_session_dump_with(config, session, out, start_ns, None, |_| {})
}

/// Where a dump's camera frames come from.
#[derive(Clone, Copy)]
pub enum FrameSource<'a> {
    /// The ray caster draws each frame.
    Render(&'a Renderer),
    /// A second renderer drew them from the session's scene description
    /// (`sim::images::RenderedSet`): same topics, CameraInfo and stamps.
    Files(&'a RenderedSet, Camera),
}

/// Camera frames for [`write_session_dump_with`]: where they come from and
/// how many threads make them (the output does not depend on it).
#[derive(Clone, Copy)]
pub struct DumpFrames<'a> {
    pub source: FrameSource<'a>,
    pub threads: usize,
}

impl<'a> DumpFrames<'a> {
    pub fn rendered(renderer: &'a Renderer, threads: usize) -> Self {
        DumpFrames { source: FrameSource::Render(renderer), threads }
    }

    /// Frame `f`'s camera, colour (rgb8) and depth (mm).
    fn images(&self, f: &FrameRef<'_>) -> Result<(Camera, Vec<u8>, Vec<u16>), SessionDumpError> {
        match self.source {
            FrameSource::Render(r) => {
                let frame = r.frame(f.trial, f.t_s, f.index).0;
                Ok((frame.camera, frame.rgb, frame.depth_mm))
            }
            FrameSource::Files(set, camera) => {
                let (rgb, depth) = set.images(f, &camera).map_err(SimError::from)?;
                Ok((camera, rgb, depth))
            }
        }
    }
}

/// [`write_session_dump`], optionally with the rendered colour (rgb8) and
/// depth (16UC1) images and a CameraInfo at every vision frame, on the
/// configured topics. `progress` is told the number of frames written.
pub fn write_session_dump_with(
    config: &Config,
    session: &Session,
    out: &Path,
    start_ns: u64,
    frames: Option<DumpFrames<'_>>,
    mut progress: impl FnMut(u64),
) -> Result<RecordSummary, SessionDumpError> {
    let mut w = SessionWriter::create(config, out, frames.is_some())?;
    let torque_period_ns = config.torque.period_ns();
    let vision_period_ns = config.vision.period_ns();
    let end_ns = (session.duration_s() * 1e9) as u64;
    let ns_s = |ns: u64| ns as f64 * 1e-9;
    let frame_count =
        if frames.is_some() { images::camera_frame_count(session, vision_period_ns) as usize } else { 0 };
    let render =
        |n: usize| frames.map(|f| f.images(&images::camera_frame(session, vision_period_ns, n as u64)));
    let threads = frames.map_or(1, |f| f.threads);
    images::ordered(frame_count, threads, render, |next_frame| -> Result<RecordSummary, SessionDumpError> {
        let (mut next_torque, mut next_vision, mut next_trial) = (0u64, 0u64, 0usize);
        let (mut index, mut frame_index) = (0u64, 0u64);
        loop {
            let trial_ns =
                session.trials.get(next_trial).map_or(u64::MAX, |t| (t.start_s * 1e9).round() as u64);
            let t = next_torque.min(next_vision).min(trial_ns);
            if t >= end_ns {
                break;
            }
            if t == trial_ns {
                let tr = &session.trials[next_trial];
                let tl = tr.timeline;
                let at = |s: f64| start_ns + ((tr.start_s + s) * 1e9).round() as u64;
                w.trial(&TrialAnnotation {
                    trial: tr.index,
                    subject: subject_name(&tr.subject),
                    action: tr.action,
                    start_ns: at(0.0),
                    action_start_ns: at(tl.action_start_s()),
                    end_ns: at(tl.len_s()),
                    contact_ns: tr.contact_s().map(at),
                    force_onset_ns: tr.force_onset_s().map(at),
                    peak_force_n: session.peak_receiver_force_n(tr),
                    object_mass_kg: Some(session.setups[tr.setup].object.mass_kg),
                    expected: if tr.action.is_receiving() { Expected::Release } else { Expected::Hold },
                })?;
                next_trial += 1;
            } else if t == next_torque {
                let sample = TorqueSample {
                    time: Timestamp::from_nanos(start_ns + t),
                    torques_nm: session.measured_torques(ns_s(t), index)?,
                    positions_rad: Some(session.measured_positions(ns_s(t), index)),
                    tool_wrench: None,
                };
                w.torque(start_ns + t, &sample)?;
                index += 1;
                next_torque += torque_period_ns;
            } else {
                let grasped = session.trial_at(ns_s(t)).is_some_and(|tr| tr.grasped_at(ns_s(t)));
                w.vision(&VisionRecord { frame_ns: start_ns + t, grasped, object_seen: true })?;
                let frame = if frames.is_some() { next_frame().flatten() } else { None };
                if let Some(frame) = frame {
                    let (camera, rgb, depth_mm) = frame?;
                    let (c, d) = (camera.color, camera.depth);
                    w.camera_info(start_ns + t, c.width, c.height, c.k())?;
                    let depth: Vec<u8> = depth_mm.iter().flat_map(|v| v.to_le_bytes()).collect();
                    w.frames(start_ns + t, (c.width, c.height, &rgb), (d.width, d.height, &depth))?;
                    frame_index += 1;
                    progress(frame_index);
                }
                next_vision += vision_period_ns;
            }
        }
        Ok(w.finish()?)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{parse, DEFAULT_CONFIG_TOML};
    use crate::dump::file::DumpReader;
    use crate::sim::receiver::{Group, Subject};
    use crate::sim::render;

    #[test]
    fn a_session_dump_is_deterministic_and_annotated() {
        let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
        let subjects = &Subject::group(Group::Collection)[..1];
        let session = Session::new(subjects, 1, 0.35, 5).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        let s = write_session_dump(&config, &session, &a, 1_000).unwrap();
        write_session_dump(&config, &session, &b, 1_000).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(s.trials, 6);
        assert_eq!(s.joint_states, (session.duration_s() * 40.0).round() as u64);
        let r = DumpReader::open(&a).unwrap();
        let trials: Vec<String> = r
            .messages()
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.topic() == "/handover/trial")
            .map(|m| {
                crate::msgs::ros2::RosMessage::decode(&m.data)
                    .map(|s: crate::msgs::ros2::StringMsg| s.data)
                    .unwrap()
            })
            .collect();
        assert_eq!(trials.len(), 6);
        assert!(trials[0].contains("\"subject\":\"collection-00\""), "{}", trials[0]);
    }

    /// The arm's real-time port streams at 1 kHz; the simulator samples at
    /// whatever torque.rate_hz says, on the same continuous force model.
    #[test]
    fn a_session_samples_torques_at_1_khz_too() {
        let text = DEFAULT_CONFIG_TOML.replace("\nrate_hz = 40.0\n", "\nrate_hz = 1000.0\n");
        let config = parse(&text, "1khz").unwrap();
        assert_eq!(config.torque.period_ns(), 1_000_000);
        let session = Session::new(&Subject::group(Group::Collection)[..1], 1, 0.35, 5).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let s = write_session_dump(&config, &session, &dir.path().join("1khz.mcap"), 0).unwrap();
        assert_eq!(s.joint_states, (session.duration_s() * 1000.0).round() as u64);
        let r = DumpReader::open(&dir.path().join("1khz.mcap")).unwrap();
        let stamps: Vec<u64> = r
            .messages()
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.topic() == config.topics.joint_states)
            .take(5)
            .map(|m| m.log_time_ns)
            .collect();
        assert!(stamps.windows(2).all(|w| w[1] - w[0] == 1_000_000), "{stamps:?}");
    }

    /// One collection subject's trials with a small, slow camera: a few
    /// tiny frames keep the debug tests quick.
    fn tiny_camera_session() -> (Config, Session, render::Camera, Renderer) {
        let mut config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
        (config.camera.width, config.camera.height, config.vision.rate_hz) = (32, 18, 2.0);
        let session = Session::new(&Subject::group(Group::Collection)[..1], 1, 0.35, 5).unwrap();
        let camera = render::Camera::from_config(&config.camera);
        let renderer = Renderer::new(camera, 5, render::scene::ObjectChoice::PerTrial, 0.35);
        (config, session, camera, renderer)
    }

    #[test]
    fn a_dump_from_a_second_renderers_folder_carries_its_frames_at_the_same_stamps() {
        use crate::sim::images::{camera_frames, write_set, RenderedSet};
        let (config, session, camera, renderer) = tiny_camera_session();
        let frames: Vec<_> = camera_frames(&session, config.vision.period_ns()).collect();
        let dir = tempfile::tempdir().unwrap();
        // The folder a second renderer writes (the same files render_scene.py
        // writes), here drawn by the ray caster: its dump must be the ray
        // caster's, byte for byte (same pixels, topics, CameraInfo, stamps).
        let set_dir = dir.path().join("set");
        write_set(&set_dir, &renderer, &frames, None, 2, |_| {}, |_, _| {}).unwrap();
        let set = RenderedSet::open(&set_dir).unwrap();
        assert_eq!(set.len(), frames.len());
        let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        let ray = Some(DumpFrames::rendered(&renderer, 2));
        let files = Some(DumpFrames { source: FrameSource::Files(&set, camera), threads: 2 });
        let sa = write_session_dump_with(&config, &session, &a, 1_000, ray, |_| {}).unwrap();
        let sb = write_session_dump_with(&config, &session, &b, 1_000, files, |_| {}).unwrap();
        assert_eq!(sa.frames, frames.len() as u64);
        assert_eq!(sa, sb);
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());

        // A folder drawn from another session (another seed: other trials at
        // those times) is refused, naming index.csv and the frame.
        let other = Session::new(&Subject::group(Group::Collection)[1..2], 1, 0.35, 9).unwrap();
        let c = dir.path().join("c.mcap");
        let files = Some(DumpFrames { source: FrameSource::Files(&set, camera), threads: 1 });
        let e = write_session_dump_with(&config, &other, &c, 1_000, files, |_| {}).unwrap_err().to_string();
        assert!(e.contains("index.csv") && e.contains("another session"), "{e}");

        // A camera of another size is refused, naming the image.
        let mut small = camera;
        small.color.width = 16;
        let files = Some(DumpFrames { source: FrameSource::Files(&set, small), threads: 1 });
        let e = write_session_dump_with(&config, &session, &c, 1_000, files, |_| {}).unwrap_err().to_string();
        assert!(e.contains("images/frame_000000.png") && e.contains("32x18"), "{e}");

        // A frame missing from the folder is refused, naming it.
        std::fs::remove_file(set_dir.join("depth/frame_000003.png")).unwrap();
        let files = Some(DumpFrames { source: FrameSource::Files(&set, camera), threads: 2 });
        let e = write_session_dump_with(&config, &session, &c, 1_000, files, |_| {}).unwrap_err().to_string();
        assert!(e.contains("depth/frame_000003.png"), "{e}");
        let e = set.check_covers(frames.iter().copied()).unwrap_err().to_string();
        assert!(e.contains("depth/frame_000003.png") && e.contains("missing"), "{e}");
    }

    #[test]
    fn a_session_dump_with_frames_has_images_and_camera_info_on_any_thread_count() {
        use crate::msgs::ros2::{CameraInfo, Image, RosMessage};
        let (config, session, _, renderer) = tiny_camera_session();
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        let frames = |threads| Some(DumpFrames::rendered(&renderer, threads));
        let s = write_session_dump_with(&config, &session, &a, 1_000, frames(1), |_| {}).unwrap();
        write_session_dump_with(&config, &session, &b, 1_000, frames(2), |_| {}).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(s.frames, s.vision);
        assert_eq!(s.frames, (session.duration_s() * 2.0).ceil() as u64);
        let r = DumpReader::open(&a).unwrap();
        let (mut colour, mut depth, mut info) = (0, 0, 0);
        for m in r.messages().unwrap().map(|m| m.unwrap()) {
            if m.topic() == config.topics.color {
                let img = Image::decode(&m.data).unwrap();
                assert_eq!(
                    (img.width, img.height, img.encoding, img.data.len()),
                    (32, 18, "rgb8", 32 * 18 * 3)
                );
                colour += 1;
            } else if m.topic() == config.topics.depth {
                let img = Image::decode(&m.data).unwrap();
                assert_eq!((img.width, img.height, img.encoding, img.step), (16, 9, "16UC1", 32));
                depth += 1;
            } else if m.topic() == config.topics.camera_info {
                let ci = CameraInfo::decode(&m.data).unwrap();
                assert_eq!((ci.width, ci.height), (32, 18));
                assert!((ci.k[0] - 1297.67 / 40.0).abs() < 1e-9 && ci.k[8] == 1.0);
                info += 1;
            }
        }
        assert_eq!((colour, depth, info), (s.frames, s.frames, s.frames));
    }
}
