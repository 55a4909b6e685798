//! `handover calibrate`: fits a still, loaded arm's torques to the Gen3
//! model and prints what a lab needs to set `torque.sign` and
//! `torque.offsets_nm` for its arm: both signs' fits, the payload, each
//! joint's residual, and the check the controller would make.

use std::fmt::Write;

use crate::arm::{Gen3, DOF};
use crate::domain::TorqueSample;
use crate::torque::features::{calibrate, fit_payload, FeatureConfig, Fit, Misfit, PayloadFit, IN_ORDER};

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
    // Longest run whose every pose stays within still_rad of its first.
    let (mut best, mut start) = ((0, 0), 0);
    for i in 0..posed.len() {
        let moved = crate::torque::features::far(&posed[i].1, &posed[start].1, cfg.still_rad);
        if moved || i - start >= max {
            start = i;
        }
        if i + 1 - start > best.1 - best.0 {
            best = (start, i + 1);
        }
    }
    let run = &posed[best.0..best.1];
    if run.len() < min.max(1) {
        return Err(CalibrationError::NotStill { need: min });
    }
    let n = run.len() as f64;
    let mean_nm: [f64; DOF] = std::array::from_fn(|j| run.iter().map(|x| x.0.torques_nm[j]).sum::<f64>() / n);
    let q: [f64; DOF] = std::array::from_fn(|j| run.iter().map(|x| x.1[j]).sum::<f64>() / n);
    let arm = Gen3::urdf();
    let seconds = run.last().map_or(0.0, |l| l.0.time.saturating_since(run[0].0.time).as_secs_f64());
    Ok(Report {
        samples: run.len(),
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
}
