//! Dumps: deterministic replay, a recorder killed mid-write, bad input.

mod common;
use common::{handover, root, text};

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use handover::config::{parse, Config, DEFAULT_CONFIG_TOML};
use handover::dump::file::{DumpError, DumpMessage, DumpReader, DumpWriter, Encoding};
use handover::dump::record::{write_scripted_dump, Frames};
use handover::msgs::log_msgs::DecisionMsg;
use handover::msgs::ros2::{Header, Image, JointState, RosMessage, StringMsg};

const START_NS: u64 = 1_700_000_000_000_000_000;

fn config() -> Config {
    parse(DEFAULT_CONFIG_TOML, "default").unwrap()
}

/// Replays a scripted dump with the scripted config (its fixture model).
fn replay(dump: &Path, log: &Path) -> Output {
    let config = common::scripted_config(log.parent().unwrap());
    handover(&[
        "replay",
        dump.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--log",
        log.to_str().unwrap(),
    ])
}

#[test]
fn replaying_a_dump_twice_gives_byte_identical_decision_logs() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("session.mcap");
    // Three trials: pull, push, hold.
    let s = write_scripted_dump(&config(), &dump, 7.5, START_NS, Frames::None).unwrap();
    assert_eq!((s.joint_states, s.trials), (300, 3));
    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    let first = replay(&dump, &a);
    let second = replay(&dump, &b);
    assert_eq!(first.status.code(), Some(0), "{}", text(&first.stderr));
    assert_eq!(second.status.code(), Some(0));
    let out = text(&first.stdout);
    assert!(out.contains("trial 0 pull: released"), "{out}");
    assert!(out.contains("trial 1 push: held; expected hold: ok"), "{out}");
    assert!(out.contains("trial 2 hold: released"), "{out}");
    let body = |o: &Output| text(&o.stdout).lines().skip(1).collect::<Vec<_>>().join("\n");
    assert_eq!(body(&first), body(&second), "the printed decisions match");
    let (la, lb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert!(la.len() > 1000);
    assert!(la == lb, "decision logs differ ({} and {} bytes)", la.len(), lb.len());
    // And the log holds what it should.
    let log = DumpReader::open(&a).unwrap();
    let mut releases = 0;
    let mut states = 0;
    for m in log.messages().unwrap() {
        let m = m.unwrap();
        match m.topic() {
            "/handover/decision" => {
                let d = DecisionMsg::decode(&m.data).unwrap();
                if d.kind == "command" && d.command == "RELEASE" {
                    releases += 1;
                    assert_eq!(d.state, "releasing");
                    assert!(d.grasped && d.has_vision);
                    assert!(["pull", "hold"].contains(&d.torque_class.as_str()), "{}", d.torque_class);
                    assert!(d.probabilities.iter().any(|&p| p >= 0.8), "{:?}", d.probabilities);
                    assert!(d.latency_ms >= 0.0 && d.latency_ms < 100.0, "{}", d.latency_ms);
                }
            }
            "/handover/state" => states += 1,
            _ => {}
        }
    }
    assert_eq!(releases, 2);
    assert!(states >= 6);
}

#[test]
fn a_recorder_killed_with_sigkill_leaves_a_readable_dump() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("killed.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_handover"))
        .args(["record", "--out", dump.to_str().unwrap(), "--duration", "60"])
        .current_dir(root())
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(3300));
    child.kill().unwrap(); // SIGKILL: no chance to finish the file
    child.wait().unwrap();
    let reader = DumpReader::open(&dump).unwrap();
    let mut joint_states = 0;
    let mut end = None;
    for m in reader.messages().unwrap() {
        match m {
            Ok(m) if m.topic() == "/joint_states" => {
                JointState::decode(&m.data).expect("complete messages decode");
                joint_states += 1;
            }
            Ok(_) => {}
            Err(e) => end = Some(e),
        }
    }
    // Flushed at least once a second: at least 2 of the 3.3 s survive.
    assert!(joint_states >= 80, "only {joint_states} joint states survived");
    assert!(matches!(end, Some(DumpError::Truncated { .. })), "{end:?}");
    let out = replay(&dump, &dir.path().join("log.mcap"));
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("the dump was truncated"), "{}", text(&out.stdout));
}

/// Copies `src` into `dst` on the same channels; `edit` gives what to write
/// for each message: `(log time, bytes)` pairs.
fn rewrite_dump(src: &Path, dst: &Path, mut edit: impl FnMut(&DumpMessage) -> Vec<(u64, Vec<u8>)>) {
    let mut w = DumpWriter::create(dst, Duration::from_secs(1)).unwrap();
    for m in DumpReader::open(src).unwrap().messages().unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        let schema_text = std::str::from_utf8(&schema.data).unwrap();
        let ch = w.channel(m.topic(), &schema.name, schema_text, Encoding::Ros2).unwrap();
        for (ns, bytes) in edit(&m) {
            w.write(ch, ns, &bytes).unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn a_1_khz_recording_replays_at_the_models_rate_by_stamp() {
    // The scripted session re-written as ros2_control at 1 kHz would give
    // it: 25 joint states per 40 Hz sample, stamped 1 ms apart.
    let dir = tempfile::tempdir().unwrap();
    let slow = dir.path().join("slow.mcap");
    write_scripted_dump(&config(), &slow, 7.5, START_NS, Frames::None).unwrap();
    let fast = dir.path().join("fast.mcap");
    let mut written = 0u64;
    rewrite_dump(&slow, &fast, |m| {
        if m.topic() != "/joint_states" {
            return vec![(m.log_time_ns, m.data.to_vec())];
        }
        let js = JointState::decode(&m.data).unwrap();
        (0..25u64)
            .map(|k| {
                let ns = m.log_time_ns + k * 1_000_000;
                let stamped = JointState {
                    header: Header {
                        stamp: handover::msgs::ros2::Time::from_nanos(ns as i64).unwrap(),
                        ..js.header.clone()
                    },
                    ..js.clone()
                };
                written += 1;
                (ns, stamped.encode().unwrap())
            })
            .collect()
    });
    assert_eq!(written, 300 * 25);
    let out = replay(&fast, &dir.path().join("fast.log.mcap"));
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(stdout.contains("(7500 joint states, 300 to the ring,"), "{stdout}");
    // The same decisions as at 40 Hz: the window spans 1 s, not 40 ms.
    let slow_out = text(&replay(&slow, &dir.path().join("slow.log.mcap")).stdout);
    let outcomes = |s: &str| {
        s.lines().filter(|l| l.trim_start().starts_with("=> trial")).map(str::to_string).collect::<Vec<_>>()
    };
    assert_eq!(outcomes(&stdout).len(), 3, "{stdout}");
    assert_eq!(outcomes(&stdout), outcomes(&slow_out));
}

#[test]
fn colour_and_depth_stamped_apart_pair_within_the_tolerance() {
    // A camera may stamp its two streams a few ms apart; the replay pairs
    // them as the live source does (sources.ros2.pair_tolerance_ms = 20).
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("frames.mcap");
    write_scripted_dump(&config(), &dump, 2.0, START_NS, Frames::Gradient).unwrap();
    let strict = dir.path().join("strict.toml");
    let text_config = DEFAULT_CONFIG_TOML.replace("pair_tolerance_ms = 20", "pair_tolerance_ms = 2");
    assert_ne!(text_config, DEFAULT_CONFIG_TOML);
    std::fs::write(&strict, text_config.replace("\"models/", &format!("\"{}/models/", root().display())))
        .unwrap();
    let pairs = |shift_ms: u64, config: Option<&Path>| {
        let shifted = dir.path().join(format!("shift{shift_ms}.mcap"));
        rewrite_dump(&dump, &shifted, |m| {
            if m.topic() != "/camera/depth/image_raw" {
                return vec![(m.log_time_ns, m.data.to_vec())];
            }
            let img = Image::decode(&m.data).unwrap();
            let ns = img.header.stamp.as_nanos() + (shift_ms * 1_000_000) as i64;
            let moved = Image {
                header: Header {
                    stamp: handover::msgs::ros2::Time::from_nanos(ns).unwrap(),
                    ..img.header.clone()
                },
                ..img
            };
            vec![(m.log_time_ns + shift_ms * 1_000_000, moved.encode().unwrap())]
        });
        // The default config: the SSD looks at every pair.
        let log = dir.path().join("log.mcap");
        let mut args = vec!["replay", shifted.to_str().unwrap(), "--log", log.to_str().unwrap()];
        if let Some(c) = config {
            args.extend(["--config", c.to_str().unwrap()]);
        }
        let out = handover(&args);
        assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
        let stdout = text(&out.stdout);
        let n = stdout.split(" frame pairs through the detector").next().and_then(|s| s.rsplit(' ').next());
        n.and_then(|n| n.parse::<u64>().ok()).unwrap_or_else(|| panic!("no pair count in {stdout}"))
    };
    let frames = 2 * 30;
    assert!(pairs(0, None) >= frames - 1, "same stamps pair");
    assert!(pairs(5, None) >= frames - 1, "5 ms apart pair");
    // Beyond the tolerance, from the capture before and the one after.
    assert_eq!(pairs(5, Some(&strict)), 0, "5 ms apart at a 2 ms tolerance are two captures");
}

/// A dump with one hand-made channel and message, for bad-input tests.
fn one_message_dump(path: &Path, topic: &str, schema_name: &str, encoding: Encoding, data: &[u8]) {
    let mut w = DumpWriter::create(path, Duration::from_secs(1)).unwrap();
    let ch = w.channel(topic, schema_name, "string data\n", encoding).unwrap();
    w.write(ch, START_NS, data).unwrap();
    w.finish().unwrap();
}

fn replay_error(dump: &Path) -> String {
    let out = replay(dump, &dump.with_extension("log.mcap"));
    assert_eq!(out.status.code(), Some(6), "{}\n{}", text(&out.stdout), text(&out.stderr));
    text(&out.stderr)
}

#[test]
fn a_dump_without_joint_states_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("nojs.mcap");
    let msg = StringMsg { data: "hello".into() }.encode().unwrap();
    one_message_dump(&dump, "/chatter", StringMsg::NAME, Encoding::Ros2, &msg);
    let err = replay_error(&dump);
    assert!(err.contains("nojs.mcap") && err.contains("no messages on topic /joint_states"), "{err}");
}

#[test]
fn wrong_schema_or_encoding_on_a_known_topic_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("schema.mcap");
    let msg = StringMsg { data: "hello".into() }.encode().unwrap();
    one_message_dump(&dump, "/joint_states", StringMsg::NAME, Encoding::Ros2, &msg);
    let err = replay_error(&dump);
    assert!(err.contains("topic /joint_states") && err.contains("sensor_msgs/msg/JointState"), "{err}");

    let dump = dir.path().join("json.mcap");
    one_message_dump(&dump, "/joint_states", JointState::NAME, Encoding::Json, b"{}");
    let err = replay_error(&dump);
    assert!(err.contains("message encoding \"json\""), "{err}");
}

#[test]
fn a_malformed_message_names_topic_index_and_offset() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("bad.mcap");
    let mut good = JointState {
        header: Header::default(),
        name: vec!["joint_1".into()],
        position: vec![],
        velocity: vec![],
        effort: vec![1.0],
    }
    .encode()
    .unwrap();
    good.truncate(good.len() - 6); // cut into the effort sequence
    let mut w = DumpWriter::create(&dump, Duration::from_secs(1)).unwrap();
    let ch = w.channel("/joint_states", JointState::NAME, JointState::SCHEMA, Encoding::Ros2).unwrap();
    w.write(ch, START_NS, &good).unwrap();
    w.finish().unwrap();
    let err = replay_error(&dump);
    assert!(err.contains("topic /joint_states, message 0") && err.contains("offset"), "{err}");
}

#[test]
fn an_image_whose_size_does_not_match_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("img.mcap");
    let data = vec![0u8; 100];
    let img = Image {
        header: Header::default(),
        height: 10,
        width: 10,
        encoding: "rgb8",
        is_bigendian: 0,
        step: 30,
        data: &data,
    };
    let mut w = DumpWriter::create(&dump, Duration::from_secs(1)).unwrap();
    let cfg = config();
    let js = JointState {
        header: Header::default(),
        name: cfg.torque.joint_names.to_vec(),
        position: vec![],
        velocity: vec![],
        effort: vec![0.0; 7],
    };
    let jch = w.channel("/joint_states", JointState::NAME, JointState::SCHEMA, Encoding::Ros2).unwrap();
    w.write(jch, START_NS, &js.encode().unwrap()).unwrap();
    let ch = w.channel("/camera/color/image_raw", Image::NAME, Image::SCHEMA, Encoding::Ros2).unwrap();
    w.write(ch, START_NS + 1, &img.encode().unwrap()).unwrap();
    w.finish().unwrap();
    let err = replay_error(&dump);
    assert!(err.contains("topic /camera/color/image_raw, message 1") && err.contains("100"), "{err}");
}

#[test]
fn a_truncated_file_replays_up_to_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("cut.mcap");
    // With camera frames the dump spans many 1 MiB chunks.
    write_scripted_dump(&config(), &dump, 4.0, START_NS, Frames::Gradient).unwrap();
    let bytes = std::fs::read(&dump).unwrap();
    std::fs::write(&dump, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out = replay(&dump, &dir.path().join("log.mcap"));
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("truncated"), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.contains("images") && stdout.contains("the dump was truncated"), "{stdout}");
}
