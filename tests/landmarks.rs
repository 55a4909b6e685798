//! The landmarks fingertip backend on a real photograph no one here made:
//! Debian's opencv-doc ships handSrc.jpg (an open left hand, 640x480,
//! fingers pointing right, thumb up). `.ci/run` fetches it with apt and
//! makes the model with training/landmarks/setup.sh, both cached under
//! target/; without them these tests say "skipped" and why (and fail
//! under `.ci/run`, which sets HANDOVER_CI).

mod common;
use common::root;

use std::path::PathBuf;

use handover::vision::label::read_rgb;
use handover::vision::landmarks::{Crop, Hand, LandmarkModel, TIPS};

fn photo() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("HANDOVER_HAND_PHOTO").map(PathBuf::from),
        Some(root().join("target/landmarks-cache/handSrc.jpg")),
        Some(PathBuf::from("/usr/share/doc/opencv-doc/opencv4/html/handSrc.jpg")),
    ];
    candidates.into_iter().flatten().find(|p| p.is_file())
}

/// The converted model, or `None` after saying it is missing ("skipped: why").
fn model() -> Option<PathBuf> {
    let model_path = root().join("models/hand_landmark_lite.onnx");
    if !model_path.is_file() {
        common::skip(&format!("{} absent (training/landmarks/setup.sh makes it)", model_path.display()));
        return None;
    }
    Some(model_path)
}

/// The converted model and the photograph, or `None` after saying which is
/// missing ("skipped: why").
fn model_and_photo() -> Option<(PathBuf, PathBuf)> {
    let Some(photo) = photo() else {
        common::skip(
            "handSrc.jpg not found (apt's opencv-doc; .ci/landmarks.sh caches it in target/landmarks-cache)",
        );
        return None;
    };
    Some((model()?, photo))
}

/// Kovac et al.'s RGB skin rule (uniform daylight): the photo's hand is
/// pink-beige on a grey-white table, which the rule separates.
fn skin(rgb: &[u8]) -> bool {
    let (r, g, b) = (i32::from(rgb[0]), i32::from(rgb[1]), i32::from(rgb[2]));
    r > 95
        && g > 40
        && b > 20
        && r.max(g).max(b) - r.min(g).min(b) > 15
        && (r - g).abs() > 15
        && r > g
        && r > b
}

/// The fraction of skin pixels in the (2r+1)^2 window around (x, y).
fn skin_fraction(img: &handover::vision::label::RgbImage, x: f32, y: f32, r: i64) -> f32 {
    let (mut n, mut s) = (0, 0);
    for dy in -r..=r {
        for dx in -r..=r {
            let (px, py) = (x.round() as i64 + dx, y.round() as i64 + dy);
            if px < 0 || py < 0 || px >= i64::from(img.width) || py >= i64::from(img.height) {
                continue;
            }
            let i = (py as usize * img.width as usize + px as usize) * 3;
            n += 1;
            s += usize::from(skin(&img.data[i..i + 3]));
        }
    }
    s as f32 / n.max(1) as f32
}

/// Rings at the fingertip pads (red: the thumb), written as PNG.
fn draw(img: &handover::vision::label::RgbImage, hand: &Hand, out: &std::path::Path) {
    let mut data = img.data.clone();
    for (k, d) in hand.tip_detections().enumerate() {
        let (cx, cy) = ((d.bbox.x_min + d.bbox.x_max) / 2.0, (d.bbox.y_min + d.bbox.y_max) / 2.0);
        let colour = if k == 0 { [255, 0, 0] } else { [0, 64, 255] };
        for step in 0..360 {
            for radius in [7.0f32, 8.0, 9.0] {
                let a = (step as f32).to_radians();
                let (x, y) = ((cx + radius * a.cos()).round() as i64, (cy + radius * a.sin()).round() as i64);
                if x >= 0 && y >= 0 && x < i64::from(img.width) && y < i64::from(img.height) {
                    let i = (y as usize * img.width as usize + x as usize) * 3;
                    data[i..i + 3].copy_from_slice(&colour);
                }
            }
        }
    }
    std::fs::write(out, handover::sim::images::png_rgb(img.width, img.height, &data).unwrap()).unwrap();
}

#[test]
fn fingertips_on_a_real_photograph_fall_on_skin_at_the_fingers_ends() {
    let Some((model_path, photo)) = model_and_photo() else { return };
    let img = read_rgb(&photo).unwrap();
    assert_eq!((img.width, img.height), (640, 480));
    let mut model = LandmarkModel::load(&model_path).unwrap();
    // The whole photo, turned upright for the model (its fingers point
    // right: a quarter turn counter-clockwise), as vision.landmarks.
    // rotation_deg does for a camera. (Unturned, this photo's thumb tip
    // lands beside the thumb: the model expects an upright hand.)
    let rotation = 90;
    let hand = model.run(&img.frame(), &Crop::whole(img.width, img.height, rotation)).unwrap();
    assert!(hand.presence > 0.9, "rotation {rotation}: presence {}", hand.presence);
    let pads: Vec<_> = hand
        .tip_detections()
        .map(|d| ((d.bbox.x_min + d.bbox.x_max) / 2.0, (d.bbox.y_min + d.bbox.y_max) / 2.0))
        .collect();
    for (k, (&(i, _), &(x, y))) in TIPS.iter().zip(&pads).enumerate() {
        let (tx, ty) = hand.points[i];
        // On the finger...
        let on = skin_fraction(&img, x, y, 2);
        assert!(on >= 0.6, "rotation {rotation}: tip {k} pad ({x:.0}, {y:.0}) on {:.0}% skin", on * 100.0);
        // ...at its end: background within reach, not the palm's inside.
        // (Measured: 41-63% for these five; 100% inside the palm.)
        let around = skin_fraction(&img, tx, ty, 30);
        assert!(
            around < 0.75,
            "rotation {rotation}: tip {k} ({tx:.0}, {ty:.0}) has {:.0}% skin around it",
            around * 100.0
        );
    }
    for a in 0..pads.len() {
        for b in a + 1..pads.len() {
            let d = ((pads[a].0 - pads[b].0).powi(2) + (pads[a].1 - pads[b].1).powi(2)).sqrt();
            assert!(d > 25.0, "rotation {rotation}: tips {a} and {b} only {d:.0} px apart");
        }
    }
    // The thumb is the photo's thumb: the topmost tip, left of the others.
    let thumb = pads[0];
    assert!(pads[1..].iter().all(|p| p.1 > thumb.1 + 50.0 && p.0 > thumb.0 + 50.0), "{pads:?}");
    let out = root().join("target/landmarks-handSrc.png");
    draw(&img, &hand, &out);
    println!("fingertips drawn on the photo: {} (presence {:.3})", out.display(), hand.presence);
}

#[test]
fn label_needs_the_model_and_says_how_to_get_it() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("c.toml");
    let text = handover::config::DEFAULT_CONFIG_TOML
        .replace("model = \"models/hand_landmark_lite.onnx\"", "model = \"absent/hand_landmark_lite.onnx\"");
    std::fs::write(&config, text).unwrap();
    let out =
        common::handover(&["label", dir.path().to_str().unwrap(), "--config", config.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(4));
    let err = common::text(&out.stderr);
    assert!(
        err.contains("absent/hand_landmark_lite.onnx") && err.contains("training/landmarks/setup.sh"),
        "{err}"
    );
}

#[test]
fn label_keeps_existing_xml_unless_forced() {
    let Some((_, photo)) = model_and_photo() else { return };
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(&photo, dir.path().join("hand.jpg")).unwrap();
    let xml = dir.path().join("hand.xml");
    // A person's corrected label: kept.
    std::fs::write(&xml, "<annotation>corrected</annotation>\n").unwrap();
    let d = dir.path().to_str().unwrap();
    let out = common::handover(&["label", d, "--whole", "--rotation", "90"]);
    assert_eq!(out.status.code(), Some(0), "{}", common::text(&out.stderr));
    assert!(common::text(&out.stdout).contains("0 XML written (0 without a hand), 1 kept"));
    assert_eq!(std::fs::read_to_string(&xml).unwrap(), "<annotation>corrected</annotation>\n");
    let out = common::handover(&["label", d, "--whole", "--rotation", "90", "--force"]);
    assert_eq!(out.status.code(), Some(0));
    let voc = handover::voc::Voc::parse(&std::fs::read_to_string(&xml).unwrap()).unwrap();
    let names: Vec<_> = voc.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["thumb_tip", "finger_tip", "finger_tip", "finger_tip", "finger_tip"]);
    assert_eq!((voc.filename.as_str(), voc.width, voc.height), ("hand.jpg", 640, 480));
}

#[test]
fn run_with_the_landmarks_backend_decides_on_the_simulators_session() {
    if model().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("c.toml");
    let text = handover::config::DEFAULT_CONFIG_TOML
        .replace("\ndetector = \"ssd\"\n", "\ndetector = \"landmarks\"\n");
    assert_ne!(text, handover::config::DEFAULT_CONFIG_TOML);
    std::fs::write(&config, text.replace("\"models/", &format!("\"{}/models/", root().display()))).unwrap();
    let log = dir.path().join("log.mcap");
    let out = common::handover(&[
        "run",
        "--config",
        config.to_str().unwrap(),
        "--duration",
        "15",
        "--log",
        log.to_str().unwrap(),
    ]);
    let stdout = common::text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", common::text(&out.stderr));
    let summary = stdout.lines().find(|l| l.contains("trials scored")).unwrap_or_else(|| panic!("{stdout}"));
    // Frames went through the model all along. (Its rate
    // is measured by `cargo bench --bench vision_latency`, not here.)
    let verdicts: u64 =
        summary.split(" vision verdicts").next().and_then(|s| s.rsplit(' ').next()).unwrap().parse().unwrap();
    assert!(verdicts >= 100, "{summary}");
    // No "0 faults" here: on CI's 2 cores, with this file's other tests
    // running beside it, a 20-ms landmark frame can come late enough for a
    // stale-vision fault once (a hold, the safe side; seen once in three
    // fresh-clone runs). Timing belongs to `cargo bench --bench vision_latency`.
    // Never a wrong release: the bump and the push trials of these 15 s
    // held. (Behind the object, MediaPipe's model seldom sees the rendered
    // hands as a hand: docs/simulator.md's judge table. Most receiving trials hold too.)
    let holds: Vec<_> = stdout.lines().filter(|l| l.contains("expected hold")).collect();
    assert!(!holds.is_empty() && holds.iter().all(|l| l.ends_with("expected hold: ok")), "{stdout}");
    assert!(std::fs::metadata(&log).unwrap().len() > 0);
}

#[test]
fn mediapipe_judges_the_rendered_hands_against_the_ground_truth() {
    use handover::hand_judge::{judge, JudgeOptions};
    use handover::sim::render::scene::HandLook;
    let Some(model_path) = model() else { return };
    let config = handover::config::parse(handover::config::DEFAULT_CONFIG_TOML, "default").unwrap();
    let mut model = LandmarkModel::load(&model_path).unwrap();
    for hands in [HandLook::Capsules, HandLook::Mesh] {
        let options = JudgeOptions {
            hands,
            subjects: handover::config::SubjectGroup::Evaluation,
            repeats: 1,
            seed: 1,
            every: 60,
            without_object: false,
            sheet: 6,
        };
        let r = judge(&config, &mut model, &options).unwrap();
        println!("{}", r.text());
        // The contact sheet: the first frame of each action with four tips clear.
        assert_eq!(r.sheet.len(), 6, "{hands:?}");
        let (w, h, rgb) = handover::hand_judge::contact_sheet(&r.sheet, 3).unwrap();
        assert_eq!((w, h, rgb.len()), (3 * (640 + 6) + 6, 2 * (360 + 6) + 6, (w * h * 3) as usize));
        assert!(r.tips_clear.frames >= 50, "{hands:?}: {} frames with tips clear", r.tips_clear.frames);
        // The judge sees some hands, not every one (docs/simulator.md: the figures).
        let share = r.in_view.presence_share();
        assert!(share > 0.0 && share < 1.0, "{hands:?}: presence share {share}");
        // Every frame is in one fifth of "how much of the hand shows", and
        // the object hides most of most hands.
        let fifths: u32 = r.per_shown.values().map(|t| t.frames).sum();
        assert_eq!(fifths, r.in_view.frames);
        assert_eq!(r.occluded.frames + r.unoccluded.frames, r.in_view.frames);
        assert!(r.occluded.frames > r.unoccluded.frames, "{hands:?}");
        // The frames that hold the object are among those in view.
        assert!(r.holding.frames > 0 && r.holding.frames < r.in_view.frames, "{hands:?}");
        assert!(r.text().contains("hand_landmark_lite.onnx on "), "{}", r.text());
        // Where it sees a hand, its fingertips land near the renderer's:
        // the crop, its turn and the projection agree with the ground truth.
        let err = r.in_view.median_tip_error_px().unwrap();
        assert!(err < 15.0, "{hands:?}: median tip error {err:.1} px");
        // Both receiving hands are judged on the mesh look. Its digits
        // close round the object, which hides the palm: the judge sees
        // fewer hands that hold it than hands in view. (On the capsule
        // hand it sees more: docs/simulator.md's judge table.)
        if hands == HandLook::Mesh {
            let holding = r.holding.presence_share();
            assert!(holding < share, "{hands:?}: holding {holding}, in view {share}");
            assert!(
                r.per_hand.contains_key("left") && r.per_hand.contains_key("right"),
                "{:?}",
                r.per_hand.keys()
            );
        }
    }
}

#[test]
fn with_nothing_in_front_mediapipe_sees_the_mesh_hands_to_the_issues_targets() {
    use handover::hand_judge::{judge, JudgeOptions};
    use handover::sim::render::scene::HandLook;
    let Some(model_path) = model() else { return };
    let config = handover::config::parse(handover::config::DEFAULT_CONFIG_TOML, "default").unwrap();
    let mut model = LandmarkModel::load(&model_path).unwrap();
    let options = JudgeOptions {
        hands: HandLook::Mesh,
        subjects: handover::config::SubjectGroup::Evaluation,
        repeats: 1,
        seed: 1,
        every: 60,
        without_object: true,
        sheet: 0,
    };
    let r = judge(&config, &mut model, &options).unwrap();
    println!("{}", r.text());
    // The same poses, backdrops and light with the object left out: nothing
    // hides the hand, and MediaPipe's model (trained on photographs) takes
    // it for a hand (issue 20's targets: presence in 90 % of unoccluded
    // frames, median tip error 4 px at 320x180; docs/simulator.md has the full run).
    assert!(r.unoccluded.frames >= 200, "{} unoccluded frames", r.unoccluded.frames);
    let share = r.unoccluded.presence_share();
    assert!(share >= 0.9, "presence share {share}");
    let err = r.unoccluded.median_tip_error_px().unwrap();
    assert!(err <= 4.0, "median tip error {err:.2} px");
    // Both receiving hands, every skin tone.
    assert!(
        r.per_hand.len() == 2 && r.per_tone.len() == 6,
        "{:?} {:?}",
        r.per_hand.keys(),
        r.per_tone.keys()
    );
}

/// opencv-doc's photographs that show no hand (.ci/landmarks.sh).
fn no_hand_photos() -> Vec<PathBuf> {
    let dir = root().join("target/landmarks-cache/no-hand");
    let mut photos: Vec<_> = std::fs::read_dir(&dir)
        .map(|d| {
            d.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|e| e == "jpg")).collect()
        })
        .unwrap_or_default();
    photos.sort();
    photos
}

/// A config for `backend` with `object_from`, models from the repository.
fn vision_config(backend: &str, object_from: &str) -> handover::config::Config {
    let text = handover::config::DEFAULT_CONFIG_TOML
        .replace("\ndetector = \"ssd\"\n", &format!("\ndetector = \"{backend}\"\n"))
        .replace("\nobject_from = \"ssd\"\n", &format!("\nobject_from = \"{object_from}\"\n"));
    handover::config::parse(&text, "test").unwrap()
}

#[test]
fn photographs_without_a_hand_give_no_hand_no_grasp_and_no_release() {
    use handover::domain::{ActionClass, HandCommand, TorqueVerdict, VisionVerdict};
    use handover::fusion::{Event, Fsm, FsmConfig};
    // A sure pull with a firm force behind it.
    let pull = |t| {
        let mut p = [0.0; ActionClass::COUNT];
        p[ActionClass::ALL.iter().position(|a| *a == ActionClass::Pull).unwrap()] = 1.0;
        let mut v = TorqueVerdict::from_probabilities(p, t);
        v.receiver_force_n = Some([8.0, 0.0]);
        v
    };
    use handover::time::Timestamp;
    use handover::vision::{DepthFrame, VisionPipeline};
    let photos = no_hand_photos();
    if photos.len() < 8 {
        common::skip("opencv-doc's photographs without a hand (.ci/landmarks.sh caches them)");
        return;
    }
    let Some(model_path) = model() else { return };
    let mut model = LandmarkModel::load(&model_path).unwrap();
    // Both backends; the landmarks one with its object from the SSD and
    // from the configured box (which is always "seen": the harder case).
    let backends = [("ssd", "ssd"), ("landmarks", "ssd"), ("landmarks", "object-box")];
    let mut pipelines: Vec<_> = backends
        .iter()
        .map(|&(b, o)| {
            let config = vision_config(b, o);
            (format!("{b}/{o}"), config.clone(), VisionPipeline::load(&config, root()).unwrap())
        })
        .collect();
    for photo in &photos {
        let name = photo.file_name().unwrap().to_string_lossy().into_owned();
        let img = read_rgb(photo).unwrap();
        // The whole photograph in each of the four turns: no hand.
        for turn in [0, 90, 180, 270] {
            let hand = model.run(&img.frame(), &Crop::whole(img.width, img.height, turn)).unwrap();
            println!("{name} turned {turn}: presence {:.3}", hand.presence);
            assert!(hand.presence < 0.5, "{name} turned {turn}: presence {:.3}", hand.presence);
        }
        // Depth flat at the distance an object is held at, with a
        // millimetre of noise that differs frame to frame (an unchanging
        // camera is a frozen one, a fault): every fingertip found would lie
        // between the object's planes, so only the detections decide.
        let pixels = (img.width * img.height) as usize;
        let depth_at = |k: u64| -> Vec<u8> {
            (0..pixels).flat_map(|i| (450 + ((i as u64 * 7 + k) % 3) as u16).to_le_bytes()).collect()
        };
        for (label, config, pipeline) in pipelines.iter_mut() {
            let mut fsm = Fsm::new(FsmConfig::new(config.runtime.mode, config), Timestamp::ZERO);
            let mut released = false;
            let mut seen = (0, 0);
            // Ten frames at 30 fps, each beside a sure "pull" on a whole
            // window after the FSM's start (2 s on): the torque branch says
            // release, so only vision stands between.
            for k in 1..=10u64 {
                let t = Timestamp::from_nanos(2_000_000_000 + k * 33_333_333);
                let depth = depth_at(k);
                let depth = DepthFrame::mono16_le(img.width, img.height, &depth);
                let v = pipeline.process(&img.frame(), &depth, t).unwrap();
                assert!(v.camera_fault.is_none(), "{name} through {label}: {v:?}");
                seen = (seen.0 + usize::from(v.object_seen), seen.1.max(v.fingertips().count()));
                assert!(!v.grasped, "{name} through {label}: grasped");
                if label.starts_with("ssd") {
                    assert!(
                        v.fingertips().count() < 3,
                        "{name} through {label}: {} fingertips",
                        v.fingertips().count()
                    );
                }
                for event in [Event::Torque(pull(t)), Event::Vision(v)] {
                    released |= fsm.step(event, t) == Some(HandCommand::Release);
                }
            }
            assert!(!released, "{name} through {label}: released");
            // The same FSM releases once vision says grasped: it was vision
            // that held.
            for k in 11..=20u64 {
                let t = Timestamp::from_nanos(2_000_000_000 + k * 33_333_333);
                for event in [Event::Torque(pull(t)), Event::Vision(VisionVerdict::new(t, true, true))] {
                    released |= fsm.step(event, t) == Some(HandCommand::Release);
                }
            }
            assert!(released, "{name} through {label}: a grasp and a pull did not release");
            println!(
                "{name} through {label}: object in {}/10 frames, at most {} fingertips; no grasp, no release",
                seen.0, seen.1
            );
        }
    }
}

#[test]
fn without_an_object_box_from_the_ssd_there_is_no_object() {
    use handover::time::Timestamp;
    use handover::vision::{ColorFrame, DepthFrame, VisionPipeline};
    if model().is_none() {
        return;
    }
    // A plain grey frame at the camera's size: nothing for the SSD.
    let (w, h) = (320u32, 180u32);
    let grey = vec![128u8; (w * h * 3) as usize];
    let depth: Vec<u8> = std::iter::repeat_n(450u16.to_le_bytes(), (w * h) as usize).flatten().collect();
    let (frame, depth) = (ColorFrame::rgb8(w, h, &grey), DepthFrame::mono16_le(w, h, &depth));
    let mut from_ssd = VisionPipeline::load(&vision_config("landmarks", "ssd"), root()).unwrap();
    let v = from_ssd.process(&frame, &depth, Timestamp::ZERO).unwrap();
    assert!(!v.object_seen && !v.grasped, "{v:?}");
    // The configured box is there whatever the frame shows.
    let mut from_box = VisionPipeline::load(&vision_config("landmarks", "object-box"), root()).unwrap();
    let v = from_box.process(&frame, &depth, Timestamp::ZERO).unwrap();
    assert!(v.object_seen && !v.grasped, "{v:?}");
}

/// The shipped SSD learned rendered hands only (both looks, both
/// renderers, no photograph); on the real hand it finds some fingertips,
/// not all (docs/vision.md: two finger tips, no thumb, no object). What it does
/// find lies on the hand.
#[test]
fn the_ssd_on_the_real_hand_photograph_finds_tips_on_skin_only() {
    use handover::vision::{DetClass, VisionPipeline};
    let Some((_, photo)) = model_and_photo() else { return };
    let img = read_rgb(&photo).unwrap();
    let mut p = VisionPipeline::load(&vision_config("ssd", "ssd"), root()).unwrap();
    let (pre, det, dec, _) = p.stages().unwrap();
    let input = pre.run(&img.frame()).unwrap();
    let (boxes, scores) = det.run(input).unwrap();
    let mut tips = 0;
    for d in dec.decode(boxes, scores, img.width, img.height).unwrap() {
        let (x, y) = ((d.bbox.x_min + d.bbox.x_max) / 2.0, (d.bbox.y_min + d.bbox.y_max) / 2.0);
        let on = skin_fraction(&img, x, y, 2);
        println!(
            "SSD on handSrc.jpg: {} {:.2} at ({x:.0}, {y:.0}), {:.0}% skin",
            d.class.name(),
            d.score,
            on * 100.0
        );
        if d.class != DetClass::Object {
            tips += 1;
            assert!(on >= 0.6, "a {} off the hand at ({x:.0}, {y:.0})", d.class.name());
        }
    }
    assert!(tips >= 1, "the SSD found no fingertip on the real hand");
}
