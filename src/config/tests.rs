use super::*;

fn invalid(text: &str) -> ConfigError {
    parse(text, "test.toml").expect_err("config should be rejected")
}

fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "fixture text `{from}` must occur once");
    text.replacen(from, to, 1)
}

fn line_of(text: &str, needle: &str) -> usize {
    text.lines().position(|l| l.contains(needle)).expect("needle present") + 1
}

#[test]
fn embedded_default_is_valid() {
    let c = parse(DEFAULT_CONFIG_TOML, DEFAULT_CONFIG_NAME).expect("default parses");
    assert_eq!(c.torque.window_len(), 40);
    assert_eq!(c.runtime.mode, FusionMode::Fusion);
    assert_eq!(c.hand.transport, HandTransport::DryRun);
    assert_eq!(c.hand.can.tx_id, 0x02A);
}

#[test]
fn misspelt_key_names_file_key_and_line() {
    let text = replace_once(DEFAULT_CONFIG_TOML, "confirm_windows = 2", "confirm_window = 2");
    let err = invalid(&text);
    let ConfigError::Invalid { file, key, line, message, .. } = &err else {
        panic!("unexpected {err:?}");
    };
    assert_eq!(file, "test.toml");
    assert_eq!(key, "fusion.confirm_window");
    assert!(message.contains("confirm_window"), "{message}");
    assert_eq!(*line, line_of(&text, "confirm_window = 2"));
    let shown = err.to_string();
    assert!(shown.starts_with(&format!("test.toml:{line}:")), "{shown}");
}

#[test]
fn out_of_range_value_names_key_and_line_column() {
    let text = replace_once(DEFAULT_CONFIG_TOML, "release_threshold = 0.55", "release_threshold = 1.7");
    let err = invalid(&text);
    let ConfigError::Invalid { key, line, column, message, .. } = &err else {
        panic!("unexpected {err:?}");
    };
    assert_eq!(key, "fusion.release_threshold");
    assert_eq!(*line, line_of(&text, "release_threshold = 1.7"));
    assert_eq!(*column, "release_threshold = ".len() + 1);
    assert!(message.contains("1.7") && message.contains("(0.5, 1]"), "{message}");
    let text = replace_once(DEFAULT_CONFIG_TOML, "release_threshold = 0.55", "release_threshold = 0.5");
    assert_eq!(invalid(&text).key(), "fusion.release_threshold", "a tie must not pass");
}

/// The release rule's evidence settings are range-checked by name: a
/// sustain share of 1 would refuse every force that is not a new peak.
#[test]
fn evidence_settings_out_of_range_are_named() {
    for (from, to, key) in [
        ("release_evidence = 4.2", "release_evidence = -1.0", "fusion.release_evidence"),
        ("min_hold_share = 0.2", "min_hold_share = 1.5", "fusion.min_hold_share"),
        ("sustain_share = 0.5", "sustain_share = 1.0", "fusion.sustain_share"),
        ("carried_load_nats = 0.5", "carried_load_nats = 5.0", "fusion.carried_load_nats"),
    ] {
        let text = replace_once(DEFAULT_CONFIG_TOML, from, to);
        let err = invalid(&text);
        assert_eq!(err.key(), key, "{err}");
        assert!(err.to_string().contains(&format!("test.toml:{}:", line_of(&text, to))), "{err}");
    }
}

#[test]
fn array_element_out_of_range_points_at_the_element() {
    let text = replace_once(
        DEFAULT_CONFIG_TOML,
        "open_angles_deg = [0.0, -20.0, 0.0, -20.0, 0.0, -20.0, 0.0]",
        "open_angles_deg = [0.0, -20.0, 0.0, -120.0, 0.0, -20.0, 0.0]",
    );
    let err = invalid(&text);
    let ConfigError::Invalid { key, line, column, .. } = &err else {
        panic!("unexpected {err:?}");
    };
    assert_eq!(key, "hand.open_angles_deg[3]");
    assert_eq!(*line, line_of(&text, "-120.0"));
    let l = text.lines().nth(line - 1).unwrap();
    assert_eq!(*column, l.find("-120.0").unwrap() + 1);
}

#[test]
fn wrong_type_and_unknown_enum_are_located() {
    let text = replace_once(DEFAULT_CONFIG_TOML, "tick_ms = 10", "tick_ms = \"ten\"");
    let err = invalid(&text);
    assert_eq!(err.key(), "runtime.tick_ms");
    assert!(err.to_string().contains(&format!(":{}:", line_of(&text, "tick_ms = \"ten\""))));

    let text = replace_once(DEFAULT_CONFIG_TOML, "transport = \"dry-run\"", "transport = \"usb\"");
    let err = invalid(&text);
    assert_eq!(err.key(), "hand.transport");
    assert!(err.to_string().contains("usb"), "{err}");
    // The dry-run hand's older name still works.
    let text = replace_once(DEFAULT_CONFIG_TOML, "transport = \"dry-run\"", "transport = \"log\"");
    assert_eq!(parse(&text, "x.toml").unwrap().hand.transport, HandTransport::DryRun);

    let text = replace_once(DEFAULT_CONFIG_TOML, "\"bump\", ", "\"bumpp\", ");
    let err = invalid(&text);
    assert!(err.key().starts_with("sources.scripted.actions"), "{}", err.key());
}

#[test]
fn missing_key_is_reported() {
    let text = replace_once(DEFAULT_CONFIG_TOML, "vision_stale_ms = 200\n", "");
    let err = invalid(&text);
    assert!(err.key().starts_with("fusion"), "{}", err.key());
    assert!(err.to_string().contains("vision_stale_ms"), "{err}");
}

#[test]
fn nan_is_out_of_range() {
    let text = replace_once(DEFAULT_CONFIG_TOML, "mass_kg = 0.35", "mass_kg = nan");
    assert_eq!(invalid(&text).key(), "object.mass_kg");
}

#[test]
fn cross_field_checks() {
    let text = replace_once(DEFAULT_CONFIG_TOML, "fault_recovery_ms = 1000", "fault_recovery_ms = 150");
    assert_eq!(invalid(&text).key(), "fusion.fault_recovery_ms");
    let text = replace_once(DEFAULT_CONFIG_TOML, "rx_id = 0x02B", "rx_id = 0x02A");
    assert_eq!(invalid(&text).key(), "hand.can.rx_id");
    let text = replace_once(DEFAULT_CONFIG_TOML, "stride = 1", "stride = 8");
    assert_eq!(invalid(&text).key(), "fusion.torque_stale_ms");
    let text = replace_once(DEFAULT_CONFIG_TOML, "move_timeout_ms = 2000", "move_timeout_ms = 3000");
    let err = invalid(&text);
    assert_eq!(err.key(), "fusion.release_ack_timeout_ms");
    assert!(err.to_string().contains("4500 ms"), "{err}");
}

#[test]
fn topics_and_joint_names_are_checked() {
    let text = replace_once(
        DEFAULT_CONFIG_TOML,
        "depth = \"/camera/depth/image_raw\"",
        "depth = \"/camera/color/image_raw\"",
    );
    let err = invalid(&text);
    assert_eq!(err.key(), "topics.depth");
    assert!(err.to_string().contains("already used by topics.color"), "{err}");
    let text = replace_once(DEFAULT_CONFIG_TOML, "trial = \"/handover/trial\"", "trial = \"handover trial\"");
    assert_eq!(invalid(&text).key(), "topics.trial");
    let text = replace_once(DEFAULT_CONFIG_TOML, "\"joint_6\", \"joint_7\"", "\"joint_6\", \"joint_6\"");
    let err = invalid(&text);
    assert_eq!(err.key(), "torque.joint_names[6]");
    let text = replace_once(DEFAULT_CONFIG_TOML, "\"joint_6\", \"joint_7\"]", "\"joint_6\"]");
    assert!(invalid(&text).key().starts_with("torque.joint_names"));
}

#[test]
fn effective_config_round_trips() {
    let c = parse(DEFAULT_CONFIG_TOML, DEFAULT_CONFIG_NAME).unwrap();
    let again = parse(&to_toml(&c), "rendered").expect("rendered config parses");
    assert_eq!(c, again);
}

#[test]
fn load_reads_files_and_names_missing_ones() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.toml");
    std::fs::write(&p, DEFAULT_CONFIG_TOML).unwrap();
    let loaded = load(Some(&p)).unwrap();
    assert_eq!(loaded.base_dir, dir.path());
    assert_eq!(loaded.resolve(Path::new("m.onnx")), dir.path().join("m.onnx"));
    let err = load(Some(&dir.path().join("nope.toml"))).unwrap_err();
    assert!(matches!(err, ConfigError::Read { .. }));
    assert!(err.to_string().contains("nope.toml"));
}

#[test]
fn camera_section_is_checked_and_located() {
    let c = parse(DEFAULT_CONFIG_TOML, DEFAULT_CONFIG_NAME).unwrap();
    assert_eq!((c.camera.width, c.camera.height, c.camera.depth_scale), (320, 180, 0.5));
    let text = replace_once(DEFAULT_CONFIG_TOML, "depth_scale = 0.5", "depth_scale = 2.0");
    let err = invalid(&text);
    assert_eq!(err.key(), "camera.depth_scale");
    assert!(err.to_string().contains(&format!(":{}:", line_of(&text, "depth_scale = 2.0"))), "{err}");
    let text = replace_once(DEFAULT_CONFIG_TOML, "max_depth_m = 6.0", "max_depth_m = 0.15");
    assert_eq!(invalid(&text).key(), "camera.max_depth_m");
    let text = replace_once(DEFAULT_CONFIG_TOML, "cx = 620.91", "cx = 1620.91");
    assert_eq!(invalid(&text).key(), "camera.cx");
}

#[test]
fn vision_detector_keys_are_checked_and_located() {
    let c = parse(DEFAULT_CONFIG_TOML, DEFAULT_CONFIG_NAME).unwrap();
    assert_eq!(c.vision.detector_model, PathBuf::from("models/fingertip_ssd.onnx"));
    assert_eq!((c.vision.score_threshold, c.vision.nms_iou, c.vision.max_detections), (0.5, 0.45, 12));
    for (from, to, key) in [
        ("score_threshold = 0.5", "score_threshold = 0.0", "vision.score_threshold"),
        ("score_threshold = 0.5", "score_threshold = nan", "vision.score_threshold"),
        ("nms_iou = 0.45", "nms_iou = 1.5", "vision.nms_iou"),
        ("max_detections = 12", "max_detections = 0", "vision.max_detections"),
        ("detector_model = \"models/fingertip_ssd.onnx\"", "detector_model = \"\"", "vision.detector_model"),
    ] {
        let text = replace_once(DEFAULT_CONFIG_TOML, from, to);
        let err = invalid(&text);
        let ConfigError::Invalid { key: k, line, .. } = &err else { panic!("unexpected {err:?}") };
        assert_eq!(k, key, "{to}");
        assert_eq!(*line, line_of(&text, to), "{to}");
    }
}

#[test]
fn realtime_section_is_optional_checked_and_located() {
    let c = parse(DEFAULT_CONFIG_TOML, DEFAULT_CONFIG_NAME).unwrap();
    assert_eq!((c.realtime.fsm.priority, c.realtime.camera.priority, c.realtime.lock_memory), (85, 0, false));
    assert_eq!(c.realtime.cpu_wakeup_latency_us, Some(0), "idle CPUs poll while the controller runs");
    // A file without the section runs every thread on the normal scheduler.
    let cut = &DEFAULT_CONFIG_TOML[..DEFAULT_CONFIG_TOML.find("\n[realtime]").unwrap()];
    let c = parse(cut, "cut.toml").unwrap();
    assert_eq!(c.realtime, RealtimeConfig::default());
    for (from, to, key) in [
        (
            "fsm = { priority = 85, cpus = [] }",
            "fsm = { priority = 100, cpus = [] }",
            "realtime.fsm.priority",
        ),
        (
            "classifier = { priority = 75, cpus = [] }",
            "classifier = { priority = 75, cpus = [1, 1] }",
            "realtime.classifier.cpus",
        ),
        (
            "camera = { priority = 0, cpus = [] }",
            "camera = { priority = 0, cpus = [4096] }",
            "realtime.camera.cpus",
        ),
        ("prefault_stack_kib = 256", "prefault_stack_kib = 4096", "realtime.prefault_stack_kib"),
        ("cpu_wakeup_latency_us = 0", "cpu_wakeup_latency_us = 2000000", "realtime.cpu_wakeup_latency_us"),
    ] {
        let text = replace_once(DEFAULT_CONFIG_TOML, from, to);
        let err = invalid(&text);
        let ConfigError::Invalid { key: k, line, .. } = &err else { panic!("unexpected {err:?}") };
        assert_eq!(k, key, "{to}");
        assert_eq!(*line, line_of(&text, to), "{to}");
    }
    let text =
        replace_once(DEFAULT_CONFIG_TOML, "fsm = { priority = 85, cpus = [] }", "fsm = { priorty = 85 }");
    assert!(parse(&text, "typo.toml").unwrap_err().to_string().contains("priorty"));
}

#[test]
fn the_ros2_source_needs_the_detector_and_a_ros_domain() {
    let ros2 = replace_once(DEFAULT_CONFIG_TOML, "\nkind = \"sim\"", "\nkind = \"ros2\"");
    let c = parse(&ros2, "test.toml").expect("ros2 with the detector parses");
    assert_eq!(c.sources.kind, SourceKind::Ros2);
    assert_eq!(c.sources.ros2.discovery, Discovery::Localhost);
    let truth = replace_once(&ros2, "verdicts = \"detector\"", "verdicts = \"ground-truth\"");
    assert_eq!(invalid(&truth).key(), "vision.verdicts");
    let far = replace_once(&ros2, "domain_id = 0", "domain_id = 233");
    assert_eq!(invalid(&far).key(), "sources.ros2.domain_id");
    let typo = replace_once(&ros2, "discovery = \"localhost\"", "discovery = \"subnet\"");
    assert_eq!(invalid(&typo).key(), "sources.ros2.discovery");
}
