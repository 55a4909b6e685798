//! The human receiver: who they are (subjects) and what they do to the
//! object (force and moment profiles per action).
//!
//! Forces are built in the object's task frame, then expressed in the base
//! frame: `away` = the approach axis from the robot toward the receiver,
//! `up` = against gravity, `side` = away x up. Ranges, as plausible human
//! values for a light object handed over at chest height (hand-over studies
//! report pulling forces of a few newtons to ~20 N and durations under 2 s):
//!
//! | action | force | onset ramp | duration |
//! |---|---|---|---|
//! | pull | 6–18 N along `away` | 0.10–0.30 s | until released or the action ends |
//! | pull-up | 5–14 N, elevated 40–70° from `away` toward `up` | 0.10–0.30 s | as pull |
//! | push | 5–14 N along `-away` | 0.10–0.30 s | 0.6–1.4 s |
//! | bump | 10–30 N peak half-sine, any direction in the `side`/`up` plane or `-away` | — | 50–150 ms |
//! | hold | takes 30–80 % of the object's weight (`up`) | 0.15–0.40 s | held |
//! | no-action | none | — | — |
//!
//! Subjects scale strength (0.6–1.4x) and speed (ramps and durations
//! 0.7–1.3x), scatter the direction (5–15° standard deviation), and add
//! physiological tremor (8–12 Hz, 0.1–0.5 N) once they touch the object.
//!
//! A pull-up starts at 40° so that it stays apart from a pull whose direction
//! is scattered upward (2 standard deviations of scatter reach 30°).

use nalgebra::Vector3;

use crate::domain::ActionClass;
use crate::rng::SplitMix64;

pub use crate::config::SubjectGroup as Group;

impl Group {
    pub fn size(self) -> u32 {
        match self {
            Group::Collection => 10,
            Group::Evaluation => 30,
        }
    }

    /// Seeds never shared between the groups.
    fn seed_base(self) -> u64 {
        match self {
            Group::Collection => 0x0C01_1EC7_0000,
            Group::Evaluation => 0xE7A1_0000_0000,
        }
    }
}

/// One receiver's traits, drawn once from their seed.
#[derive(Clone, Debug, PartialEq)]
pub struct Subject {
    pub group: Group,
    pub id: u32,
    pub seed: u64,
    /// Multiplies every force.
    pub strength: f64,
    /// Divides ramps and durations (faster people act sooner).
    pub speed: f64,
    /// Standard deviation of the force direction (rad).
    pub scatter_rad: f64,
    pub tremor_hz: f64,
    pub tremor_n: f64,
}

impl Subject {
    pub fn new(group: Group, id: u32) -> Self {
        let seed = group.seed_base() + u64::from(id);
        let mut r = SplitMix64::new(seed);
        Subject {
            group,
            id,
            seed,
            strength: r.range(0.6, 1.4),
            speed: r.range(0.7, 1.3),
            scatter_rad: r.range(5.0, 15.0).to_radians(),
            tremor_hz: r.range(8.0, 12.0),
            tremor_n: r.range(0.1, 0.5),
        }
    }

    /// Every subject of a group.
    pub fn group(group: Group) -> Vec<Subject> {
        (0..group.size()).map(|id| Subject::new(group, id)).collect()
    }

    /// The profile of one trial of `action` by this subject (trial `n` of
    /// theirs picks its own draw).
    pub fn action(&self, action: ActionClass, n: u32) -> ActionProfile {
        let mut r = SplitMix64::at(self.seed, 0xAC7, u64::from(n) * 8 + action.index() as u64);
        let ramp_s = r.range(0.10, 0.30) / self.speed;
        let (magnitude, elevation, duration_s) = match action {
            ActionClass::Pull => (r.range(6.0, 18.0), 0.0, f64::INFINITY),
            ActionClass::PullUp => (r.range(5.0, 14.0), r.range(40.0, 70.0).to_radians(), f64::INFINITY),
            ActionClass::Push => (r.range(5.0, 14.0), 0.0, r.range(0.6, 1.4) / self.speed),
            ActionClass::Bump => (r.range(10.0, 30.0), 0.0, r.range(0.05, 0.15) / self.speed),
            ActionClass::Hold => (r.range(0.3, 0.8), 0.0, f64::INFINITY),
            ActionClass::NoAction => (0.0, 0.0, 0.0),
        };
        // Bumps come from anywhere around the object but the robot's side.
        let bump_angle = r.range(0.0, std::f64::consts::TAU);
        let scatter = (r.gaussian() * self.scatter_rad, r.gaussian() * self.scatter_rad);
        ActionProfile {
            action,
            magnitude: if action == ActionClass::Hold { magnitude } else { magnitude * self.strength },
            elevation,
            ramp_s: if action == ActionClass::Hold { ramp_s * 1.5 } else { ramp_s },
            duration_s,
            bump_angle,
            scatter,
            tremor_hz: self.tremor_hz,
            tremor_n: self.tremor_n,
            tremor_phase: r.range(0.0, std::f64::consts::TAU),
        }
    }
}

/// The task frame at the object, in base coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskFrame {
    pub away: Vector3<f64>,
    pub up: Vector3<f64>,
    pub side: Vector3<f64>,
}

impl TaskFrame {
    /// From the approach axis (robot toward receiver); `up` is base +z made
    /// orthogonal to it.
    pub fn from_approach(approach: Vector3<f64>) -> Self {
        let away = approach.try_normalize(1e-9).unwrap_or_else(Vector3::x);
        let z = Vector3::z();
        let up = (z - away * away.dot(&z)).try_normalize(1e-9).unwrap_or_else(Vector3::y);
        TaskFrame { away, up, side: away.cross(&up) }
    }
}

/// What one receiver does in one trial: a force on the object over time.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionProfile {
    pub action: ActionClass,
    /// N; for hold, the fraction of the object's weight taken.
    pub magnitude: f64,
    /// Elevation from `away` toward `up` (rad), for pull-up.
    pub elevation: f64,
    pub ramp_s: f64,
    /// How long the action lasts (infinite: until the object is released).
    pub duration_s: f64,
    bump_angle: f64,
    scatter: (f64, f64),
    tremor_hz: f64,
    tremor_n: f64,
    tremor_phase: f64,
}

impl ActionProfile {
    /// Force (N, base frame) on the object `t` seconds after the action
    /// starts; `weight_n` is the object's weight.
    pub fn force(&self, t: f64, frame: &TaskFrame, weight_n: f64) -> Vector3<f64> {
        if t < 0.0 || self.action == ActionClass::NoAction || t > self.duration_s {
            return Vector3::zeros();
        }
        let (dir, envelope) = match self.action {
            ActionClass::Pull | ActionClass::PullUp => {
                let dir = frame.away * self.elevation.cos() + frame.up * self.elevation.sin();
                (dir, self.magnitude * (t / self.ramp_s).min(1.0))
            }
            ActionClass::Push => (-frame.away, self.magnitude * (t / self.ramp_s).min(1.0)),
            ActionClass::Hold => (frame.up, self.magnitude * weight_n * (t / self.ramp_s).min(1.0)),
            ActionClass::Bump => {
                let (s, c) = self.bump_angle.sin_cos();
                // Half the directions in the side/up plane, the rest pushing in.
                let dir = if c > -0.3 { frame.side * c + frame.up * s } else { -frame.away };
                (dir, self.magnitude * (std::f64::consts::PI * t / self.duration_s).sin())
            }
            ActionClass::NoAction => return Vector3::zeros(),
        };
        // Direction scatter: small rotations toward `side` and `up`.
        let dir = (dir + frame.side * self.scatter.0 + frame.up * self.scatter.1).normalize();
        let tremor = self.tremor_n * (std::f64::consts::TAU * self.tremor_hz * t + self.tremor_phase).sin();
        dir * envelope + frame.away * tremor * (envelope > 0.0) as u8 as f64
    }
}

/// `collection-03`, `evaluation-17`: how trials name their subject.
pub fn subject_name(s: &Subject) -> String {
    format!("{}-{:02}", s.group.name(), s.id)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> TaskFrame {
        TaskFrame::from_approach(Vector3::new(1.0, 0.0, 0.0))
    }

    #[test]
    fn groups_are_disjoint_and_deterministic() {
        let c = Subject::group(Group::Collection);
        let e = Subject::group(Group::Evaluation);
        assert_eq!((c.len(), e.len()), (10, 30));
        for s in &c {
            assert!(e.iter().all(|x| x.seed != s.seed));
        }
        assert_eq!(Subject::new(Group::Evaluation, 3), e[3]);
        for s in c.iter().chain(&e) {
            assert!((0.6..1.4).contains(&s.strength) && (0.7..1.3).contains(&s.speed));
        }
    }

    #[test]
    fn task_frame_is_orthonormal() {
        let f = TaskFrame::from_approach(Vector3::new(1.0, 0.2, -0.3));
        for (a, b) in [(f.away, f.up), (f.up, f.side), (f.side, f.away)] {
            assert!(a.dot(&b).abs() < 1e-12);
        }
        assert!((f.away.norm() - 1.0).abs() < 1e-12 && f.up.z > 0.9);
    }

    #[test]
    fn each_action_pushes_the_way_it_should() {
        let s = Subject::new(Group::Collection, 0);
        let f = frame();
        let w = 0.35 * 9.81;
        let at = |a: ActionClass, t: f64| s.action(a, 0).force(t, &f, w);
        assert!(at(ActionClass::Pull, 0.5).dot(&f.away) > 3.0);
        let up = at(ActionClass::PullUp, 0.5);
        assert!(up.dot(&f.away) > 1.0 && up.dot(&f.up) > 1.0);
        assert!(at(ActionClass::Push, 0.4).dot(&f.away) < -3.0);
        let hold = at(ActionClass::Hold, 1.0);
        assert!(hold.dot(&f.up) > 0.25 * w && hold.dot(&f.up) < 0.85 * w, "{hold}");
        assert_eq!(at(ActionClass::NoAction, 0.5), Vector3::zeros());
        let bump = s.action(ActionClass::Bump, 0);
        assert!(bump.force(bump.duration_s / 2.0, &f, w).norm() > 5.0);
        assert_eq!(bump.force(bump.duration_s + 0.01, &f, w), Vector3::zeros(), "a bump is short");
        assert_eq!(at(ActionClass::Pull, -0.1), Vector3::zeros(), "nothing before the action");
    }

    #[test]
    fn ramps_rise_monotonically_to_the_plateau() {
        let p = Subject::new(Group::Evaluation, 7).action(ActionClass::Pull, 2);
        let f = frame();
        let mut last = 0.0;
        for k in 1..=20 {
            let t = p.ramp_s * f64::from(k) / 20.0;
            let along = p.force(t, &f, 3.4).dot(&f.away);
            assert!(along + 0.6 >= last, "tremor aside, the ramp rises");
            last = along;
        }
    }
}
