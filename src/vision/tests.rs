//! Tests of the vision path that need no trained model; the two that do
//! skip with a message until `models/fingertip_ssd.onnx` exists.

use std::path::{Path, PathBuf};

use proptest::prelude::*;

use super::card::{load_card, parse_card};
use super::decode::{decode_box, iou, nms};
use super::depth::{box_centre_px, deproject, depth_window, median, nearest_cluster};
use super::grasp::{
    tip_counts, TipMotion, TipTally, LATERAL_MARGIN, STILL_BASELINE_MAX_NS, STILL_BASELINE_MIN_NS,
    STILL_SPEED_M_S,
};
use super::*;
use crate::config::{parse, DEFAULT_CONFIG_NAME, DEFAULT_CONFIG_TOML};
use crate::domain::{FingertipClass, PixelBox, SceneCondition, VisionVerdict};
use crate::model_file::ModelError;
use crate::sim::render::{Camera, Intrinsics, V3};
use crate::time::Timestamp;

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn pb(b: [f32; 4]) -> PixelBox {
    PixelBox { x_min: b[0], y_min: b[1], x_max: b[2], y_max: b[3] }
}

fn det(class: DetClass, score: f32, b: [f32; 4]) -> Detection {
    Detection { class, score, bbox: pb(b), anchor: 0 }
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

const VAR: [f32; 4] = [0.1, 0.1, 0.2, 0.2];

fn params(score: f32, iou: f32, max: usize) -> DecodeParams {
    DecodeParams { score_threshold: score, nms_iou: iou, max_detections: max }
}

/// Logits that softmax to about `p` for `class` (the rest shared evenly).
fn logits_for(class: usize, p: f32) -> [f32; 4] {
    let mut l = [0.0; 4];
    // e^x / (e^x + 3) = p  =>  x = ln(3p / (1 - p)).
    l[class] = (3.0 * p / (1.0 - p)).ln();
    l
}

// ---- decoding and NMS --------------------------------------------------

#[test]
fn an_anchor_with_zero_deltas_decodes_to_itself() {
    let b = decode_box(&[0.5, 0.25, 0.2, 0.1], &[0.0; 4], &VAR);
    let expect = [0.4, 0.2, 0.6, 0.3];
    for (x, e) in b.iter().zip(expect) {
        assert!(close(*x, e, 1e-6), "{b:?}");
    }
}

#[test]
fn known_deltas_decode_to_known_boxes() {
    // cx = 0.5 + 1 * 0.1 * 0.2 = 0.52; cy = 0.5 - 2 * 0.1 * 0.4 = 0.42;
    // w = 0.2 * exp(ln 2) = 0.4; h = 0.4 * exp(0) = 0.4.
    let b = decode_box(&[0.5, 0.5, 0.2, 0.4], &[1.0, -2.0, 2f32.ln() / 0.2, 0.0], &VAR);
    for (x, e) in b.iter().zip([0.32, 0.22, 0.72, 0.62]) {
        assert!(close(*x, e, 1e-6), "{b:?}");
    }
    // Through the decoder: normalised x 320 x 180 pixels.
    let mut d = Decoder::new(vec![[0.5, 0.5, 0.2, 0.4]], VAR, params(0.5, 0.45, 10));
    let deltas = [1.0, -2.0, 2f32.ln() / 0.2, 0.0];
    let out = d.decode(&deltas, &logits_for(1, 0.9), 320, 180).unwrap();
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].class, DetClass::Thumb);
    assert!(close(out[0].score, 0.9, 1e-5));
    let b = out[0].bbox;
    for (x, e) in [b.x_min, b.y_min, b.x_max, b.y_max].iter().zip([102.4, 39.6, 230.4, 111.6]) {
        assert!(close(*x, e, 1e-3), "{b:?}");
    }
}

#[test]
fn of_two_overlapping_same_class_boxes_the_better_is_kept() {
    // Two anchors a little apart: IoU of the boxes 0.6 > 0.45.
    let anchors = vec![[0.5, 0.5, 0.2, 0.2], [0.52, 0.5, 0.2, 0.2]];
    let mut d = Decoder::new(anchors, VAR, params(0.5, 0.45, 10));
    let mut scores = [0.0f32; 8];
    scores[..4].copy_from_slice(&logits_for(2, 0.7));
    scores[4..].copy_from_slice(&logits_for(2, 0.95));
    let out = d.decode(&[0.0; 8], &scores, 100, 100).unwrap();
    assert_eq!(out.len(), 1, "{out:?}");
    assert_eq!((out[0].anchor, out[0].class), (1, DetClass::Finger));
    assert!(close(out[0].score, 0.95, 1e-5));
    // Apart enough (IoU below the threshold): both kept, best first.
    let mut d = Decoder::new(vec![[0.3, 0.5, 0.2, 0.2], [0.6, 0.5, 0.2, 0.2]], VAR, params(0.5, 0.45, 10));
    let out = d.decode(&[0.0; 8], &scores, 100, 100).unwrap();
    assert_eq!(out.iter().map(|x| x.anchor).collect::<Vec<_>>(), [1, 0]);
}

#[test]
fn different_classes_never_suppress_each_other() {
    // The same box, thumb and finger both likely (0.5 each): both kept.
    let mut d = Decoder::new(vec![[0.5, 0.5, 0.2, 0.2]], VAR, params(0.4, 0.1, 10));
    let out = d.decode(&[0.0; 4], &[-20.0, 3.0, 3.0, -20.0], 100, 100).unwrap();
    let mut classes: Vec<_> = out.iter().map(|x| x.class).collect();
    classes.sort_by_key(|c| c.index());
    assert_eq!(classes, [DetClass::Thumb, DetClass::Finger]);
    let mut cands =
        [det(DetClass::Object, 0.9, [0., 0., 10., 10.]), det(DetClass::Thumb, 0.8, [0., 0., 10., 10.])];
    let mut kept = Vec::with_capacity(2);
    nms(&mut cands, 0.0, 10, &mut kept);
    assert_eq!(kept.len(), 2);
}

#[test]
fn threshold_and_max_detections_are_honoured() {
    // Five well separated anchors, object probability 0.3 .. 0.9.
    let anchors: Vec<[f32; 4]> = (0..5).map(|k| [0.1 + 0.2 * k as f32, 0.5, 0.1, 0.1]).collect();
    let probs = [0.3, 0.9, 0.5, 0.7, 0.49];
    let scores: Vec<f32> = probs.iter().flat_map(|&p| logits_for(3, p)).collect();
    let mut d = Decoder::new(anchors.clone(), VAR, params(0.5, 0.45, 10));
    let out = d.decode(&[0.0; 20], &scores, 100, 100).unwrap();
    assert_eq!(out.iter().map(|x| x.anchor).collect::<Vec<_>>(), [1, 3, 2], ">= 0.5, best first");
    let mut d = Decoder::new(anchors, VAR, params(0.5, 0.45, 2));
    let out = d.decode(&[0.0; 20], &scores, 100, 100).unwrap();
    assert_eq!(out.iter().map(|x| x.anchor).collect::<Vec<_>>(), [1, 3], "the best two");
}

#[test]
fn non_finite_outputs_drop_their_anchor_and_bad_lengths_are_errors() {
    let anchors = vec![[0.5, 0.5, 0.2, 0.2]; 3];
    let mut d = Decoder::new(anchors, VAR, params(0.5, 0.45, 10));
    let mut scores: Vec<f32> = (0..3).flat_map(|_| logits_for(1, 0.9)).collect();
    scores[1] = f32::NAN;
    let mut boxes = [0.0f32; 12];
    boxes[4 + 2] = 1e30; // exp overflows: an infinite box
    let out = d.decode(&boxes, &scores, 10, 10).unwrap();
    assert_eq!(out.iter().map(|x| x.anchor).collect::<Vec<_>>(), [2]);
    assert!(matches!(
        d.decode(&boxes[..8], &scores, 10, 10),
        Err(VisionError::Model(ModelError::Inference { .. }))
    ));
}

#[test]
fn iou_of_known_boxes() {
    let a = pb([0.0, 0.0, 10.0, 10.0]);
    assert!(close(iou(&a, &a), 1.0, 1e-6));
    assert!(close(iou(&a, &pb([5.0, 0.0, 15.0, 10.0])), 50.0 / 150.0, 1e-6));
    assert_eq!(iou(&a, &pb([10.0, 0.0, 20.0, 10.0])), 0.0, "touching");
    assert_eq!(iou(&a, &pb([f32::NAN, 0.0, 20.0, 10.0])), 0.0);
}

fn arb_detection() -> impl Strategy<Value = Detection> {
    (0usize..3, 0.0f32..1.0, 0.0f32..90.0, 0.0f32..90.0, 1.0f32..30.0, 1.0f32..30.0, 0u32..1000).prop_map(
        |(c, score, x, y, w, h, anchor)| Detection {
            class: DetClass::from_index(c + 1).unwrap(),
            score,
            bbox: pb([x, y, x + w, y + h]),
            anchor,
        },
    )
}

proptest! {
    #[test]
    fn nms_never_keeps_two_same_class_boxes_overlapping_above_the_threshold(
        mut cands in proptest::collection::vec(arb_detection(), 0..60),
        thr in 0.05f32..0.95,
        max in 1usize..40,
    ) {
        let mut kept = Vec::with_capacity(max);
        nms(&mut cands, thr, max, &mut kept);
        prop_assert!(kept.len() <= max);
        for (i, a) in kept.iter().enumerate() {
            for b in &kept[i + 1..] {
                prop_assert!(a.score >= b.score, "best first");
                if a.class == b.class {
                    prop_assert!(iou(&a.bbox, &b.bbox) <= thr, "{a:?} {b:?}");
                }
            }
        }
        // Greedy NMS keeps the best candidate of all.
        if let Some(best) = cands.first() {
            prop_assert_eq!(kept.first(), Some(best));
        }
    }
}

/// The plain decoding the shortcut must reproduce: softmax in f64 at every
/// anchor, every class against the threshold.
fn reference_candidates(scores: &[f32], thr: f32) -> Vec<(u32, usize)> {
    let mut out = Vec::new();
    for (k, l) in scores.chunks(4).enumerate() {
        let max = l.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
        let e: Vec<f64> = l.iter().map(|&x| (x as f64 - max).exp()).collect();
        let sum: f64 = e.iter().sum();
        for (c, v) in e.iter().enumerate().skip(1) {
            if v / sum >= thr as f64 {
                out.push((k as u32, c));
            }
        }
    }
    out
}

proptest! {
    // Logits as a trained model gives them: background far ahead (-300 ..
    // 300 apart, where exp underflows), a few near the threshold.
    #[test]
    fn decoding_keeps_what_a_full_softmax_keeps(
        scores in proptest::collection::vec(prop_oneof![-300.0f32..300.0, -3.0f32..3.0], 4 * 40),
        thr in prop_oneof![Just(0.5f32), 0.02f32..0.99],
    ) {
        let anchors: Vec<[f32; 4]> = (0..40).map(|k| [(k % 8) as f32 / 8.0, (k / 8) as f32 / 5.0, 0.1, 0.1]).collect();
        let mut d = Decoder::new(anchors, VAR, params(thr, 1.0, 1000));
        let mut got: Vec<(u32, usize)> =
            d.decode(&[0.0; 160], &scores, 100, 100).unwrap().iter().map(|x| (x.anchor, x.class.index())).collect();
        got.sort_unstable();
        let want = reference_candidates(&scores, thr);
        // Exactly at the threshold f32 and f64 may round apart; the drawn
        // logits almost never land there.
        prop_assert_eq!(got, want);
    }
}

// ---- model card ----------------------------------------------------------

fn card_json(anchors: usize) -> serde_json::Value {
    serde_json::json!({
        "name": "fingertip_ssd",
        "kind": "ssd",
        "sha256": "0".repeat(64),
        "input": {"name": "image", "shape": [1, 3, 90, 160], "layout": "NCHW", "color": "rgb",
                  "mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225]},
        "source_image": {"width": 320, "height": 180},
        "outputs": {"boxes": {"name": "boxes", "shape": [1, anchors, 4]},
                    "scores": {"name": "scores", "shape": [1, anchors, 4], "kind": "logits"}},
        "classes": ["background", "thumb_tip", "finger_tip", "object"],
        "anchors": vec![[0.5, 0.5, 0.1, 0.2]; anchors],
        "variances": [0.1, 0.1, 0.2, 0.2],
        "decode": "center_size",
        "metrics": {"mAP@0.5": 0.9}
    })
}

fn refused_field(card: &serde_json::Value) -> String {
    match parse_card(&card.to_string(), Path::new("m.json")) {
        Err(ModelError::CardRefused { field, file, .. }) => {
            assert_eq!(file, Path::new("m.json"));
            field
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[test]
fn a_contract_card_loads_and_extra_fields_are_ignored() {
    let c = parse_card(&card_json(3).to_string(), Path::new("m.json")).unwrap();
    assert_eq!((c.input_hw(), c.anchor_count(), c.variance_array()), ((90, 160), 3, VAR));
    assert!(!c.wants_bgr());
}

#[test]
fn card_refusals_name_the_field() {
    let cases: [(&str, serde_json::Value, &str); 12] = [
        ("/input/shape", serde_json::json!([1, 1, 90, 160]), "input.shape"),
        ("/input/shape", serde_json::json!([1, 3, 90]), "input.shape"),
        ("/input/std", serde_json::json!([0.2, 0.0, 0.2]), "input.std"),
        ("/classes", serde_json::json!(["background", "finger_tip", "thumb_tip", "object"]), "classes"),
        ("/classes", serde_json::json!(["background", "thumb_tip", "finger_tip"]), "classes"),
        ("/anchors/1", serde_json::json!([0.5, 0.5, 0.0, 0.2]), "anchors[1]"),
        ("/anchors/2", serde_json::json!([0.5, 0.5, 0.2]), "anchors[2]"),
        ("/anchors/0", serde_json::json!([0.5, 0.5, 0.2, -0.2]), "anchors[0]"),
        ("/variances", serde_json::json!([0.1, 0.1, 0.2]), "variances"),
        ("/variances", serde_json::json!([0.1, -0.1, 0.2, 0.2]), "variances"),
        ("/outputs/scores/shape", serde_json::json!([1, 3, 5]), "outputs.scores.shape"),
        ("/decode", serde_json::json!("corner"), "decode"),
    ];
    for (pointer, value, field) in cases {
        let mut c = card_json(3);
        *c.pointer_mut(pointer).unwrap() = value;
        assert_eq!(refused_field(&c), field, "{pointer}");
    }
    let mut c = card_json(3);
    c["anchors"] = serde_json::json!([[0.5, 0.5, 0.1, 0.1]]);
    assert_eq!(refused_field(&c), "outputs.boxes.shape", "anchor count against the outputs");
    // A number no f32 holds is refused as it is read, at its place (it
    // never becomes an infinite anchor).
    let mut c = card_json(3);
    *c.pointer_mut("/anchors/0").unwrap() = serde_json::json!([0.5, 1e300, 0.2, 0.2]);
    let err = parse_card(&c.to_string(), Path::new("m.json")).unwrap_err();
    assert!(matches!(err, ModelError::CardInvalid { .. }), "{err:?}");
    assert!(err.to_string().starts_with("m.json:1:"), "{err}");
}

#[test]
fn card_json_errors_carry_line_and_column() {
    let text = "{\n  \"name\": \"x\",\n  \"kind\": 7\n}";
    let Err(ModelError::CardInvalid { line, column, .. }) = parse_card(text, Path::new("m.json")) else {
        panic!("expected a located JSON error");
    };
    assert_eq!((line, column), (3, 11));
    let e = parse_card(text, Path::new("m.json")).unwrap_err().to_string();
    assert!(e.starts_with("m.json:3:11: invalid model card"), "{e}");
    let err = load_card(Path::new("/nonexistent/m.json")).unwrap_err();
    assert!(matches!(err, ModelError::CardRead { .. }) && err.to_string().contains("/nonexistent/m.json"));
}

// ---- detector loading ----------------------------------------------------

#[test]
fn a_missing_model_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("ssd.onnx");
    std::fs::write(dir.path().join("ssd.json"), card_json(3).to_string()).unwrap();
    let err = SsdDetector::load(&model).err().expect("refused");
    assert!(matches!(err, VisionError::Model(ModelError::Load { .. })), "{err:?}");
    let shown = err.to_string();
    assert!(shown.contains("ssd.onnx") && shown.contains("no such file"), "{shown}");
    // A model without its card: the card is named.
    std::fs::remove_file(dir.path().join("ssd.json")).unwrap();
    std::fs::write(&model, b"placeholder").unwrap();
    let err = SsdDetector::load(&model).err().expect("refused");
    assert!(
        matches!(err, VisionError::Model(ModelError::CardRead { .. }))
            && err.to_string().contains("ssd.json"),
        "{err}"
    );
}

#[test]
fn a_model_that_is_not_the_one_its_card_describes_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("ssd.onnx");
    std::fs::copy(repo("models/torque_fixture.onnx"), &model).unwrap();
    std::fs::write(dir.path().join("ssd.json"), card_json(3).to_string()).unwrap();
    let err = SsdDetector::load(&model).err().expect("refused");
    let shown = err.to_string();
    assert!(
        matches!(err, VisionError::Model(ModelError::Refused { .. })) && shown.contains("sha256"),
        "{shown}"
    );
    // The right bytes, but a torque CNN is no SSD: refused by tract's check.
    let mut card = card_json(3);
    card["sha256"] = crate::torque::classifier::file_sha256(&model).unwrap().into();
    std::fs::write(dir.path().join("ssd.json"), card.to_string()).unwrap();
    let err = SsdDetector::load(&model).err().expect("refused");
    let shown = err.to_string();
    assert!(
        matches!(err, VisionError::Model(ModelError::Refused { .. })) && shown.contains("two outputs"),
        "{shown}"
    );
}

const TRAINED: &str = "models/fingertip_ssd.onnx";

fn trained() -> Option<SsdDetector> {
    if !repo(TRAINED).is_file() {
        println!("skipped: {TRAINED} not trained yet");
        return None;
    }
    Some(SsdDetector::load(&repo(TRAINED)).expect("the trained model and its card load"))
}

#[test]
fn the_trained_detector_runs_through_the_pipeline() {
    let Some(_) = trained() else { return };
    let config = parse(DEFAULT_CONFIG_TOML, DEFAULT_CONFIG_NAME).unwrap();
    let mut p = VisionPipeline::load(&config, &repo(".")).unwrap();
    let (frame, gt) =
        sim_frame(crate::sim::render::scene::ObjectKind::Bottle, crate::domain::ActionClass::Hold);
    let depth_bytes = frame.depth_le_bytes();
    let (cw, ch) = (frame.camera.color.width, frame.camera.color.height);
    let (dw, dh) = (frame.camera.depth.width, frame.camera.depth.height);
    let v = p
        .process(
            &ColorFrame::rgb8(cw, ch, &frame.rgb),
            &DepthFrame::mono16_le(dw, dh, &depth_bytes),
            Timestamp::ZERO,
        )
        .unwrap();
    println!(
        "trained detector: grasped {} (truth {}), object seen {}, {} tips",
        v.grasped,
        gt.grasped,
        v.object_seen,
        v.fingertips().count()
    );
    assert!(v.object_seen, "the held object is in every frame");
}

/// Little base64 decoder for the golden fixture (no dependency for a test).
fn base64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' | b'-' => 62,
        b'/' | b'_' => 63,
        _ => panic!("not base64: {c}"),
    };
    let clean: Vec<u8> = s.bytes().filter(|c| !c.is_ascii_whitespace() && *c != b'=').collect();
    let mut out = Vec::with_capacity(clean.len() * 3 / 4);
    for chunk in clean.chunks(4) {
        let mut n = 0u32;
        for (k, &c) in chunk.iter().enumerate() {
            n |= u32::from(val(c)) << (18 - 6 * k);
        }
        let bytes = n.to_be_bytes();
        out.extend_from_slice(&bytes[1..chunk.len()]);
    }
    out
}

fn f32s(b64: &str) -> Vec<f32> {
    base64(b64).chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

#[test]
fn base64_decodes() {
    assert_eq!(base64("aGFuZG92ZXI="), b"handover");
    assert_eq!(base64("aGk="), b"hi");
    assert_eq!(f32s("AACAPw=="), [1.0]);
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn the_trained_detector_matches_onnx_runtime_on_the_golden_fixture() {
    let golden_path = repo("tests/fixtures/fingertip_ssd_golden.json");
    let Some(mut det) = trained() else { return };
    if !golden_path.is_file() {
        println!("skipped: tests/fixtures/fingertip_ssd_golden.json not made yet");
        return;
    }
    let golden: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(golden_path).unwrap()).unwrap();
    assert_eq!(golden["sha256"].as_str(), Some(det.card().sha256.as_str()), "golden made with this model");
    let tol = golden["tolerance"].as_f64().unwrap() as f32;
    let card = det.card().clone();
    let (sw, sh) = (card.source_image.width, card.source_image.height);
    let mut pre = Preprocessor::new(&card);
    let mut dec = Decoder::new(card.anchor_rows(), card.variance_array(), params(0.5, 0.45, 1000));
    let cases = golden["cases"].as_array().unwrap();
    assert!(!cases.is_empty());
    for (n, case) in cases.iter().enumerate() {
        let rgb = if let Some(p) = case["image_png"].as_str() {
            let decoder = png::Decoder::new(std::fs::File::open(repo(p)).unwrap());
            let mut reader = decoder.read_info().unwrap();
            let mut buf = vec![0; reader.output_buffer_size()];
            let info = reader.next_frame(&mut buf).unwrap();
            assert_eq!((info.width, info.height, info.color_type), (sw, sh, png::ColorType::Rgb), "case {n}");
            buf.truncate(info.buffer_size());
            Some(buf)
        } else {
            case["image_rgb_b64"].as_str().map(base64)
        };
        // A case stores the exact model input, the pixels (then our
        // pre-processing makes the input, by the fixture's `input_from_rgb`
        // formula), or both (then both must agree).
        let ours = rgb.map(|rgb| pre.run(&ColorFrame::rgb8(sw, sh, &rgb)).unwrap().to_vec());
        let input = match (case["input_b64"].as_str().map(f32s), ours) {
            (Some(input), Some(ours)) => {
                let d = max_diff(&ours, &input);
                assert!(
                    d <= tol.max(1e-4),
                    "case {n}: preprocessing differs from the fixture's input by {d}"
                );
                input
            }
            (Some(input), None) => input,
            (None, Some(ours)) => ours,
            (None, None) => panic!("case {n} has neither an input nor an image"),
        };
        // The fixture's own input, so the network is checked on its own.
        let (boxes, scores) = det.run(&input).unwrap();
        let (boxes, scores) = (boxes.to_vec(), scores.to_vec());
        let (gb, gs) =
            (f32s(case["boxes_b64"].as_str().unwrap()), f32s(case["scores_b64"].as_str().unwrap()));
        assert!(max_diff(&boxes, &gb) <= tol, "case {n}: boxes differ by {}", max_diff(&boxes, &gb));
        assert!(max_diff(&scores, &gs) <= tol, "case {n}: scores differ by {}", max_diff(&scores, &gs));
        // The reference decoding of the reference outputs.
        let ours = dec.decode(&gb, &gs, sw, sh).unwrap();
        let expected = case["detections"].as_array().unwrap();
        assert_eq!(ours.len(), expected.len(), "case {n}: {ours:?}");
        for e in expected {
            let class = e["class"].as_str().unwrap();
            let score = e["score"].as_f64().unwrap() as f32;
            let b: Vec<f32> = serde_json::from_value(e["box_px"].clone()).unwrap();
            let found = ours.iter().any(|o| {
                o.class.name() == class
                    && close(o.score, score, 1e-3)
                    && [o.bbox.x_min, o.bbox.y_min, o.bbox.x_max, o.bbox.y_max]
                        .iter()
                        .zip(&b)
                        .all(|(x, y)| close(*x, *y, 0.05))
            });
            assert!(found, "case {n}: reference detection {e} not among {ours:?}");
        }
    }
}

// ---- preprocessing -------------------------------------------------------

fn image(w: u32, h: u32, f: impl Fn(u32, u32, usize) -> u8) -> Vec<u8> {
    let mut v = Vec::new();
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                v.push(f(x, y, c));
            }
        }
    }
    v
}

#[test]
fn equal_sizes_copy_exactly_and_normalise_per_channel() {
    let (mean, std) = ([0.5, 0.25, 0.0], [0.5, 0.25, 1.0]);
    let mut pre = Preprocessor::with_size(4, 3, mean, std, false);
    let img = image(4, 3, |x, y, c| (x * 40 + y * 7 + c as u32 * 3) as u8);
    let out = pre.run(&ColorFrame::rgb8(4, 3, &img)).unwrap().to_vec();
    for y in 0..3 {
        for x in 0..4 {
            for c in 0..3 {
                let v = f32::from(img[((y * 4 + x) * 3 + c) as usize]);
                let expect = (v / 255.0 - mean[c as usize]) / std[c as usize];
                let got = out[c as usize * 12 + y as usize * 4 + x as usize];
                assert!(close(got, expect, 1e-6), "({x}, {y}, {c}) {got} vs {expect}");
            }
        }
    }
    // BGR in, RGB model: the same values.
    let bgr = image(4, 3, |x, y, c| (x * 40 + y * 7 + (2 - c) as u32 * 3) as u8);
    let frame = ColorFrame { encoding: ColorEncoding::Bgr8, ..ColorFrame::rgb8(4, 3, &bgr) };
    assert_eq!(pre.run(&frame).unwrap(), &out[..]);
}

#[test]
fn halving_averages_pixel_pairs_and_upscaling_keeps_a_flat_image_flat() {
    let mut pre = Preprocessor::with_size(2, 1, [0.0; 3], [1.0 / 255.0; 3], false);
    let img = image(4, 2, |x, y, _| (x * 10 + y * 100) as u8);
    let out = pre.run(&ColorFrame::rgb8(4, 2, &img)).unwrap();
    // Output (0, 0) samples source (0.5, 0.5): mean of 0, 10, 100, 110.
    assert!(close(out[0], 55.0, 1e-4) && close(out[1], 75.0, 1e-4), "{out:?}");
    let mut up = Preprocessor::with_size(7, 5, [0.0; 3], [1.0 / 255.0; 3], false);
    let flat = image(3, 2, |_, _, c| [10, 20, 30][c]);
    let out = up.run(&ColorFrame::rgb8(3, 2, &flat)).unwrap();
    for (i, v) in out.iter().enumerate() {
        assert!(close(*v, [10.0, 20.0, 30.0][i / 35], 1e-4));
    }
}

#[test]
fn padded_rows_are_read_and_short_buffers_refused() {
    let mut pre = Preprocessor::with_size(2, 2, [0.0; 3], [1.0 / 255.0; 3], false);
    // Rows of 2 pixels padded to 8 bytes.
    let data = [1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12];
    let frame = ColorFrame { step: 8, ..ColorFrame::rgb8(2, 2, &data) };
    let out = pre.run(&frame).unwrap();
    assert_eq!(&out[..4], &[1.0, 4.0, 7.0, 10.0]);
    let short = ColorFrame::rgb8(2, 2, &data[..11]);
    assert!(matches!(pre.run(&short), Err(VisionError::BadFrame { what: "colour image", .. })));
    let narrow = ColorFrame { step: 5, ..ColorFrame::rgb8(2, 2, &data) };
    assert!(pre.run(&narrow).is_err());
    assert!(pre.run(&ColorFrame::rgb8(0, 2, &data)).is_err());
}

// ---- depth ---------------------------------------------------------------

fn mm_bytes(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|d| d.to_le_bytes()).collect()
}

fn m_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|d| d.to_le_bytes()).collect()
}

#[test]
fn the_median_ignores_missing_readings() {
    let mm = mm_bytes(&[0, 500, 0, 510, 0, 2000, 505, 0, 0]);
    let depth = DepthFrame::mono16_le(3, 3, &mm);
    let mut est = DepthEstimator::new(16);
    let all = pb([0.0, 0.0, 3.0, 3.0]);
    let d = est.box_depth(&depth, 3, 3, &all).unwrap();
    assert!(close(d, 0.5075, 1e-6), "median of 500, 505, 510, 2000: {d}");
    let m = m_bytes(&[f32::NAN, 0.5, 0.0, 0.51, f32::INFINITY, -1.0, 0.505, f32::NAN, 0.0]);
    let depth = DepthFrame::float32_le(3, 3, &m);
    assert_eq!(est.box_depth(&depth, 3, 3, &all), Some(0.505));
    assert_eq!(median(&mut []), None);
    assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
}

#[test]
fn an_all_invalid_box_has_no_depth() {
    let mm = mm_bytes(&[0, 0, 700, 0, 0, 700]);
    let depth = DepthFrame::mono16_le(3, 2, &mm);
    let mut est = DepthEstimator::new(16);
    assert_eq!(est.box_depth(&depth, 3, 2, &pb([0.0, 0.0, 2.0, 2.0])), None);
    assert_eq!(est.box_depth(&depth, 3, 2, &pb([2.0, 0.0, 3.0, 2.0])), Some(0.7));
    // Outside the image, empty or not finite: no depth, no panic.
    for b in [[5.0, 0.0, 9.0, 2.0], [1.0, 1.0, 1.0, 1.0], [f32::NAN, 0.0, 2.0, 2.0], [-9.0, -9.0, -1.0, -1.0]]
    {
        assert_eq!(est.box_depth(&depth, 3, 2, &pb(b)), None, "{b:?}");
    }
    // A buffer shorter than its size says: no depth rather than a panic.
    assert_eq!(est.box_depth(&DepthFrame::mono16_le(3, 3, &mm), 3, 3, &pb([0.0, 0.0, 3.0, 3.0])), None);
    let m = m_bytes(&[f32::NAN; 4]);
    assert_eq!(est.box_depth(&DepthFrame::float32_le(2, 2, &m), 2, 2, &pb([0.0, 0.0, 2.0, 2.0])), None);
}

#[test]
fn a_half_size_depth_image_maps_boxes_by_the_size_ratio() {
    let cam = Camera::default_320x180();
    let data = vec![0u8; 160 * 90 * 2];
    let depth = DepthFrame::mono16_le(160, 90, &data);
    assert_eq!(depth_window(&pb([100.0, 50.0, 120.0, 70.0]), 320, 180, &depth), Some([50, 60, 25, 35]));
    // Partial pixels round outward; the border clamps.
    assert_eq!(depth_window(&pb([101.0, 51.0, 121.0, 71.0]), 320, 180, &depth), Some([50, 61, 25, 36]));
    assert_eq!(depth_window(&pb([-10.0, 170.0, 5.0, 200.0]), 320, 180, &depth), Some([0, 3, 85, 90]));
    // The depth pixel under a box centre sees the same ray, as the
    // renderer's depth intrinsics are the colour ones scaled alike.
    let p = V3::new(0.03, -0.02, 0.4);
    let (u, v) = cam.color.project(&p).unwrap();
    let (ud, vd) = cam.depth.project(&p).unwrap();
    let b = pb([u as f32 - 3.5, v as f32 - 3.5, u as f32 + 4.5, v as f32 + 4.5]);
    let [x0, x1, y0, y1] = depth_window(&b, 320, 180, &depth).unwrap();
    assert!((x0 as f64) <= ud && ud < x1 as f64 && (y0 as f64) <= vd && vd < y1 as f64);
}

#[test]
fn a_large_box_is_read_on_a_sub_grid_that_fits_the_scratch() {
    let v: Vec<u16> = (0..100 * 100).map(|i| if i % 2 == 0 { 800 } else { 0 }).collect();
    let mm = mm_bytes(&v);
    let depth = DepthFrame::mono16_le(100, 100, &mm);
    let mut est = DepthEstimator::new(50);
    assert_eq!(est.box_depth(&depth, 100, 100, &pb([0.0, 0.0, 100.0, 100.0])), Some(0.8));
    assert_eq!(est.capacity(), 50, "no growth");
}

#[test]
fn a_tip_sliver_over_the_wall_reads_the_finger_not_the_wall() {
    // The finger fills one column of three, the wall the rest (and a hole).
    let mm = mm_bytes(&[350, 2000, 2000, 350, 2000, 2000, 350, 2000, 0]);
    let depth = DepthFrame::mono16_le(3, 3, &mm);
    let mut est = DepthEstimator::new(16);
    let b = pb([0.0, 0.0, 3.0, 3.0]);
    assert_eq!(est.box_depth(&depth, 3, 3, &b), Some(2.0), "the median reads the wall");
    assert_eq!(est.tip_depth(&depth, 3, 3, &b), Some(0.35));
    assert_eq!(est.capacity(), 16, "no growth");
}

#[test]
fn the_nearest_cluster_needs_a_fair_share_of_the_readings() {
    let (gap, share) = (0.05, 0.2);
    // A speck in front (1 of 11) is not the tip.
    let mut v = [0.2, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5];
    assert_eq!(nearest_cluster(&mut v, gap, share), Some(0.5));
    // Two near readings of ten are a fifth: they are.
    let mut v = [2.0, 0.34, 2.0, 2.0, 0.36, 2.0, 2.0, 2.0, 2.0, 2.0];
    assert!(close(nearest_cluster(&mut v, gap, share).unwrap(), 0.35, 1e-6));
    // Steps within the gap are one surface, however deep it runs.
    let mut v = [0.42, 2.0, 0.30, 0.38, 0.34];
    assert!(close(nearest_cluster(&mut v, gap, share).unwrap(), 0.36, 1e-6));
    // No cluster of two: the median of all; one reading is itself.
    assert_eq!(nearest_cluster(&mut [0.7, 0.3, 0.5], gap, share), Some(0.5));
    assert_eq!(nearest_cluster(&mut [0.4], gap, share), Some(0.4));
    assert_eq!(nearest_cluster(&mut [], gap, share), None);
}

#[test]
fn a_projected_point_deprojects_back() {
    let k = Camera::default_320x180().color;
    for p in [V3::new(0.0, 0.0, 0.3), V3::new(0.05, -0.04, 0.35), V3::new(-0.2, 0.1, 1.2)] {
        let (u, v) = k.project(&p).unwrap();
        let q = deproject(&k, u, v, p.z);
        assert!((q - p).norm() < 1e-12, "{p:?} -> {q:?}");
    }
    // A box centred on pixel (i, j) has its centre there.
    assert_eq!(box_centre_px(&pb([10.0, 20.0, 13.0, 25.0])), (11.0, 22.0));
}

// ---- grasp test ----------------------------------------------------------

const OBJECT: [f32; 4] = [140.0, 60.0, 180.0, 120.0];
const THUMB: [f32; 4] = [130.0, 80.0, 138.0, 88.0];
const FINGERS: [[f32; 4]; 3] =
    [[182.0, 70.0, 190.0, 78.0], [182.0, 86.0, 190.0, 94.0], [182.0, 102.0, 190.0, 110.0]];

/// A 320x180 scene's 160x90 depth image (mm): a far wall, the object's
/// box at 300 mm and each (box, mm) given.
fn depth_scene(boxes: &[([f32; 4], u16)]) -> Vec<u16> {
    let mut v = vec![2000u16; 160 * 90];
    let data = vec![0u8; 160 * 90 * 2];
    let frame = DepthFrame::mono16_le(160, 90, &data);
    for (b, mm) in std::iter::once(&(OBJECT, 300)).chain(boxes) {
        let [x0, x1, y0, y1] = depth_window(&pb(*b), 320, 180, &frame).unwrap();
        for j in y0..y1 {
            for i in x0..x1 {
                v[j * 160 + i] = *mm;
            }
        }
    }
    v
}

fn stage() -> GraspStage {
    let config = parse(DEFAULT_CONFIG_TOML, DEFAULT_CONFIG_NAME).unwrap();
    assert_eq!((config.object.depth_extent_m, config.object.plane_tolerance_m), (0.07, 0.01));
    GraspStage::new(GraspParams::from_config(&config.object), Camera::default_320x180().color, 160 * 90)
}

fn hand(thumb: bool, fingers: usize, dx: f32) -> Vec<Detection> {
    let shift = |b: [f32; 4]| [b[0] + dx, b[1], b[2] + dx, b[3]];
    let mut d = vec![det(DetClass::Object, 0.99, OBJECT)];
    if thumb {
        d.push(det(DetClass::Thumb, 0.9, shift(THUMB)));
    }
    d.extend(FINGERS[..fingers].iter().map(|&b| det(DetClass::Finger, 0.8, shift(b))));
    d
}

/// The depth image (16UC1 bytes) of `dets`' tips at `tip_mm`, in order.
fn tip_depths(dets: &[Detection], tip_mm: &[u16]) -> Vec<u8> {
    let tips: Vec<([f32; 4], u16)> = dets
        .iter()
        .filter(|d| d.class != DetClass::Object)
        .zip(tip_mm)
        .map(|(d, &mm)| {
            let b = d.bbox;
            ([b.x_min, b.y_min, b.x_max, b.y_max], mm)
        })
        .collect();
    mm_bytes(&depth_scene(&tips))
}

/// 30 fps.
const FRAME_NS: u64 = 33_333_333;

/// The verdict on the last of three frames at 30 fps, from `start`, that
/// show the same hand: still for over [`STILL_BASELINE_MIN_NS`], so that
/// the plane test alone decides.
fn still_verdict(s: &mut GraspStage, dets: &[Detection], depth: &[u8], start: Timestamp) -> VisionVerdict {
    let frame = DepthFrame::mono16_le(160, 90, depth);
    let at = |k: u64| Timestamp::from_nanos(start.as_nanos() + k * FRAME_NS);
    for k in 0..2 {
        s.verdict(dets, 320, 180, &frame, at(k)).unwrap();
    }
    s.verdict(dets, 320, 180, &frame, at(2)).unwrap()
}

/// When [`judge`]'s verdict was taken.
const JUDGED_AT: Timestamp = Timestamp::from_nanos(5_000_000 + 2 * FRAME_NS);

/// The plane test on a still hand (see [`still_verdict`]).
fn judge(dets: &[Detection], tip_mm: &[u16]) -> VisionVerdict {
    still_verdict(&mut stage(), dets, &tip_depths(dets, tip_mm), Timestamp::from_millis(5))
}

#[test]
fn tips_inside_the_slab_grasp_and_in_front_or_behind_do_not() {
    // Front plane 0.30 m, back 0.37 m, tolerance 0.01: counts in 0.29..=0.38.
    let all = hand(true, 3, 0.0);
    for (mm, grasped) in [(330, true), (292, true), (378, true), (250, false), (285, false), (400, false)] {
        let v = judge(&all, &[mm; 4]);
        assert_eq!((v.grasped, v.object_seen), (grasped, true), "tips at {mm} mm");
        assert_eq!(v.frame_time, JUDGED_AT);
    }
    // One tip behind: the other three (with the thumb) still grasp.
    assert!(judge(&all, &[330, 330, 330, 450]).grasped);
    assert!(!judge(&all, &[450, 330, 330, 330]).grasped, "the thumb is out of the slab");
}

#[test]
fn tips_that_are_slivers_over_the_wall_still_count() {
    // Each tip fills one of its box's four depth columns, the wall the
    // rest: a median would read 2 m; the nearest cluster reads the tip.
    let dets = hand(true, 3, 0.0);
    let slivers = |mm: u16| -> Vec<([f32; 4], u16)> {
        dets.iter()
            .skip(1)
            .map(|d| ([d.bbox.x_min, d.bbox.y_min, d.bbox.x_min + 2.0, d.bbox.y_max], mm))
            .collect()
    };
    for (mm, grasped) in [(330, true), (450, false)] {
        let depth = mm_bytes(&depth_scene(&slivers(mm)));
        let v = still_verdict(&mut stage(), &dets, &depth, Timestamp::ZERO);
        assert_eq!(v.grasped, grasped, "slivers at {mm} mm");
        for t in v.fingertips() {
            assert!((t.position_m.unwrap()[2] - f64::from(mm) / 1000.0).abs() < 1e-6, "{t:?}");
        }
    }
}

#[test]
fn without_the_thumb_or_with_two_tips_there_is_no_grasp() {
    let v = judge(&hand(false, 3, 0.0), &[330; 3]);
    assert!(!v.grasped && v.object_seen, "three fingers, no thumb");
    assert!(!judge(&hand(true, 1, 0.0), &[330; 2]).grasped, "two tips");
    assert!(judge(&hand(true, 2, 0.0), &[330; 3]).grasped, "thumb and two fingers");
}

#[test]
fn tips_far_beside_the_object_do_not_grasp() {
    // 120 px right: the thumb's centre is at 254, beyond 180 + 0.5 x 40.
    assert!(!judge(&hand(true, 3, 120.0), &[330; 4]).grasped);
    // Just beside, inside the margin: they do.
    assert!(judge(&hand(true, 3, 8.0), &[330; 4]).grasped);
    let p = GraspParams {
        depth_extent_m: 0.07,
        plane_tolerance_m: 0.01,
        lateral_margin: LATERAL_MARGIN,
        still_speed_m_s: STILL_SPEED_M_S,
    };
    let obj = pb(OBJECT);
    assert!(tip_counts(&pb([195.0, 80.0, 203.0, 88.0]), Some(0.33), &obj, 0.3, &p), "centre 199 <= 200");
    assert!(!tip_counts(&pb([198.0, 80.0, 206.0, 88.0]), Some(0.33), &obj, 0.3, &p), "centre 202 > 200");
    assert!(!tip_counts(&pb([160.0, 20.0, 168.0, 28.0]), Some(0.33), &obj, 0.3, &p), "above: 24 < 30");
    assert!(!tip_counts(&pb(THUMB), None, &obj, 0.3, &p), "no depth");
}

#[test]
fn no_object_means_not_grasped_and_not_seen() {
    let tips: Vec<Detection> = hand(true, 3, 0.0).into_iter().skip(1).collect();
    let v = judge(&tips, &[330; 4]);
    assert_eq!((v.grasped, v.object_seen), (false, false));
    assert_eq!(v.condition(), SceneCondition::NoObject);
    assert_eq!(v.fingertips().count(), 4, "the tips are still reported");
}

#[test]
fn tips_without_depth_do_not_count_and_have_no_position() {
    let v = judge(&hand(true, 3, 0.0), &[0, 330, 330, 330]);
    assert!(!v.grasped, "the thumb has no reading");
    let thumb = v.fingertips().find(|t| t.class == FingertipClass::Thumb).unwrap();
    assert_eq!(thumb.position_m, None);
    // The others are deprojected at their box centre and their depth.
    let k = Camera::default_320x180().color;
    for t in v.fingertips().filter(|t| t.class == FingertipClass::Finger) {
        let p = t.position_m.unwrap();
        assert!((p[2] - 0.33).abs() < 1e-6);
        let (u, v) = k.project(&V3::new(p[0], p[1], p[2])).unwrap();
        let (bu, bv) = box_centre_px(&t.bbox);
        assert!((u - bu).abs() < 1e-9 && (v - bv).abs() < 1e-9, "({u}, {v}) vs ({bu}, {bv})");
    }
    // An object without any depth reading: seen, not grasped.
    let mm = mm_bytes(&vec![0u16; 160 * 90]);
    let v =
        stage().verdict(&hand(true, 3, 0.0), 320, 180, &DepthFrame::mono16_le(160, 90, &mm), Timestamp::ZERO);
    let v = v.unwrap();
    assert_eq!((v.grasped, v.object_seen, v.condition()), (false, true, SceneCondition::NoObjectDepth));
    assert_eq!(judge(&hand(true, 3, 0.0), &[330; 4]).condition(), SceneCondition::Clear);
}

// ---- grasped means touching: the tips must have stopped -----------------

/// One stage fed `frames` (detections, their tips' depths in mm) every
/// `period_ns` from `start_ns`: each frame's grasped flag.
fn sequence_from(
    s: &mut GraspStage,
    start_ns: u64,
    period_ns: u64,
    frames: &[(Vec<Detection>, Vec<u16>)],
) -> Vec<bool> {
    frames
        .iter()
        .enumerate()
        .map(|(k, (dets, mm))| {
            let depth = tip_depths(dets, mm);
            let t = Timestamp::from_nanos(start_ns + k as u64 * period_ns);
            s.verdict(dets, 320, 180, &DepthFrame::mono16_le(160, 90, &depth), t).unwrap().grasped
        })
        .collect()
}

fn sequence(period_ns: u64, frames: &[(Vec<Detection>, Vec<u16>)]) -> Vec<bool> {
    sequence_from(&mut stage(), 0, period_ns, frames)
}

/// The thumb and three fingers, every box moved by (dx, dy) px.
fn hand_at(moves: [(f32, f32); 4]) -> Vec<Detection> {
    let mut d = hand(true, 3, 0.0);
    for (tip, (dx, dy)) in d[1..].iter_mut().zip(moves) {
        let b = &mut tip.bbox;
        (b.x_min, b.x_max, b.y_min, b.y_max) = (b.x_min + dx, b.x_max + dx, b.y_min + dy, b.y_max + dy);
    }
    d
}

#[test]
fn one_frame_of_a_grasp_is_not_yet_a_grasp() {
    // The same perfect grasp (tips on the object, inside the slab) four
    // frames running: with nothing before it the first frame is doubt, and
    // the second is too close to it (33 ms < 50 ms) to measure a speed.
    let still = (hand(true, 3, 0.0), vec![310; 4]);
    assert_eq!(sequence(FRAME_NS, &vec![still.clone(); 4]), [false, false, true, true]);
    // At 10 fps the frame before is far enough back.
    assert_eq!(sequence(100_000_000, &vec![still; 3]), [false, true, true]);
}

// At 30 fps the baseline is two frames.
const _: () = assert!(STILL_BASELINE_MIN_NS > FRAME_NS && STILL_BASELINE_MIN_NS < 2 * FRAME_NS);

#[test]
fn tips_between_the_planes_but_still_closing_on_the_object_are_not_grasped() {
    // The tips come forward 15 mm a frame onto the object (375 mm, 4.5 cm
    // behind its front face, to 330), inside the slab (290..=380 mm) all
    // the way: the plane test alone said grasped in every frame, and a
    // frame 2 cm off the surface was where vision-only released early.
    let at = |mm: u16| (hand(true, 3, 0.0), vec![mm; 4]);
    let frames = [at(375), at(360), at(345), at(330), at(330), at(330), at(330)];
    // 345 -> 330 over 67 ms is 0.22 m/s: still closing. Two frames at rest: grasped.
    assert_eq!(sequence(FRAME_NS, &frames), [false, false, false, false, false, true, true]);
    // Sliding along the object's sides, 8 px (8 mm at 0.33 m) a frame, then stopping.
    let slide = |k: f32| (hand_at([(0.0, 8.0 * k); 4]), vec![330; 4]);
    let frames = [slide(0.0), slide(1.0), slide(2.0), slide(3.0), slide(3.0), slide(3.0)];
    assert_eq!(sequence(FRAME_NS, &frames), [false, false, false, false, true, true]);
}

#[test]
fn a_tip_still_moving_does_not_count_but_three_still_ones_grasp() {
    // The last finger still closes in depth: the thumb and two fingers hold.
    let frames: Vec<_> = (0..5u16).map(|k| (hand(true, 3, 0.0), vec![330, 330, 330, 375 - 15 * k])).collect();
    assert_eq!(sequence(FRAME_NS, &frames), [false, false, true, true, true]);
    // The thumb still closes: three still fingers are no grasp.
    let frames: Vec<_> = (0..5u16).map(|k| (hand(true, 3, 0.0), vec![375 - 15 * k, 330, 330, 330])).collect();
    assert_eq!(sequence(FRAME_NS, &frames), [false; 5]);
    // Two tips moving: the thumb and one finger are too few.
    let frames: Vec<_> =
        (0..5u16).map(|k| (hand(true, 3, 0.0), vec![330, 330, 375 - 15 * k, 375 - 15 * k])).collect();
    assert_eq!(sequence(FRAME_NS, &frames), [false; 5]);
}

#[test]
fn a_held_hand_that_jitters_by_the_sensor_s_noise_is_still() {
    // A pixel of box jitter and 2-3 mm of depth noise a frame (at 0.33 m
    // a pixel is 1 mm): at most 0.1 m/s over 67 ms, under the 0.15.
    let px = [0.0, 1.0, -1.0, 0.0, 1.0, -1.0, 1.0, 0.0];
    let mm = [330u16, 332, 329, 331, 328, 330, 332, 329];
    let frames: Vec<_> = px.iter().zip(mm).map(|(&dx, mm)| (hand(true, 3, dx), vec![mm; 4])).collect();
    let got = sequence(FRAME_NS, &frames);
    assert_eq!(got, [false, false, true, true, true, true, true, true]);
}

#[test]
fn a_tip_without_depth_earlier_has_no_speed_and_does_not_count() {
    // The thumb has no depth reading in the first two frames: it is first
    // placed in frame 2 and has a speed from frame 4 (67 ms after it) on.
    let frames: Vec<_> =
        (0..5).map(|k| (hand(true, 3, 0.0), vec![if k < 2 { 0 } else { 330 }, 330, 330, 330])).collect();
    assert_eq!(sequence(FRAME_NS, &frames), [false, false, false, false, true]);
}

#[test]
fn a_gap_in_the_frames_or_time_going_back_forgets_the_tips() {
    let still = (hand(true, 3, 0.0), vec![330; 4]);
    let mut s = stage();
    assert_eq!(sequence_from(&mut s, 0, FRAME_NS, &vec![still.clone(); 3]), [false, false, true]);
    // The next frame comes 250 ms later: no frame 50-200 ms before it.
    let after = 2 * FRAME_NS + 250_000_000;
    assert!(after - 2 * FRAME_NS > STILL_BASELINE_MAX_NS);
    assert_eq!(sequence_from(&mut s, after, FRAME_NS, &vec![still.clone(); 3]), [false, false, true]);
    // Time goes back (a replay from the start): everything before is forgotten.
    assert_eq!(sequence_from(&mut s, 0, FRAME_NS, &vec![still.clone(); 3]), [false, false, true]);
    // The same time twice is no later frame either.
    assert_eq!(sequence_from(&mut s, 2 * FRAME_NS, FRAME_NS, &vec![still.clone(); 3]), [false, false, true]);
    // New intrinsics: the positions remembered were made with the old ones.
    s.set_intrinsics(Camera::default_320x180().color);
    assert_eq!(sequence_from(&mut s, 10 * FRAME_NS, FRAME_NS, &vec![still; 3]), [false, false, true]);
}

#[test]
fn tip_motion_is_the_slowest_against_the_frames_50_to_200_ms_back() {
    let mut m = TipMotion::default();
    let ms = |v: u64| Timestamp::from_millis(v);
    let frame = |m: &mut TipMotion, t: Timestamp, tips: &[(FingertipClass, [f64; 3])]| {
        m.begin(t);
        for &(c, p) in tips {
            m.note(c, p);
        }
        m.commit();
    };
    let (thumb, finger) = (FingertipClass::Thumb, FingertipClass::Finger);
    frame(&mut m, ms(0), &[(thumb, [0.0, 0.0, 0.33]), (finger, [0.05, 0.0, 0.33])]);
    frame(&mut m, ms(40), &[(finger, [0.05, 0.0, 0.34]), (finger, [0.08, 0.0, 0.35])]);
    frame(&mut m, ms(80), &[(finger, [0.05, 0.0, 0.35])]);
    m.begin(ms(100));
    // The thumb: only frame 0 shows one: 1 cm in 0.1 s.
    let v = m.speed(thumb, [0.01, 0.0, 0.33]).unwrap();
    assert!((v - 0.1).abs() < 1e-9, "{v}");
    // A finger: frame 80 is 20 ms back, too close; frame 40 (its nearest
    // finger 1 cm away in 60 ms: 0.17 m/s) and frame 0 (2 cm in 100 ms:
    // 0.2 m/s): the slower.
    let v = m.speed(finger, [0.05, 0.0, 0.35]).unwrap();
    assert!((v - 0.01 / 0.06).abs() < 1e-9, "{v}");
    // Back where it was at 0 ms: still against that frame, whatever came between.
    assert!(m.speed(finger, [0.05, 0.0, 0.33]).unwrap() < 1e-9);
    // At 290 ms the newest frame is 210 ms back: beyond the window, no speed.
    m.begin(ms(290));
    assert_eq!(m.speed(finger, [0.05, 0.0, 0.35]), None);
    // The memory holds its last frames, the oldest dropped.
    let mut m = TipMotion::default();
    for k in 0..40u64 {
        frame(&mut m, ms(10 * k), &[(finger, [0.0, 0.0, 0.3 + 0.001 * k as f64])]);
    }
    m.begin(ms(400));
    // Frame 350 ms (50 ms back, z = 0.335) is in the window.
    let v = m.speed(finger, [0.0, 0.0, 0.335]).unwrap();
    assert!(v.abs() < 1e-9, "{v}");
    assert_eq!(m.speed(thumb, [0.0, 0.0, 0.335]), None, "no thumb seen");
}

#[test]
fn intrinsics_follow_the_image_size() {
    // Detections on a 640x360 image with 320x180 intrinsics: rescaled.
    let k = Camera::default_320x180().color;
    let mut s = stage();
    let mm = mm_bytes(&vec![500u16; 160 * 90]);
    let d = [det(DetClass::Finger, 0.9, [300.0, 170.0, 310.0, 180.0])];
    let v = s.verdict(&d, 640, 360, &DepthFrame::mono16_le(160, 90, &mm), Timestamp::ZERO).unwrap();
    let p = v.fingertips().next().unwrap().position_m.unwrap();
    let big: Intrinsics = k.scaled(640, 360);
    let (u, vv) = big.project(&V3::new(p[0], p[1], p[2])).unwrap();
    assert!((u - 304.5).abs() < 1e-9 && (vv - 174.5).abs() < 1e-9);
}

// ---- end to end on rendered frames, boxes from the ground truth ----------

use crate::domain::ActionClass;
use crate::sim::render::scene::{GroundTruth, HandLook, ObjectChoice, ObjectKind, Renderer};
use crate::sim::render::Frame;

fn sim_session() -> crate::sim::session::Session {
    use crate::sim::receiver::{Group, Subject};
    crate::sim::session::Session::new(&Subject::group(Group::Collection)[..2], 1, 0.35, 3).unwrap()
}

/// The renderer of the tests' frames: `kind` in every trial, `hands`' look.
fn sim_renderer(kind: ObjectKind, hands: HandLook) -> Renderer {
    Renderer { hands, ..Renderer::new(Camera::default_320x180(), 11, ObjectChoice::Fixed(kind), 0.35) }
}

/// A rendered mid-action frame of the first trial of `action`.
fn sim_frame(kind: ObjectKind, action: ActionClass) -> (Frame, GroundTruth) {
    let s = sim_session();
    let tr = s.trials.iter().find(|t| t.action == action).unwrap();
    let t = tr.start_s + tr.timeline.action_start_s() + 0.5 * tr.timeline.action_s;
    sim_renderer(kind, HandLook::Capsules).frame(Some(tr), t, (t * 30.0) as u64)
}

/// Frame `index` (at 30 fps) of `trial` and its verdict by `stage`, with
/// the ground truth's boxes as the detections.
fn sim_verdict(
    s: &mut GraspStage,
    r: &Renderer,
    trial: &crate::sim::session::Trial,
    index: u64,
) -> (VisionVerdict, Vec<Detection>, Frame, GroundTruth) {
    let t = index as f64 / 30.0;
    let (frame, gt) = r.frame(Some(trial), t, index);
    let dets = truth_detections(&gt);
    let bytes = frame.depth_le_bytes();
    let (dw, dh) = (frame.camera.depth.width, frame.camera.depth.height);
    let depth = DepthFrame::mono16_le(dw, dh, &bytes);
    let v = s.verdict(&dets, 320, 180, &depth, Timestamp::from_nanos(index * FRAME_NS)).unwrap();
    (v, dets, frame, gt)
}

/// The ground truth's boxes as a perfect detector would give them.
fn truth_detections(gt: &GroundTruth) -> Vec<Detection> {
    let px = |b: &crate::sim::render::scene::LabelRegion| {
        [b.xmin as f32, b.ymin as f32, b.xmax as f32 + 1.0, b.ymax as f32 + 1.0]
    };
    let mut d: Vec<Detection> = gt.object_box.iter().map(|b| det(DetClass::Object, 1.0, px(b))).collect();
    for t in &gt.tips {
        if let Some(b) = &t.bbox {
            let class = if t.digit == 0 { DetClass::Thumb } else { DetClass::Finger };
            d.push(det(class, 1.0, px(b)));
        }
    }
    d
}

#[test]
fn rendered_frames_with_true_boxes_agree_with_the_ground_truth_grasp() {
    let s = sim_session();
    for kind in ObjectKind::ALL {
        let r = sim_renderer(kind, HandLook::Capsules);
        for action in [ActionClass::Hold, ActionClass::Pull, ActionClass::NoAction] {
            let tr = s.trials.iter().find(|t| t.action == action).unwrap();
            // Mid-action, after two frames before it (the tips' motion).
            let mid = tr.start_s + tr.timeline.action_start_s() + 0.5 * tr.timeline.action_s;
            let last = (mid * 30.0) as u64;
            let mut stage = stage();
            for index in last - 2..last {
                sim_verdict(&mut stage, &r, tr, index);
            }
            let (v, _, _, gt) = sim_verdict(&mut stage, &r, tr, last);
            assert!(v.object_seen, "{kind:?} {action}");
            // No-action frames still show the hand, farther away: the test has teeth.
            assert!(v.fingertips().count() >= 1, "{kind:?} {action}");
            assert_eq!(v.grasped, gt.grasped, "{kind:?} {action}: {:?}", v.fingertips().collect::<Vec<_>>());
            assert_eq!(gt.grasped, action != ActionClass::NoAction, "{kind:?} {action}");
        }
    }
}

/// The plane test alone (the rule before the tips' motion counted).
fn plane_test_alone(dets: &[Detection], depth: &DepthFrame) -> bool {
    let p = stage().params();
    let mut est = DepthEstimator::new(160 * 90);
    let Some(o) = dets.iter().find(|d| d.class == DetClass::Object) else { return false };
    let Some(front) = est.box_depth(depth, 320, 180, &o.bbox) else { return false };
    let mut tally = TipTally::default();
    for d in dets.iter().filter(|d| d.class != DetClass::Object) {
        let class = if d.class == DetClass::Thumb { FingertipClass::Thumb } else { FingertipClass::Finger };
        let z = est.tip_depth(depth, 320, 180, &d.bbox);
        tally.add(class, tip_counts(&d.bbox, z, &o.bbox, front, &p));
    }
    tally.grasped()
}

#[test]
fn rendered_hands_are_grasped_only_after_their_fingers_touch() {
    // Every frame at 30 fps from 0.3 s before contact (the hand still
    // open) to 0.2 s after, both looks, every object, two grasps, the
    // truth's boxes as a perfect detector's: never grasped before the
    // fingers touch, grasped within 4 frames after.
    let s = sim_session();
    let mut plane_test_before_contact = 0;
    for hands in [HandLook::Capsules, HandLook::Mesh] {
        for kind in ObjectKind::ALL {
            let r = sim_renderer(kind, hands);
            for action in [ActionClass::Pull, ActionClass::Hold] {
                let tr = s.trials.iter().find(|t| t.action == action).unwrap();
                let contact = tr.start_s + tr.contact_s().unwrap();
                let mut stage = stage();
                let mut first = None;
                for index in ((contact - 0.3) * 30.0).ceil() as u64..=((contact + 0.2) * 30.0) as u64 {
                    let t = index as f64 / 30.0;
                    let (v, dets, frame, _) = sim_verdict(&mut stage, &r, tr, index);
                    let bytes = frame.depth_le_bytes();
                    let (dw, dh) = (frame.camera.depth.width, frame.camera.depth.height);
                    if t < contact {
                        assert!(
                            !v.grasped,
                            "{hands:?} {kind:?} {action}: grasped {:.3} s before contact",
                            contact - t
                        );
                        plane_test_before_contact +=
                            usize::from(plane_test_alone(&dets, &DepthFrame::mono16_le(dw, dh, &bytes)));
                    } else if v.grasped && first.is_none() {
                        first = Some(t - contact);
                    }
                }
                let first = first.unwrap_or(f64::INFINITY);
                assert!(
                    first <= 4.0 / 30.0,
                    "{hands:?} {kind:?} {action}: first grasped {first:.3} s after contact"
                );
            }
        }
    }
    // The rule before: three tips between the planes while still closing.
    assert!(plane_test_before_contact >= 6, "{plane_test_before_contact}");
}
