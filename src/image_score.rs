//! `handover sim score`: the controller's vision path on image sets, scored
//! against their labels. A set is a folder as `handover sim images` or the
//! second renderer (training/blender/render_scene.py) writes it:
//! images/NAME.png and NAME.xml (VOC), depth/NAME.png (16-bit mm) and
//! index.csv (each frame's trial and ground-truth grasp). Per set: AP@0.5 per
//! class (every detection down to a score of 0.05, VOC's all-point
//! interpolation, difficult boxes neither hits nor misses), the share of
//! grasped frames in which the SSD finds the thumb and two finger tips (at
//! the configured score threshold), and the grasp verdict's precision and
//! recall against the ground truth (each frame on its own: the plane test,
//! the frame fed twice so that the motion check sees a still hand). This is how a detector is measured on
//! a renderer it never saw (the leave-renderer-out rows).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::config::Config;
use crate::domain::PixelBox;
use crate::sim::images::{read_depth_png, read_rgb_png, ImagesError};
use crate::time::Timestamp;
use crate::vision::decode::{DecodeParams, Decoder, Detection};
use crate::vision::{ColorFrame, DepthFrame, DetClass, VisionError, VisionPipeline};
use crate::voc::Voc;

/// Why a set cannot be scored; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum ScoreError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
    #[error(transparent)]
    Vision(#[from] VisionError),
    #[error(transparent)]
    Images(#[from] ImagesError),
}

/// One set's scores.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct SetScore {
    pub name: String,
    pub frames: usize,
    pub grasped_frames: usize,
    /// AP@0.5 of thumb_tip, finger_tip, object.
    pub ap50: [f64; 3],
    /// Grasped frames in which the thumb and at least two finger tips are
    /// detected (score >= the configured threshold).
    pub tips_found_in_grasps: f64,
    /// Frames the vision path calls grasped that are, and grasped frames it calls so.
    pub grasp_precision: f64,
    pub grasp_recall: f64,
    /// Frames in which the object is detected.
    pub object_found: f64,
}

const CLASSES: [(DetClass, &str); 3] =
    [(DetClass::Thumb, "thumb_tip"), (DetClass::Finger, "finger_tip"), (DetClass::Object, "object")];

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ScoreError + '_ {
    move |source| ScoreError::Io { path: path.to_path_buf(), source }
}

fn format(path: &Path, message: impl Into<String>) -> ScoreError {
    ScoreError::Format { path: path.to_path_buf(), message: message.into() }
}

/// The `(name, grasped)` rows of a set's index.csv.
fn index(dir: &Path) -> Result<Vec<(String, bool)>, ScoreError> {
    let path = dir.join("index.csv");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header.iter().position(|h| *h == name).ok_or_else(|| format(&path, format!("no column {name:?}")))
    };
    let (n, g) = (col("name")?, col("grasped")?);
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            match (f.get(n), f.get(g)) {
                (Some(name), Some(&"true")) => Ok((name.to_string(), true)),
                (Some(name), Some(&"false")) => Ok((name.to_string(), false)),
                _ => Err(format(&path, format!("line {}: no name or grasped (true/false)", i + 2))),
            }
        })
        .collect()
}

/// VOC's 1-based inclusive pixels as the detector's pixel-edge box.
fn voc_box(b: [u32; 4]) -> PixelBox {
    PixelBox { x_min: b[0] as f32 - 1.0, y_min: b[1] as f32 - 1.0, x_max: b[2] as f32, y_max: b[3] as f32 }
}

fn iou(a: &PixelBox, b: &PixelBox) -> f32 {
    let w = (a.x_max.min(b.x_max) - a.x_min.max(b.x_min)).max(0.0);
    let h = (a.y_max.min(b.y_max) - a.y_min.max(b.y_min)).max(0.0);
    let inter = w * h;
    let area = |p: &PixelBox| (p.x_max - p.x_min).max(0.0) * (p.y_max - p.y_min).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// VOC's all-point AP from (score, hit) pairs over `positives` boxes.
fn average_precision(mut scored: Vec<(f32, bool)>, positives: usize) -> f64 {
    if positives == 0 {
        return f64::NAN;
    }
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut tp, mut fp) = (0.0, 0.0);
    let mut curve = Vec::with_capacity(scored.len());
    for (_, hit) in &scored {
        if *hit {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        curve.push((tp / positives as f64, tp / (tp + fp)));
    }
    // Precision made monotone from the right, summed over recall steps.
    let mut ap = 0.0;
    let mut last_recall = 0.0;
    for i in 0..curve.len() {
        let best = curve[i..].iter().map(|c| c.1).fold(0.0, f64::max);
        ap += (curve[i].0 - last_recall) * best;
        last_recall = curve[i].0;
    }
    ap
}

/// Matches one frame's detections of one class to its labelled boxes,
/// VOC's way: by score, each box at most once at IoU >= 0.5; a match to a
/// difficult box is neither a hit nor a miss.
fn match_frame(dets: &[&Detection], truth: &[(PixelBox, bool)], out: &mut Vec<(f32, bool)>) -> usize {
    let mut taken = vec![false; truth.len()];
    let mut order: Vec<&&Detection> = dets.iter().collect();
    order.sort_by(|a, b| b.score.total_cmp(&a.score));
    for d in order {
        let best = truth
            .iter()
            .enumerate()
            .map(|(i, (b, _))| (i, iou(&d.bbox, b)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .filter(|(_, o)| *o >= 0.5);
        match best {
            Some((i, _)) if truth[i].1 => {}
            Some((i, _)) if !taken[i] => {
                taken[i] = true;
                out.push((d.score, true));
            }
            _ => out.push((d.score, false)),
        }
    }
    truth.iter().filter(|(_, difficult)| !difficult).count()
}

/// Scores the set in `dir` with the configuration's vision path.
pub fn score_set(config: &Config, base_dir: &Path, dir: &Path) -> Result<SetScore, ScoreError> {
    let mut config = config.clone();
    // Frames of a set are unrelated: none is a frozen repeat of the last.
    config.vision.frozen_frames = 0;
    let threshold = config.vision.score_threshold;
    let frames = index(dir)?;
    let mut scored: [Vec<(f32, bool)>; 3] = Default::default();
    let mut positives = [0usize; 3];
    let (mut grasped, mut tips_found, mut called, mut called_right, mut object_found) = (0, 0, 0, 0, 0);
    let mut decoder: Option<Decoder> = None;
    let mut pipeline = VisionPipeline::load(&config, base_dir)?;
    for (n, (name, truly_grasped)) in frames.iter().enumerate() {
        let (w, h, rgb) = read_rgb_png(&dir.join(format!("images/{name}.png")))?;
        let (dw, dh, depth_mm) = read_depth_png(&dir.join(format!("depth/{name}.png")))?;
        let depth_le: Vec<u8> = depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect();
        let xml_path = dir.join(format!("images/{name}.xml"));
        let xml = std::fs::read_to_string(&xml_path).map_err(io(&xml_path))?;
        let voc = Voc::parse(&xml).map_err(|e| format(&xml_path, e.to_string()))?;
        let color = ColorFrame::rgb8(w, h, &rgb);
        let depth = DepthFrame::mono16_le(dw, dh, &depth_le);
        // Each frame twice, 100 ms apart and 10 s after the last frame's:
        // a still hand to the grasp test's motion check, so the verdict is
        // the frame's own (the paper's plane test), never another frame's.
        let t = Timestamp::from_millis(10_000 * (n as u64 + 1));
        pipeline.process(&color, &depth, t)?;
        let verdict =
            pipeline.process(&color, &depth, t.saturating_add(std::time::Duration::from_millis(100)))?;
        // Every detection down to 0.05 for the precision-recall curves.
        let (pre, detector, _, _) = pipeline
            .stages()
            .ok_or_else(|| format(dir, "the score needs the SSD backend ([vision] detector)"))?;
        let input = pre.run(&color)?.to_vec();
        let (boxes, scores) = detector.run(&input)?;
        let (boxes, scores) = (boxes.to_vec(), scores.to_vec());
        let dec = decoder.get_or_insert_with(|| {
            let card = detector.card();
            let params =
                DecodeParams { score_threshold: 0.05, nms_iou: config.vision.nms_iou, max_detections: 50 };
            Decoder::new(card.anchor_rows(), card.variance_array(), params)
        });
        let dets = dec.decode(&boxes, &scores, w, h)?.to_vec();
        for (k, (class, label)) in CLASSES.iter().enumerate() {
            let of: Vec<&Detection> = dets.iter().filter(|d| d.class == *class).collect();
            let truth: Vec<(PixelBox, bool)> = voc
                .objects
                .iter()
                .filter(|o| o.name == *label)
                .map(|o| (voc_box(o.bndbox), o.difficult))
                .collect();
            positives[k] += match_frame(&of, &truth, &mut scored[k]);
        }
        let found = |c: DetClass| dets.iter().filter(|d| d.class == c && d.score >= threshold).count();
        if found(DetClass::Object) > 0 {
            object_found += 1;
        }
        if *truly_grasped {
            grasped += 1;
            if found(DetClass::Thumb) >= 1 && found(DetClass::Finger) >= 2 {
                tips_found += 1;
            }
        }
        if verdict.grasped {
            called += 1;
            called_right += usize::from(*truly_grasped);
        }
    }
    let share = |a: usize, b: usize| if b == 0 { f64::NAN } else { a as f64 / b as f64 };
    let ap50 = [0, 1, 2].map(|k| average_precision(std::mem::take(&mut scored[k]), positives[k]));
    Ok(SetScore {
        name: dir.display().to_string(),
        frames: frames.len(),
        grasped_frames: grasped,
        ap50,
        tips_found_in_grasps: share(tips_found, grasped),
        grasp_precision: share(called_right, called),
        grasp_recall: share(called_right, grasped),
        object_found: share(object_found, frames.len()),
    })
}

/// The scores as a Markdown table, one row a set.
pub fn table(model: &str, sets: &[SetScore]) -> String {
    let mut s = format!(
        "model {model}\n\n| set | frames | grasped | AP@0.5 thumb | AP@0.5 finger | AP@0.5 object | thumb + 2 tips found in grasps | grasp precision | grasp recall |\n|---|---|---|---|---|---|---|---|---|\n"
    );
    let pct = |v: f64| if v.is_nan() { "-".to_string() } else { format!("{:.1} %", 100.0 * v) };
    for r in sets {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.3} | {:.3} | {:.3} | {} | {} | {} |",
            r.name,
            r.frames,
            r.grasped_frames,
            r.ap50[0],
            r.ap50[1],
            r.ap50[2],
            pct(r.tips_found_in_grasps),
            pct(r.grasp_precision),
            pct(r.grasp_recall)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn average_precision_is_vocs_all_point_area() {
        // Two boxes; hits at ranks 1 and 3: recall 0.5 at precision 1, then 1.0 at 2/3.
        let ap = average_precision(vec![(0.9, true), (0.8, false), (0.7, true)], 2);
        assert!((ap - (0.5 * 1.0 + 0.5 * 2.0 / 3.0)).abs() < 1e-12, "{ap}");
        assert_eq!(average_precision(vec![(0.9, false)], 1), 0.0);
        assert!(average_precision(vec![], 0).is_nan());
    }

    #[test]
    fn a_box_is_matched_once_and_difficult_ones_do_not_count() {
        let b = |x: f32| PixelBox { x_min: x, y_min: 0.0, x_max: x + 10.0, y_max: 10.0 };
        let det = |x: f32, score: f32| Detection { class: DetClass::Finger, score, bbox: b(x), anchor: 0 };
        let (d1, d2, d3) = (det(0.0, 0.9), det(1.0, 0.8), det(50.0, 0.7));
        let mut out = vec![];
        let positives = match_frame(&[&d2, &d1, &d3], &[(b(0.0), false), (b(50.0), true)], &mut out);
        assert_eq!(positives, 1);
        // The best-scored takes the box, the second is a duplicate, the third hit a difficult box.
        assert_eq!(out, vec![(0.9, true), (0.8, false)]);
    }
}
