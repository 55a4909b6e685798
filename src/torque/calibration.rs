//! `handover calibrate`: fits a still, loaded arm's torques to the Gen3
//! model and prints what a lab needs to set `torque.sign` and
//! `torque.offsets_nm` for its arm: both signs' fits, the payload, each
//! joint's residual, and the check the controller would make.

use std::fmt::Write;

use crate::arm::{Gen3, DOF};
use crate::domain::TorqueSample;
use crate::torque::features::{
    calibrate, fit_payload, FeatureConfig, Fit, Misfit, PayloadFit, StillRun, IN_ORDER,
};

/// What ten seconds (or so) of a still arm fitted to.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub samples: usize,
    pub seconds: f64,
    pub q_deg: [f64; DOF],
    pub mean_nm: [f64; DOF],
    pub configured: Option<PayloadFit>,
    pub reversed: Option<PayloadFit>,
    pub check: Result<Fit, Misfit>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrationError {
    #[error(
        "no samples with joint positions (and torque.fixed_pose_deg is empty): the arm model needs the pose"
    )]
    NoPose,
    #[error("no still stretch of {need} samples: the arm moved (by more than torque.calibration.still_deg) throughout")]
    NotStill { need: usize },
}

/// The longest still stretch among `samples` (at most `max` samples, at
/// least `min`), averaged and fitted.
pub fn report(
    cfg: &FeatureConfig,
    samples: &[TorqueSample],
    min: usize,
    max: usize,
) -> Result<Report, CalibrationError> {
    let posed: Vec<(TorqueSample, [f64; DOF])> =
        samples.iter().filter_map(|s| s.positions_rad.or(cfg.fixed_pose_rad).map(|q| (*s, q))).collect();
    if posed.is_empty() {
        return Err(CalibrationError::NoPose);
    }
    // The longest run whose every pose stays within still_rad of its first
    // (at most `max` samples): the feature stage's own still run.
    let mut best: Option<(StillRun, usize, usize)> = None;
    let (mut run, mut start) = (StillRun::new(posed[0].1), 0);
    for (i, (sample, q)) in posed.iter().enumerate() {
        if !run.holds(q, cfg.still_rad) || run.len() as usize >= max {
            (run, start) = (StillRun::new(*q), i);
        }
        run.add(q, &sample.torques_nm);
        if best.is_none_or(|(b, _, _)| run.len() > b.len()) {
            best = Some((run, start, i));
        }
    }
    let Some((run, first, last)) = best.filter(|(b, _, _)| b.len() as usize >= min.max(1)) else {
        return Err(CalibrationError::NotStill { need: min });
    };
    let still = run.mean();
    let (q, mean_nm) = (still.q, still.torques_nm);
    let arm = Gen3::urdf();
    let seconds = posed[last].0.time.saturating_since(posed[first].0.time).as_secs_f64();
    Ok(Report {
        samples: run.len() as usize,
        seconds,
        q_deg: q.map(f64::to_degrees),
        mean_nm,
        configured: fit_payload(&arm, cfg, &q, &mean_nm, cfg.sign, &IN_ORDER),
        reversed: fit_payload(&arm, cfg, &q, &mean_nm, -cfg.sign, &IN_ORDER),
        check: calibrate(&arm, cfg, &q, &mean_nm),
    })
}

impl Report {
    pub fn text(&self, sign: f64) -> String {
        let mut s = String::new();
        let row = |v: &[f64; DOF]| v.iter().map(|x| format!("{x:8.3}")).collect::<Vec<_>>().join(" ");
        let _ = writeln!(s, "still stretch: {} samples, {:.1} s", self.samples, self.seconds);
        let _ = writeln!(s, "pose (deg):         {}", row(&self.q_deg));
        let _ = writeln!(s, "mean torque (N·m):  {}", row(&self.mean_nm));
        for (name, this_sign, fit) in
            [("as configured", sign, &self.configured), ("reversed", -sign, &self.reversed)]
        {
            match fit {
                Some(f) => {
                    let com = if f.mass_kg.abs() > 0.05 { f.mass_offset_kgm / f.mass_kg } else { f64::NAN };
                    let _ = writeln!(
                        s,
                        "sign {this_sign:+} ({name}): payload {:.3} kg at {:.3} m, worst residual {:.3} N·m",
                        f.mass_kg,
                        com,
                        f.worst()
                    );
                    let _ = writeln!(s, "  residual (N·m):   {}", row(&f.residual_nm));
                }
                None => {
                    let _ = writeln!(s, "sign {this_sign:+} ({name}): no fit (non-finite pose)");
                }
            }
        }
        match &self.check {
            Ok(fit) => {
                let _ = writeln!(
                    s,
                    "check: ok (residual {:.3} N·m; the reversed sign would miss by {:.3} N·m). Residuals this \
                     size at several poses are sensor offsets: torque.offsets_nm.",
                    fit.residual_nm, fit.reversed_residual_nm
                );
            }
            Err(m) => {
                let _ = writeln!(s, "check: torque-calibration fault: {m}");
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::Payload;
    use crate::time::Timestamp;
    use nalgebra::Vector3;

    fn cfg() -> FeatureConfig {
        crate::config::parse(crate::config::DEFAULT_CONFIG_TOML, "default").unwrap().torque.features()
    }

    #[test]
    fn a_still_loaded_arm_reports_its_payload_and_the_sign_that_fits() {
        let arm = Gen3::urdf();
        let q = [0.0, 20.0, 180.0, 240.0, 0.0, 50.0, 90.0].map(f64::to_radians);
        let object = Payload { mass_kg: 0.6, com_ee: Vector3::new(0.0, 0.0, 0.12) };
        let g = arm.gravity_torques(&q, &[Payload::SDH, object]).unwrap();
        let samples: Vec<TorqueSample> = (0..400)
            .map(|k| TorqueSample {
                time: Timestamp::from_millis(25 * k),
                torques_nm: std::array::from_fn(|j| -g[j] + 0.1 * ((k as f64) + j as f64).sin()),
                // The arm moves for the first 2 s, then stands.
                positions_rad: Some(if k < 80 { q.map(|v| v + 0.01 * k as f64) } else { q }),
                tool_wrench: None,
            })
            .collect();
        let r = report(&cfg(), &samples, 200, 400).unwrap();
        assert_eq!(r.samples, 320, "the still stretch only");
        let fit = r.check.as_ref().unwrap();
        assert!((fit.payload_kg - 0.6).abs() < 0.05, "{fit:?}");
        let reversed = r.reversed.unwrap();
        assert!(
            reversed.worst() > 1.5 || reversed.mass_kg < -0.05,
            "the other sign explains nothing: {reversed:?}"
        );
        let text = r.text(-1.0);
        assert!(text.contains("check: ok") && text.contains("sign +1 (reversed)"), "{text}");
        let flipped: Vec<TorqueSample> =
            samples.iter().map(|s| TorqueSample { torques_nm: s.torques_nm.map(|v| -v), ..*s }).collect();
        let r = report(&cfg(), &flipped, 200, 400).unwrap();
        assert!(matches!(r.check, Err(Misfit::Sign(_))), "{:?}", r.check);
        assert!(r.text(-1.0).contains("torque.sign"));
        let blind: Vec<TorqueSample> =
            samples.iter().map(|s| TorqueSample { positions_rad: None, ..*s }).collect();
        assert_eq!(report(&cfg(), &blind, 200, 400), Err(CalibrationError::NoPose));
    }

    /// Still samples at pose `q` holding `object`, each joint wrapped to
    /// [-pi, pi) as a Kortex arm's 0..360 degrees are, with a little
    /// noise on joint 3.
    fn still_at(q: [f64; DOF], object: Payload) -> Vec<TorqueSample> {
        let g = Gen3::urdf().gravity_torques(&q, &[Payload::SDH, object]).unwrap();
        (0..400)
            .map(|k| {
                let mut qk = q;
                qk[2] += 0.002 * if k % 2 == 0 { 1.0 } else { -1.0 };
                TorqueSample {
                    time: Timestamp::from_millis(25 * k),
                    torques_nm: std::array::from_fn(|j| -g[j] + 0.05 * ((k * 7 + j as u64) as f64).sin()),
                    positions_rad: Some(qk.map(crate::arm::wrap_pi)),
                    tool_wrench: None,
                }
            })
            .collect()
    }

    /// Joint 3 at 180 degrees reads +pi and -pi by turns: the mean pose and
    /// the payload are those of 180 degrees, as at 179 (a plain mean would
    /// put joint 3 near 0 and fit the payload half a turn away).
    #[test]
    fn a_joint_reading_plus_and_minus_pi_by_turns_calibrates_at_its_pose() {
        let object = Payload { mass_kg: 0.6, com_ee: Vector3::new(0.0, 0.0, 0.12) };
        let at = |joint3_deg: f64| {
            let q = [0.0, 15.0, joint3_deg, 230.0, 0.0, 55.0, 90.0].map(f64::to_radians);
            let samples = still_at(q, object);
            (samples.clone(), report(&cfg(), &samples, 200, 400).unwrap())
        };
        let (samples, at_180) = at(180.0);
        let signs = samples.iter().map(|s| s.positions_rad.unwrap()[2] > 0.0).collect::<Vec<_>>();
        assert!(signs.iter().any(|&p| p) && signs.iter().any(|&p| !p), "joint 3 reads both +pi and -pi");
        let (_, at_179) = at(179.0);
        assert_eq!(at_180.samples, 400, "one still stretch: +pi and -pi are the same pose");
        let d = crate::arm::wrap_pi(at_180.q_deg[2].to_radians() - std::f64::consts::PI).to_degrees();
        assert!(d.abs() < 0.01, "joint 3 averaged to {} deg", at_180.q_deg[2]);
        for (fit, want_q3) in [(&at_180, 180.0), (&at_179, 179.0)] {
            let got = fit.check.as_ref().unwrap_or_else(|m| panic!("{m}"));
            assert!((got.payload_kg - 0.6).abs() < 0.02, "at {want_q3} deg: {got:?}");
        }
        let (a, b) = (at_180.check.unwrap(), at_179.check.unwrap());
        assert!((a.payload_kg - b.payload_kg).abs() < 0.02, "{a:?} vs {b:?}");
        for j in [0, 1, 3, 4, 5, 6] {
            assert!((at_180.q_deg[j] - at_179.q_deg[j]).abs() < 0.01, "joint {}", j + 1);
        }
    }
}
