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

/// Copies `model` to `dir/name.onnx` with the fixture's card, its sha256
/// rewritten to vouch for the copy: a card that agrees on the bytes but
/// lies about the shapes.
fn lying_pair(dir: &Path, name: &str, model: &str) -> PathBuf {
    let dest = dir.join(format!("{name}.onnx"));
    std::fs::copy(repo(model), &dest).unwrap();
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(repo("models/torque_fixture.json")).unwrap()).unwrap();
    card["sha256"] = file_sha256(&dest).unwrap().into();
    std::fs::write(dir.join(format!("{name}.json")), card.to_string()).unwrap();
    dest
}

/// A full window of constant torques.
fn window_of(torques: [f64; JOINTS]) -> TorqueWindow {
    let (mut w, r) = TorqueRing::pair(40, 37_500_000);
    for i in 0..40u64 {
        w.push(&TorqueSample {
            time: Timestamp::from_nanos(i * 25_000_000),
            torques_nm: torques,
            positions_rad: None,
            tool_wrench: None,
        });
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
    let model = lying_pair(dir.path(), "lying", "tests/fixtures/torque_window20.onnx");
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
    let model = lying_pair(dir.path(), "five", "tests/fixtures/torque_5class.onnx");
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
    // Neither model nor card: the model is named first.
    let err = TorqueClassifier::load(&model, 40, 40.0).err().unwrap();
    assert!(
        matches!(err, ModelError::Load { .. }) && err.to_string().contains("m.onnx: cannot load"),
        "{err}"
    );
    assert!(err.to_string().contains("no such file"), "{err}");
    // A model without its card: the card is named.
    std::fs::write(&model, b"placeholder").unwrap();
    let err = TorqueClassifier::load(&model, 40, 40.0).err().unwrap();
    assert!(matches!(err, ModelError::CardRead { .. }) && err.to_string().contains("m.json"), "{err}");
    std::fs::remove_file(&model).unwrap();

    std::fs::copy(repo("models/torque_fixture.json"), dir.path().join("m.json")).unwrap();
    let err = TorqueClassifier::load(&model, 40, 40.0).err().unwrap();
    assert!(matches!(err, ModelError::Load { .. }) && err.to_string().contains("m.onnx"), "{err}");

    std::fs::write(&model, b"not a protobuf at all").unwrap();
    let err = TorqueClassifier::load(&model, 40, 40.0).err().unwrap();
    assert!(matches!(err, ModelError::Refused { .. }) && err.to_string().contains("sha256"), "{err}");
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("m.json")).unwrap()).unwrap();
    card["sha256"] = file_sha256(&model).unwrap().into();
    std::fs::write(dir.path().join("m.json"), card.to_string()).unwrap();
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

#[test]
fn a_model_that_is_not_the_one_its_card_describes_is_refused() {
    // The shipped fixture with one byte changed: same size, same shapes.
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("torque_fixture.onnx");
    let mut bytes = std::fs::read(repo("models/torque_fixture.onnx")).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&model, &bytes).unwrap();
    std::fs::copy(repo("models/torque_fixture.json"), dir.path().join("torque_fixture.json")).unwrap();
    let err = TorqueClassifier::load(&model, 40, 40.0).err().expect("refused");
    let msg = err.to_string();
    assert!(matches!(err, ModelError::Refused { .. }), "{msg}");
    assert!(msg.contains("torque_fixture.onnx") && msg.contains("differs from its card"), "{msg}");
}

/// The trained torque CNN gives ONNX Runtime's probabilities (the golden
/// fixture training/train_torque.py wrote) on raw N·m windows, so the
/// card's normalisation and tract's arithmetic agree with the reference.
#[test]
fn trained_model_matches_onnx_runtime_on_the_golden_windows() {
    let golden: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(repo("tests/fixtures/torque_cnn_golden.json")).unwrap(),
    )
    .unwrap();
    let mut c =
        TorqueClassifier::load(&repo("models/torque_cnn.onnx"), 40, 40.0).expect("trained model loads");
    assert_eq!(golden["sha256"].as_str(), Some(c.card().sha256.as_str()), "golden made with this model");
    let tolerance = golden["tolerance"].as_f64().unwrap() as f32;
    let cases = golden["cases"].as_array().unwrap();
    assert!(cases.len() >= 6);
    for case in cases {
        let joints: Vec<Vec<f64>> = serde_json::from_value(case["torques_nm"].clone()).unwrap();
        let expected: Vec<f32> = serde_json::from_value(case["probabilities"].clone()).unwrap();
        let (mut w, r) = TorqueRing::pair(40, 37_500_000);
        for k in 0..40 {
            let mut torques_nm = [0.0; JOINTS];
            for (dst, joint) in torques_nm.iter_mut().zip(&joints) {
                *dst = joint[k];
            }
            w.push(&TorqueSample {
                time: Timestamp::from_nanos(k as u64 * 25_000_000),
                torques_nm,
                positions_rad: None,
                tool_wrench: None,
            });
        }
        let mut window = TorqueWindow::new(40);
        r.read_into(&mut window).unwrap();
        let v = c.classify(&window).unwrap();
        for (i, class) in ActionClass::ALL.iter().enumerate() {
            let diff = (v.probability(*class) - expected[i]).abs();
            assert!(
                diff <= tolerance,
                "{}: {class} tract {} vs onnxruntime {}",
                case["label"],
                v.probability(*class),
                expected[i]
            );
        }
    }
}
