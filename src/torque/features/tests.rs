use super::*;
use crate::rng::SplitMix64;

const HOME_DEG: [f64; DOF] = [0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0];

fn cfg() -> FeatureConfig {
    FeatureConfig {
        sign: -1.0,
        offsets_nm: [0.0; JOINTS],
        grasp_point_m: 0.16,
        fixed_pose_rad: None,
        baseline_samples: 16,
        still_rad: 0.01,
        max_residual_nm: 1.5,
        max_payload_kg: 3.0,
        min_gravity_nm: 2.0,
    }
}

/// What a Kinova arm would report: -(holding torques of hand, object and
/// the receiver's force at the grasp point).
fn measured(q: &[f64; DOF], object: Payload, force: Vector3<f64>) -> [f64; DOF] {
    let arm = Gen3::urdf();
    let g = arm.gravity_torques(q, &[Payload::SDH, object]).unwrap();
    let w = arm.wrench_torques(q, force, Vector3::zeros(), Vector3::new(0.0, 0.0, 0.16)).unwrap();
    std::array::from_fn(|j| -(g[j] + w[j]))
}

fn sample(k: u64, q: [f64; DOF], torques_nm: [f64; DOF]) -> TorqueSample {
    TorqueSample {
        time: Timestamp::from_millis(25 * k),
        torques_nm,
        positions_rad: Some(q),
        tool_wrench: None,
    }
}

/// Poses around the workspace: home with every joint moved a little.
fn pose(r: &mut SplitMix64) -> [f64; DOF] {
    std::array::from_fn(|j| (HOME_DEG[j] + r.range(-25.0, 25.0)).to_radians())
}

#[test]
fn the_receivers_force_reads_the_same_at_any_pose_and_with_any_object() {
    let mut r = SplitMix64::new(5);
    for _ in 0..20 {
        let q = pose(&mut r);
        let object =
            Payload { mass_kg: r.range(0.1, 1.5), com_ee: Vector3::new(0.0, 0.0, r.range(0.10, 0.16)) };
        let mut stage = FeatureStage::new(cfg());
        let still = measured(&q, object, Vector3::zeros());
        let mut last = None;
        for k in 0..16 {
            let step = stage.push(&sample(k, q, still));
            last = step.changed.or(last);
        }
        let Some(Evidence::Trusted { since, fit, .. }) = last else { panic!("{last:?}") };
        assert_eq!(since, Timestamp::from_millis(25 * 15), "from the sample that completed the baseline");
        assert!((fit.payload_kg - object.mass_kg).abs() < 0.05, "{fit:?} vs {object:?}");
        // A 10 N pull away from the robot, along the approach axis.
        let away = Gen3::urdf().forward(&q).unwrap().ee.rotation * Vector3::z();
        let pulled = measured(&q, object, away * 10.0);
        // Held for a few samples.
        let mut f = [0.0; CHANNELS];
        for k in 16..22 {
            f = stage.push(&sample(k, q, pulled)).features;
        }
        assert!((f[0] - 10.0).abs() < 0.05 && f[1].abs() < 0.05 && f[2].abs() < 0.05, "{f:?}");
        assert!(f[6] < 0.01, "a force at the grasp point is explained: {f:?}");
        let mut quiet = f;
        for k in 22..28 {
            quiet = stage.push(&sample(k, q, still)).features;
        }
        assert!(quiet.iter().all(|v| v.abs() < 1e-6), "{quiet:?}");
    }
}

#[test]
fn a_reversed_sign_is_a_calibration_fault_not_a_pull() {
    let q = HOME_DEG.map(f64::to_radians);
    let object = Payload { mass_kg: 0.5, com_ee: Vector3::new(0.0, 0.0, 0.12) };
    let reversed = measured(&q, object, Vector3::zeros()).map(|v| -v);
    let mut stage = FeatureStage::new(cfg());
    let changes: Vec<Evidence> =
        (0..40).filter_map(|k| stage.push(&sample(k, q, reversed)).changed).collect();
    assert!(matches!(changes.last(), Some(Evidence::Miscalibrated(Misfit::Sign(_)))), "{changes:?}");
    assert_eq!(
        changes.iter().filter(|e| matches!(e, Evidence::Miscalibrated(_))).count(),
        1,
        "once, not per sample"
    );
    assert!(stage.evidence().trusted_since().is_none());
    let text = match changes.last() {
        Some(Evidence::Miscalibrated(m)) => m.to_string(),
        _ => unreachable!(),
    };
    assert!(text.contains("torque.sign"), "{text}");
    // The next object presented gets a new check (and the same answer).
    stage.rearm();
    let again = (0..16).filter_map(|k| stage.push(&sample(100 + k, q, reversed)).changed).last();
    assert!(matches!(again, Some(Evidence::Miscalibrated(Misfit::Sign(_)))), "{again:?}");
}

#[test]
fn swapped_joints_are_named() {
    let q = [0.0, 40.0, 180.0, 250.0, 10.0, 60.0, 90.0].map(f64::to_radians);
    let mut t =
        measured(&q, Payload { mass_kg: 0.4, com_ee: Vector3::new(0.0, 0.0, 0.12) }, Vector3::zeros());
    t.swap(1, 3);
    match calibrate(&Gen3::urdf(), &cfg(), &q, &t) {
        Err(Misfit::Swapped { joints: (1, 3), .. }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn without_joint_angles_only_a_configured_pose_will_do() {
    let q = HOME_DEG.map(f64::to_radians);
    let still =
        measured(&q, Payload { mass_kg: 0.35, com_ee: Vector3::new(0.0, 0.0, 0.16) }, Vector3::zeros());
    let blind = |k| TorqueSample { positions_rad: None, ..sample(k, q, still) };
    let mut stage = FeatureStage::new(cfg());
    assert_eq!(stage.push(&blind(0)).changed, Some(Evidence::NoPose));
    assert_eq!(stage.push(&blind(1)).changed, None, "said once");
    let mut stage = FeatureStage::new(FeatureConfig { fixed_pose_rad: Some(q), ..cfg() });
    let last = (0..16).filter_map(|k| stage.push(&blind(k)).changed).last();
    assert!(matches!(last, Some(Evidence::Trusted { .. })), "{last:?}");
}

#[test]
fn motion_withdraws_trust_until_a_new_still_baseline() {
    let q = HOME_DEG.map(f64::to_radians);
    let object = Payload { mass_kg: 0.35, com_ee: Vector3::new(0.0, 0.0, 0.16) };
    let mut stage = FeatureStage::new(cfg());
    for k in 0..16 {
        stage.push(&sample(k, q, measured(&q, object, Vector3::zeros())));
    }
    assert_eq!(stage.evidence().trusted_since(), Some(Timestamp::from_millis(25 * 15)));
    // The arm moves to another pose over 20 samples.
    let mut target = q;
    target[1] += 0.3;
    let mut seen = Vec::new();
    for k in 0..20u64 {
        let mut qk = q;
        qk[1] += 0.3 * (k + 1) as f64 / 20.0;
        seen.extend(stage.push(&sample(16 + k, qk, measured(&qk, object, Vector3::zeros()))).changed);
        assert!(stage.evidence().trusted_since().is_none(), "no evidence while moving");
    }
    assert_eq!(seen.first(), Some(&Evidence::Moving));
    for k in 36..60 {
        seen.extend(stage.push(&sample(k, target, measured(&target, object, Vector3::zeros()))).changed);
    }
    let since = stage.evidence().trusted_since().expect("a new baseline once still");
    // The still run starts with the first sample at the new pose.
    assert!(since >= Timestamp::from_millis(25 * (35 + 15)), "{since}");
}

/// The baseline's force noise is the scatter the features then show on the
/// still arm: the same sensor noise, carried through the same map.
#[test]
fn the_baselines_force_noise_is_the_scatter_of_the_force_it_reads() {
    let mut r = SplitMix64::new(11);
    for sd_nm in [0.0, 0.05, 0.2] {
        let q = pose(&mut r);
        let object = Payload { mass_kg: 1.2, com_ee: Vector3::new(0.0, 0.0, 0.13) };
        let still = measured(&q, object, Vector3::zeros());
        let noisy = |r: &mut SplitMix64| still.map(|t| t + sd_nm * r.gaussian());
        let mut stage = FeatureStage::new(FeatureConfig { baseline_samples: 400, ..cfg() });
        let mut last = None;
        for k in 0..400 {
            last = stage.push(&sample(k, q, noisy(&mut r))).changed.or(last);
        }
        let Some(Evidence::Trusted { noise, .. }) = last else { panic!("{last:?}") };
        let rows: Vec<[f64; CHANNELS]> =
            (400..2400).map(|k| stage.push(&sample(k, q, noisy(&mut r))).features).collect();
        for (axis, predicted) in noise.sample_sd_n.iter().enumerate() {
            let mean = rows.iter().map(|f| f[axis]).sum::<f64>() / rows.len() as f64;
            let seen =
                (rows.iter().map(|f| (f[axis] - mean).powi(2)).sum::<f64>() / rows.len() as f64).sqrt();
            if sd_nm == 0.0 {
                assert!(*predicted < 1e-4 && seen < 1e-6, "no noise: {predicted} {seen}");
            } else {
                assert!(
                    (predicted / seen - 1.0).abs() < 0.15,
                    "axis {axis}: predicted {predicted} N, seen {seen} N"
                );
            }
        }
    }
}

#[test]
fn a_joint_at_180_degrees_reading_plus_and_minus_pi_is_still() {
    // Home has joint 3 at 180 degrees; a Kortex arm's 0..360 readings,
    // wrapped, give +pi and -pi by turns in the sensor's noise.
    let q = HOME_DEG.map(f64::to_radians);
    let object = Payload { mass_kg: 0.5, com_ee: Vector3::new(0.0, 0.0, 0.12) };
    let still = measured(&q, object, Vector3::zeros());
    let mut stage = FeatureStage::new(cfg());
    let mut last = None;
    for k in 0..16 {
        let mut read = q;
        read[2] = if k % 2 == 0 { std::f64::consts::PI - 1e-4 } else { -std::f64::consts::PI + 1e-4 };
        last = stage.push(&sample(k, read, still)).changed.or(last);
    }
    // A baseline, with the payload of the true pose (averaging +pi and -pi
    // to 0 would put joint 3 half a turn off and misfit it).
    let Some(Evidence::Trusted { fit, .. }) = last else { panic!("{last:?}") };
    assert!((fit.payload_kg - object.mass_kg).abs() < 0.05, "{fit:?}");
}

/// A sample that does not map on the trusted baseline (a torque that is not
/// finite, an angle that is not a number, should one pass the intake)
/// withdraws trust, with the reason, until a new still baseline: its
/// features are no evidence, and zeros in their place would read as a
/// receiver who does nothing.
#[test]
fn a_sample_that_does_not_map_withdraws_trust_until_a_new_baseline() {
    let q = HOME_DEG.map(f64::to_radians);
    let object = Payload { mass_kg: 0.35, com_ee: Vector3::new(0.0, 0.0, 0.16) };
    let still = measured(&q, object, Vector3::zeros());
    let baselined = || {
        let mut stage = FeatureStage::new(cfg());
        for k in 0..16 {
            stage.push(&sample(k, q, still));
        }
        assert!(stage.evidence().trusted_since().is_some());
        stage
    };
    let mut torque_nan = still;
    torque_nan[3] = f64::NAN;
    let mut angle_nan = q;
    angle_nan[5] = f64::NAN;
    for (bad, want) in [
        (sample(16, q, torque_nan), Evidence::Unmodelled(FitFailure::NotFinite)),
        (sample(16, angle_nan, still), Evidence::Moving),
    ] {
        let mut stage = baselined();
        let step = stage.push(&bad);
        assert_eq!(step.changed, Some(want), "{bad:?}");
        assert_eq!(step.features, [0.0; CHANNELS]);
        assert!(stage.evidence().trusted_since().is_none());
        // Good samples again: no evidence until 16 of them make a new baseline.
        for k in 17..32 {
            stage.push(&sample(k, q, still));
            assert!(stage.evidence().trusted_since().is_none(), "sample {k}");
        }
        stage.push(&sample(32, q, still));
        assert_eq!(stage.evidence().trusted_since(), Some(Timestamp::from_millis(25 * 32)));
    }
    assert!(FitFailure::Singular.to_string().contains("singular"));
}

/// The still run behind the baseline and `handover calibrate`: a joint at
/// pi read as +pi and -pi by turns is one still pose, averaged to pi.
#[test]
fn the_still_run_averages_angles_the_short_way_round() {
    use std::f64::consts::PI;
    let mut q = HOME_DEG.map(f64::to_radians);
    q[2] = PI - 0.001;
    let mut run = StillRun::new(q);
    for k in 0..10 {
        let mut qk = q;
        qk[2] = if k % 2 == 0 { PI - 0.001 } else { -PI + 0.001 };
        assert!(run.holds(&qk, 0.01), "+pi and -pi are the same pose");
        run.add(&qk, &[k as f64; DOF]);
    }
    let mean = run.mean();
    assert_eq!(run.len(), 10);
    assert!(wrap_pi(mean.q[2] - PI).abs() < 1e-9, "{}", mean.q[2]);
    assert!((mean.torques_nm[0] - 4.5).abs() < 1e-12);
    assert!((mean.variance[0] - 8.25).abs() < 1e-9);
    let mut nan = q;
    nan[0] = f64::NAN;
    assert!(!run.holds(&nan, 0.01), "an angle that is not a number is no stillness");
}
