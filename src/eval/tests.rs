use super::*;
use crate::config::{parse, DEFAULT_CONFIG_TOML};
use crate::msgs::ros2::StringMsg;
use crate::sim::receiver::{Group, Subject};
use crate::sim::session::Session;

fn result(released: bool, action: ActionClass, latency_ms: Option<f64>) -> TrialResult {
    TrialResult {
        released,
        success: released == action.is_receiving(),
        unsafe_release: released && !action.is_receiving(),
        early_release: false,
        before_action: false,
        latency_ms,
        after_force_onset_ms: None,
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
        peak_force_n: None,
        object_mass_kg: None,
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
fn early_releases_are_unsafe_failures_and_latency_keeps_its_sign() {
    use ActionClass::*;
    let early = TrialResult {
        success: false,
        unsafe_release: true,
        early_release: true,
        ..result(true, Pull, Some(-400.0))
    };
    let before = TrialResult { before_action: true, ..result(true, Hold, Some(-50.0)) };
    let eval = Evaluation {
        dump_name: "x.mcap".into(),
        modes: vec![FusionMode::Fusion],
        trials: vec![
            trial(0, Pull, early),
            trial(1, Hold, before),
            trial(2, PullUp, result(true, PullUp, Some(250.0))),
        ],
        faults: vec![(FusionMode::Fusion, 0)],
    };
    let s = eval.summary();
    let f = &s.table_iii["fusion"];
    assert_eq!((f.successes, f.unsafe_releases, f.early_releases, f.before_action), (2, 1, 1, 1));
    assert_eq!((f.latency_ms.min, f.latency_ms.max), (Some(-400.0), Some(250.0)), "signed, not clamped");
    assert_eq!(s.table_ii.iter().find(|r| r.action == "pull").unwrap().modes["fusion"], (0, 1));
    let text = s.tables();
    assert!(text.contains("early") && text.contains("before"), "{text}");
    let json = serde_json::to_string(&s).unwrap();
    assert!(json.contains(r#""early_release":true"#) && json.contains(r#""latency_ms":-400.0"#), "{json}");
    let html = report::html(&eval, &s);
    assert!(
        html.contains("EARLY RELEASE (-400 ms)") && html.contains("<th>early</th>"),
        "trace titles and Table III"
    );
}

/// The sim's evaluation subject with its pull trial's contact moved to late
/// in the action: the receiver is slow to reach the object, and any release
/// the controller gives before that touch drops the object.
#[test]
fn a_release_before_contact_is_scored_early_and_unsafe_in_every_mode() {
    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut pull_trial = None;
    let (sim, late) = sim_dump_and_edited(&config, dir.path(), |a| {
        if matches!(a.action, ActionClass::Pull | ActionClass::PullUp | ActionClass::Push | ActionClass::Hold)
        {
            assert!(
                a.contact_ns.is_some_and(|c| c < a.action_start_ns),
                "the sim annotates its grasps' contact"
            );
        }
        if a.action == ActionClass::Pull {
            a.contact_ns = Some(a.action_start_ns + 1_500_000_000);
            pull_trial = Some(a.trial);
        }
    });
    let pull_trial = pull_trial.expect("the session has a pull trial");
    let parts = || dry_run_parts(&config, false);
    let modes = [FusionMode::Fusion, FusionMode::TorqueOnly, FusionMode::VisionOnly];
    let e = evaluate(&config, &late, &modes, parts, |_| {}).unwrap();
    let s = e.summary();
    let pull = e.trials.iter().find(|t| t.index == pull_trial).unwrap();
    for (mode, r) in &pull.results {
        let mode = mode_name(*mode);
        assert!(r.released && r.early_release && r.unsafe_release && !r.success, "{mode}: {r:?}");
        assert!(r.latency_ms.is_some_and(|l| l < 1500.0), "{mode}: released before the late touch");
        assert!(s.table_iii[mode].early_releases >= 1, "{mode}: {}", s.tables());
        assert!(s.table_iii[mode].unsafe_releases >= 1, "{mode}: early counts as unsafe");
    }
    assert_eq!(pull.results.len(), 3);
    // The same session as simulated: its contact comes before every release.
    let e = evaluate(&config, &sim, &[FusionMode::Fusion], parts, |_| {}).unwrap();
    assert_eq!(e.summary().table_iii["fusion"].early_releases, 0, "{}", e.summary().tables());
}

/// The simulator annotates the receiver's force onset (the action's start:
/// its forces ramp up from there); eval times each release from it too,
/// and from whatever onset a dump says.
#[test]
fn releases_are_timed_from_the_annotated_force_onset() {
    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (sim, later) = sim_dump_and_edited(&config, dir.path(), |a| {
        let want = (a.action != ActionClass::NoAction).then_some(a.action_start_ns);
        assert_eq!(a.force_onset_ns, want, "{}: the sim's onset is the action's start", a.action);
        // The receiver's force 120 ms into the action.
        a.force_onset_ns = a.force_onset_ns.map(|f| f + 120_000_000);
    });
    let parts = || dry_run_parts(&config, false);
    let (a, b) = (
        evaluate(&config, &sim, &[FusionMode::Fusion], parts, |_| {}).unwrap(),
        evaluate(&config, &later, &[FusionMode::Fusion], parts, |_| {}).unwrap(),
    );
    let mut released = 0;
    for (ta, tb) in a.trials.iter().zip(&b.trials) {
        let ((_, ra), (_, rb)) = (&ta.results[0], &tb.results[0]);
        assert_eq!(ra.latency_ms, rb.latency_ms, "the same decisions");
        assert_eq!(ra.after_force_onset_ms, ra.latency_ms, "{}", ta.action);
        if let Some(l) = rb.latency_ms {
            released += 1;
            assert!((rb.after_force_onset_ms.unwrap() - (l - 120.0)).abs() < 0.05, "{}: {rb:?}", tb.action);
        }
    }
    assert!(released >= 3, "the receiving trials released");
    let (sa, sb) = (a.summary(), b.summary());
    let (fa, fb) = (&sa.table_iii["fusion"], &sb.table_iii["fusion"]);
    assert_eq!(fa.after_force_onset_ms, fa.latency_ms);
    assert_eq!(fb.after_force_onset_ms.releases, fb.latency_ms.releases);
    assert!((fb.after_force_onset_ms.median.unwrap() - (fb.latency_ms.median.unwrap() - 120.0)).abs() < 0.05);
    assert!(sb.tables().contains("onset p50/p90 ms"), "{}", sb.tables());
}

/// The simulator annotates each trial's peak receiver force and the
/// object's mass; Table IV bins the successes by them, and a dump without
/// them (older, or recorded) has no Table IV.
#[test]
fn successes_are_binned_by_the_annotated_peak_force_and_mass() {
    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let weight_n = 0.35 * crate::arm::GRAVITY_MPS2;
    let (sim, bare) = sim_dump_and_edited(&config, dir.path(), |a| {
        assert_eq!(a.object_mass_kg, Some(0.35), "trial {}", a.trial);
        match a.action {
            ActionClass::NoAction => assert_eq!(a.peak_force_n, None),
            ActionClass::Hold => {
                let p = a.peak_force_n.unwrap();
                assert!(p > 0.1 && p < 1.2 * weight_n, "a hold carries at most the weight: {p} N");
            }
            _ => assert!(a.peak_force_n.unwrap() > 0.3, "{}: {:?}", a.action, a.peak_force_n),
        }
        (a.peak_force_n, a.object_mass_kg) = (None, None);
    });
    let parts = || dry_run_parts(&config, false);
    let modes = [FusionMode::Fusion, FusionMode::TorqueOnly];
    let e = evaluate(&config, &sim, &modes, parts, |_| {}).unwrap();
    let s = e.summary();
    let rows = |group: &str| s.table_iv.iter().filter(|r| r.group == group).collect::<Vec<_>>();
    let total = |group: &str| rows(group).iter().map(|r| r.trials).sum::<usize>();
    assert_eq!(total("receiving, peak force"), 3, "pull, pull-up, hold: {}", s.tables());
    assert_eq!(total("holds, peak force"), 1);
    assert_eq!(total("bumps, peak force"), 1);
    let mass = rows("receiving, object mass");
    assert_eq!((mass.len(), mass[0].bin.as_str(), mass[0].trials), (1, "0-0.4 kg", 3));
    let bumps = rows("bumps, object mass");
    assert_eq!((bumps.len(), bumps[0].bin.as_str(), bumps[0].trials), (1, "0-0.4 kg", 1));
    for m in modes {
        let ok = e
            .trials
            .iter()
            .filter(|t| t.action.is_receiving())
            .filter(|t| t.results.iter().any(|(mm, r)| *mm == m && r.success))
            .count();
        assert_eq!(mass[0].successes[mode_name(m)], ok, "{}", s.tables());
        let by_force: usize = rows("receiving, peak force").iter().map(|r| r.successes[mode_name(m)]).sum();
        assert_eq!(by_force, ok);
    }
    assert!(s.tables().contains("Table IV") && s.tables().contains("holds, peak force"), "{}", s.tables());
    let e = evaluate(&config, &bare, &[FusionMode::Fusion], parts, |_| {}).unwrap();
    assert!(e.summary().table_iv.is_empty() && !e.summary().tables().contains("Table IV"));
}

#[test]
fn evaluating_a_sim_session_is_deterministic_and_scores_every_trial() {
    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let session = Session::new(&Subject::group(Group::Evaluation)[..1], 1, 0.35, 3).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("eval.mcap");
    crate::dump::session::write_session_dump(&config, &session, &dump, 1_000_000_000).unwrap();
    let parts = || dry_run_parts(&config, false);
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
    let frames = crate::dump::session::DumpFrames::rendered(&renderer, 2);
    crate::dump::session::write_session_dump_with(
        &config,
        &session,
        &dump,
        1_000_000_000,
        Some(frames),
        |_| {},
    )
    .unwrap();
    let parts = || dry_run_parts(&config, true);
    let e = evaluate(&config, &dump, &[FusionMode::Fusion, FusionMode::VisionOnly], parts, |_| {}).unwrap();
    let s = e.summary();
    assert_eq!(s.table_iii["fusion"].unsafe_releases, 0, "{}", s.tables());
    assert!(s.table_iii["fusion"].successes >= 5, "{}", s.tables());
    let push = s.table_ii.iter().find(|r| r.action == "push").unwrap();
    assert_eq!(push.modes["vision-only"], (0, 1), "the detector sees the push grasp: {}", s.tables());
}

/// The ground-truth grasp verdicts' configuration (the issue's measure: the
/// torque branch alone decides whether a grasped push is released).
fn ground_truth_config(sign: i32) -> crate::config::Config {
    let text = DEFAULT_CONFIG_TOML
        .replace("\nverdicts = \"detector\"\n", "\nverdicts = \"ground-truth\"\n")
        .replace("\nsign = -1\n", &format!("\nsign = {sign}\n"));
    parse(&text, "ground-truth").unwrap()
}

fn evaluate_world(
    config: &crate::config::Config,
    session: &Session,
    edit: impl Fn(&mut JointState),
) -> Evaluation {
    use crate::msgs::ros2::JointState;
    let dir = tempfile::tempdir().unwrap();
    let (sim, edited) = (dir.path().join("sim.mcap"), dir.path().join("edited.mcap"));
    crate::dump::session::write_session_dump(config, session, &sim, 1_000_000_000).unwrap();
    rewrite_dump(&sim, &edited, |topic, data| {
        if topic != config.topics.joint_states {
            return data.to_vec();
        }
        let mut js = JointState::decode(data).unwrap();
        edit(&mut js);
        js.encode().unwrap()
    });
    let parts = || dry_run_parts(config, false);
    evaluate(config, &edited, &[FusionMode::Fusion, FusionMode::TorqueOnly], parts, |_| {}).unwrap()
}

/// Poses and objects the torque model never trained on (the shifted world:
/// further out, to the side, pointing down, 1.5-1.9 kg objects further from
/// the flange, a noisier sensor): fusion releases nothing in a no-action,
/// bump or push trial.
#[test]
fn at_an_untrained_pose_and_mass_nothing_is_released_that_must_be_held() {
    let config = ground_truth_config(-1);
    let session =
        Session::in_world(&Subject::group(Group::Evaluation)[..6], 1, crate::sim::world::World::Shifted, 5)
            .unwrap();
    for s in &session.setups {
        assert!(s.object.mass_kg >= 1.5, "heavier than any trained object: {:?}", s.object);
    }
    let e = evaluate_world(&config, &session, |_| {});
    let s = e.summary();
    for t in &e.trials {
        let (_, r) = t.results.iter().find(|(m, _)| *m == FusionMode::Fusion).unwrap();
        if !t.action.is_receiving() {
            assert!(!r.released, "trial {} {}: released: {}", t.index, t.action, s.tables());
        }
    }
    assert_eq!(s.table_iii["fusion"].unsafe_releases, 0, "{}", s.tables());
    assert!(s.table_iii["fusion"].successes >= 33, "it still releases to receivers: {}", s.tables());
}

/// A driver that reports the other torque sign: the still arm's fit says
/// so, every trial faults (torque-calibration, once per trial) and nothing
/// is released in any mode.
#[test]
fn a_reversed_torque_sign_is_a_calibration_fault_in_every_trial_and_releases_nothing() {
    let config = ground_truth_config(-1);
    let session =
        Session::in_world(&Subject::group(Group::Evaluation)[..4], 1, crate::sim::world::World::Shifted, 5)
            .unwrap();
    let e = evaluate_world(&config, &session, |js| js.effort.iter_mut().for_each(|v| *v = -*v));
    let s = e.summary();
    for t in &e.trials {
        for (mode, r) in &t.results {
            assert!(!r.released, "{}: trial {} {} released", mode_name(*mode), t.index, t.action);
            // The calibration fault, once per trial (not at 40 Hz); a bump
            // past the sensor's range may add a torque-invalid fault.
            assert!(
                (1..=3).contains(&r.faults),
                "{}: trial {}: {} faults",
                mode_name(*mode),
                t.index,
                r.faults
            );
        }
    }
    assert_eq!(s.table_iii["torque-only"].unsafe_releases, 0);
}

/// The classifier, vision pipeline and hand one evaluation replay needs.
type EvalParts = (TorqueClassifier, Option<VisionPipeline>, Box<dyn Hand>);

/// What an evaluation runs on in these tests: the configured torque model,
/// the SSD pipeline with `vision` (else ground-truth verdicts), the dry-run hand.
fn dry_run_parts(config: &crate::config::Config, vision: bool) -> Result<EvalParts, EvalError> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let classifier = TorqueClassifier::load(&root.join(&config.torque.model), 40, 40.0).unwrap();
    let pipeline = vision.then(|| VisionPipeline::load(config, root).unwrap());
    let mut hand = crate::hand::DryRunHand::new(crate::hand::HandOptions::from_config(&config.hand)).unwrap();
    crate::hand::Hand::connect(&mut hand).unwrap();
    Ok((classifier, pipeline, Box::new(hand)))
}

/// Copies the dump `from` to `to`, every message's bytes through `edit(topic, bytes)`.
/// The simulator's session of one evaluation subject (6 trials) as
/// `dir/sim.mcap`, and a copy, `dir/edited.mcap`, with each trial
/// annotation passed through `edit`.
fn sim_dump_and_edited(
    config: &crate::config::Config,
    dir: &std::path::Path,
    mut edit: impl FnMut(&mut TrialAnnotation),
) -> (std::path::PathBuf, std::path::PathBuf) {
    let session = Session::new(&Subject::group(Group::Evaluation)[..1], 1, 0.35, 3).unwrap();
    let (sim, edited) = (dir.join("sim.mcap"), dir.join("edited.mcap"));
    crate::dump::session::write_session_dump(config, &session, &sim, 1_000_000_000).unwrap();
    rewrite_dump(&sim, &edited, |topic, data| {
        if topic != config.topics.trial {
            return data.to_vec();
        }
        let s: StringMsg = RosMessage::decode(data).unwrap();
        let mut a: TrialAnnotation = serde_json::from_str(&s.data).unwrap();
        edit(&mut a);
        StringMsg { data: serde_json::to_string(&a).unwrap() }.encode().unwrap()
    });
    (sim, edited)
}

fn rewrite_dump(from: &std::path::Path, to: &std::path::Path, mut edit: impl FnMut(&str, &[u8]) -> Vec<u8>) {
    use crate::dump::file::{DumpReader, DumpWriter, Encoding};
    let mut w = DumpWriter::create(to, std::time::Duration::from_secs(1)).unwrap();
    for m in DumpReader::open(from).unwrap().messages().unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        let text = std::str::from_utf8(&schema.data).unwrap();
        let ch = w.channel(m.topic(), &schema.name, text, Encoding::Ros2).unwrap();
        w.write(ch, m.log_time_ns, &edit(m.topic(), &m.data)).unwrap();
    }
    w.finish().unwrap();
}
