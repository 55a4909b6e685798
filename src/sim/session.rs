//! Simulated sessions: trials of receivers acting on the held object, and
//! the joint torques the arm's sensors would report.
//!
//! The arm holds its presenting pose (position control, as in the paper);
//! what changes the torques is the load: the SDH, the object, and the force
//! the receiver applies at the object. Measured torque per joint =
//! `MEASURED_SIGN` x (holding torque against gravity + receiver wrench)
//! + a per-session sensor bias + Gaussian noise, quantised.
//!
//! Sensor noise, bias and resolution of the Gen3 are not published: the
//! values below are assumptions, stated here and in the dump's trial
//! annotations' subject names, to be replaced by a lab's own measurements.
//!
//! Timeline of a trial: `present` (robot holds the object out, no one
//! near), `approach` (the hand comes close; no force), then the action
//! (force profile from [`receiver`](super::receiver)), then `rest`.

use nalgebra::Vector3;

use crate::domain::{ActionClass, JOINTS};
use crate::rng::SplitMix64;
use crate::sim::arm::{ArmError, Gen3, Payload};
use crate::sim::receiver::{ActionProfile, Subject, TaskFrame};

/// The presenting pose (Kinova's "home"), degrees.
pub const HOME_DEG: [f64; JOINTS] = [0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0];

/// Kinova reports joint torque with the sign reversed relative to the
/// actuator's command (its own torque example says so): measured =
/// -(torque the actuator applies to hold).
pub const MEASURED_SIGN: f64 = -1.0;

/// Assumed sensor model (not published by Kinova).
pub const NOISE_NM: [f64; JOINTS] = [0.06, 0.06, 0.06, 0.06, 0.03, 0.03, 0.03];
pub const BIAS_MAX_NM: f64 = 0.2;
pub const RESOLUTION_NM: f64 = 0.01;

/// Where the object sits in the hand, in the end-effector frame (m): held
/// between the fingers, in front of the palm.
pub const OBJECT_IN_EE: Vector3<f64> = Vector3::new(0.0, 0.0, 0.16);

/// Phase lengths of a trial (s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timeline {
    pub present_s: f64,
    pub approach_s: f64,
    pub action_s: f64,
    pub rest_s: f64,
}

impl Timeline {
    pub const DEFAULT: Timeline = Timeline { present_s: 0.5, approach_s: 0.7, action_s: 2.0, rest_s: 0.3 };

    pub fn len_s(&self) -> f64 {
        self.present_s + self.approach_s + self.action_s + self.rest_s
    }

    /// Seconds from the trial's start to the receiver's action.
    pub fn action_start_s(&self) -> f64 {
        self.present_s + self.approach_s
    }
}

/// One planned trial.
#[derive(Clone, Debug, PartialEq)]
pub struct Trial {
    pub index: u32,
    pub subject: Subject,
    pub action: ActionClass,
    pub profile: ActionProfile,
    pub start_s: f64,
    pub timeline: Timeline,
}

impl Trial {
    /// Whether the receiver's fingers are wrapped around the object (ground
    /// truth for the vision branch): push, hold, pull and pull-up grasp; a
    /// bump only touches; no-action stays away.
    pub fn grasped_at(&self, t_s: f64) -> bool {
        let into = t_s - self.start_s - self.timeline.action_start_s();
        let wraps = matches!(
            self.action,
            ActionClass::Pull | ActionClass::PullUp | ActionClass::Push | ActionClass::Hold
        );
        // Fingers close shortly before the force builds up.
        wraps && into >= -0.15 && into <= self.timeline.action_s
    }
}

/// A session: the arm, the object, the trials, and the sensor's bias.
pub struct Session {
    arm: Gen3,
    q: [f64; JOINTS],
    payloads: [Payload; 2],
    frame: TaskFrame,
    object_weight_n: f64,
    bias: [f64; JOINTS],
    seed: u64,
    pub trials: Vec<Trial>,
}

impl Session {
    /// Every subject performs every action `repeats` times, in a seeded
    /// order (actions shuffled per subject).
    pub fn new(subjects: &[Subject], repeats: u32, object_mass_kg: f64, seed: u64) -> Result<Self, ArmError> {
        let arm = Gen3::urdf();
        let q = HOME_DEG.map(f64::to_radians);
        let pose = arm.forward(&q)?;
        // The approach axis: the end effector's z, toward the receiver.
        let approach = pose.ee.rotation * Vector3::z();
        let mut r = SplitMix64::new(seed);
        let mut trials = Vec::new();
        let timeline = Timeline::DEFAULT;
        let mut t = 0.0;
        for subject in subjects {
            let mut plan: Vec<(ActionClass, u32)> =
                (0..repeats).flat_map(|n| ActionClass::ALL.map(|a| (a, n))).collect();
            for i in (1..plan.len()).rev() {
                plan.swap(i, (r.next_u64() % (i as u64 + 1)) as usize);
            }
            for (action, n) in plan {
                let profile = subject.action(action, n);
                trials.push(Trial {
                    index: trials.len() as u32,
                    subject: subject.clone(),
                    action,
                    profile,
                    start_s: t,
                    timeline,
                });
                t += timeline.len_s();
            }
        }
        let mut b = SplitMix64::at(seed, 0xB1A5, 0);
        let bias = std::array::from_fn(|_| b.range(-BIAS_MAX_NM, BIAS_MAX_NM));
        Ok(Session {
            arm,
            q,
            payloads: [Payload::SDH, Payload { mass_kg: object_mass_kg, com_ee: OBJECT_IN_EE }],
            frame: TaskFrame::from_approach(approach),
            object_weight_n: object_mass_kg * crate::sim::arm::GRAVITY_MPS2,
            bias,
            seed,
            trials,
        })
    }

    /// Keeps only the trials of `actions`, back to back from time zero
    /// (benches that want a release in every trial).
    pub fn retain_actions(&mut self, actions: &[ActionClass]) {
        self.trials.retain(|t| actions.contains(&t.action));
        let mut t = 0.0;
        for (i, tr) in self.trials.iter_mut().enumerate() {
            tr.index = i as u32;
            tr.start_s = t;
            t += tr.timeline.len_s();
        }
    }

    pub fn duration_s(&self) -> f64 {
        self.trials.last().map_or(0.0, |t| t.start_s + t.timeline.len_s())
    }

    /// The trial running at `t_s`.
    pub fn trial_at(&self, t_s: f64) -> Option<&Trial> {
        let i = self.trials.partition_point(|tr| tr.start_s <= t_s).checked_sub(1)?;
        self.trials.get(i).filter(|tr| t_s < tr.start_s + tr.timeline.len_s())
    }

    /// The receiver's force on the object at `t_s` (base frame, N).
    pub fn receiver_force(&self, t_s: f64) -> Vector3<f64> {
        match self.trial_at(t_s) {
            Some(tr) => tr.profile.force(
                t_s - tr.start_s - tr.timeline.action_start_s(),
                &self.frame,
                self.object_weight_n,
            ),
            None => Vector3::zeros(),
        }
    }

    /// Noise-free joint torques as the sensors report them (N·m).
    pub fn true_torques(&self, t_s: f64) -> Result<[f64; JOINTS], ArmError> {
        let gravity = self.arm.gravity_torques(&self.q, &self.payloads)?;
        let wrench =
            self.arm.wrench_torques(&self.q, self.receiver_force(t_s), Vector3::zeros(), OBJECT_IN_EE)?;
        Ok(std::array::from_fn(|j| MEASURED_SIGN * (gravity[j] + wrench[j])))
    }

    /// Sample `index` of the torque stream at `t_s`: bias, noise, resolution.
    pub fn measured_torques(&self, t_s: f64, index: u64) -> Result<[f64; JOINTS], ArmError> {
        let clean = self.true_torques(t_s)?;
        let mut r = SplitMix64::at(self.seed, 0x7042, index);
        Ok(std::array::from_fn(|j| {
            let v = clean[j] + self.bias[j] + NOISE_NM[j] * r.gaussian();
            (v / RESOLUTION_NM).round() * RESOLUTION_NM
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::receiver::Group;

    fn session() -> Session {
        Session::new(&Subject::group(Group::Evaluation)[..2], 1, 0.35, 9).unwrap()
    }

    #[test]
    fn every_subject_does_every_action() {
        let s = Session::new(&Subject::group(Group::Evaluation), 1, 0.35, 1).unwrap();
        assert_eq!(s.trials.len(), 180);
        for a in ActionClass::ALL {
            assert_eq!(s.trials.iter().filter(|t| t.action == a).count(), 30);
        }
        assert!((s.duration_s() - 180.0 * Timeline::DEFAULT.len_s()).abs() < 1e-9);
    }

    #[test]
    fn torques_at_rest_are_the_held_load_within_limits() {
        let s = session();
        let rest = s.true_torques(0.1).unwrap();
        let hold = Gen3::urdf().gravity_torques(&HOME_DEG.map(f64::to_radians), &s.payloads).unwrap();
        for j in 0..JOINTS {
            assert!((rest[j] + hold[j]).abs() < 1e-9, "measured = -holding at rest");
            assert!(rest[j].abs() < crate::sim::arm::EFFORT_LIMITS_NM[j]);
        }
    }

    #[test]
    fn a_pull_changes_the_torques_as_the_jacobian_says() {
        let s = session();
        let tr = s.trials.iter().find(|t| t.action == ActionClass::Pull).unwrap();
        let t = tr.start_s + tr.timeline.action_start_s() + 1.0;
        let f = s.receiver_force(t);
        assert!(f.norm() > 3.0);
        let arm = Gen3::urdf();
        let q = HOME_DEG.map(f64::to_radians);
        let expected = arm.wrench_torques(&q, f, Vector3::zeros(), OBJECT_IN_EE).unwrap();
        let (with, without) = (s.true_torques(t).unwrap(), s.true_torques(tr.start_s + 0.1).unwrap());
        for j in 0..JOINTS {
            assert!((with[j] - without[j] - MEASURED_SIGN * expected[j]).abs() < 1e-9);
        }
        assert!(
            (0..JOINTS).map(|j| (with[j] - without[j]).abs()).fold(0.0, f64::max) > 0.5,
            "a pull is visible"
        );
    }

    #[test]
    fn measurement_is_seeded_quantised_and_noisy() {
        let s = session();
        let a = s.measured_torques(0.2, 8).unwrap();
        assert_eq!(a, s.measured_torques(0.2, 8).unwrap());
        assert_ne!(a, s.measured_torques(0.2, 9).unwrap());
        for v in a {
            assert!(((v / RESOLUTION_NM) - (v / RESOLUTION_NM).round()).abs() < 1e-6);
        }
    }

    #[test]
    fn only_wrapping_actions_are_grasped() {
        let s = session();
        for tr in &s.trials {
            let mid = tr.start_s + tr.timeline.action_start_s() + 0.5;
            let wraps = matches!(
                tr.action,
                ActionClass::Pull | ActionClass::PullUp | ActionClass::Push | ActionClass::Hold
            );
            assert_eq!(tr.grasped_at(mid), wraps, "{}", tr.action);
            assert!(!tr.grasped_at(tr.start_s + 0.1));
            assert_eq!(s.trial_at(mid).map(|t| t.index), Some(tr.index));
        }
    }
}
