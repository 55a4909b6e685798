//! One ingest path: the same raw messages through the live ROS 2 source's
//! per-message path (`LiveJoints`, `LiveCamera`: what its DDS readers
//! feed) and through replay give the same decisions, verdict for verdict.

mod common;
use common::{handover, root, text};

use std::sync::{Arc, Mutex};

use handover::config::{parse, Config, DEFAULT_CONFIG_TOML};
use handover::dump::file::DumpReader;
use handover::hand::{DryRunHand, HandOptions};
use handover::runtime::decisions::Decision;
use handover::runtime::lockstep::Lockstep;
use handover::sources::pairing::Half;
use handover::sources::ros2::{LiveCamera, LiveJoints};
use handover::sources::stamps::EpochMap;
use handover::time::Timestamp;
use handover::torque::TorqueClassifier;
use handover::vision::VisionPipeline;

fn config() -> Config {
    parse(DEFAULT_CONFIG_TOML, "default").unwrap()
}

/// A lock-step controller on the default models whose decisions (as JSON
/// lines) land in the returned log.
fn controller(c: &Config, start: Timestamp) -> (Lockstep, Arc<Mutex<Vec<String>>>) {
    let t = &c.torque;
    let classifier = TorqueClassifier::load(&root().join(&t.model), t.window_len(), t.rate_hz).unwrap();
    let hand = DryRunHand::new(HandOptions::from_config(&c.hand)).unwrap();
    let log = Arc::new(Mutex::new(Vec::new()));
    let sink_log = log.clone();
    let sink = Box::new(move |d: &Decision| sink_log.lock().unwrap().push(d.json().to_string()));
    (Lockstep::new(c, classifier, Box::new(hand), start, sink), log)
}

fn pipeline(c: &Config) -> VisionPipeline {
    VisionPipeline::load(c, root()).expect("the SSD (models/) loads")
}

#[test]
fn live_and_replay_ingest_decide_the_same_on_the_same_messages() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("session.mcap");
    // Two trials with rendered frames (pull, then another action), so that
    // the SSD's verdicts and the torque windows both change.
    let out = handover(&["sim", "session", "--frames", "--trials", "2", "--out", dump.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let c = config();

    // Replay.
    let first_ns = DumpReader::open(&dump).unwrap().messages().unwrap().next().unwrap().unwrap().log_time_ns;
    let start = Timestamp::from_nanos(first_ns);
    let (replayed, replay_log) = controller(&c, start);
    let mut slot = Some(replayed);
    let mut vision = pipeline(&c);
    let summary =
        handover::runtime::replay::replay(&c, &dump, false, Some(&mut vision), |_| slot.take().unwrap())
            .unwrap();
    assert!(summary.frames_processed > 100 && summary.torque_samples > 200, "{summary:?}");

    // The live path, message by message, on the dump's own clock (ROS
    // time = the controller's: an epoch at zero); each message arrives 3 ms
    // after its stamp, as over a network: the samples and captures still
    // take their stamps' times.
    let (mut live, live_log) = controller(&c, start);
    let epoch = EpochMap::new(0);
    let mut joints = LiveJoints::new(&c, epoch);
    let mut camera = LiveCamera::new(&c, epoch, pipeline(&c));
    let t = &c.topics;
    for m in DumpReader::open(&dump).unwrap().messages().unwrap() {
        let m = m.unwrap();
        let at = Timestamp::from_nanos(m.log_time_ns);
        let arrival = Timestamp::from_nanos(m.log_time_ns + 3_000_000);
        let topic = m.topic();
        if topic == t.joint_states {
            if let Some(s) = joints.sample(&m.data, arrival) {
                live.torque(&s, at);
            }
        } else if topic == t.trial {
            live.trial(joints.trial(&m.data).unwrap(), at);
        } else if topic == t.camera_info {
            camera.camera_info(&m.data);
        } else if topic == t.color || topic == t.depth {
            camera.image(if topic == t.color { Half::Color } else { Half::Depth }, &m.data, arrival);
            if let Some(v) = camera.verdict() {
                live.vision(v, at);
            }
        }
    }
    // As replay ends its controller.
    live.finish(Timestamp::from_nanos(summary.last_ns));
    let (replay_log, live_log) = (replay_log.lock().unwrap(), live_log.lock().unwrap());
    let count = |log: &[String], event: &str| {
        log.iter().filter(|l| l.contains(&format!("\"event\":\"{event}\""))).count()
    };
    assert!(count(&replay_log, "vision") > 100 && count(&replay_log, "torque") > 20, "verdicts were made");
    assert!(count(&replay_log, "command") >= 1, "the pull is released: {replay_log:?}");
    assert!(
        replay_log.iter().any(|l| l.contains("\"grasped\":true"))
            && replay_log.iter().any(|l| l.contains("\"grasped\":false")),
        "the SSD saw both a grasp and none"
    );
    for (i, (r, l)) in replay_log.iter().zip(live_log.iter()).enumerate() {
        assert_eq!(r, l, "decision {i} differs");
    }
    assert_eq!(replay_log.len(), live_log.len());
}
