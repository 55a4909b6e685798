use super::*;
use crate::domain::TorqueSample;
use crate::sources::scripted::{BASELINE_NM, SCALE_NM, TEMPLATES};
use crate::time::Timestamp;
use crate::torque::ring::TorqueRing;

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn fixture() -> TorqueClassifier {
    TorqueClassifier::load(&repo("models/torque_fixture.onnx"), 40, 40.0).expect("fixture loads")
}

/// A full window of constant torques.
fn window_of(torques: [f64; JOINTS]) -> TorqueWindow {
    let (mut w, r) = TorqueRing::pair(40, 37_500_000);
    for i in 0..40u64 {
        w.push(&TorqueSample { time: Timestamp::from_nanos(i * 25_000_000), torques_nm: torques });
    }
    let mut win = TorqueWindow::new(40);
    r.read_into(&mut win).unwrap();
    win
}

#[test]
fn fixture_classifies_each_scripted_template() {
    let mut c = fixture();
    for class in ActionClass::ALL {
        let d = TEMPLATES[class.index()];
        let torques = std::array::from_fn(|j| BASELINE_NM[j] + SCALE_NM[j] * d[j]);
        let v = c.classify(&window_of(torques)).unwrap();
        assert_eq!(v.class, class, "{:?}", v.probabilities);
        assert!(v.probability(class) > 0.99, "{class}: {:?}", v.probabilities);
        assert_eq!(v.window_end, Timestamp::from_nanos(39 * 25_000_000));
    }
}

#[test]
fn normalisation_comes_from_the_card() {
    let c = fixture();
    assert_eq!(c.card().normalisation.mean_nm, BASELINE_NM.to_vec());
    assert_eq!(c.card().normalisation.std_nm, SCALE_NM.to_vec());
}

#[test]
fn model_with_other_window_is_refused() {
    let err = TorqueClassifier::load(&repo("tests/fixtures/torque_window20.onnx"), 40, 40.0)
        .err()
        .expect("refused");
    let msg = err.to_string();
    assert!(matches!(err, ModelError::Refused { .. }), "{msg}");
    assert!(msg.contains("torque_window20.json") && msg.contains("[1, 7, 20]"), "{msg}");
}

#[test]
fn onnx_input_shape_is_checked_even_when_the_card_agrees() {
    // A card that claims 40 samples in front of a model that takes 20.
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("lying.onnx");
    std::fs::copy(repo("tests/fixtures/torque_window20.onnx"), &model).unwrap();
    std::fs::copy(repo("models/torque_fixture.json"), dir.path().join("lying.json")).unwrap();
    let err = TorqueClassifier::load(&model, 40, 40.0).err().expect("refused");
    let msg = err.to_string();
    assert!(matches!(err, ModelError::Refused { .. }), "{msg}");
    assert!(msg.contains("lying.onnx") && msg.contains("input shape [1, 7, 20]"), "{msg}");
}

#[test]
fn model_with_other_output_is_refused() {
    let err =
        TorqueClassifier::load(&repo("tests/fixtures/torque_5class.onnx"), 40, 40.0).err().expect("refused");
    assert!(err.to_string().contains("classes"), "{err}");

    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("five.onnx");
    std::fs::copy(repo("tests/fixtures/torque_5class.onnx"), &model).unwrap();
    std::fs::copy(repo("models/torque_fixture.json"), dir.path().join("five.json")).unwrap();
    let err = TorqueClassifier::load(&model, 40, 40.0).err().expect("refused");
    assert!(err.to_string().contains("output [1, 5]"), "{err}");
}

#[test]
fn configured_rate_must_match_the_card() {
    let err = TorqueClassifier::load(&repo("models/torque_fixture.onnx"), 40, 100.0).err().unwrap();
    assert!(err.to_string().contains("40 Hz"), "{err}");
}

#[test]
fn missing_corrupt_and_malformed_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m.onnx");
    let err = TorqueClassifier::load(&model, 40, 40.0).err().unwrap();
    assert!(matches!(err, ModelError::CardRead { .. }) && err.to_string().contains("m.json"), "{err}");

    std::fs::copy(repo("models/torque_fixture.json"), dir.path().join("m.json")).unwrap();
    let err = TorqueClassifier::load(&model, 40, 40.0).err().unwrap();
    assert!(matches!(err, ModelError::Load { .. }) && err.to_string().contains("m.onnx"), "{err}");

    std::fs::write(&model, b"not a protobuf at all").unwrap();
    let err = TorqueClassifier::load(&model, 40, 40.0).err().unwrap();
    assert!(matches!(err, ModelError::Load { .. }) && err.to_string().contains("m.onnx"), "{err}");

    std::fs::write(dir.path().join("m.json"), "{\n  \"name\": 3\n}").unwrap();
    let err = TorqueClassifier::load(&model, 40, 40.0).err().unwrap();
    match err {
        ModelError::CardInvalid { line, .. } => assert_eq!(line, 2),
        other => panic!("unexpected {other}"),
    }
}

#[test]
fn logits_are_softmaxed() {
    let mut v = [1.0, 2.0, 3.0, 0.0, -1.0, 0.5];
    softmax(&mut v);
    let s: f32 = v.iter().sum();
    assert!((s - 1.0).abs() < 1e-6);
    assert!(v[2] > v[1] && v[1] > v[0]);
}
