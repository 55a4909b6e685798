//! The simulator as a live source: a session's joint torques at the
//! configured rate and its eye-in-hand camera (rendered frames through the
//! vision pipeline, or the timeline's ground-truth grasp). The session
//! repeats when it ends.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use crate::arm::ArmError;
use crate::config::Config;
use crate::domain::{TorqueSample, VisionVerdict};
use crate::sim::receiver::Subject;
use crate::sim::render::scene::Renderer;
use crate::sim::session::Session;
use crate::sim::world::World;
use crate::sources::inject::CameraInjector;
use crate::sources::pacer::Pacer;
use crate::sources::{TorqueItem, TorqueSource, TrialMarker, VisionItem, VisionSource};
use crate::time::Timestamp;
use crate::vision::{ColorFrame, DepthFrame, VisionPipeline};

/// Builds the configured session, shared by the torque and camera sources.
pub fn session(config: &Config) -> Result<Arc<Session>, ArmError> {
    let s = &config.sources.sim;
    let world = World::configured(s.world, None, config.object.mass_kg);
    Ok(Arc::new(Session::in_world(&Subject::group(s.subjects), s.repeats, world, s.seed)?))
}

/// Seconds into the (repeating) session at `time`.
fn session_time(session: &Session, origin: Timestamp, time: Timestamp) -> f64 {
    let t = time.saturating_since(origin).as_secs_f64();
    let len = session.duration_s();
    if len > 0.0 {
        t % len
    } else {
        0.0
    }
}

/// The session's trial boundaries on the stream clock: a marker each time
/// a sample's time enters a new trial.
pub struct TrialMarks {
    session: Arc<Session>,
    origin: Timestamp,
    current: Option<usize>,
}

impl TrialMarks {
    pub fn new(session: Arc<Session>, origin: Timestamp) -> Self {
        TrialMarks { session, origin, current: None }
    }

    /// The marker of the trial a sample at `time` opens, if it opens one.
    /// Between set-ups (a changeover) no trial runs: no marker.
    pub fn entering(&mut self, time: Timestamp) -> Option<TrialMarker> {
        let t = session_time(&self.session, self.origin, time);
        let trial = self.session.trial_at(t)?;
        if self.current == Some(trial.index as usize) {
            return None;
        }
        self.current = Some(trial.index as usize);
        // Session seconds to stream time, relative to this sample.
        let offset = |s: f64| {
            let d = s - t;
            if d >= 0.0 {
                time.saturating_add(Duration::from_secs_f64(d))
            } else {
                Timestamp::from_nanos(time.as_nanos().saturating_sub((-d * 1e9) as u64))
            }
        };
        let tl = trial.timeline;
        Some(TrialMarker {
            trial: trial.index,
            action: trial.action,
            start: offset(trial.start_s),
            action_start: offset(trial.start_s + tl.action_start_s()),
            end: offset(trial.start_s + tl.len_s()),
            contact: trial.contact_s().map(|c| offset(trial.start_s + c)),
        })
    }
}

/// Joint torques from the session, with trial markers.
pub struct SimTorque {
    session: Arc<Session>,
    pacer: Pacer,
    origin: Timestamp,
    marks: TrialMarks,
    pending: Option<TorqueSample>,
}

impl SimTorque {
    pub fn new(session: Arc<Session>, pacer: Pacer, origin: Timestamp) -> Self {
        let marks = TrialMarks::new(session.clone(), origin);
        SimTorque { session, pacer, origin, marks, pending: None }
    }
}

impl TorqueSource for SimTorque {
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem> {
        if let Some(s) = self.pending.take() {
            return Some(TorqueItem::Sample(s));
        }
        let (index, time) = self.pacer.wait_next(stop)?;
        let t = session_time(&self.session, self.origin, time);
        let torques_nm = match self.session.measured_torques(t, index) {
            Ok(v) => v,
            // The home pose and finite forces cannot fail; if they did, an
            // all-NaN sample makes the intake fault and hold, as live.
            Err(e) => {
                tracing::error!("simulator: {e}");
                [f64::NAN; 7]
            }
        };
        let positions_rad = Some(self.session.measured_positions(t, index));
        let sample = TorqueSample { time, torques_nm, positions_rad, tool_wrench: None };
        match self.marks.entering(time) {
            Some(marker) => {
                self.pending = Some(sample);
                Some(TorqueItem::Trial(marker))
            }
            None => Some(TorqueItem::Sample(sample)),
        }
    }
}

/// Another torque source (a Kortex arm serving the same session) with the
/// session's trial markers put in before the samples that open trials.
pub struct WithTrialMarks<S> {
    inner: S,
    marks: TrialMarks,
    pending: Option<TorqueItem>,
}

impl<S: TorqueSource> WithTrialMarks<S> {
    pub fn new(inner: S, session: Arc<Session>, origin: Timestamp) -> Self {
        WithTrialMarks { inner, marks: TrialMarks::new(session, origin), pending: None }
    }
}

impl<S: TorqueSource> TorqueSource for WithTrialMarks<S> {
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem> {
        if let Some(item) = self.pending.take() {
            return Some(item);
        }
        let item = self.inner.next(stop)?;
        let TorqueItem::Sample(sample) = item else { return Some(item) };
        match self.marks.entering(sample.time) {
            Some(marker) => {
                self.pending = Some(item);
                Some(TorqueItem::Trial(marker))
            }
            None => Some(item),
        }
    }
}

/// The session's joints as a Kortex arm reports them at `t` seconds since
/// `handover sim kortex`'s first session: the 40 Hz stream held between
/// its samples (the same noise draw per sample), torques in N·m, angles in
/// degrees 0..360.
pub fn kortex_joints(session: Arc<Session>, rate_hz: f64) -> crate::sources::kortex::emulator::Joints {
    Arc::new(move |t: f64| {
        let len = session.duration_s();
        let index = (t.max(0.0) * rate_hz).floor();
        let ts = if len > 0.0 { (index / rate_hz) % len } else { 0.0 };
        let torques = session.measured_torques(ts, index as u64).unwrap_or([f64::NAN; 7]);
        let positions =
            session.measured_positions(ts, index as u64).map(|a| a.to_degrees().rem_euclid(360.0));
        (torques, positions)
    })
}

/// The simulated camera: each frame either reports the timeline's
/// ground-truth grasp or, with a detector, is rendered and run through the
/// vision pipeline (SSD, depth, grasp test), as a real camera's would be.
/// The pacer skips frames the camera was too slow for: always the newest.
pub struct SimVision {
    session: Arc<Session>,
    pacer: Pacer,
    origin: Timestamp,
    detector: Option<Box<(Renderer, VisionPipeline)>>,
    faults: Option<CameraInjector>,
    /// The frame a `camera-freeze` keeps resending: rgb, depth bytes.
    frozen: Option<(Vec<u8>, Vec<u8>)>,
}

impl SimVision {
    pub fn new(session: Arc<Session>, pacer: Pacer, origin: Timestamp) -> Self {
        SimVision { session, pacer, origin, detector: None, faults: None, frozen: None }
    }

    /// A camera whose verdicts come from `pipeline` on frames `renderer` draws.
    pub fn with_detector(
        session: Arc<Session>,
        pacer: Pacer,
        origin: Timestamp,
        renderer: Renderer,
        pipeline: VisionPipeline,
    ) -> Self {
        SimVision {
            session,
            pacer,
            origin,
            detector: Some(Box::new((renderer, pipeline))),
            faults: None,
            frozen: None,
        }
    }

    /// Applies the plan's camera faults to the frames (`--inject`).
    pub fn with_faults(mut self, faults: CameraInjector) -> Self {
        self.faults = Some(faults);
        self
    }
}

impl VisionSource for SimVision {
    fn next(&mut self, stop: &AtomicBool) -> Option<VisionItem> {
        loop {
            let (index, time) = self.pacer.wait_next(stop)?;
            let plan = self.faults.as_mut().map(|f| f.frame(time)).unwrap_or_default();
            if plan.drop {
                return Some(VisionItem::Idle);
            }
            let stamp = Timestamp::from_nanos(
                time.as_nanos().saturating_sub(crate::time::duration_nanos(plan.stamp_lag)),
            );
            let t = session_time(&self.session, self.origin, time);
            let trial = self.session.trial_at(t);
            let Some(d) = self.detector.as_deref_mut() else {
                let grasped = trial.is_some_and(|tr| tr.grasped_at(t));
                let v = VisionVerdict::new(stamp, grasped, true).received_at(time);
                return Some(VisionItem::Verdict(v));
            };
            let (renderer, pipeline) = (&d.0, &mut d.1);
            let (frame, _) = renderer.frame(trial, t, index);
            let mut depth = frame.depth_le_bytes();
            let mut rgb = frame.rgb;
            if plan.freeze {
                let (r, d) = self.frozen.get_or_insert_with(|| (rgb.clone(), depth.clone()));
                rgb.clone_from(r);
                depth.clone_from(d);
            } else {
                self.frozen = None;
            }
            if plan.depth_invalid {
                depth.fill(0);
            }
            let (c, k) = (&frame.camera.color, &frame.camera.depth);
            let color = ColorFrame::rgb8(c.width, c.height, &rgb);
            let depth = DepthFrame::mono16_le(k.width, k.height, &depth);
            match pipeline.process(&color, &depth, stamp) {
                Ok(v) => return Some(VisionItem::Verdict(v.received_at(time))),
                // No verdict for this frame: vision goes stale if it lasts.
                Err(e) => tracing::error!("simulated camera frame {index}: vision stage: {e}"),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{parse, SubjectGroup, DEFAULT_CONFIG_TOML};

    #[test]
    fn sim_source_streams_trials_and_torques_in_order() {
        let mut config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
        config.sources.sim.subjects = SubjectGroup::Collection;
        let session = session(&config).unwrap();
        let period = config.torque.period_ns();
        let mut src =
            SimTorque::new(session.clone(), Pacer::unpaced(Timestamp::ZERO, period), Timestamp::ZERO);
        let stop = AtomicBool::new(false);
        let (mut trials, mut samples, mut last) = (vec![], 0u64, None);
        while samples < (session.duration_s() * 40.0) as u64 {
            match src.next(&stop).unwrap() {
                TorqueItem::Trial(m) => trials.push(m),
                TorqueItem::Sample(s) => {
                    assert!(last.is_none_or(|l| s.time > l));
                    assert!(s.torques_nm.iter().all(|v| v.is_finite()));
                    last = Some(s.time);
                    samples += 1;
                }
                TorqueItem::Idle | TorqueItem::ArmFault(_) => panic!("the simulator never idles"),
            }
        }
        assert_eq!(trials.len(), 60);
        assert_eq!(trials[1].start, Timestamp::from_nanos((session.trials[1].start_s * 1e9).round() as u64));
        assert!(trials.windows(2).all(|w| w[0].end <= w[1].start.saturating_add(Duration::from_millis(1))));
    }
}
