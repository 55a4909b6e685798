//! Kinematics and statics of the Kinova Gen3 7-DOF arm
//! (URDF `GEN3-7DOF-VISION_ARM_URDF_V12`).
//!
//! Everything here is static: forward kinematics, the geometric
//! Jacobian of a point on the flange, the joint torques that hold a pose against gravity, and the
//! joint torques that resist an external wrench. All types are fixed-size
//! (no allocation per call). The controller uses it live (the torque
//! features and the calibration check in `torque/`) and the simulator uses
//! it to make torques; its gravity is checked against the independent
//! `pyKinovaGen3` model (`tests/fixtures/pykinova_gravity.json`,
//! `interop/pykinova_gravity.py`).
//!
//! # Sign convention (all torque outputs)
//!
//! Every torque this module returns is **the torque the actuator applies
//! about its own +z axis to hold the pose** (static equilibrium) — the sign
//! the reference values use. In generalized-force terms, with `J` the
//! Jacobian of the point where a force acts:
//!
//! * against an external wrench `[F; M]`: `tau = -Jᵀ [F; M]`;
//! * against gravity: `tau = dV/dq`, `V(q) = Σ m g z_com(q)`, which is the
//!   same thing with `F = -m g ẑ` at each centre of mass, so
//!   `gravity_torques` equals the sum of `wrench_torques` over the weights.
//!
//! Kinova's *measured* joint torque is reversed relative to the actuator's
//! command direction (see Kinova's own torque example), so the controller's
//! measured torques carry a configured sign (`torque.sign`, checked against
//! this model on the still arm); this module only speaks in actuator
//! (holding) torques.

use nalgebra::{Isometry3, Matrix4, SMatrix, Translation3, UnitQuaternion, Vector3};

/// Number of actuated joints.
pub const DOF: usize = 7;

/// Standard gravity (m/s², the CGPM value pyKinovaGen3 also uses); gravity acts along base −z.
pub const GRAVITY_MPS2: f64 = 9.80665;

/// A URDF joint origin: translation (m) then roll-pitch-yaw (rad) from the
/// parent frame, `R = Rz(yaw)·Ry(pitch)·Rx(roll)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Origin {
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
}

impl Origin {
    /// The origin as a rigid transform (parent → child, before any joint motion).
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.xyz;
        let [roll, pitch, yaw] = self.rpy;
        // Composed explicitly so the URDF order is visible, not implied by a helper.
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll);
        Isometry3::from_parts(Translation3::new(x, y, z), rot)
    }
}

/// Mass and centre of mass of one link, COM in the link's (child joint) frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkInertial {
    pub mass_kg: f64,
    pub com: [f64; 3],
}

const FRAC_PI_2: f64 = std::f64::consts::FRAC_PI_2;
const PI: f64 = std::f64::consts::PI;

/// Joint origins j1..j7 from the URDF; the parent of j1 is the base frame.
pub const JOINT_ORIGINS: [Origin; DOF] = [
    Origin { xyz: [0.0, 0.0, 0.15643], rpy: [PI, 0.0, 0.0] },
    Origin { xyz: [0.0, 0.005375, -0.12838], rpy: [FRAC_PI_2, 0.0, 0.0] },
    Origin { xyz: [0.0, -0.21038, -0.006375], rpy: [-FRAC_PI_2, 0.0, 0.0] },
    Origin { xyz: [0.0, 0.006375, -0.21038], rpy: [FRAC_PI_2, 0.0, 0.0] },
    Origin { xyz: [0.0, -0.20843, -0.006375], rpy: [-FRAC_PI_2, 0.0, 0.0] },
    Origin { xyz: [0.0, 0.00017505, -0.10593], rpy: [FRAC_PI_2, 0.0, 0.0] },
    Origin { xyz: [0.0, -0.10593, -0.00017505], rpy: [-FRAC_PI_2, 0.0, 0.0] },
];

/// Fixed end-effector frame relative to the j7 frame.
pub const EE_ORIGIN: Origin = Origin { xyz: [0.0, 0.0, -0.061525], rpy: [PI, 0.0, 0.0] };

/// Links 1..7 (link i moves with joint i). The base link's mass never loads a joint.
pub const LINKS: [LinkInertial; DOF] = [
    LinkInertial { mass_kg: 1.3773, com: [-2.3e-5, -0.010364, -0.07336] },
    LinkInertial { mass_kg: 1.1636, com: [-4.4e-5, -0.09958, -0.013278] },
    LinkInertial { mass_kg: 1.1636, com: [-4.4e-5, -0.006641, -0.117892] },
    LinkInertial { mass_kg: 0.9302, com: [-1.8e-5, -0.075478, -0.015006] },
    LinkInertial { mass_kg: 0.6781, com: [1e-6, -0.009432, -0.063883] },
    LinkInertial { mass_kg: 0.6781, com: [1e-6, -0.045483, -0.00965] },
    LinkInertial { mass_kg: 0.5006, com: [-0.000281, -0.011402, -0.029798] },
];

/// Continuous effort limits (N·m): large actuators j1–j4, small j5–j7.
pub const EFFORT_LIMITS_NM: [f64; DOF] = [39.0, 39.0, 39.0, 39.0, 9.0, 9.0, 9.0];

/// A point mass carried by the end effector (the hand, a held object).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Payload {
    pub mass_kg: f64,
    /// Centre of mass in the end-effector frame (m).
    pub com_ee: Vector3<f64>,
}

impl Payload {
    /// The Schunk SDH: 1.95 kg, COM 0.08 m along the end-effector z.
    pub const SDH: Payload = Payload { mass_kg: 1.95, com_ee: Vector3::new(0.0, 0.0, 0.08) };
}

/// Why a kinematics or statics call refused its inputs.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ArmError {
    #[error("joint angle q[{index}] is not finite ({value})")]
    NonFiniteJoint { index: usize, value: f64 },
    #[error("payload {index}: mass {mass_kg} kg must be finite and non-negative")]
    InvalidPayloadMass { index: usize, mass_kg: f64 },
    #[error("payload {index}: centre of mass is not finite")]
    NonFinitePayloadCom { index: usize },
    #[error("{what} has a non-finite component")]
    NonFiniteWrench { what: &'static str },
}

/// Every frame of one configuration, in base coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Frame of joint i *after* its rotation q_i (= link i's frame). Its origin
    /// and z axis are the joint's pivot and axis (a z rotation moves neither).
    pub joints: [Isometry3<f64>; DOF],
    /// The end-effector frame.
    pub ee: Isometry3<f64>,
}

impl Pose {
    /// End-effector origin in base coordinates (m).
    pub fn ee_position(&self) -> Vector3<f64> {
        self.ee.translation.vector
    }

    /// End-effector frame as a homogeneous matrix.
    pub fn ee_matrix(&self) -> Matrix4<f64> {
        self.ee.to_homogeneous()
    }

    /// Position (base frame) of a point given in the end-effector frame.
    pub fn ee_point(&self, point_ee: &Vector3<f64>) -> Vector3<f64> {
        self.ee.transform_point(&(*point_ee).into()).coords
    }

    /// Pivot of joint i and its unit axis, base frame.
    fn axis(&self, i: usize) -> (Vector3<f64>, Vector3<f64>) {
        let f = &self.joints[i];
        (f.translation.vector, f.rotation * Vector3::z())
    }
}

/// The Gen3 model: joint origins, link inertials, gravity. Built once,
/// then every call is allocation-free.
#[derive(Debug, Clone, PartialEq)]
pub struct Gen3 {
    origins: [Isometry3<f64>; DOF],
    ee_origin: Isometry3<f64>,
    link_mass: [f64; DOF],
    link_com: [Vector3<f64>; DOF],
    gravity: Vector3<f64>,
}

impl Default for Gen3 {
    fn default() -> Self {
        Self::urdf()
    }
}

impl Gen3 {
    /// The model from `GEN3-7DOF-VISION_ARM_URDF_V12` ([`JOINT_ORIGINS`],
    /// [`EE_ORIGIN`], [`LINKS`]), gravity −[`GRAVITY_MPS2`] along base z.
    pub fn urdf() -> Self {
        Gen3 {
            origins: JOINT_ORIGINS.map(|o| o.isometry()),
            ee_origin: EE_ORIGIN.isometry(),
            link_mass: LINKS.map(|l| l.mass_kg),
            link_com: LINKS.map(|l| Vector3::from(l.com)),
            gravity: Vector3::new(0.0, 0.0, -GRAVITY_MPS2),
        }
    }

    /// Gravity acceleration vector in the base frame (m/s²).
    pub fn gravity(&self) -> Vector3<f64> {
        self.gravity
    }

    /// Effort limits (N·m), same order as q.
    pub fn effort_limits(&self) -> [f64; DOF] {
        EFFORT_LIMITS_NM
    }

    /// All joint frames and the end-effector frame for joint angles `q` (rad).
    ///
    /// # Errors
    /// [`ArmError::NonFiniteJoint`] if any `q[i]` is NaN or infinite.
    pub fn forward(&self, q: &[f64; DOF]) -> Result<Pose, ArmError> {
        check_q(q)?;
        let mut t = Isometry3::identity();
        let mut joints = [Isometry3::identity(); DOF];
        for (i, frame) in joints.iter_mut().enumerate() {
            let spin = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[i]);
            t = t * self.origins[i] * Isometry3::from_parts(Translation3::identity(), spin);
            *frame = t;
        }
        Ok(Pose { joints, ee: t * self.ee_origin })
    }

    /// Joint torques that hold the pose against gravity on links 1–7 plus
    /// `payloads` (hand, held object) carried by the end effector.
    ///
    /// Sign: **the torque each actuator applies about its +z axis to hold the
    /// pose** (the sign of the reference values), i.e. `tau = dV/dq`
    /// with `V = Σ m g z_com`. Equals the sum of [`Gen3::wrench_torques`] of
    /// each weight `F = m·g` (pointing down) at its COM. Kinova's *measured*
    /// torque is reversed relative to this command direction (module docs).
    ///
    /// # Errors
    /// Non-finite `q`, a payload with non-finite or negative mass, or a
    /// non-finite payload COM.
    pub fn gravity_torques(&self, q: &[f64; DOF], payloads: &[Payload]) -> Result<[f64; DOF], ArmError> {
        let pose = self.forward(q)?;
        // Payloads all ride on link 7, so they can be lumped into one mass moment.
        let mut mass = 0.0;
        let mut moment = Vector3::zeros(); // Σ m·c, base frame
        for (index, p) in payloads.iter().enumerate() {
            if !(p.mass_kg.is_finite() && p.mass_kg >= 0.0) {
                return Err(ArmError::InvalidPayloadMass { index, mass_kg: p.mass_kg });
            }
            if !p.com_ee.iter().all(|v| v.is_finite()) {
                return Err(ArmError::NonFinitePayloadCom { index });
            }
            mass += p.mass_kg;
            moment += p.mass_kg * pose.ee_point(&p.com_ee);
        }
        // Tip to base: joint i carries every link from i outwards, so one
        // running sum gives all joints in O(n).
        let mut tau = [0.0; DOF];
        for i in (0..DOF).rev() {
            mass += self.link_mass[i];
            moment += self.link_mass[i] * pose.joints[i].transform_point(&self.link_com[i].into()).coords;
            let (o, z) = pose.axis(i);
            // Torque of the weights about the pivot is (Σmc − M·o) × g; hold = its negative.
            tau[i] = -z.dot(&(moment - mass * o).cross(&self.gravity));
        }
        Ok(tau)
    }

    /// Joint torques that resist (hold against) an external wrench: force
    /// `force_base` (N) applied at `point_ee` (a point in the end-effector
    /// frame, m) plus a free moment `moment_base` (N·m), both in base frame.
    ///
    /// Sign: the torque each actuator applies about its +z axis to hold,
    /// `tau = -J_pᵀ [F; M]` with `J_p` the geometric Jacobian of that point —
    /// the same convention as [`Gen3::gravity_torques`].
    ///
    /// # Errors
    /// Non-finite `q`, force, moment or point.
    pub fn wrench_torques(
        &self,
        q: &[f64; DOF],
        force_base: Vector3<f64>,
        moment_base: Vector3<f64>,
        point_ee: Vector3<f64>,
    ) -> Result<[f64; DOF], ArmError> {
        for (what, v) in [("force", &force_base), ("moment", &moment_base), ("application point", &point_ee)]
        {
            if !v.iter().all(|c| c.is_finite()) {
                return Err(ArmError::NonFiniteWrench { what });
            }
        }
        let pose = self.forward(q)?;
        let p = pose.ee_point(&point_ee);
        let mut tau = [0.0; DOF];
        for (i, t) in tau.iter_mut().enumerate() {
            let (o, z) = pose.axis(i);
            // Column i of J_p is [z × (p − o); z]; its dot with [F; M] is z·((p − o) × F + M).
            *t = -z.dot(&((p - o).cross(&force_base) + moment_base));
        }
        Ok(tau)
    }
}

impl Gen3 {
    /// Geometric Jacobian of a point fixed in the end-effector frame
    /// (`point_ee`, m), base frame, with the pose it was computed at.
    pub fn point_jacobian(
        &self,
        q: &[f64; DOF],
        point_ee: &Vector3<f64>,
    ) -> Result<(Pose, SMatrix<f64, 6, DOF>), ArmError> {
        let pose = self.forward(q)?;
        let p = pose.ee_point(point_ee);
        let mut jac = SMatrix::<f64, 6, DOF>::zeros();
        for i in 0..DOF {
            let (o, z) = pose.axis(i);
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&z.cross(&(p - o)));
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        Ok((pose, jac))
    }

    /// The holding torques of an unknown payload of mass `m` whose centre
    /// lies `d` along the end-effector z axis are `m·a + (m·d)·b`: linear in
    /// (m, m·d), so a still arm's torques identify both by least squares.
    /// Returns `(a, b)`.
    pub fn payload_basis(&self, q: &[f64; DOF]) -> Result<([f64; DOF], [f64; DOF]), ArmError> {
        let unit = Payload { mass_kg: 1.0, com_ee: Vector3::zeros() };
        let a = self.wrench_torques(q, self.gravity, Vector3::zeros(), unit.com_ee)?;
        let b_at_1m = self.wrench_torques(q, self.gravity, Vector3::zeros(), Vector3::z())?;
        Ok((a, std::array::from_fn(|i| b_at_1m[i] - a[i])))
    }
}

/// A joint angle (or an angle difference) wrapped to [-pi, pi): the one
/// wrap for every angle we read. Kortex reports 0..360 degrees, so a joint at
/// 180 degrees (the Gen3's joint 3 at home) reads +pi and -pi by turns in its
/// noise; comparisons and means go the short way round through this.
pub fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    (a + PI).rem_euclid(TAU) - PI
}

fn check_q(q: &[f64; DOF]) -> Result<(), ArmError> {
    match q.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(ArmError::NonFiniteJoint { index, value: q[index] }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deg(d: [f64; DOF]) -> [f64; DOF] {
        d.map(f64::to_radians)
    }

    const HANDOVER_POSE_DEG: [f64; DOF] = [0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0];

    /// Random poses and vectors from the crate's one seeded generator.
    struct Rng(crate::rng::SplitMix64);
    impl Rng {
        fn seeded(seed: u64) -> Self {
            Rng(crate::rng::SplitMix64::new(seed))
        }
        fn next(&mut self, lo: f64, hi: f64) -> f64 {
            self.0.range(lo, hi)
        }
        fn q(&mut self) -> [f64; DOF] {
            [0; DOF].map(|_| self.next(-PI, PI))
        }
        fn v3(&mut self, s: f64) -> Vector3<f64> {
            Vector3::new(self.next(-s, s), self.next(-s, s), self.next(-s, s))
        }
    }

    /// The Jacobian of the end-effector origin.
    fn ee_jacobian(arm: &Gen3, q: &[f64; DOF]) -> SMatrix<f64, 6, DOF> {
        arm.point_jacobian(q, &Vector3::zeros()).unwrap().1
    }

    #[test]
    fn angles_wrap_the_short_way_round() {
        assert_eq!(wrap_pi(PI), -PI);
        assert!((wrap_pi(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_pi(-0.25) + 0.25).abs() < 1e-15);
        assert!((wrap_pi(-PI + 0.01) - (PI - 0.02) - 0.03).abs() > 6.0, "a value, not a difference");
        assert!((wrap_pi((-PI + 0.01) - (PI - 0.02)) - 0.03).abs() < 1e-12, "a difference the short way");
    }

    /// Central difference of a scalar function of q, per joint.
    fn grad(q: &[f64; DOF], f: impl Fn(&[f64; DOF]) -> f64) -> [f64; DOF] {
        const H: f64 = 1e-6;
        let mut g = [0.0; DOF];
        for (i, gi) in g.iter_mut().enumerate() {
            let (mut qp, mut qm) = (*q, *q);
            qp[i] += H;
            qm[i] -= H;
            *gi = (f(&qp) - f(&qm)) / (2.0 * H);
        }
        g
    }

    fn assert_close(got: &[f64; DOF], want: &[f64; DOF], tol: f64, what: &str) {
        let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        for i in 0..DOF {
            assert!(
                (got[i] - want[i]).abs() <= tol * scale,
                "{what}: joint {} got {:?} want {:?}",
                i + 1,
                got,
                want
            );
        }
    }

    #[test]
    fn forward_matches_reference_ee_position() {
        let pose = Gen3::urdf().forward(&deg(HANDOVER_POSE_DEG)).unwrap();
        let p = pose.ee_position();
        let want = Vector3::new(0.4567, 0.0014, 0.4337);
        assert!((p - want).abs().max() < 1e-3, "ee at {p:?}");
        assert_eq!(pose.ee_matrix().fixed_view::<3, 1>(0, 3).into_owned(), p);
    }

    #[test]
    fn forward_at_zero_is_straight_up() {
        // All-zero is the arm fully extended vertically: x ≈ 0, z = sum of link lengths.
        let p = Gen3::urdf().forward(&[0.0; DOF]).unwrap().ee_position();
        let z = 0.15643 + 0.12838 + 0.21038 + 0.21038 + 0.20843 + 0.10593 + 0.10593 + 0.061525;
        assert!(p.x.abs() < 1e-12 && (p.z - z).abs() < 1e-12, "{p:?}");
    }

    /// The independent symbolic Gen3 model of PyPI's `pyKinovaGen3` 0.2.0
    /// (arm links only, g = 9.80665), at 120 random poses within the joint
    /// limits; `interop/pykinova_gravity.py --check` recomputes the fixture
    /// with the package itself in CI.
    #[test]
    fn gravity_matches_pykinovagen3_at_random_poses() {
        #[derive(serde::Deserialize)]
        struct Fixture {
            g: f64,
            poses: Vec<Sample>,
        }
        #[derive(serde::Deserialize)]
        struct Sample {
            q: [f64; DOF],
            tau: [f64; DOF],
        }
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/pykinova_gravity.json");
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let fixture: Fixture = serde_json::from_str(&text).unwrap();
        assert_eq!(fixture.g, GRAVITY_MPS2, "the same standard gravity");
        assert!(fixture.poses.len() >= 100);
        let arm = Gen3::urdf();
        let mut worst = 0.0f64;
        for s in &fixture.poses {
            let tau = arm.gravity_torques(&s.q, &[]).unwrap();
            for (ours, theirs) in tau.iter().zip(&s.tau) {
                worst = worst.max((ours - theirs).abs());
            }
        }
        assert!(worst <= 0.02, "max |ours - pyKinovaGen3| = {worst} N·m");
    }

    #[test]
    fn a_payload_is_linear_in_mass_and_mass_times_offset() {
        let arm = Gen3::urdf();
        let mut rng = Rng::seeded(9);
        for _ in 0..20 {
            let q = rng.q();
            let (a, b) = arm.payload_basis(&q).unwrap();
            let (m, d) = (rng.next(0.1, 1.5), rng.next(0.05, 0.2));
            let direct = arm
                .gravity_torques(&q, &[Payload { mass_kg: m, com_ee: Vector3::new(0.0, 0.0, d) }])
                .unwrap();
            let links = arm.gravity_torques(&q, &[]).unwrap();
            let want: [f64; DOF] = std::array::from_fn(|i| direct[i] - links[i]);
            let got: [f64; DOF] = std::array::from_fn(|i| m * a[i] + m * d * b[i]);
            assert_close(&got, &want, 1e-9, "payload basis");
        }
    }

    #[test]
    fn holding_torques_match_reference_at_handover_pose() {
        let tau = Gen3::urdf().gravity_torques(&deg(HANDOVER_POSE_DEG), &[Payload::SDH]).unwrap();
        let want = [0.0, -19.0, -0.2, 12.7, 0.0, 5.7, 0.0];
        for i in 0..DOF {
            assert!((tau[i] - want[i]).abs() <= 0.5, "joint {}: {tau:?} vs {want:?}", i + 1);
        }
    }

    #[test]
    fn holding_torques_match_reference_arm_horizontal() {
        let tau = Gen3::urdf()
            .gravity_torques(&deg([0.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0]), &[Payload::SDH])
            .unwrap();
        let want = [0.0, -42.3, 0.6, -17.9, 0.0, -5.7, -0.1];
        for i in 0..DOF {
            assert!((tau[i] - want[i]).abs() <= 0.5, "joint {}: {tau:?} vs {want:?}", i + 1);
        }
    }

    #[test]
    fn jacobian_linear_rows_match_finite_differences() {
        let arm = Gen3::urdf();
        let mut rng = Rng::seeded(1);
        for _ in 0..50 {
            let q = rng.q();
            let jac = ee_jacobian(&arm, &q);
            for axis in 0..3 {
                let fd = grad(&q, |q| arm.forward(q).unwrap().ee_position()[axis]);
                let row: [f64; DOF] = std::array::from_fn(|i| jac[(axis, i)]);
                assert_close(&row, &fd, 1e-6, "linear row");
            }
        }
    }

    #[test]
    fn jacobian_angular_rows_match_rotation_finite_differences() {
        let arm = Gen3::urdf();
        let mut rng = Rng::seeded(2);
        const H: f64 = 1e-6;
        for _ in 0..20 {
            let q = rng.q();
            let jac = ee_jacobian(&arm, &q);
            for i in 0..DOF {
                let (mut qp, mut qm) = (q, q);
                qp[i] += H;
                qm[i] -= H;
                let rp = arm.forward(&qp).unwrap().ee.rotation;
                let rm = arm.forward(&qm).unwrap().ee.rotation;
                // Base-frame angular velocity: log(R+ · R−ᵀ) / 2h.
                let w = (rp * rm.inverse()).scaled_axis() / (2.0 * H);
                let col = jac.fixed_view::<3, 1>(3, i).into_owned();
                assert!((w - col).abs().max() < 1e-6, "joint {}: {w:?} vs {col:?}", i + 1);
            }
        }
    }

    #[test]
    fn wrench_torques_match_virtual_work() {
        // Holding against F at p: tau = -d(F·p)/dq.
        let arm = Gen3::urdf();
        let mut rng = Rng::seeded(3);
        for _ in 0..50 {
            let q = rng.q();
            let force = rng.v3(20.0);
            let point = rng.v3(0.2);
            let tau = arm.wrench_torques(&q, force, Vector3::zeros(), point).unwrap();
            let fd = grad(&q, |q| -force.dot(&arm.forward(q).unwrap().ee_point(&point)));
            assert_close(&tau, &fd, 1e-6, "wrench vs work");
        }
    }

    #[test]
    fn wrench_moment_equals_jacobian_transpose() {
        // At the EE origin, tau = -Jᵀ[F; M] exactly.
        let arm = Gen3::urdf();
        let mut rng = Rng::seeded(4);
        for _ in 0..20 {
            let q = rng.q();
            let (force, moment) = (rng.v3(10.0), rng.v3(3.0));
            let tau = arm.wrench_torques(&q, force, moment, Vector3::zeros()).unwrap();
            let mut w = SMatrix::<f64, 6, 1>::zeros();
            w.fixed_view_mut::<3, 1>(0, 0).copy_from(&force);
            w.fixed_view_mut::<3, 1>(3, 0).copy_from(&moment);
            let jt = -(ee_jacobian(&arm, &q).transpose() * w);
            let want: [f64; DOF] = std::array::from_fn(|i| jt[i]);
            assert_close(&tau, &want, 1e-12, "moment");
        }
    }

    /// V(q) = Σ m g z_com over links and payloads.
    fn potential(arm: &Gen3, q: &[f64; DOF], payloads: &[Payload]) -> f64 {
        let pose = arm.forward(q).unwrap();
        let links: f64 = (0..DOF)
            .map(|i| {
                let c = pose.joints[i].transform_point(&Vector3::from(LINKS[i].com).into());
                LINKS[i].mass_kg * GRAVITY_MPS2 * c.z
            })
            .sum();
        let loads: f64 = payloads.iter().map(|p| p.mass_kg * GRAVITY_MPS2 * pose.ee_point(&p.com_ee).z).sum();
        links + loads
    }

    #[test]
    fn gravity_torques_match_potential_gradient() {
        let arm = Gen3::urdf();
        let mut rng = Rng::seeded(5);
        for _ in 0..50 {
            let q = rng.q();
            let object = Payload { mass_kg: rng.next(0.0, 2.0), com_ee: rng.v3(0.15) };
            let loads = [Payload::SDH, object];
            let tau = arm.gravity_torques(&q, &loads).unwrap();
            let fd = grad(&q, |q| potential(&arm, q, &loads));
            assert_close(&tau, &fd, 1e-6, "gravity vs dV/dq");
        }
    }

    #[test]
    fn gravity_torques_equal_sum_of_weight_wrenches() {
        let arm = Gen3::urdf();
        let mut rng = Rng::seeded(6);
        for _ in 0..20 {
            let q = rng.q();
            let tau = arm.gravity_torques(&q, &[Payload::SDH]).unwrap();
            let pose = arm.forward(&q).unwrap();
            let mut sum = [0.0; DOF];
            // A weight on link i loads only joints 1..=i (`upto`); the EE-frame
            // wrench_torques would also charge the joints beyond it.
            let mut add =
                |t: [f64; DOF], upto: usize| sum.iter_mut().zip(t).take(upto + 1).for_each(|(s, t)| *s += t);
            for (i, link) in LINKS.iter().enumerate() {
                // Express the link COM in the EE frame so wrench_torques can take it.
                let c_base = pose.joints[i].transform_point(&Vector3::from(link.com).into());
                let c_ee = pose.ee.inverse_transform_point(&c_base).coords;
                add(arm.wrench_torques(&q, link.mass_kg * arm.gravity(), Vector3::zeros(), c_ee).unwrap(), i);
            }
            let sdh = Payload::SDH;
            let weight = sdh.mass_kg * arm.gravity();
            add(arm.wrench_torques(&q, weight, Vector3::zeros(), sdh.com_ee).unwrap(), DOF - 1);
            assert_close(&tau, &sum, 1e-9, "gravity vs Σ wrench");
        }
    }

    #[test]
    fn payloads_add_linearly() {
        let arm = Gen3::urdf();
        let q = deg(HANDOVER_POSE_DEG);
        let bare = arm.gravity_torques(&q, &[]).unwrap();
        let obj = Payload { mass_kg: 0.5, com_ee: Vector3::new(0.0, 0.02, 0.15) };
        let both = arm.gravity_torques(&q, &[Payload::SDH, obj]).unwrap();
        let each: [f64; DOF] = std::array::from_fn(|i| {
            arm.gravity_torques(&q, &[Payload::SDH]).unwrap()[i] + arm.gravity_torques(&q, &[obj]).unwrap()[i]
                - bare[i]
        });
        assert_close(&both, &each, 1e-12, "superposition");
    }

    #[test]
    fn non_finite_inputs_are_rejected() {
        let arm = Gen3::urdf();
        let mut q = [0.0; DOF];
        q[3] = f64::NAN;
        assert!(matches!(arm.forward(&q), Err(ArmError::NonFiniteJoint { index: 3, .. })));
        assert!(arm.point_jacobian(&q, &Vector3::zeros()).is_err());
        assert!(arm.gravity_torques(&q, &[]).is_err());
        q[3] = f64::INFINITY;
        assert!(arm.wrench_torques(&q, Vector3::x(), Vector3::zeros(), Vector3::zeros()).is_err());

        let q = [0.0; DOF];
        let bad_mass = Payload { mass_kg: -1.0, ..Payload::SDH };
        assert!(matches!(
            arm.gravity_torques(&q, &[Payload::SDH, bad_mass]),
            Err(ArmError::InvalidPayloadMass { index: 1, .. })
        ));
        let bad_com = Payload { com_ee: Vector3::new(0.0, f64::NAN, 0.0), ..Payload::SDH };
        assert!(matches!(
            arm.gravity_torques(&q, &[bad_com]),
            Err(ArmError::NonFinitePayloadCom { index: 0 })
        ));
        let nan = Vector3::new(f64::NAN, 0.0, 0.0);
        for (f, m, p) in
            [(nan, Vector3::zeros(), Vector3::zeros()), (Vector3::zeros(), nan, Vector3::zeros())]
        {
            assert!(matches!(arm.wrench_torques(&q, f, m, p), Err(ArmError::NonFiniteWrench { .. })));
        }
        assert!(arm.wrench_torques(&q, Vector3::x(), Vector3::zeros(), nan).is_err());
    }
}
