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
//!
//! Each subject has a set-up ([`world`](super::world)): the pose, the
//! object and the sensor model. Between two subjects with different
//! set-ups comes a changeover ([`CHANGEOVER`]): the old object out, the arm
//! moving to the next pose with an empty hand, the new object in.

use nalgebra::Vector3;

use crate::arm::{ArmError, Gen3, Payload};
use crate::domain::{ActionClass, JOINTS};
use crate::rng::SplitMix64;
use crate::sim::receiver::{ActionProfile, Subject, TaskFrame};
use crate::sim::world::{Setup, TorqueSensor, World};

pub use crate::sim::world::HOME_DEG;

/// A changeover between set-ups (s from its start): the object is taken
/// out at `unload`, the arm moves from `move_from` to `move_to` (smooth
/// start and stop), the next object is put in at `load`, and the next
/// trial starts at `len`.
pub struct Changeover {
    pub unload: f64,
    pub move_from: f64,
    pub move_to: f64,
    pub load: f64,
    pub len: f64,
}

pub const CHANGEOVER: Changeover =
    Changeover { unload: 0.3, move_from: 0.8, move_to: 2.8, load: 3.3, len: 3.8 };

/// Kinova reports joint torque with the sign reversed relative to the
/// actuator's command (its own torque example says so): measured =
/// -(torque the actuator applies to hold).
pub const MEASURED_SIGN: f64 = -1.0;

// The sensor model and the object's place are the world's (sim/world.rs).
pub use super::world::RESOLUTION_NM;
pub use crate::sim::world::{BIAS_MAX_NM, NOISE_NM, OBJECT_IN_EE};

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
    /// Index into the session's set-ups.
    pub setup: usize,
    pub subject: Subject,
    pub action: ActionClass,
    pub profile: ActionProfile,
    pub start_s: f64,
    pub timeline: Timeline,
}

/// The receiver's fingers close on the object this long before the force
/// of a grasping action builds up (s).
pub const GRASP_LEAD_S: f64 = 0.15;

impl Trial {
    fn wraps(&self) -> bool {
        matches!(self.action, ActionClass::Pull | ActionClass::PullUp | ActionClass::Push | ActionClass::Hold)
    }

    /// Whether the receiver's fingers are wrapped around the object (ground
    /// truth for the vision branch): push, hold, pull and pull-up grasp; a
    /// bump only touches; no-action stays away.
    pub fn grasped_at(&self, t_s: f64) -> bool {
        let into = t_s - self.start_s - self.timeline.action_start_s();
        self.wraps() && into >= -GRASP_LEAD_S && into <= self.timeline.action_s
    }

    /// Seconds from the trial's start to the receiver's first force on the
    /// object: the action's start (`ActionProfile::force` ramps up from
    /// zero there), a bump's blow included; never for no-action.
    pub fn force_onset_s(&self) -> Option<f64> {
        (self.action != ActionClass::NoAction).then(|| self.timeline.action_start_s())
    }

    /// Seconds from the trial's start to the receiver's first touch: the
    /// fingers closing for a grasp, the blow's start for a bump; never for
    /// no-action.
    pub fn contact_s(&self) -> Option<f64> {
        let action = self.timeline.action_start_s();
        match self.action {
            _ if self.wraps() => Some(action - GRASP_LEAD_S),
            ActionClass::Bump => Some(action),
            _ => None,
        }
    }
}

/// Instants the filtered sensor averages ([`TorqueSensor::Filtered`]).
const FILTER_TAPS: usize = 8;

/// A session: the arm, the set-ups, the trials.
pub struct Session {
    arm: Gen3,
    pub setups: Vec<Setup>,
    /// Per set-up: the object's task frame at its pose.
    frames: Vec<TaskFrame>,
    seed: u64,
    pub trials: Vec<Trial>,
}

impl Session {
    /// The paper's set-up: every subject at Kinova's home pose with one
    /// object of `object_mass_kg` (see [`Session::in_world`]).
    pub fn new(subjects: &[Subject], repeats: u32, object_mass_kg: f64, seed: u64) -> Result<Self, ArmError> {
        Session::in_world(subjects, repeats, World::Fixed { object_mass_kg }, seed)
    }

    /// Every subject performs every action `repeats` times, in a seeded
    /// order (actions shuffled per subject), in its own set-up of `world`;
    /// a changeover separates two set-ups.
    pub fn in_world(subjects: &[Subject], repeats: u32, world: World, seed: u64) -> Result<Self, ArmError> {
        let arm = Gen3::urdf();
        let mut setups: Vec<Setup> = Vec::new();
        let mut frames = Vec::new();
        let mut r = SplitMix64::new(seed);
        let mut trials = Vec::new();
        let timeline = Timeline::DEFAULT;
        let mut t = 0.0;
        let fixed = matches!(world, World::Fixed { .. });
        for (n, subject) in subjects.iter().enumerate() {
            let mut plan: Vec<(ActionClass, u32)> =
                (0..repeats).flat_map(|n| ActionClass::ALL.map(|a| (a, n))).collect();
            if fixed {
                // One set-up: the subject's trials shuffled together.
                for i in (1..plan.len()).rev() {
                    plan.swap(i, (r.next_u64() % (i as u64 + 1)) as usize);
                }
            } else {
                // A set-up per block of six (every action once, shuffled):
                // a subject's 30 repeats span 30 poses, objects and sensors.
                for block in plan.chunks_mut(ActionClass::COUNT) {
                    for i in (1..block.len()).rev() {
                        block.swap(i, (r.next_u64() % (i as u64 + 1)) as usize);
                    }
                }
            }
            for (action, k) in plan {
                let key = if fixed { 0 } else { n as u32 * 1000 + k };
                let setup = world.setup(&arm, seed, key);
                if setups.last() != Some(&setup) {
                    if !setups.is_empty() {
                        t += CHANGEOVER.len;
                    }
                    let pose = arm.forward(&setup.q)?;
                    // The approach axis: the end effector's z, toward the receiver.
                    frames.push(TaskFrame::from_approach(pose.ee.rotation * Vector3::z()));
                    setups.push(setup);
                }
                let setup_index = setups.len() - 1;
                let mut profile = subject.action(action, k);
                if action != ActionClass::Hold {
                    profile.magnitude *= setups[setup_index].force_scale;
                }
                trials.push(Trial {
                    index: trials.len() as u32,
                    setup: setup_index,
                    subject: subject.clone(),
                    action,
                    profile,
                    start_s: t,
                    timeline,
                });
                t += timeline.len_s();
            }
        }
        Ok(Session { arm, setups, frames, seed, trials })
    }

    /// Keeps only the trials of `actions`, back to back from time zero
    /// (benches that want a release in every trial).
    pub fn retain_actions(&mut self, actions: &[ActionClass]) {
        self.trials.retain(|t| actions.contains(&t.action));
        let mut t = 0.0;
        for i in 0..self.trials.len() {
            if i > 0 && self.trials[i].setup != self.trials[i - 1].setup {
                t += CHANGEOVER.len;
            }
            let tr = &mut self.trials[i];
            tr.index = i as u32;
            tr.start_s = t;
            t += tr.timeline.len_s();
        }
    }

    /// The set-up at `t_s` and, during a changeover, where in it: the arm's
    /// joint angles and its payloads (the hand, and the object if held).
    fn state_at(&self, t_s: f64) -> ([f64; JOINTS], [Payload; 2], Option<&Trial>) {
        let i = self.trials.partition_point(|tr| tr.start_s <= t_s);
        let empty = Payload { mass_kg: 0.0, com_ee: OBJECT_IN_EE };
        let Some(prev) = i.checked_sub(1).map(|k| &self.trials[k]) else {
            let s = &self.setups[self.trials.first().map_or(0, |t| t.setup)];
            return (s.q, [Payload::SDH, s.object], None);
        };
        let here = &self.setups[prev.setup];
        let end = prev.start_s + prev.timeline.len_s();
        if t_s < end {
            return (here.q, [Payload::SDH, here.object], Some(prev));
        }
        let Some(next) = self.trials.get(i).filter(|n| n.setup != prev.setup) else {
            return (here.q, [Payload::SDH, here.object], None);
        };
        let there = &self.setups[next.setup];
        let c = t_s - end;
        let x = ((c - CHANGEOVER.move_from) / (CHANGEOVER.move_to - CHANGEOVER.move_from)).clamp(0.0, 1.0);
        let blend = x * x * (3.0 - 2.0 * x);
        let q = std::array::from_fn(|j| here.q[j] + (there.q[j] - here.q[j]) * blend);
        let object = if c < CHANGEOVER.unload {
            here.object
        } else if c < CHANGEOVER.load {
            empty
        } else {
            there.object
        };
        (q, [Payload::SDH, object], None)
    }

    /// The joint angles the encoders report at sample `index` (rad).
    pub fn measured_positions(&self, t_s: f64, index: u64) -> [f64; JOINTS] {
        let (q, _, _) = self.state_at(t_s);
        let noise = self.setup_at(t_s).sensor.position_noise_rad;
        let mut r = SplitMix64::at(self.seed, 0x905, index);
        std::array::from_fn(|j| q[j] + noise * r.gaussian())
    }

    /// The set-up in force at `t_s` (during a changeover, the next one).
    pub fn setup_at(&self, t_s: f64) -> &Setup {
        let i = self.trials.partition_point(|tr| tr.start_s <= t_s);
        let tr = self
            .trials
            .get(i)
            .filter(|n| i > 0 && self.trial_at(t_s).is_none() && n.setup != self.trials[i - 1].setup);
        let k = tr.or_else(|| self.trials.get(i.saturating_sub(1))).map_or(0, |t| t.setup);
        &self.setups[k]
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
            Some(tr) => self.force_in(tr, t_s - tr.start_s - tr.timeline.action_start_s()),
            None => Vector3::zeros(),
        }
    }

    /// The receiver's force in `tr`, `tau` seconds into its action (base frame, N).
    fn force_in(&self, tr: &Trial, tau: f64) -> Vector3<f64> {
        let weight_n = self.setups[tr.setup].object.mass_kg * crate::arm::GRAVITY_MPS2;
        tr.profile.force(tau, &self.frames[tr.setup], weight_n)
    }

    /// The largest force the receiver puts on the object in `tr` (N, sampled
    /// every 5 ms of the action); none for no-action.
    pub fn peak_receiver_force_n(&self, tr: &Trial) -> Option<f64> {
        if tr.action == ActionClass::NoAction {
            return None;
        }
        let steps = (tr.timeline.action_s / 0.005).ceil() as u32;
        let peak = (0..=steps).map(|k| self.force_in(tr, f64::from(k) * 0.005).norm()).fold(0.0, f64::max);
        Some(peak)
    }

    /// Noise-free joint torques as the sensors report them (N·m).
    pub fn true_torques(&self, t_s: f64) -> Result<[f64; JOINTS], ArmError> {
        let (q, payloads, trial) = self.state_at(t_s);
        let gravity = self.arm.gravity_torques(&q, &payloads)?;
        // The receiver holds the object where its centre is.
        let at = trial.map_or(OBJECT_IN_EE, |tr| self.setups[tr.setup].object.com_ee);
        let wrench = self.arm.wrench_torques(&q, self.receiver_force(t_s), Vector3::zeros(), at)?;
        Ok(std::array::from_fn(|j| MEASURED_SIGN * (gravity[j] + wrench[j])))
    }

    /// Every set-up's sensor reports through `model` (the second model for
    /// evaluations under shift; [`TorqueSensor::Standard`] changes nothing).
    pub fn with_torque_sensor(mut self, model: TorqueSensor) -> Self {
        for (k, setup) in self.setups.iter_mut().enumerate() {
            setup.sensor = model.apply(setup.sensor, self.seed, k as u64);
        }
        self
    }

    /// Sample `index` of the torque stream at `t_s`: the set-up's sensor
    /// model (its gain and filter, bias, noise, heavy tails, drift, an
    /// aliased structural mode), then the resolution.
    pub fn measured_torques(&self, t_s: f64, index: u64) -> Result<[f64; JOINTS], ArmError> {
        let sensor = &self.setup_at(t_s).sensor;
        let t_s = t_s + sensor.phase_s;
        let clean: [f64; JOINTS] = if sensor.average_s > 0.0 {
            // The mean of FILTER_TAPS instants over `average_s`, the newest
            // `delay_s` before the sample.
            let mut sum = [0.0; JOINTS];
            for k in 0..FILTER_TAPS {
                let at = t_s - sensor.delay_s - sensor.average_s * k as f64 / FILTER_TAPS as f64;
                let tk = self.true_torques(at.max(0.0))?;
                for j in 0..JOINTS {
                    sum[j] += tk[j] / FILTER_TAPS as f64;
                }
            }
            sum
        } else {
            self.true_torques(t_s)?
        };
        let mut r = SplitMix64::at(self.seed, 0x7042, index);
        // A stream of its own, so the default sensor's draws stay as they were.
        let mut extra = SplitMix64::at(self.seed, 0x7A11, index);
        let tau = std::f64::consts::TAU;
        Ok(std::array::from_fn(|j| {
            let mut v = sensor.gain[j] * clean[j] + sensor.bias_nm[j] + sensor.noise_nm[j] * r.gaussian();
            if sensor.tail_share > 0.0 && extra.uniform() < sensor.tail_share {
                v += sensor.tail_scale * sensor.noise_nm[j] * extra.gaussian()
                    / extra.uniform().max(0.05).sqrt();
            }
            v += sensor.drift_nm[j] * (tau * t_s / sensor.drift_period_s + j as f64).sin();
            v += sensor.resonance_nm[j] * (tau * sensor.resonance_hz * t_s + 0.7 * j as f64).sin();
            (v / sensor.resolution_nm).round() * sensor.resolution_nm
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
        let payloads = [Payload::SDH, s.setups[0].object];
        let hold = Gen3::urdf().gravity_torques(&HOME_DEG.map(f64::to_radians), &payloads).unwrap();
        for j in 0..JOINTS {
            assert!((rest[j] + hold[j]).abs() < 1e-9, "measured = -holding at rest");
            assert!(rest[j].abs() < crate::arm::EFFORT_LIMITS_NM[j]);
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

    /// The second torque sensor: its readings lag a pull's onset (filtered
    /// and late), sit on its coarser grid, and differ from the standard
    /// sensor's by its gains; the standard model changes nothing.
    #[test]
    fn the_filtered_sensor_lags_is_coarser_and_has_its_own_gains() {
        let standard = session();
        let same = session().with_torque_sensor(TorqueSensor::Standard);
        assert_eq!(standard.measured_torques(1.9, 3).unwrap(), same.measured_torques(1.9, 3).unwrap());
        let filtered = session().with_torque_sensor(TorqueSensor::Filtered);
        for setup in &filtered.setups {
            assert!(setup.sensor.gain.iter().all(|g| (0.96..=1.04).contains(g)), "{:?}", setup.sensor.gain);
            assert!(setup.sensor.gain.iter().any(|&g| g != 1.0));
        }
        for v in filtered.measured_torques(0.7, 5).unwrap() {
            assert!(((v / 0.05) - (v / 0.05).round()).abs() < 1e-6, "{v} on the 0.05 N·m grid");
        }
        // A pull's trial, on sensors without noise or bias: 60 ms into the
        // action the standard sensor's reading has moved, the filtered one's
        // (15 ms late, 40 ms averaged) far less.
        let quiet = |s: Session| {
            let mut s = s;
            for setup in &mut s.setups {
                setup.sensor.noise_nm = [0.0; JOINTS];
                setup.sensor.bias_nm = [0.0; JOINTS];
            }
            s
        };
        let (standard, filtered) = (quiet(standard), quiet(filtered));
        let tr = standard.trials.iter().find(|t| t.action == ActionClass::Pull).unwrap();
        let start = tr.start_s + tr.timeline.action_start_s();
        let moved = |s: &Session| {
            let (a, b) =
                (s.measured_torques(start - 0.1, 1).unwrap(), s.measured_torques(start + 0.06, 2).unwrap());
            (0..JOINTS).map(|j| (b[j] - a[j]).abs()).fold(0.0, f64::max)
        };
        let (f, t) = (moved(&filtered), moved(&standard));
        assert!(t > 0.3 && f < 0.6 * t, "filtered {f} vs standard {t} N·m");
    }

    #[test]
    fn a_changeover_unloads_moves_and_reloads_between_set_ups() {
        let world = World::Training { only: None };
        // One repeat: one block, one set-up per subject.
        let s = Session::in_world(&Subject::group(Group::Collection)[..2], 1, world, 4).unwrap();
        assert_eq!(s.setups.len(), 2);
        let (last, next) = (&s.trials[5], &s.trials[6]);
        assert_eq!((last.setup, next.setup), (0, 1));
        let end = last.start_s + last.timeline.len_s();
        assert!((next.start_s - end - CHANGEOVER.len).abs() < 1e-9);
        assert!(s.trial_at(end + 1.0).is_none(), "no trial during the changeover");
        let (q0, q1) = (s.setups[0].q, s.setups[1].q);
        let (_, loaded, _) = s.state_at(end + 0.1);
        let (mid, empty, _) = s.state_at(end + (CHANGEOVER.move_from + CHANGEOVER.move_to) / 2.0);
        let (arrived, reloaded, _) = s.state_at(next.start_s - 0.1);
        assert_eq!(loaded[1], s.setups[0].object);
        assert_eq!(empty[1].mass_kg, 0.0, "the arm moves with an empty hand");
        assert!(arrived.iter().zip(&q1).all(|(a, b)| (a - b).abs() < 1e-12), "arrived at the next pose");
        assert_eq!(reloaded[1], s.setups[1].object);
        assert!((0..JOINTS).any(|j| (mid[j] - q0[j]).abs() > 1e-3 && (mid[j] - q1[j]).abs() > 1e-3));
        let p = s.measured_positions(end + (CHANGEOVER.move_from + CHANGEOVER.move_to) / 2.0, 3);
        assert!(p.iter().zip(&mid).all(|(a, b)| (a - b).abs() < 1e-3), "encoders follow the motion");
        // Each set-up's sensor model applies to its own trials.
        assert_eq!(s.setup_at(next.start_s + 0.1).sensor, s.setups[1].sensor);
        assert_eq!(s.setup_at(end + 1.0).sensor, s.setups[1].sensor);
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
