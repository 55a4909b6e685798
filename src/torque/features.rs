//! Torque features that do not depend on the presenting pose or the object:
//! the receiver's wrench at the object, in the object's frame.
//!
//! Raw joint torques mix three things: the arm's and the hand's weight, the
//! object's weight, and the receiver's push or pull. The first two depend on
//! the pose and the object and dwarf the third, so a classifier trained on
//! raw torques at one pose reads a still arm at another as a pull. Here,
//! per sample:
//!
//! 1. `τ_hold = sign · (τ_measured − offset)` (`torque.sign`, `torque.offsets_nm`);
//! 2. `τ_ext = τ_hold − G(q; links, hand, payload) − r₀`: what gravity does
//!    not explain, with the payload (mass, centre along the flange axis)
//!    fitted on the still, presented arm and `r₀` that fit's residual, so
//!    `τ_ext ≈ 0` at the baseline;
//! 3. the receiver's wrench `w` from `τ_ext = −Jᵀ w` (damped least squares,
//!    7 joints → 6 components; `J` at the grasp point), with the force and
//!    moment expressed along the object's axes `away` (the approach axis,
//!    toward the receiver), `up` (base z made orthogonal to it) and `side`;
//! 4. the part of `τ_ext` no wrench at the object explains (a touch on the
//!    arm elsewhere, a model error), as its norm.
//!
//! The 7 channels, in order: force away, up, side (N); moment about away,
//! up, side (N·m); unexplained torque (N·m). Pull is +away, push −away,
//! pull-up +away and +up, hold +up.
//!
//! Trust: a baseline is taken over `baseline_samples` samples of a still arm
//! after every rearm (a new object presented) and at start-up, and again
//! whenever the arm has moved. Until it is set, and while the arm moves, the
//! features carry no evidence; the stage reports each change
//! ([`Evidence`]), and the FSM does not count a verdict whose window began
//! before the baseline was set (a window holding the zeros of the settling
//! rows shows a step from nothing, not the receiver). The baseline's fit is
//! the calibration check: a residual beyond `max_residual_nm`, a payload that
//! is not a payload, a sign or joint order that fits better than the
//! configured one is a `torque-calibration` fault (see [`calibrate`]). The
//! scatter of the same samples, carried through the force's map, is the
//! baseline's [`ForceNoise`]: a heavy object held far out reads 1-2 N of
//! noise as force, and the FSM wants a receiver's force to stand out of it.
//!
//! No allocation and no clock: time comes with the samples.

use nalgebra::{SMatrix, SVector, Vector3};

use crate::arm::{wrap_pi, Gen3, Payload, DOF};
use crate::domain::{TorqueSample, JOINTS};
use crate::time::Timestamp;

/// The feature set's name in model cards.
pub const FEATURES: &str = "task-wrench-v1";
/// Channels per sample.
pub const CHANNELS: usize = 7;
/// Channel names, in order (model cards list them).
pub const CHANNEL_NAMES: [&str; CHANNELS] =
    ["force_away", "force_up", "force_side", "moment_away", "moment_up", "moment_side", "unexplained"];

/// Settings of the feature stage and its calibration check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureConfig {
    /// `+1` or `-1`: measured torque = sign x the torque the actuator
    /// applies to hold (Kinova reports it reversed: -1).
    pub sign: f64,
    /// Subtracted from each measured torque first (N·m).
    pub offsets_nm: [f64; JOINTS],
    /// Where the receiver's hand meets the object, along the end-effector z
    /// axis from the flange (m).
    pub grasp_point_m: f64,
    /// The presenting pose (rad) for samples without joint angles.
    pub fixed_pose_rad: Option<[f64; JOINTS]>,
    /// Still samples that make a baseline.
    pub baseline_samples: u32,
    /// A joint further than this from the baseline pose (rad) means the arm moved.
    pub still_rad: f64,
    /// Largest residual of the still arm's fit (N·m, any joint).
    pub max_residual_nm: f64,
    /// Largest payload the fit may find (kg).
    pub max_payload_kg: f64,
    /// The sign can only be checked where gravity loads the joints by at
    /// least this (N·m, the largest joint).
    pub min_gravity_nm: f64,
}

/// Whether the features are evidence, as the stage last reported it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Evidence {
    /// Verdicts on windows starting at or after `since` may count.
    Trusted { since: Timestamp, fit: Fit, noise: ForceNoise },
    /// Collecting a still baseline (after a rearm, at start-up, after motion).
    Settling,
    /// The arm moves: the baseline no longer holds.
    Moving,
    /// The still arm's torques do not fit the model: a fault.
    Miscalibrated(Misfit),
    /// No joint angles and no configured fixed pose: nothing to model.
    NoPose,
    /// A sample's features could not be computed on the trusted baseline
    /// (the arm model refused the pose, a singular map, a non-finite
    /// result): trust is withdrawn until a new still baseline.
    Unmodelled(FitFailure),
}

/// Why one sample's features could not be computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FitFailure {
    /// The arm model refused the pose or the payloads (a non-finite angle).
    ArmModel,
    /// A least-squares map did not factor (Cholesky failed): the Jacobian
    /// is singular or not finite here.
    Singular,
    /// The computed features are not all finite (a non-finite torque).
    NotFinite,
}

impl std::fmt::Display for FitFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            FitFailure::ArmModel => "the arm model refused the sample's pose",
            FitFailure::Singular => "the Jacobian at the grasp point is singular here (no least-squares map)",
            FitFailure::NotFinite => "the sample's features are not finite",
        })
    }
}

impl Evidence {
    pub fn trusted_since(&self) -> Option<Timestamp> {
        match self {
            Evidence::Trusted { since, .. } => Some(*since),
            _ => None,
        }
    }
}

/// How much the receiver's force (feature channels `away` and `up`) scatters
/// on the still arm, sample to sample: the sensor's noise at this pose and
/// load, seen through the force's least-squares map. A force the FSM takes
/// as the receiver's must stand out of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForceNoise {
    /// Standard deviation of one sample's force along `away` and `up` (N).
    pub sample_sd_n: [f64; 2],
}

/// What the still arm's torques fitted to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fit {
    pub payload_kg: f64,
    /// The payload's centre along the flange axis (m); the nominal grasp
    /// point where the mass is too small to place it.
    pub payload_com_m: f64,
    /// Largest joint residual after the fit (N·m).
    pub residual_nm: f64,
    /// The same fit with the sign reversed: its residual and payload.
    pub reversed_residual_nm: f64,
    pub reversed_payload_kg: f64,
    /// Largest gravity torque at the pose (N·m): how well the sign is seen.
    pub gravity_nm: f64,
}

/// Why a still arm's torques cannot be right.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Misfit {
    /// The reversed sign explains them and the configured one does not.
    Sign(Fit),
    /// Two joints' readings fit the model only when swapped.
    Swapped { joints: (usize, usize), fit: Fit },
    /// No payload explains them.
    Residual(Fit),
    /// The fitted payload is negative or heavier than allowed.
    Payload(Fit),
    /// Gravity barely loads the joints here: the sign cannot be checked.
    Unobservable(Fit),
}

impl std::fmt::Display for Misfit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Misfit::Sign(fit) => write!(
                f,
                "the still arm's torques fit the model with the sign reversed (payload {:.2} kg, residual \
                 {:.2} N·m) and not as configured (payload {:.2} kg, residual {:.2} N·m): check torque.sign",
                fit.reversed_payload_kg, fit.reversed_residual_nm, fit.payload_kg, fit.residual_nm
            ),
            Misfit::Swapped { joints: (a, b), fit } => write!(
                f,
                "joints {} and {} look swapped (residual {:.2} N·m as configured): check torque.joint_names",
                a + 1,
                b + 1,
                fit.residual_nm
            ),
            Misfit::Residual(fit) => write!(
                f,
                "the still arm's torques miss the model by {:.2} N·m (bound torque.calibration \
                 max_residual_nm); payload fit {:.2} kg at {:.3} m",
                fit.residual_nm, fit.payload_kg, fit.payload_com_m
            ),
            Misfit::Payload(fit) => write!(
                f,
                "the fitted payload {:.2} kg (at {:.3} m) is not a held object",
                fit.payload_kg, fit.payload_com_m
            ),
            Misfit::Unobservable(fit) => write!(
                f,
                "gravity loads the joints by only {:.2} N·m at this pose: the torque sign cannot be checked",
                fit.gravity_nm
            ),
        }
    }
}

/// The least-squares payload of a still arm and what it leaves over.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PayloadFit {
    pub mass_kg: f64,
    /// Mass x centre offset along the flange axis (kg·m).
    pub mass_offset_kgm: f64,
    /// Per joint: holding torque read minus the model with this payload (N·m).
    pub residual_nm: [f64; DOF],
}

impl PayloadFit {
    pub fn worst(&self) -> f64 {
        self.residual_nm.iter().fold(0.0f64, |w, r| w.max(r.abs()))
    }
}

/// Fits the payload to mean torques `measured` at pose `q`, read with
/// `sign` and joint `order` (`measured[order[j]]` is joint j): hand known,
/// object unknown, `m·a + (m·d)·b` linear in (m, m·d).
pub fn fit_payload(
    arm: &Gen3,
    cfg: &FeatureConfig,
    q: &[f64; DOF],
    measured: &[f64; DOF],
    sign: f64,
    order: &[usize; DOF],
) -> Option<PayloadFit> {
    let (a, b) = arm.payload_basis(q).ok()?;
    let hand = arm.gravity_torques(q, &[Payload::SDH]).ok()?;
    let y: [f64; DOF] = std::array::from_fn(|j| sign * (measured[order[j]] - cfg.offsets_nm[j]) - hand[j]);
    let (aa, ab, bb) = (dot(&a, &a), dot(&a, &b), dot(&b, &b));
    let (ay, by) = (dot(&a, &y), dot(&b, &y));
    let det = aa * bb - ab * ab;
    let free = (det.abs() > 1e-9 * (aa * bb).max(1e-30))
        .then(|| ((ay * bb - by * ab) / det, (aa * by - ab * ay) / det));
    // A centre off the flange axis's plausible stretch (a poorly observed
    // offset at this pose, noise) falls back to the mass alone at the grasp
    // point: one unknown, well observed wherever gravity loads the wrist.
    let (m, md) = match free {
        Some((m, md)) if m > 0.05 && (0.0..=MAX_PAYLOAD_OFFSET_M).contains(&(md / m)) => (m, md),
        _ => {
            let d = cfg.grasp_point_m;
            let c: [f64; DOF] = std::array::from_fn(|j| a[j] + d * b[j]);
            let cc = dot(&c, &c);
            let m = if cc > 1e-12 { dot(&c, &y) / cc } else { 0.0 };
            (m, m * d)
        }
    };
    let residual_nm = std::array::from_fn(|j| y[j] - m * a[j] - md * b[j]);
    Some(PayloadFit { mass_kg: m, mass_offset_kgm: md, residual_nm })
}

/// The farthest a payload's centre may sit from the flange along its axis (m).
pub const MAX_PAYLOAD_OFFSET_M: f64 = 0.4;

/// The identity joint order.
pub const IN_ORDER: [usize; DOF] = [0, 1, 2, 3, 4, 5, 6];

/// Fits a still arm's mean torques at pose `q` to the model ([`fit_payload`]),
/// then checks it. A plausible fit leaves at most `max_residual_nm` on any
/// joint with a payload between nothing and `max_payload_kg`. `Ok` is a
/// fit the controller may trust.
pub fn calibrate(
    arm: &Gen3,
    cfg: &FeatureConfig,
    q: &[f64; DOF],
    measured: &[f64; DOF],
) -> Result<Fit, Misfit> {
    let plausible = |f: &PayloadFit| {
        f.worst() <= cfg.max_residual_nm && (-0.05..=cfg.max_payload_kg).contains(&f.mass_kg)
    };
    let fit_as = |sign: f64, order: &[usize; DOF]| fit_payload(arm, cfg, q, measured, sign, order);
    let gravity =
        arm.gravity_torques(q, &[Payload::SDH]).map_or(0.0, |g| g.iter().fold(0.0f64, |w, v| w.max(v.abs())));
    let configured = fit_as(cfg.sign, &IN_ORDER);
    let reversed = fit_as(-cfg.sign, &IN_ORDER);
    let (m, md, residual) =
        configured.map_or((f64::NAN, f64::NAN, f64::INFINITY), |f| (f.mass_kg, f.mass_offset_kgm, f.worst()));
    let fit = Fit {
        payload_kg: m,
        payload_com_m: if m.abs() > 0.05 { md / m } else { cfg.grasp_point_m },
        residual_nm: residual,
        reversed_residual_nm: reversed.map_or(f64::INFINITY, |f| f.worst()),
        reversed_payload_kg: reversed.map_or(f64::NAN, |f| f.mass_kg),
        gravity_nm: gravity,
    };
    if gravity < cfg.min_gravity_nm {
        return Err(Misfit::Unobservable(fit));
    }
    if configured.is_some_and(|f| plausible(&f)) {
        return Ok(fit);
    }
    if reversed.is_some_and(|f| plausible(&f)) {
        return Err(Misfit::Sign(fit));
    }
    for a in 0..DOF {
        for b in a + 1..DOF {
            let mut order = IN_ORDER;
            order.swap(a, b);
            if fit_as(cfg.sign, &order).is_some_and(|f| plausible(&f)) {
                return Err(Misfit::Swapped { joints: (a, b), fit });
            }
        }
    }
    if residual > cfg.max_residual_nm || residual.is_nan() {
        return Err(Misfit::Residual(fit));
    }
    Err(Misfit::Payload(fit))
}

fn dot(a: &[f64; DOF], b: &[f64; DOF]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The model at the baseline: what is subtracted from every later sample.
#[derive(Clone, Copy, Debug)]
struct Baseline {
    q: [f64; DOF],
    payloads: [Payload; 2],
    /// The fit's residual: what the model leaves unexplained at rest.
    rest: [f64; DOF],
    /// The object's axes at the baseline pose (base frame).
    away: Vector3<f64>,
    up: Vector3<f64>,
    side: Vector3<f64>,
}

/// A run of still samples being averaged: the one still-run and averaging
/// routine of the feature stage's baseline and of `handover calibrate`.
/// Still means every pose within `still_rad` of the run's first, the short
/// way round; the mean pose is taken the same way, so a joint at 180
/// degrees reading +pi and -pi by turns averages to pi, not 0.
#[derive(Clone, Copy, Debug)]
pub struct StillRun {
    q0: [f64; DOF],
    n: u32,
    /// The first `skip` samples count toward the run's length and its
    /// stillness but not its torques (see [`StillRun::settling`]).
    skip: u32,
    sum_tau: [f64; DOF],
    sum_tau2: [f64; DOF],
    /// Offsets from `q0`, each wrapped.
    sum_q: [f64; DOF],
}

/// What a still run averaged to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StillMean {
    /// Mean pose (rad), each joint in [-pi, pi).
    pub q: [f64; DOF],
    /// Mean measured torque (N·m).
    pub torques_nm: [f64; DOF],
    /// Each joint's torque variance about that mean (N·m²).
    pub variance: [f64; DOF],
}

impl StillRun {
    /// A run that starts at pose `q0` (no samples yet).
    pub fn new(q0: [f64; DOF]) -> Self {
        StillRun::settling(q0, 0)
    }

    /// A run whose first `skip` samples give the torques time to settle: a
    /// sensor that filters lags its encoder, so an object loaded as the arm
    /// comes still (or as it is presented) is still arriving in the first
    /// torques of a still pose.
    pub fn settling(q0: [f64; DOF], skip: u32) -> Self {
        StillRun { q0, n: 0, skip, sum_tau: [0.0; DOF], sum_tau2: [0.0; DOF], sum_q: [0.0; DOF] }
    }

    /// Whether pose `q` is still within `tol` of the run's first pose.
    pub fn holds(&self, q: &[f64; DOF], tol: f64) -> bool {
        !far(q, &self.q0, tol)
    }

    pub fn add(&mut self, q: &[f64; DOF], torques_nm: &[f64; DOF]) {
        self.n += 1;
        if self.n <= self.skip {
            return;
        }
        for j in 0..DOF {
            let t = torques_nm[j];
            self.sum_tau[j] += t;
            self.sum_tau2[j] += t * t;
            self.sum_q[j] += wrap_pi(q[j] - self.q0[j]);
        }
    }

    pub fn len(&self) -> u32 {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The mean of the samples after the skipped ones.
    pub fn mean(&self) -> StillMean {
        let n = f64::from(self.n.saturating_sub(self.skip).max(1));
        let tau = self.sum_tau.map(|v| v / n);
        StillMean {
            q: std::array::from_fn(|j| wrap_pi(self.q0[j] + self.sum_q[j] / n)),
            torques_nm: tau,
            variance: std::array::from_fn(|j| (self.sum_tau2[j] / n - tau[j] * tau[j]).max(0.0)),
        }
    }
}

/// A baseline's first quarter (100 ms of the default 0.4 s) is the torques'
/// settling: stillness only, no torque statistics. The second torque sensor
/// model (`sim session --torque-sensor filtered`, reading 15-55 ms late)
/// put an object's loading into the first samples of a still pose, biasing
/// the baseline's forces and inflating their noise tenfold.
const SETTLE_DIVISOR: u32 = 4;

/// The per-sample feature computation and its trust state.
#[derive(Clone, Debug)]
pub struct FeatureStage {
    cfg: FeatureConfig,
    arm: Gen3,
    grasp: Vector3<f64>,
    baseline: Option<Baseline>,
    settle: Option<StillRun>,
    /// After a misfit, no new baseline until the next rearm (one fault per
    /// trial, not one per sample).
    refused: bool,
    evidence: Evidence,
}

/// What one sample gave.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// The sample's feature row (zeros while there is no baseline, and
    /// while the evidence is not trusted).
    pub features: [f64; CHANNELS],
    /// The evidence changed with this sample.
    pub changed: Option<Evidence>,
}

impl FeatureStage {
    pub fn new(cfg: FeatureConfig) -> Self {
        FeatureStage {
            cfg,
            arm: Gen3::urdf(),
            grasp: Vector3::new(0.0, 0.0, cfg.grasp_point_m),
            baseline: None,
            settle: None,
            refused: false,
            evidence: Evidence::Settling,
        }
    }

    pub fn config(&self) -> &FeatureConfig {
        &self.cfg
    }

    pub fn evidence(&self) -> Evidence {
        self.evidence
    }

    /// A new object is presented: the old baseline shows the previous load.
    pub fn rearm(&mut self) -> Option<Evidence> {
        self.baseline = None;
        self.settle = None;
        self.refused = false;
        self.set(Evidence::Settling)
    }

    fn set(&mut self, e: Evidence) -> Option<Evidence> {
        let changed = std::mem::discriminant(&e) != std::mem::discriminant(&self.evidence)
            || matches!((e, self.evidence), (Evidence::Trusted { since: a, .. }, Evidence::Trusted { since: b, .. }) if a != b);
        self.evidence = e;
        changed.then_some(e)
    }

    /// One validated sample (finite torques and angles).
    pub fn push(&mut self, sample: &TorqueSample) -> Step {
        let Some(q) = sample.positions_rad.or(self.cfg.fixed_pose_rad) else {
            self.baseline = None;
            self.settle = None;
            return Step { features: [0.0; CHANNELS], changed: self.set(Evidence::NoPose) };
        };
        if let Some(b) = &self.baseline {
            if far(&q, &b.q, self.cfg.still_rad) {
                self.baseline = None;
                self.settle = None;
                let changed = self.set(Evidence::Moving);
                return Step { features: [0.0; CHANNELS], changed };
            }
            return match self.features(b, &q, &sample.torques_nm) {
                Ok(features) => Step { features, changed: None },
                Err(why) => self.withdraw(why),
            };
        }
        if self.refused {
            return Step { features: [0.0; CHANNELS], changed: None };
        }
        let mut changed = None;
        let settle = match self.settle {
            Some(s) if s.holds(&q, self.cfg.still_rad) => self.settle.insert(s),
            Some(_) => {
                // Still moving: start the still run again from here.
                changed = self.set(Evidence::Moving);
                self.settle.insert(StillRun::settling(q, self.cfg.baseline_samples / SETTLE_DIVISOR))
            }
            None => {
                if !matches!(self.evidence, Evidence::Moving) {
                    changed = self.set(Evidence::Settling);
                }
                self.settle.insert(StillRun::settling(q, self.cfg.baseline_samples / SETTLE_DIVISOR))
            }
        };
        settle.add(&q, &sample.torques_nm);
        if settle.len() < self.cfg.baseline_samples.max(1) {
            if matches!(self.evidence, Evidence::Moving) && settle.len() >= 2 {
                changed = self.set(Evidence::Settling).or(changed);
            }
            return Step { features: [0.0; CHANNELS], changed };
        }
        let still = settle.mean();
        self.settle = None;
        let (qm, tau) = (still.q, still.torques_nm);
        match calibrate(&self.arm, &self.cfg, &qm, &tau).and_then(|fit| self.baseline_at(&qm, &tau, fit)) {
            Ok((baseline, fit)) => {
                let noise = self.force_noise(&baseline, &still.variance);
                // The baseline's own sample must map too, or nothing is trusted.
                let features = match self.features(&baseline, &q, &sample.torques_nm) {
                    Ok(f) => f,
                    Err(why) => return self.withdraw(why),
                };
                self.baseline = Some(baseline);
                // Rows before this one were measured before the baseline
                // existed (zeros): a window holding them shows a step from
                // nothing, not the receiver.
                let changed = self.set(Evidence::Trusted { since: sample.time, fit, noise });
                Step { features, changed }
            }
            Err(misfit) => {
                self.refused = true;
                Step { features: [0.0; CHANNELS], changed: self.set(Evidence::Miscalibrated(misfit)) }
            }
        }
    }

    /// A sample did not map on the trusted baseline: no feature of it (or
    /// of any sample after it) is evidence until a new still baseline is
    /// set. Zeros fed as features would read as a receiver who does nothing.
    fn withdraw(&mut self, why: FitFailure) -> Step {
        self.baseline = None;
        self.settle = None;
        Step { features: [0.0; CHANNELS], changed: self.set(Evidence::Unmodelled(why)) }
    }

    fn baseline_at(&self, q: &[f64; DOF], tau: &[f64; DOF], fit: Fit) -> Result<(Baseline, Fit), Misfit> {
        let m = fit.payload_kg.max(0.0);
        let payloads =
            [Payload::SDH, Payload { mass_kg: m, com_ee: Vector3::new(0.0, 0.0, fit.payload_com_m) }];
        let g = self.arm.gravity_torques(q, &payloads).map_err(|_| Misfit::Residual(fit))?;
        let rest: [f64; DOF] = std::array::from_fn(|j| self.hold(tau, j) - g[j]);
        let pose = self.arm.forward(q).map_err(|_| Misfit::Residual(fit))?;
        let away = pose.ee.rotation * Vector3::z();
        let up = (Vector3::z() - away * away.z)
            .try_normalize(1e-6)
            .unwrap_or_else(|| pose.ee.rotation * Vector3::y());
        Ok((Baseline { q: *q, payloads, rest, away, up, side: away.cross(&up) }, fit))
    }

    /// Each joint's torque variance on the still arm, carried into the
    /// force along `away` and `up` by the same map as [`features`](Self::features)
    /// (joints taken as independent). Unknown (a singular pose) reads as
    /// infinite: no force then stands out of it.
    fn force_noise(&self, b: &Baseline, var: &[f64; DOF]) -> ForceNoise {
        let map = || {
            let (_, jac) = self.arm.point_jacobian(&b.q, &self.grasp).ok()?;
            let jv = jac.fixed_rows::<3>(0).into_owned();
            let jvt: SMatrix<f64, 3, 3> = jv * jv.transpose() + SMatrix::<f64, 3, 3>::identity() * 1e-6;
            // force = −(Jv Jvᵀ)⁻¹ Jv τ_ext: one row of that map per axis.
            let a = jvt.cholesky()?.solve(&jv);
            Some([b.away, b.up].map(|axis| {
                let row = axis.transpose() * a;
                row.iter().zip(var).map(|(r, v)| r * r * v).sum::<f64>().sqrt()
            }))
        };
        ForceNoise { sample_sd_n: map().unwrap_or([f64::INFINITY; 2]) }
    }

    fn hold(&self, tau: &[f64; DOF], j: usize) -> f64 {
        self.cfg.sign * (tau[j] - self.cfg.offsets_nm[j])
    }

    /// Steps 2-4 of the module docs for one sample, on baseline `b`.
    fn features(
        &self,
        b: &Baseline,
        q: &[f64; DOF],
        tau: &[f64; DOF],
    ) -> Result<[f64; CHANNELS], FitFailure> {
        let g = self.arm.gravity_torques(q, &b.payloads).map_err(|_| FitFailure::ArmModel)?;
        let ext = SVector::<f64, DOF>::from_fn(|j, _| self.hold(tau, j) - g[j] - b.rest[j]);
        let (_, jac) = self.arm.point_jacobian(q, &self.grasp).map_err(|_| FitFailure::ArmModel)?;
        // τ_ext = −Jᵀ w  →  w = −(J Jᵀ + λI)⁻¹ J τ_ext (damped near singularities).
        let jjt: SMatrix<f64, 6, 6> = jac * jac.transpose() + SMatrix::<f64, 6, 6>::identity() * 1e-6;
        let w = -(jjt.cholesky().ok_or(FitFailure::Singular)?.solve(&(jac * ext)));
        let unexplained = (ext + jac.transpose() * w).norm();
        let moment = w.fixed_rows::<3>(3).into_owned();
        // The force alone (3 unknowns from 7 joints): the redundancy averages
        // sensor error down instead of trading it against a moment, and the
        // wrist joints' errors (small levers) no longer swing it.
        let jv = jac.fixed_rows::<3>(0).into_owned();
        let jvt: SMatrix<f64, 3, 3> = jv * jv.transpose() + SMatrix::<f64, 3, 3>::identity() * 1e-6;
        let force = -(jvt.cholesky().ok_or(FitFailure::Singular)?.solve(&(jv * ext)));
        let row = [
            force.dot(&b.away),
            force.dot(&b.up),
            force.dot(&b.side),
            moment.dot(&b.away),
            moment.dot(&b.up),
            moment.dot(&b.side),
            unexplained,
        ];
        if row.iter().all(|v| v.is_finite()) {
            Ok(row)
        } else {
            Err(FitFailure::NotFinite)
        }
    }
}

/// Whether any joint of `a` is more than `tol` from `b`'s, the short way
/// round: a joint at 180 degrees (the Gen3's joint 3 at home) reads +pi and
/// -pi by turns in its noise, as a Kortex arm's 0..360 angles wrapped do.
/// An angle that is not a number is far: it is no evidence of stillness.
pub fn far(a: &[f64; DOF], b: &[f64; DOF], tol: f64) -> bool {
    a.iter().zip(b).any(|(x, y)| {
        let d = wrap_pi(x - y).abs();
        d.is_nan() || d > tol
    })
}

// The configuration's view of this stage; defined here, not in config/, so
// that the configuration depends on nothing above it (tests/layers.rs).
impl crate::config::TorqueConfig {
    /// The feature stage's settings.
    pub fn features(&self) -> FeatureConfig {
        let c = &self.calibration;
        FeatureConfig {
            sign: self.sign,
            offsets_nm: self.offsets_nm,
            grasp_point_m: self.grasp_point_m,
            fixed_pose_rad: <[f64; JOINTS]>::try_from(self.fixed_pose_deg.as_slice())
                .ok()
                .map(|d| d.map(f64::to_radians)),
            baseline_samples: (c.baseline_s * self.rate_hz).round().max(1.0) as u32,
            still_rad: c.still_deg.to_radians(),
            max_residual_nm: c.max_residual_nm,
            max_payload_kg: c.max_payload_kg,
            min_gravity_nm: c.min_gravity_nm,
        }
    }
}

#[cfg(test)]
mod tests;
