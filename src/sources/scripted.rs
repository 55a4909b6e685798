//! The built-in scripted arm and camera: no hardware, no physics.
//!
//! A repeating script of trials, one receiver action each: the robot
//! presents the object (`approach_s`), the receiver acts (`action_s`), then
//! rests (`rest_s`). Torques are a per-joint baseline plus the action's
//! template direction times an envelope, plus seeded Gaussian noise; the
//! camera says "grasped" while the receiver's fingers are wrapped around the
//! object (pull, pull-up, hold and push: vision cannot tell push from pull).
//!
//! Everything is a pure function of the sample index, so two sources with
//! the same configuration produce the same stream. The physics simulator
//! (src/sim/, a later issue) replaces this as the realistic source.

use std::sync::atomic::AtomicBool;

use crate::config::ScriptedConfig;
use crate::domain::{ActionClass, TorqueSample, VisionVerdict, JOINTS};
use crate::sources::pacer::Pacer;
use crate::sources::{TorqueItem, TorqueSource, TrialMarker, VisionItem, VisionSource};
use crate::time::Timestamp;

/// Per-joint torque baseline (N·m) and scale of the template directions.
/// Equal to the fixture model's normalisation (training/make_fixture_models.py).
pub const BASELINE_NM: [f64; JOINTS] = [0.0, -12.0, 0.5, 6.0, 0.1, 1.5, 0.0];
pub const SCALE_NM: [f64; JOINTS] = [1.0, 1.5, 0.8, 1.2, 0.5, 0.5, 0.3];

/// Direction of each action in units of `SCALE_NM`, in [`ActionClass::ALL`]
/// order. Equal to TEMPLATES in training/make_fixture_models.py.
pub const TEMPLATES: [[f64; JOINTS]; ActionClass::COUNT] = [
    [0.0, 2.0, 0.0, -1.0, 0.0, 1.0, 0.0],  // pull
    [0.0, 2.0, 0.0, -2.5, 0.0, 0.0, 1.0],  // pull-up
    [0.0, -2.0, 0.0, 1.0, 0.0, -1.0, 0.0], // push
    [2.0, 0.0, 1.5, 0.0, 1.0, 0.0, 0.0],   // bump
    [0.0, 0.0, 0.0, -1.5, 0.0, -1.0, 1.0], // hold
    [0.0; JOINTS],                         // no-action
];

/// Seconds over which a sustained action ramps up.
const ONSET_S: f64 = 0.15;
/// A bump is a short, strong impulse.
const BUMP_S: f64 = 0.3;
const BUMP_GAIN: f64 = 3.0;
/// Fingers close around the object this long after the action starts.
const GRASP_DELAY_S: f64 = 0.2;

/// Where in the script a time falls.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Phase {
    pub trial: u32,
    pub action: ActionClass,
    pub trial_start_s: f64,
    /// Seconds since the receiver's action started (negative while approaching).
    pub into_action_s: f64,
    /// Seconds the action lasts.
    pub action_s: f64,
}

/// The script as a pure function of time (seconds since stream start).
#[derive(Clone, Debug)]
pub struct Script {
    cfg: ScriptedConfig,
}

impl Script {
    pub fn new(cfg: &ScriptedConfig) -> Self {
        Script { cfg: cfg.clone() }
    }

    fn trial_len(&self) -> f64 {
        self.cfg.approach_s + self.cfg.action_s + self.cfg.rest_s
    }

    pub fn phase(&self, t_s: f64) -> Phase {
        let len = self.trial_len();
        let trial = (t_s / len).floor().max(0.0) as u32;
        let start = f64::from(trial) * len;
        let actions = &self.cfg.actions;
        Phase {
            trial,
            action: actions[trial as usize % actions.len()],
            trial_start_s: start,
            into_action_s: t_s - start - self.cfg.approach_s,
            action_s: self.cfg.action_s,
        }
    }

    /// How strongly the receiver's action acts at this phase (0 = not at all).
    pub fn envelope(p: &Phase) -> f64 {
        let t = p.into_action_s;
        if t < 0.0 || t > p.action_s {
            return 0.0;
        }
        if p.action == ActionClass::Bump {
            return if t < BUMP_S { BUMP_GAIN } else { 0.0 };
        }
        (t / ONSET_S).min(1.0)
    }

    /// Noise-free joint torques (N·m).
    pub fn clean_torques(&self, t_s: f64) -> [f64; JOINTS] {
        let p = self.phase(t_s);
        let e = Self::envelope(&p);
        let d = &TEMPLATES[p.action.index()];
        std::array::from_fn(|j| BASELINE_NM[j] + SCALE_NM[j] * e * d[j])
    }

    /// Torques with the seeded measurement noise of sample `index`.
    pub fn torques(&self, t_s: f64, index: u64) -> [f64; JOINTS] {
        let clean = self.clean_torques(t_s);
        std::array::from_fn(|j| clean[j] + self.cfg.noise_nm * gaussian(self.cfg.seed, index, j as u64))
    }

    /// Whether the receiver's fingers are around the object.
    pub fn grasped(&self, t_s: f64) -> bool {
        let p = self.phase(t_s);
        let wraps = matches!(
            p.action,
            ActionClass::Pull | ActionClass::PullUp | ActionClass::Hold | ActionClass::Push
        );
        wraps && p.into_action_s >= GRASP_DELAY_S && p.into_action_s <= p.action_s
    }
}

/// A standard normal value from (seed, index, joint).
fn gaussian(seed: u64, index: u64, joint: u64) -> f64 {
    crate::rng::SplitMix64::at(seed, joint, index).gaussian()
}

/// The scripted arm: joint torques at the configured rate plus trial markers.
pub struct ScriptedTorque {
    script: Script,
    pacer: Pacer,
    origin: Timestamp,
    last_trial: Option<u32>,
    pending: Option<TorqueSample>,
}

impl ScriptedTorque {
    /// `origin` is stream time zero: the start of the first trial.
    pub fn new(cfg: &ScriptedConfig, pacer: Pacer, origin: Timestamp) -> Self {
        ScriptedTorque { script: Script::new(cfg), pacer, origin, last_trial: None, pending: None }
    }
}

impl TorqueSource for ScriptedTorque {
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem> {
        if let Some(s) = self.pending.take() {
            return Some(TorqueItem::Sample(s));
        }
        let (index, time) = self.pacer.wait_next(stop)?;
        let t_s = time.saturating_since(self.origin).as_secs_f64();
        let sample = TorqueSample {
            time,
            torques_nm: self.script.torques(t_s, index),
            positions_rad: None,
            tool_wrench: None,
        };
        let phase = self.script.phase(t_s);
        if self.last_trial != Some(phase.trial) {
            self.last_trial = Some(phase.trial);
            self.pending = Some(sample);
            let at = |s: f64| self.origin.saturating_add(std::time::Duration::from_secs_f64(s));
            return Some(TorqueItem::Trial(TrialMarker {
                trial: phase.trial,
                action: phase.action,
                start: at(phase.trial_start_s),
                action_start: at(phase.trial_start_s + self.script.cfg.approach_s),
                end: at(phase.trial_start_s + self.script.trial_len()),
                // The script's hands have no contact phase of their own.
                contact: None,
            }));
        }
        Some(TorqueItem::Sample(sample))
    }
}

/// The scripted camera: one grasp verdict per frame, stamped with the
/// frame's capture time.
pub struct ScriptedVision {
    script: Script,
    pacer: Pacer,
    origin: Timestamp,
}

impl ScriptedVision {
    pub fn new(cfg: &ScriptedConfig, pacer: Pacer, origin: Timestamp) -> Self {
        ScriptedVision { script: Script::new(cfg), pacer, origin }
    }
}

impl VisionSource for ScriptedVision {
    fn next(&mut self, stop: &AtomicBool) -> Option<VisionItem> {
        let (_, time) = self.pacer.wait_next(stop)?;
        let t_s = time.saturating_since(self.origin).as_secs_f64();
        Some(VisionItem::Verdict(VisionVerdict::new(time, self.script.grasped(t_s), true)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{parse, DEFAULT_CONFIG_TOML};
    use std::sync::atomic::Ordering;

    fn cfg() -> ScriptedConfig {
        parse(DEFAULT_CONFIG_TOML, "default").unwrap().sources.scripted
    }

    #[test]
    fn phases_follow_the_configured_actions() {
        let c = cfg();
        let s = Script::new(&c);
        let len = c.approach_s + c.action_s + c.rest_s;
        for (k, &a) in c.actions.iter().enumerate() {
            let p = s.phase(k as f64 * len + c.approach_s + 0.5);
            assert_eq!((p.trial, p.action), (k as u32, a));
            assert!((p.into_action_s - 0.5).abs() < 1e-9);
        }
        // The script repeats.
        assert_eq!(s.phase(c.actions.len() as f64 * len + 0.01).action, c.actions[0]);
    }

    #[test]
    fn torques_rest_at_baseline_outside_the_action() {
        let s = Script::new(&cfg());
        assert_eq!(s.clean_torques(0.1), BASELINE_NM);
    }

    #[test]
    fn grasp_only_for_wrapping_actions() {
        let c = cfg();
        let s = Script::new(&c);
        let len = c.approach_s + c.action_s + c.rest_s;
        for (k, &a) in c.actions.iter().enumerate() {
            let mid = k as f64 * len + c.approach_s + 1.0;
            let expect =
                matches!(a, ActionClass::Pull | ActionClass::PullUp | ActionClass::Hold | ActionClass::Push);
            assert_eq!(s.grasped(mid), expect, "{a}");
            assert!(!s.grasped(k as f64 * len + 0.1), "not grasped while approaching");
        }
    }

    #[test]
    fn same_seed_same_stream_other_seed_other_noise() {
        let c = cfg();
        let a = Script::new(&c);
        let b = Script::new(&c);
        assert_eq!(a.torques(1.0, 40), b.torques(1.0, 40));
        let mut c2 = c.clone();
        c2.seed += 1;
        assert_ne!(a.torques(1.0, 40), Script::new(&c2).torques(1.0, 40));
    }

    #[test]
    fn noise_has_the_configured_spread() {
        let n = 20_000u64;
        let (mut sum, mut sq) = (0.0, 0.0);
        for i in 0..n {
            let g = gaussian(7, i, 3);
            sum += g;
            sq += g * g;
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }

    #[test]
    fn torque_source_emits_a_marker_before_each_trials_first_sample() {
        let c = cfg();
        let period = 25_000_000;
        let mut src = ScriptedTorque::new(&c, Pacer::unpaced(Timestamp::ZERO, period), Timestamp::ZERO);
        let stop = AtomicBool::new(false);
        let mut markers = vec![];
        let mut samples = 0u64;
        let len_samples = ((c.approach_s + c.action_s + c.rest_s) * 40.0).round() as u64;
        while samples < 2 * len_samples + 1 {
            match src.next(&stop).unwrap() {
                TorqueItem::Trial(m) => markers.push((m.trial, m.action, samples)),
                TorqueItem::Sample(s) => {
                    assert_eq!(s.time.as_nanos(), samples * period);
                    samples += 1;
                }
                TorqueItem::Idle | TorqueItem::ArmFault(_) => panic!("a scripted source never idles"),
            }
        }
        assert_eq!(
            markers,
            vec![(0, c.actions[0], 0), (1, c.actions[1], len_samples), (2, c.actions[2], 2 * len_samples)]
        );
        stop.store(true, Ordering::Relaxed);
        assert!(src.next(&stop).is_none());
    }
}
