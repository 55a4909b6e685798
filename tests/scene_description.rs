//! One scene, two renderers: the committed scene description
//! (docs/blender-samples/scene.jsonl, `handover sim images --scene`) and
//! what Blender's Cycles drew from it (training/blender/render_scene.py,
//! which needs bpy, so CI keeps its output, not the renderer). The ray
//! caster draws the same description here, and the two must see one scene:
//! the same solids at the same pixels (label passes), the same boxes in
//! their VOC files, the same depth where both read one.

use std::path::{Path, PathBuf};

use handover::sim::render::description::{self, FrameDescription};
use handover::sim::render::scene::{label_regions, ID_FINGER_TIP, ID_OBJECT, ID_THUMB_TIP};
use handover::sim::render::{render, Camera};
use handover::voc::Voc;

fn samples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/blender-samples")
}

fn png(path: &Path) -> (u32, u32, png::ColorType, png::BitDepth, Vec<u8>) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(file).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, info.color_type, info.bit_depth, buf)
}

fn read_samples() -> (description::Header, Vec<FrameDescription>) {
    let path = samples().join("scene.jsonl");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    description::read(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Intersection over union of two 1-based inclusive pixel boxes.
fn iou(a: [u32; 4], b: [u32; 4]) -> f64 {
    let area = |b: [u32; 4]| f64::from(b[2] + 1 - b[0]) * f64::from(b[3] + 1 - b[1]);
    let (x0, y0, x1, y1) = (a[0].max(b[0]), a[1].max(b[1]), a[2].min(b[2]), a[3].min(b[3]));
    if x1 < x0 || y1 < y0 {
        return 0.0;
    }
    let inter = area([x0, y0, x1, y1]);
    inter / (area(a) + area(b) - inter)
}

#[test]
fn the_committed_description_is_this_builds_schema_and_camera() {
    let (header, frames) = read_samples();
    // Committed as version 1, which this build reads as version 2 without
    // noise walls or distractors.
    assert!((1..=description::VERSION).contains(&header.version), "version {}", header.version);
    let config = handover::config::parse(handover::config::DEFAULT_CONFIG_TOML, "default").unwrap();
    assert_eq!(header.camera.camera(), Camera::from_config(&config.camera), "the default camera");
    assert_eq!(header.hands, "mesh");
    assert_eq!(frames.len(), 3);
    let mesh = frames.iter().flat_map(|f| &f.solids).filter(|s| matches!(s, description::Solid::Mesh { .. }));
    assert!(mesh.count() >= 15, "the mesh hand's triangles, by label");
}

/// Blender's label pass and the ray caster's ID buffer agree on nearly
/// every pixel (they differ only where a capsule's tessellation does),
/// their object and thumb boxes overlap almost wholly, and both find the
/// same finger tips; Blender's depth reads the ray caster's where both read.
#[test]
fn both_renderers_draw_one_scene() {
    let (header, frames) = read_samples();
    let camera = header.camera.camera();
    for (n, f) in frames.iter().enumerate() {
        let scene = f.scene(n + 2).unwrap();
        let ours = render(&scene, &camera, header.seed, f.index);
        let dir = samples().join("cycles");
        let (w, h, colour, bits, labels) = png(&dir.join(format!("labels/{}.png", f.name)));
        assert_eq!(
            (w, h, colour, bits),
            (camera.color.width, camera.color.height, png::ColorType::Grayscale, png::BitDepth::Eight)
        );
        let same = labels.iter().zip(&ours.ids).filter(|(b, o)| u16::from(**b) == **o).count();
        let share = same as f64 / labels.len() as f64;
        assert!(share >= 0.97, "{}: labels agree on {:.1} % of pixels", f.name, 100.0 * share);
        // The boxes, as each renderer's VOC file has them.
        let xml = std::fs::read_to_string(dir.join(format!("images/{}.xml", f.name))).unwrap();
        let blender = Voc::parse(&xml).unwrap();
        let regions = label_regions(&ours);
        let bounds = |id: u16| regions[id as usize].map(|r| r.bounds().map(|v| v + 1));
        let theirs =
            |name: &'static str| blender.objects.iter().filter(move |o| o.name == name).map(|o| o.bndbox);
        let object = theirs("object").next().expect("Blender saw the object");
        assert!(iou(object, bounds(ID_OBJECT).unwrap()) >= 0.9, "{}: object {object:?}", f.name);
        if let (Some(thumb), Some(b)) = (theirs("thumb_tip").next(), bounds(ID_THUMB_TIP)) {
            assert!(iou(thumb, b) >= 0.6, "{}: thumb {thumb:?} vs {b:?}", f.name);
        }
        let min = handover::sim::render::scene::min_tip_pixels(&camera.color);
        let our_fingers =
            (0..4).filter(|d| regions[(ID_FINGER_TIP + d) as usize].is_some_and(|r| r.pixels >= min)).count();
        assert!(our_fingers.abs_diff(theirs("finger_tip").count()) <= 1, "{}: finger tips", f.name);
        // Depth: the same solids at the same range, millimetres.
        let (dw, dh, _, dbits, depth) = png(&dir.join(format!("depth/{}.png", f.name)));
        assert_eq!((dw, dh, dbits), (camera.depth.width, camera.depth.height, png::BitDepth::Sixteen));
        let theirs_mm: Vec<u16> = depth.chunks(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect();
        let both: Vec<f64> = theirs_mm
            .iter()
            .zip(&ours.depth_mm)
            // Near the camera (object, hand, forearm): the backdrop's 1-3 m
            // carry centimetres of each sensor model's z² noise.
            .filter(|(a, b)| **a > 0 && **b > 0 && **b < 800)
            .map(|(a, b)| f64::from(*a) - f64::from(*b))
            .collect();
        let close = both.iter().filter(|d| d.abs() <= 10.0).count() as f64 / both.len().max(1) as f64;
        assert!(
            both.len() > 1000 && close >= 0.95,
            "{}: depth within 1 cm at {:.1} %",
            f.name,
            100.0 * close
        );
    }
}

/// The randomised renders (domain randomisation) keep the labels: their VOC
/// boxes are the plain render's (the geometry is the description's; only
/// materials, lights, camera and distractors change, and a distractor may
/// hide a part, never move it).
#[test]
fn randomised_renders_keep_the_scene_and_change_its_look() {
    let (_, frames) = read_samples();
    for f in &frames {
        let voc = |dir: &str| {
            let path = samples().join(format!("{dir}/images/{}.xml", f.name));
            Voc::parse(&std::fs::read_to_string(&path).unwrap()).unwrap()
        };
        let (plain, randomised) = (voc("cycles"), voc("cycles-randomised"));
        let object = |v: &Voc| v.objects.iter().find(|o| o.name == "object").map(|o| o.bndbox);
        assert!(iou(object(&plain).unwrap(), object(&randomised).unwrap()) >= 0.8, "{}", f.name);
        let image = |dir: &str| png(&samples().join(format!("{dir}/images/{}.png", f.name))).4;
        let (a, b) = (image("cycles"), image("cycles-randomised"));
        let mean_diff =
            a.iter().zip(&b).map(|(x, y)| f64::from(x.abs_diff(*y))).sum::<f64>() / a.len() as f64;
        assert!(
            mean_diff > 5.0,
            "{}: the randomised look differs from the plain one ({mean_diff:.1})",
            f.name
        );
    }
}

/// `sim session --scene` describes every camera frame of the dump, named as
/// the dump's frames are counted (frame_NNNNNN at NNNNNN periods), and
/// `--frames-from` refuses a folder that is not this session's drawing,
/// naming the file, before it writes a dump.
#[test]
fn a_session_describes_every_camera_frame_and_takes_only_its_own_drawing_back() {
    #[path = "common/mod.rs"]
    mod common;
    let dir = tempfile::tempdir().unwrap();
    let (scene, dump) = (dir.path().join("scene"), dir.path().join("session.mcap"));
    let out = common::handover(&[
        "sim",
        "session",
        "--trials",
        "1",
        "--scene",
        scene.to_str().unwrap(),
        "--out",
        dump.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", common::text(&out.stderr));
    let text = std::fs::read_to_string(scene.join("scene.jsonl")).unwrap();
    let (header, frames) = description::read(&text).unwrap();
    assert_eq!((header.hands.as_str(), header.seed), ("capsules", 1));
    // As many as the dump has vision frames (one trial, 3.5 s at 30 fps).
    let config = handover::config::parse(handover::config::DEFAULT_CONFIG_TOML, "default").unwrap();
    let reader = handover::dump::file::DumpReader::open(&dump).unwrap();
    let vision =
        reader.messages().unwrap().filter(|m| m.as_ref().unwrap().topic() == config.topics.vision_verdicts);
    assert_eq!(frames.len(), vision.count());
    assert!((105..=106).contains(&frames.len()));
    for (n, f) in frames.iter().enumerate() {
        assert_eq!((f.index, f.name.clone()), (n as u64, format!("frame_{n:06}")));
        assert!((f.t_s - n as f64 / 30.0).abs() < 1e-6, "whole nanosecond periods");
        assert!(f.scene(n + 2).is_ok());
    }
    assert!(frames.iter().all(|f| f.trial.as_ref().is_some_and(|t| t.index == 0)));

    // A folder without index.csv, and one drawn from another session.
    let other = dir.path().join("other");
    std::fs::create_dir_all(other.join("images")).unwrap();
    let again = dir.path().join("again.mcap");
    let args = |from: &Path| {
        common::handover(&[
            "sim",
            "session",
            "--trials",
            "1",
            "--frames-from",
            from.to_str().unwrap(),
            "--out",
            again.to_str().unwrap(),
        ])
    };
    let out = args(&other);
    assert_ne!(out.status.code(), Some(0));
    assert!(common::text(&out.stderr).contains("other/index.csv"), "{}", common::text(&out.stderr));
    std::fs::write(
        other.join("index.csv"),
        "name,trial,subject,action,time_s,grasped,object\nframe_000000,0,evaluation-29,pull,0.0000,false,bottle\n",
    )
    .unwrap();
    let out = args(&other);
    let err = common::text(&out.stderr);
    assert_ne!(out.status.code(), Some(0));
    assert!(err.contains("index.csv") && err.contains("another session"), "{err}");
    assert!(!again.exists(), "no dump from a folder that is not this session's");
}
