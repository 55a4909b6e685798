use super::*;
use crate::config::{parse, DEFAULT_CONFIG_TOML};
use crate::sim::receiver::{Group, Subject};
use crate::sim::session::Session;

fn result(released: bool, action: ActionClass, latency_ms: Option<f64>) -> TrialResult {
    TrialResult {
        released,
        success: released == action.is_receiving(),
        unsafe_release: released && !action.is_receiving(),
        latency_ms,
        faults: 0,
    }
}

fn trial(index: u32, action: ActionClass, fusion: TrialResult) -> Trial {
    Trial {
        index,
        subject: format!("s{index}"),
        action,
        results: vec![(FusionMode::Fusion, fusion)],
        torque_class: Some(action),
        trace: TrialTrace::default(),
    }
}

#[test]
fn tables_count_unsafe_missed_and_late_releases() {
    use ActionClass::*;
    let trials = vec![
        trial(0, Pull, result(true, Pull, Some(300.0))),
        trial(1, Hold, result(true, Hold, Some(1500.0))), // late, still a success
        trial(2, PullUp, result(false, PullUp, None)),    // missed
        trial(3, Push, result(true, Push, Some(200.0))),  // unsafe
        trial(4, Bump, result(false, Bump, None)),
        trial(5, NoAction, result(false, NoAction, None)),
    ];
    let eval = Evaluation {
        dump_name: "x.mcap".into(),
        modes: vec![FusionMode::Fusion],
        trials,
        faults: vec![(FusionMode::Fusion, 2)],
    };
    let s = eval.summary();
    let f = &s.table_iii["fusion"];
    assert_eq!((f.trials, f.successes), (6, 4));
    assert!((f.rate - 4.0 / 6.0).abs() < 1e-12);
    assert_eq!((f.unsafe_releases, f.missed_releases, f.late_releases, f.faults), (1, 1, 1, 2));
    // Latency over receiving actions only: 300 and 1500 ms.
    assert_eq!(f.latency_ms.releases, 2);
    assert_eq!(f.latency_ms.max, Some(1500.0));
    assert_eq!(f.paper_rate, Some(0.98));
    let push = s.table_ii.iter().find(|r| r.action == "push").unwrap();
    assert_eq!(push.modes["fusion"], (0, 1));
    assert_eq!(s.torque_confusion.counts[Pull.index()][Pull.index()], 1);
    let text = s.tables();
    assert!(text.contains("Table II") && text.contains("Table III") && text.contains("98%"), "{text}");
}

#[test]
fn evaluating_a_sim_session_is_deterministic_and_scores_every_trial() {
    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let session = Session::new(&Subject::group(Group::Evaluation)[..1], 1, 0.35, 3).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("eval.mcap");
    crate::sim::write_session_dump(&config, &session, &dump, 1_000_000_000).unwrap();
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(&config.torque.model);
    let parts = || {
        let c = TorqueClassifier::load(&model, 40, 40.0).unwrap();
        let mut hand = crate::hand::LogHand::new(crate::app::hand_options(&config.hand)).unwrap();
        crate::hand::Hand::connect(&mut hand).unwrap();
        Ok::<_, EvalError>((c, None, Box::new(hand) as Box<dyn Hand>))
    };
    let modes = [FusionMode::Fusion, FusionMode::TorqueOnly, FusionMode::VisionOnly];
    let mut seen = Vec::new();
    let a = evaluate(&config, &dump, &modes, parts, |n| seen.push(n)).unwrap();
    assert_eq!(seen, [1, 2, 3], "progress per mode");
    let b = evaluate(&config, &dump, &modes, parts, |_| {}).unwrap();
    let (ja, jb) =
        (serde_json::to_string(&a.summary()).unwrap(), serde_json::to_string(&b.summary()).unwrap());
    assert_eq!(ja, jb);
    let s = a.summary();
    assert_eq!(s.trials, 6);
    for m in ["fusion", "torque-only", "vision-only"] {
        assert_eq!(s.table_iii[m].trials, 6, "{m}");
    }
    // Vision alone cannot tell a push from a pull: the push is released.
    let push = s.table_ii.iter().find(|r| r.action == "push").unwrap();
    assert_eq!(push.modes["vision-only"], (0, 1), "{}", s.tables());
    assert_eq!(s.table_iii["fusion"].unsafe_releases, 0, "{}", s.tables());
    let traced = a.trials.iter().filter(|t| !t.trace.probabilities.is_empty() && !t.trace.torques.is_empty());
    assert_eq!(traced.count(), 6);
    let html = report::html(&a, &s);
    assert!(html.contains("<svg") && html.contains("Table III"), "plots and tables");
    assert!(!html.contains("<script") && !html.contains("src=\"http"), "self-contained");
}

/// The whole vision branch on rendered frames: the SSD, depth and the grasp
/// test give the verdicts; fusion stays safe and vision alone still cannot
/// tell a push from a pull.
#[test]
fn the_detector_on_rendered_frames_drives_the_evaluation() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = DEFAULT_CONFIG_TOML
        .replace("\nverdicts = \"ground-truth\"\n", "\nverdicts = \"detector\"\n")
        .replace("\nrate_hz = 30.0\n", "\nrate_hz = 10.0\n");
    let config = parse(&text, "detector").unwrap();
    if !root.join(&config.vision.detector_model).is_file() {
        println!("skipped: {} not trained yet", config.vision.detector_model.display());
        return;
    }
    let session = Session::new(&Subject::group(Group::Evaluation)[..1], 1, 0.35, 3).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("frames.mcap");
    let camera = crate::sim::render::Camera::from_config(&config.camera);
    let renderer = crate::sim::render::scene::Renderer::new(
        camera,
        3,
        crate::sim::render::scene::ObjectChoice::PerTrial,
        0.35,
    );
    let frames = crate::sim::DumpFrames { renderer: &renderer, threads: 2 };
    crate::sim::write_session_dump_with(&config, &session, &dump, 1_000_000_000, Some(frames), |_| {})
        .unwrap();
    let parts = || {
        let c = TorqueClassifier::load(&root.join(&config.torque.model), 40, 40.0).unwrap();
        let v = VisionPipeline::load(&config, root).unwrap();
        let mut hand = crate::hand::LogHand::new(crate::app::hand_options(&config.hand)).unwrap();
        crate::hand::Hand::connect(&mut hand).unwrap();
        Ok::<_, EvalError>((c, Some(v), Box::new(hand) as Box<dyn Hand>))
    };
    let e = evaluate(&config, &dump, &[FusionMode::Fusion, FusionMode::VisionOnly], parts, |_| {}).unwrap();
    let s = e.summary();
    assert_eq!(s.table_iii["fusion"].unsafe_releases, 0, "{}", s.tables());
    assert!(s.table_iii["fusion"].successes >= 5, "{}", s.tables());
    let push = s.table_ii.iter().find(|r| r.action == "push").unwrap();
    assert_eq!(push.modes["vision-only"], (0, 1), "the detector sees the push grasp: {}", s.tables());
}
