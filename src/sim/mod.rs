//! The physics simulator: how the Gen3's joint torques respond to the
//! held load and to a human receiver, for training data, evaluation
//! sessions and tests without hardware.
//!
//! * [`arm`]: the Gen3 7-DOF chain from its URDF: forward kinematics,
//!   Jacobian, holding torques against gravity and external wrenches.
//! * [`receiver`]: subjects (two disjoint groups) and the force profiles of
//!   the six receiver actions.
//! * [`session`]: trials on a timeline and the torque sensor model.
//! * [`windows`]: labelled 1-s torque windows for training.
//!
//! The rendered RGB-D scene, image training sets and the live sim source are
//! still to come; until then sessions carry the timeline's ground-truth grasp
//! state on the vision-verdict topic.

pub mod arm;
pub mod receiver;
pub mod render;
pub mod session;
pub mod windows;

use std::path::Path;

use crate::config::Config;
use crate::dump::file::DumpError;
use crate::dump::record::{RecordSummary, SessionWriter};
use crate::dump::trial::{Expected, TrialAnnotation, VisionRecord};
use session::Session;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Arm(#[from] arm::ArmError),
    #[error(transparent)]
    Dump(#[from] DumpError),
}

/// `collection-03`, `evaluation-17`: how trials name their subject.
pub fn subject_name(s: &receiver::Subject) -> String {
    let group = match s.group {
        receiver::Group::Collection => "collection",
        receiver::Group::Evaluation => "evaluation",
    };
    format!("{group}-{:02}", s.id)
}

/// Writes a session as a dump: joint states at the configured rate, trial
/// annotations (subject `evaluation-07` etc.) and the ground-truth grasp
/// state at the vision rate. Log time starts at `start_ns`.
pub fn write_session_dump(
    config: &Config,
    session: &Session,
    out: &Path,
    start_ns: u64,
) -> Result<RecordSummary, SimError> {
    let mut w = SessionWriter::create(config, out, false)?;
    let torque_period_ns = config.torque.period_ns();
    let vision_period_ns = (1e9 / config.vision.rate_hz).round() as u64;
    let end_ns = (session.duration_s() * 1e9) as u64;
    let ns_s = |ns: u64| ns as f64 * 1e-9;
    let (mut next_torque, mut next_vision, mut next_trial) = (0u64, 0u64, 0usize);
    let mut index = 0u64;
    loop {
        let trial_ns = session.trials.get(next_trial).map_or(u64::MAX, |t| (t.start_s * 1e9).round() as u64);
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
                expected: if tr.action.is_receiving() { Expected::Release } else { Expected::Hold },
            })?;
            next_trial += 1;
        } else if t == next_torque {
            w.torque(start_ns + t, &session.measured_torques(ns_s(t), index)?)?;
            index += 1;
            next_torque += torque_period_ns;
        } else {
            let grasped = session.trial_at(ns_s(t)).is_some_and(|tr| tr.grasped_at(ns_s(t)));
            w.vision(&VisionRecord { frame_ns: start_ns + t, grasped, object_seen: true })?;
            next_vision += vision_period_ns;
        }
    }
    Ok(w.finish()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{parse, DEFAULT_CONFIG_TOML};
    use crate::dump::file::DumpReader;
    use receiver::{Group, Subject};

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
                crate::dump::ros2::RosMessage::decode(&m.data)
                    .map(|s: crate::dump::ros2::StringMsg| s.data)
                    .unwrap()
            })
            .collect();
        assert_eq!(trials.len(), 6);
        assert!(trials[0].contains("\"subject\":\"collection-00\""), "{}", trials[0]);
    }
}
