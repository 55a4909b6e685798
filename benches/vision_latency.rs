//! Latency of the whole per-frame vision path (pre-processing + SSD
//! inference + decoding + depth and grasp test), single-threaded, over
//! rendered frames of every action: p50, p99, max and frames per second.
//! Run: `cargo bench --bench vision_latency` (needs models/fingertip_ssd.onnx);
//! each stage's p50/p99 are printed too.
//! `VISION_LATENCY_FRAMES` sets the count (default 2000), and
//! `VISION_LATENCY_LANDMARK_FRAMES` the landmarks backend's (default the
//! same; CI's short mode times it on fewer: it is printed, not budgeted,
//! and takes five times the SSD's time a frame).

use std::path::Path;
use std::time::Instant;

use handover::config::{parse, DEFAULT_CONFIG_TOML};
use handover::sim::receiver::{Group, Subject};
use handover::sim::render::scene::{ObjectChoice, Renderer};
use handover::sim::render::Camera;
use handover::sim::session::Session;
use handover::time::Timestamp;
use handover::vision::{ColorFrame, DepthFrame, VisionPipeline};

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = parse(DEFAULT_CONFIG_TOML, "default").expect("default config");
    if !root.join(&config.vision.detector_model).is_file() {
        println!("skipped: {} not trained yet", config.vision.detector_model.display());
        return;
    }
    let frames =
        |var: &str, default: usize| std::env::var(var).ok().and_then(|v| v.parse().ok()).unwrap_or(default);
    let n = frames("VISION_LATENCY_FRAMES", 2000);
    measure(&config, root, "SSD", n);
    // The landmarks backend on the same frames (its weights come from a setup script).
    let mut lm = config.clone();
    lm.vision.detector = handover::config::FingertipBackend::Landmarks;
    if root.join(&lm.vision.landmarks.model).is_file() {
        measure(&lm, root, "hand landmarks", frames("VISION_LATENCY_LANDMARK_FRAMES", n));
    } else {
        println!("skipped: {} absent (training/landmarks/setup.sh)", lm.vision.landmarks.model.display());
    }
}

fn measure(config: &handover::config::Config, root: &Path, backend: &str, n: usize) {
    let mut pipeline = VisionPipeline::load(config, root).expect("pipeline loads");
    // 24 frames spread over one subject's six trials: approach, grasp, action.
    let session = Session::new(&Subject::group(Group::Evaluation)[..1], 1, 0.35, 5).expect("session");
    let renderer = Renderer::new(Camera::from_config(&config.camera), 5, ObjectChoice::PerTrial, 0.35);
    let frames: Vec<_> = (0..24)
        .map(|i| {
            let t = session.duration_s() * (i as f64 + 0.5) / 24.0;
            let (f, _) = renderer.frame(session.trial_at(t), t, i);
            let depth = f.depth_le_bytes();
            (f, depth)
        })
        .collect();
    let mut times = Vec::with_capacity(n);
    let clock = handover::time::SystemClock::new();
    let mut stage: [Vec<f64>; 4] = Default::default();
    let mut grasped = 0;
    for i in 0..n + 50 {
        let (f, depth) = &frames[i % frames.len()];
        let color = ColorFrame::rgb8(f.camera.color.width, f.camera.color.height, &f.rgb);
        let depth = DepthFrame::mono16_le(f.camera.depth.width, f.camera.depth.height, depth);
        let t0 = Instant::now();
        let (v, st) =
            pipeline.process_timed(&color, &depth, Timestamp::from_nanos(i as u64), &clock).expect("frame");
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        if i >= 50 {
            for (k, d) in [st.preprocess, st.inference, st.decode, st.depth_grasp].iter().enumerate() {
                stage[k].push(d.as_secs_f64() * 1e3);
            }
            // The first 50 warm caches and tract's buffers.
            times.push(dt);
            grasped += v.grasped as usize;
        }
    }
    let times = handover::stats::sorted(times);
    let mut stage_json = Vec::new();
    for (k, name) in ["preprocess", "inference", "decode", "depth_grasp"].iter().enumerate() {
        let s = &mut stage[k];
        s.sort_by(f64::total_cmp);
        let q = |p: f64| handover::stats::percentile(s, p).unwrap_or(f64::NAN);
        let (p50, p99) = (q(0.5), q(0.99));
        println!("  {name:<12} p50 {p50:7.3} ms  p99 {p99:7.3} ms");
        stage_json.push(format!("\"{name}_p50_ms\":{p50:.3}"));
    }
    let q = |p: f64| handover::stats::percentile(&times, p).unwrap_or(f64::NAN);
    let (p50, p99, max) = (q(0.5), q(0.99), q(1.0));
    println!(
        "vision path ({backend}: preprocess + inference + decode + depth/grasp), {}x{}, {n} frames, one thread: \
         p50 {p50:.2} ms, p99 {p99:.2} ms, max {max:.2} ms, {:.0} frames/s at p50 ({grasped} grasped)",
        config.camera.width,
        config.camera.height,
        1e3 / p50
    );
    println!(
        "{{\"backend\":\"{}\",\"frames\":{n},\"p50_ms\":{p50:.3},\"p99_ms\":{p99:.3},\"max_ms\":{max:.3},\"fps_at_p50\":{:.1},{}}}",
        if backend == "SSD" { "ssd" } else { "landmarks" },
        1e3 / p50,
        stage_json.join(",")
    );
}
