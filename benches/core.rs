//! Criterion benchmarks of the hot-path stages. Run: `cargo bench --bench core`.
//! `benches/ci.sh` runs them in a short mode against `benches/budgets.toml`.

use criterion::{black_box, criterion_group, criterion_main, Criterion};

use handover::config::{parse, FusionMode, DEFAULT_CONFIG_TOML};
use handover::domain::{ActionClass, TorqueSample, TorqueVerdict, VisionVerdict, JOINTS};
use handover::fusion::{Event, Fsm, FsmConfig};
use handover::hand::protocol::{Command, COMMAND_BUF};
use handover::time::Timestamp;
use handover::torque::{TorqueClassifier, TorqueRing, TorqueWindow};

const PERIOD_NS: u64 = 25_000_000;

fn ring(c: &mut Criterion) {
    let (mut w, r) = TorqueRing::pair(40, PERIOD_NS * 3 / 2);
    let mut i = 0u64;
    c.bench_function("ring_push", |b| {
        b.iter(|| {
            i += 1;
            w.push(black_box(&TorqueSample {
                time: Timestamp::from_nanos(i * PERIOD_NS),
                torques_nm: [1.0; JOINTS],
                positions_rad: None,
                tool_wrench: None,
            }))
        })
    });
    let mut win = TorqueWindow::new(40);
    c.bench_function("window_read_7x40", |b| b.iter(|| r.read_into(black_box(&mut win))));
}

fn classifier(c: &mut Criterion) {
    let (mut w, r) = TorqueRing::pair(40, PERIOD_NS * 3 / 2);
    for i in 0..40 {
        w.push(&TorqueSample {
            time: Timestamp::from_nanos(i * PERIOD_NS),
            torques_nm: [0.5; JOINTS],
            positions_rad: None,
            tool_wrench: None,
        });
    }
    let mut win = TorqueWindow::new(40);
    r.read_into(&mut win).unwrap();
    // The trained CNN (normalisation + tract + softmax), and the scripted
    // source's fixture model.
    for (name, file) in [
        ("torque_cnn_7x40", "models/torque_cnn.onnx"),
        ("torque_cnn_fixture_7x40", "models/torque_fixture.onnx"),
    ] {
        let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
        let mut clf = TorqueClassifier::load(&model, 40, 40.0).expect("shipped model");
        c.bench_function(name, |b| b.iter(|| clf.classify(black_box(&win)).unwrap()));
    }
}

/// The features a task-wrench model reads, per sample (arm model at the
/// measured pose, gravity, the wrench's least squares, the smoother).
fn features(c: &mut Criterion) {
    use handover::arm::{Gen3, Payload};
    use handover::torque::features::FeatureStage;
    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let mut stage = FeatureStage::new(config.torque.features());
    let q = [0.0f64, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0].map(f64::to_radians);
    let object = Payload { mass_kg: 0.35, com_ee: nalgebra::Vector3::new(0.0, 0.0, 0.16) };
    let g = Gen3::urdf().gravity_torques(&q, &[Payload::SDH, object]).unwrap();
    let mut i = 0u64;
    let mut sample = move || {
        i += 1;
        let torques_nm = std::array::from_fn(|j| -g[j] + 0.01 * ((i + j as u64) % 7) as f64);
        TorqueSample {
            time: Timestamp::from_nanos(i * PERIOD_NS),
            torques_nm,
            positions_rad: Some(q),
            tool_wrench: None,
        }
    };
    for _ in 0..32 {
        stage.push(&sample());
    }
    assert!(stage.evidence().trusted_since().is_some(), "a baseline for the bench");
    c.bench_function("torque_features_push", |b| b.iter(|| stage.push(black_box(&sample()))));
}

fn fsm(c: &mut Criterion) {
    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let mut fsm = Fsm::new(FsmConfig::new(FusionMode::Fusion, &config), Timestamp::ZERO);
    let mut ms = 0u64;
    let mut probs = [0.02f32; ActionClass::COUNT];
    probs[ActionClass::NoAction.index()] = 0.9;
    c.bench_function("fsm_step_torque_and_vision", |b| {
        b.iter(|| {
            ms += 25;
            let now = Timestamp::from_millis(ms);
            fsm.step(Event::Vision(VisionVerdict::new(now, false, true)), now);
            fsm.step(black_box(Event::Torque(TorqueVerdict::from_probabilities(probs, now))), now)
        })
    });
}

fn sdh(c: &mut Criterion) {
    let mut buf = [0u8; COMMAND_BUF];
    let open = Command::SetTargets([0.0, -20.0, 0.0, -20.0, 0.0, -20.0, 0.0]);
    c.bench_function("sdh_encode_open_targets", |b| b.iter(|| black_box(&open).encode(&mut buf).unwrap()));
}

criterion_group!(benches, ring, classifier, features, fsm, sdh);
criterion_main!(benches);
