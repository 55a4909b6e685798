//! The world a simulated session spans: where the arm presents the object
//! (a pose found by inverse kinematics for an object in front of the
//! receiver), which object it holds, and how its torque sensors misbehave.
//!
//! Three worlds:
//! * `Fixed`: Kinova's home pose, one object, the default sensor model (the
//!   paper's set-up; the default session and its tests);
//! * `Training`: every subject's set-up drawn from the training ranges;
//! * `Shifted`: every range outside the training ones (poses further out
//!   and to the side, heavier objects further from the flange, a noisier
//!   sensor with another resonance): an evaluation of what the model never
//!   saw.
//!
//! The training world can leave a factor out (`Factor`), for the model
//! card's leave-factor-out table: trained on some poses, scored on others.

use nalgebra::Vector3;

use crate::arm::{Gen3, Payload, DOF, EFFORT_LIMITS_NM};
use crate::domain::JOINTS;
use crate::rng::SplitMix64;

/// Assumed sensor model (not published by Kinova).
pub const RESOLUTION_NM: f64 = 0.01;
pub const NOISE_NM: [f64; JOINTS] = [0.06, 0.06, 0.06, 0.06, 0.03, 0.03, 0.03];
pub const BIAS_MAX_NM: f64 = 0.2;

/// Where the object sits in the hand, in the end-effector frame (m): held
/// between the fingers, in front of the palm.
pub const OBJECT_IN_EE: Vector3<f64> = Vector3::new(0.0, 0.0, 0.16);

/// Kinova's home pose (deg): the paper's presenting pose.
pub const HOME_DEG: [f64; JOINTS] = [0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0];

/// Joint limits of the Gen3's limited joints (deg; the others turn freely).
pub const JOINT_LIMITS_DEG: [Option<f64>; JOINTS] =
    [None, Some(128.9), None, Some(147.8), None, Some(120.3), None];

/// How a session's torque sensors report (all per joint, N·m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorModel {
    pub noise_nm: [f64; JOINTS],
    /// Share of samples with a heavy-tailed error (Student-t like, x `tail_scale`).
    pub tail_share: f64,
    pub tail_scale: f64,
    pub bias_nm: [f64; JOINTS],
    /// Slow drift: amplitude and period (s).
    pub drift_nm: [f64; JOINTS],
    pub drift_period_s: f64,
    /// A structural mode sampled without anti-aliasing.
    pub resonance_hz: f64,
    pub resonance_nm: [f64; JOINTS],
    /// Sampling phase of the 40 Hz grid (s).
    pub phase_s: f64,
    /// Joint-angle noise (rad).
    pub position_noise_rad: f64,
    /// The signal chain's own shape ([`TorqueSensor`]): a per-joint gain
    /// error, an averaging filter and its delay (s), the resolution (N·m).
    pub gain: [f64; JOINTS],
    pub average_s: f64,
    pub delay_s: f64,
    pub resolution_nm: f64,
}

/// Which torque sensor model a session's set-ups report through.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum TorqueSensor {
    /// The assumed Gen3 sensor of every world: the torque at the sample's
    /// instant, 0.01 N·m resolution, with the world's noise, bias, drift and
    /// mode. Every model was trained on it.
    #[default]
    Standard,
    /// A second model, for evaluations under shift, unlike the first in
    /// its chain: each joint's gain off by up to 4 % (a strain gauge's
    /// calibration), the torque averaged over 40 ms and read 15 ms late (a
    /// filtering drive), 0.05 N·m resolution; the world's noise, bias,
    /// drift and mode on top.
    Filtered,
}

impl TorqueSensor {
    /// `sensor` as this model reports; `key` seeds the gains (one draw per
    /// set-up).
    pub fn apply(self, sensor: SensorModel, seed: u64, key: u64) -> SensorModel {
        match self {
            TorqueSensor::Standard => sensor,
            TorqueSensor::Filtered => {
                let mut r = SplitMix64::at(seed, 0x6A17, key);
                SensorModel {
                    gain: std::array::from_fn(|_| r.range(0.96, 1.04)),
                    average_s: 0.040,
                    delay_s: 0.015,
                    resolution_nm: 0.05,
                    ..sensor
                }
            }
        }
    }
}

impl SensorModel {
    /// The assumed Gen3 sensor of the default session (Kinova publishes no
    /// noise figures; see `session.rs`).
    pub fn default_gen3(bias_nm: [f64; JOINTS]) -> Self {
        SensorModel {
            noise_nm: NOISE_NM,
            tail_share: 0.0,
            tail_scale: 0.0,
            bias_nm,
            drift_nm: [0.0; JOINTS],
            drift_period_s: 60.0,
            resonance_hz: 0.0,
            resonance_nm: [0.0; JOINTS],
            phase_s: 0.0,
            position_noise_rad: 2e-5,
            gain: [1.0; JOINTS],
            average_s: 0.0,
            delay_s: 0.0,
            resolution_nm: RESOLUTION_NM,
        }
    }
}

/// One subject's set-up: where, with what, measured how.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Setup {
    pub q: [f64; JOINTS],
    pub object: Payload,
    pub sensor: SensorModel,
    /// Scales the receiver's forces (wider than the subjects' own range).
    pub force_scale: f64,
}

/// A factor the training world can be restricted on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Factor {
    /// Objects to the robot's left only (y > 0).
    PosesLeft,
    /// Objects to the robot's right only.
    PosesRight,
    /// Objects up to 0.6 kg.
    Light,
    /// Objects from 0.9 kg.
    Heavy,
    /// Gaussian sensor noise only.
    CleanSensor,
    /// Heavy-tailed noise, drift and resonance only.
    RoughSensor,
}

impl Factor {
    pub fn name(self) -> &'static str {
        match self {
            Factor::PosesLeft => "poses-left",
            Factor::PosesRight => "poses-right",
            Factor::Light => "light",
            Factor::Heavy => "heavy",
            Factor::CleanSensor => "clean-sensor",
            Factor::RoughSensor => "rough-sensor",
        }
    }
}

/// Which world a session is drawn from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum World {
    Fixed { object_mass_kg: f64 },
    Training { only: Option<Factor> },
    Shifted,
}

impl World {
    /// The world a configuration or command line names (`only` restricts
    /// the training world; `object_mass_kg` is the fixed world's object).
    pub fn configured(name: crate::config::SimWorld, only: Option<Factor>, object_mass_kg: f64) -> Self {
        use crate::config::SimWorld;
        match name {
            SimWorld::Fixed => World::Fixed { object_mass_kg },
            SimWorld::Training => World::Training { only },
            SimWorld::Shifted => World::Shifted,
        }
    }
}

/// The ranges one world draws from.
struct Ranges {
    azimuth_deg: (f64, f64),
    /// Mirror the azimuth to both sides.
    both_sides: bool,
    radius_m: (f64, f64),
    height_m: (f64, f64),
    pitch_deg: (f64, f64),
    mass_kg: (f64, f64),
    com_m: (f64, f64),
    noise_nm: (f64, f64),
    tail_share: (f64, f64),
    bias_nm: f64,
    drift_nm: (f64, f64),
    resonance_hz: (f64, f64),
    resonance_nm: (f64, f64),
    force_scale: (f64, f64),
}

impl World {
    fn ranges(self) -> Ranges {
        let training = Ranges {
            azimuth_deg: (-35.0, 35.0),
            both_sides: false,
            radius_m: (0.40, 0.60),
            height_m: (0.25, 0.55),
            pitch_deg: (-20.0, 20.0),
            mass_kg: (0.1, 1.5),
            com_m: (0.08, 0.16),
            noise_nm: (0.02, 0.15),
            tail_share: (0.0, 0.02),
            bias_nm: 0.3,
            drift_nm: (0.0, 0.3),
            resonance_hz: (9.0, 18.0),
            resonance_nm: (0.0, 0.2),
            force_scale: (0.4, 2.2),
        };
        match self {
            World::Fixed { .. } => training,
            World::Training { only } => match only {
                None => training,
                Some(Factor::PosesLeft) => Ranges { azimuth_deg: (5.0, 35.0), ..training },
                Some(Factor::PosesRight) => Ranges { azimuth_deg: (-35.0, -5.0), ..training },
                Some(Factor::Light) => Ranges { mass_kg: (0.1, 0.6), ..training },
                Some(Factor::Heavy) => Ranges { mass_kg: (0.9, 1.5), ..training },
                Some(Factor::CleanSensor) => Ranges {
                    tail_share: (0.0, 0.0),
                    drift_nm: (0.0, 0.0),
                    resonance_nm: (0.0, 0.0),
                    noise_nm: (0.02, 0.08),
                    ..training
                },
                Some(Factor::RoughSensor) => Ranges {
                    tail_share: (0.01, 0.02),
                    drift_nm: (0.1, 0.3),
                    resonance_nm: (0.05, 0.2),
                    noise_nm: (0.08, 0.15),
                    ..training
                },
            },
            World::Shifted => Ranges {
                azimuth_deg: (38.0, 50.0),
                both_sides: true,
                radius_m: (0.60, 0.66),
                height_m: (0.56, 0.62),
                // Pointing down at the receiver's hand, steeper than trained.
                pitch_deg: (-45.0, -25.0),
                mass_kg: (1.5, 1.9),
                com_m: (0.165, 0.18),
                noise_nm: (0.15, 0.25),
                tail_share: (0.02, 0.04),
                bias_nm: 0.5,
                drift_nm: (0.3, 0.5),
                resonance_hz: (19.0, 24.0),
                resonance_nm: (0.2, 0.35),
                force_scale: (0.3, 2.6),
            },
        }
    }

    /// The set-up of subject `n` (seeded per world and subject).
    pub fn setup(self, arm: &Gen3, seed: u64, n: u32) -> Setup {
        if let World::Fixed { object_mass_kg } = self {
            // One bias per session, as the paper's set-up (the stream the
            // default session has always drawn it from).
            let mut b = SplitMix64::at(seed, 0xB1A5, 0);
            let bias = std::array::from_fn(|_| b.range(-BIAS_MAX_NM, BIAS_MAX_NM));
            return Setup {
                q: HOME_DEG.map(f64::to_radians),
                object: Payload { mass_kg: object_mass_kg, com_ee: OBJECT_IN_EE },
                sensor: SensorModel::default_gen3(bias),
                force_scale: 1.0,
            };
        }
        let mut r = SplitMix64::at(seed, 0x0005_E70B, u64::from(n));
        let g = self.ranges();
        let bias: [f64; JOINTS] = std::array::from_fn(|_| r.range(-g.bias_nm, g.bias_nm));
        let noise = r.range(g.noise_nm.0, g.noise_nm.1);
        let sensor = SensorModel {
            noise_nm: std::array::from_fn(|j| if j < 4 { noise } else { noise * 0.5 }),
            tail_share: r.range(g.tail_share.0, g.tail_share.1),
            tail_scale: 6.0,
            bias_nm: bias,
            drift_nm: std::array::from_fn(|_| r.range(g.drift_nm.0, g.drift_nm.1)),
            drift_period_s: r.range(20.0, 80.0),
            resonance_hz: r.range(g.resonance_hz.0, g.resonance_hz.1),
            resonance_nm: std::array::from_fn(|_| r.range(g.resonance_nm.0, g.resonance_nm.1)),
            phase_s: r.range(0.0, 0.025),
            position_noise_rad: 2e-5,
            gain: [1.0; JOINTS],
            average_s: 0.0,
            delay_s: 0.0,
            resolution_nm: RESOLUTION_NM,
        };
        let force_scale = r.range(g.force_scale.0, g.force_scale.1);
        // Poses: draw object placements until one is reachable within the
        // joint limits and the wrist's effort limit.
        for _ in 0..200 {
            let mut az = r.range(g.azimuth_deg.0, g.azimuth_deg.1);
            if g.both_sides && r.uniform() < 0.5 {
                az = -az;
            }
            let (rad, h, pitch) = (
                r.range(g.radius_m.0, g.radius_m.1),
                r.range(g.height_m.0, g.height_m.1),
                r.range(g.pitch_deg.0, g.pitch_deg.1),
            );
            let object = Payload {
                mass_kg: r.range(g.mass_kg.0, g.mass_kg.1),
                com_ee: Vector3::new(0.0, 0.0, r.range(g.com_m.0, g.com_m.1)),
            };
            let (s, c) = az.to_radians().sin_cos();
            let (ps, pc) = pitch.to_radians().sin_cos();
            let approach = Vector3::new(c * pc, s * pc, ps);
            let at = Vector3::new(rad * c, rad * s, h);
            let Some(q) = reach(arm, &at, &approach, object.com_ee.z) else { continue };
            let loads = arm.gravity_torques(&q, &[Payload::SDH, object]);
            // Room for the receiver's forces: at rest at most 80 % of each
            // large actuator's limit and 90 % of each wrist actuator's.
            let room = |j: usize| if j < 4 { 0.8 } else { 0.9 };
            if loads
                .is_ok_and(|t| t.iter().enumerate().all(|(j, t)| t.abs() <= room(j) * EFFORT_LIMITS_NM[j]))
            {
                return Setup { q, object, sensor, force_scale };
            }
        }
        // Unreachable ranges are a bug in the table above, caught by the tests.
        Setup {
            q: HOME_DEG.map(f64::to_radians),
            object: Payload { mass_kg: g.mass_kg.0, com_ee: Vector3::new(0.0, 0.0, g.com_m.0) },
            sensor,
            force_scale,
        }
    }
}

/// Joint angles that put the object's centre (`com_m` along the flange
/// axis) at `at` with the flange's z axis along `approach`, from Kinova's
/// home pose: damped least squares on the position and the axis, within
/// the joint limits. `None` if it does not converge.
pub fn reach(arm: &Gen3, at: &Vector3<f64>, approach: &Vector3<f64>, com_m: f64) -> Option<[f64; DOF]> {
    let approach = approach.try_normalize(1e-9)?;
    let home = HOME_DEG.map(f64::to_radians);
    // Seeds: home, and home turned about the base toward the target.
    let azimuth = at.y.atan2(at.x);
    [0.0, -azimuth, azimuth].into_iter().find_map(|turn| {
        let mut seed = home;
        seed[0] += turn;
        descend(arm, seed, at, &approach, com_m)
    })
}

fn descend(
    arm: &Gen3,
    mut q: [f64; DOF],
    at: &Vector3<f64>,
    approach: &Vector3<f64>,
    com_m: f64,
) -> Option<[f64; DOF]> {
    let point = Vector3::new(0.0, 0.0, com_m);
    for _ in 0..600 {
        let (pose, jac) = arm.point_jacobian(&q, &point).ok()?;
        let z = pose.ee.rotation * Vector3::z();
        let e_pos = at - pose.ee_point(&point);
        let e_rot = z.cross(approach);
        if e_pos.norm() < 1e-4 && e_rot.norm() < 1e-3 && z.dot(approach) > 0.0 {
            let in_limits = q
                .iter()
                .zip(JOINT_LIMITS_DEG)
                .all(|(v, l)| l.is_none_or(|l| wrap(*v).to_degrees().abs() <= l));
            return in_limits.then_some(q);
        }
        // Pointing backwards: push the axis round first.
        let e_rot = if z.dot(approach) < 0.0 && e_rot.norm() < 1e-6 { z.cross(&Vector3::z()) } else { e_rot };
        let e = nalgebra::SVector::<f64, 6>::new(e_pos.x, e_pos.y, e_pos.z, e_rot.x, e_rot.y, e_rot.z);
        let jjt = jac * jac.transpose() + nalgebra::SMatrix::<f64, 6, 6>::identity() * 1e-4;
        let dq = jac.transpose() * jjt.cholesky()?.solve(&e);
        for j in 0..DOF {
            q[j] += dq[j].clamp(-0.1, 0.1);
            if let Some(l) = JOINT_LIMITS_DEG[j] {
                // Limits hold on the wrapped angle (home's 230 deg is -130 deg).
                q[j] = wrap(q[j]).clamp(-l.to_radians(), l.to_radians());
            }
        }
    }
    None
}

/// An angle in (-pi, pi].
fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a.rem_euclid(t);
    if w > std::f64::consts::PI {
        w - t
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_world_draws_reachable_set_ups_within_its_ranges() {
        let arm = Gen3::urdf();
        for world in [World::Training { only: None }, World::Shifted] {
            let g = world.ranges();
            for n in 0..12 {
                let s = world.setup(&arm, 3, n);
                let p = arm.forward(&s.q).unwrap().ee_point(&s.object.com_ee);
                let radius = p.xy().norm();
                assert!(
                    (g.radius_m.0 - 1e-3..=g.radius_m.1 + 1e-3).contains(&radius),
                    "{world:?} {n}: {p:?}"
                );
                assert!((g.mass_kg.0..=g.mass_kg.1).contains(&s.object.mass_kg));
                let az = p.y.atan2(p.x).to_degrees().abs();
                if world == World::Shifted {
                    assert!(az >= 37.9, "outside the training azimuths: {az}");
                }
                let loads = arm.gravity_torques(&s.q, &[Payload::SDH, s.object]).unwrap();
                assert!(loads.iter().zip(EFFORT_LIMITS_NM).all(|(t, l)| t.abs() <= l), "{loads:?}");
            }
        }
    }

    #[test]
    fn the_home_pose_reaches_itself() {
        let arm = Gen3::urdf();
        let q = HOME_DEG.map(f64::to_radians);
        let pose = arm.forward(&q).unwrap();
        let point = Vector3::new(0.0, 0.0, 0.12);
        let got = reach(&arm, &pose.ee_point(&point), &(pose.ee.rotation * Vector3::z()), 0.12).unwrap();
        let back = arm.forward(&got).unwrap();
        assert!((back.ee_point(&point) - pose.ee_point(&point)).norm() < 1e-3);
    }
}
