//! Criterion benchmarks of the vision path's stages on a rendered 320x180
//! frame (depth at 160x90). Run: `cargo bench --bench vision`. The stages
//! that need no model always run; inference and the whole path only when
//! `models/fingertip_ssd.onnx` has been trained.

use std::path::Path;

use criterion::{black_box, criterion_group, criterion_main, Criterion};

use handover::config::{parse, DEFAULT_CONFIG_TOML};
use handover::domain::ActionClass;
use handover::rng::SplitMix64;
use handover::sim::receiver::{Group, Subject};
use handover::sim::render::scene::{
    GroundTruth, LabelRegion as TruthBox, ObjectChoice, ObjectKind, Renderer,
};
use handover::sim::render::{Camera, Frame};
use handover::sim::session::Session;
use handover::time::Timestamp;
use handover::vision::{
    ColorFrame, DecodeParams, Decoder, DepthFrame, DetClass, Detection, GraspParams, GraspStage,
    Preprocessor, VisionPipeline,
};

/// A mid-action hold frame and its ground truth.
fn frame() -> (Frame, GroundTruth) {
    let s = Session::new(&Subject::group(Group::Collection)[..1], 1, 0.35, 3).expect("session");
    let r = Renderer::new(Camera::default_320x180(), 11, ObjectChoice::Fixed(ObjectKind::Bottle), 0.35);
    let tr = s.trials.iter().find(|t| t.action == ActionClass::Hold).expect("a hold trial");
    let t = tr.start_s + tr.timeline.action_start_s() + 0.5 * tr.timeline.action_s;
    r.frame(Some(tr), t, (t * 30.0) as u64)
}

fn truth_detections(gt: &GroundTruth) -> Vec<Detection> {
    let b = |b: &TruthBox| handover::domain::PixelBox {
        x_min: b.xmin as f32,
        y_min: b.ymin as f32,
        x_max: b.xmax as f32 + 1.0,
        y_max: b.ymax as f32 + 1.0,
    };
    let mut d: Vec<Detection> = gt
        .object_box
        .iter()
        .map(|o| Detection { class: DetClass::Object, score: 1.0, bbox: b(o), anchor: 0 })
        .collect();
    for t in &gt.tips {
        if let Some(tb) = &t.bbox {
            let class = if t.digit == 0 { DetClass::Thumb } else { DetClass::Finger };
            d.push(Detection { class, score: 1.0, bbox: b(tb), anchor: 0 });
        }
    }
    d
}

/// SSD-like anchors: 4 shapes on 40x23, 20x12 and 10x6 grids (4880).
fn anchors() -> Vec<[f32; 4]> {
    let mut a = Vec::new();
    for (gw, gh, s) in [(40, 23, 0.06f32), (20, 12, 0.15), (10, 6, 0.35)] {
        for j in 0..gh {
            for i in 0..gw {
                for (w, h) in [(s, s), (s * 1.4, s / 1.4), (s / 1.4, s * 1.4), (s * 1.6, s * 1.6)] {
                    a.push([(i as f32 + 0.5) / gw as f32, (j as f32 + 0.5) / gh as f32, w, h]);
                }
            }
        }
    }
    a
}

fn stages(c: &mut Criterion) {
    let (f, gt) = frame();
    let rgb = ColorFrame::rgb8(320, 180, &f.rgb);
    let depth_bytes = f.depth_le_bytes();
    let depth = DepthFrame::mono16_le(f.camera.depth.width, f.camera.depth.height, &depth_bytes);
    let (mean, std) = ([0.485, 0.456, 0.406], [0.229, 0.224, 0.225]);

    let mut same = Preprocessor::with_size(320, 180, mean, std, false);
    c.bench_function("vision_preprocess_320x180_copy", |b| {
        b.iter(|| same.run(black_box(&rgb)).map(|v| v[0]))
    });
    let mut resize = Preprocessor::with_size(300, 300, mean, std, false);
    c.bench_function("vision_preprocess_320x180_to_300x300", |b| {
        b.iter(|| resize.run(black_box(&rgb)).map(|v| v[0]))
    });

    // Background-heavy logits with a few confident anchors, as a trained
    // model gives them.
    let a = anchors();
    let mut r = SplitMix64::new(7);
    let boxes: Vec<f32> = (0..a.len() * 4).map(|_| r.range(-1.0, 1.0) as f32).collect();
    let scores: Vec<f32> = (0..a.len())
        .flat_map(|k| {
            let hot = k % 97 == 0;
            let fg = (1 + k % 3, if hot { 6.0 } else { -2.0 });
            (0..4).map(move |c| {
                if c == 0 {
                    3.0
                } else if c == fg.0 {
                    fg.1
                } else {
                    -1.0
                }
            })
        })
        .collect();
    let params = DecodeParams { score_threshold: 0.5, nms_iou: 0.45, max_detections: 12 };
    let mut dec = Decoder::new(a.clone(), [0.1, 0.1, 0.2, 0.2], params);
    c.bench_function(&format!("vision_decode_nms_{}_anchors", a.len()), |b| {
        b.iter(|| dec.decode(black_box(&boxes), black_box(&scores), 320, 180).map(|d| d.len()))
    });

    let mut config = parse(DEFAULT_CONFIG_TOML, "config.toml").expect("default config");
    // One frame over and over is a frozen camera: the whole-path benches
    // would time the fault verdict, not the detector.
    config.vision.frozen_frames = 0;
    let mut grasp =
        GraspStage::new(GraspParams::from_config(&config.object), Camera::default_320x180().color, 320 * 180);
    let dets = truth_detections(&gt);
    c.bench_function("vision_depth_grasp_truth_boxes", |b| {
        b.iter(|| {
            grasp.verdict(black_box(&dets), 320, 180, black_box(&depth), Timestamp::ZERO).map(|v| v.grasped)
        })
    });

    // The frozen-camera and dead-depth checks every frame passes first.
    // (0: the freeze verdict never cuts the depth count short here.)
    let mut health = handover::vision::health::CameraHealth::new(0);
    c.bench_function("vision_camera_health_320x180", |b| {
        b.iter(|| health.check(black_box(&rgb), black_box(&depth)))
    });

    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if !root.join(&config.vision.detector_model).is_file() {
        println!(
            "skipped: {} not trained yet (inference, whole path)",
            config.vision.detector_model.display()
        );
        return;
    }
    let mut p = VisionPipeline::load(&config, root).expect("trained detector loads");
    let input = {
        let (pre, ..) = p.stages().expect("the SSD backend");
        pre.run(&rgb).expect("preprocess").to_vec()
    };
    c.bench_function("vision_inference", |b| {
        b.iter(|| {
            let (_, det, ..) = p.stages().expect("the SSD backend");
            det.run(black_box(&input)).map(|(bx, _)| bx[0])
        })
    });
    // Decoding the trained model's own outputs on this frame.
    let (boxes, scores) = {
        let (_, det, ..) = p.stages().expect("the SSD backend");
        let (b, s) = det.run(&input).expect("inference");
        (b.to_vec(), s.to_vec())
    };
    c.bench_function("vision_decode_nms_model", |b| {
        b.iter(|| {
            let (_, _, dec, _) = p.stages().expect("the SSD backend");
            dec.decode(black_box(&boxes), black_box(&scores), 320, 180).map(|d| d.len())
        })
    });
    c.bench_function("vision_whole_path_320x180", |b| {
        b.iter(|| p.process(black_box(&rgb), black_box(&depth), Timestamp::ZERO).map(|v| v.grasped))
    });

    // The landmarks backend on the same frame: crop + hand-landmark model
    // + the same grasp test. Its weights are made by a setup script.
    let mut lm_config = config.clone();
    lm_config.vision.detector = handover::config::FingertipBackend::Landmarks;
    if !root.join(&lm_config.vision.landmarks.model).is_file() {
        println!(
            "skipped: {} absent (training/landmarks/setup.sh makes it)",
            lm_config.vision.landmarks.model.display()
        );
        return;
    }
    let mut lm = VisionPipeline::load(&lm_config, root).expect("hand-landmark model loads");
    c.bench_function("vision_landmarks_whole_path_320x180", |b| {
        b.iter(|| lm.process(black_box(&rgb), black_box(&depth), Timestamp::ZERO).map(|v| v.grasped))
    });
}

criterion_group!(benches, stages);
criterion_main!(benches);
