//! MediaPipe as the judge of the rendered hands' realism (`handover sim
//! judge`): its hand-landmark model (trained on photographs of real hands,
//! `vision::landmarks`) looks at the simulator's frames, cropped around the
//! hand as its palm detector would crop them (a square 1.5 times the hand's
//! box, turned so that the fingers point up), and says whether it sees a
//! hand (presence) and where the five fingertips are. Scored against the
//! renderer's ground truth: the share of frames with presence >= 0.5 and
//! the median pixel error of the visible fingertips, over frames whose hand
//! is unoccluded (80 % or more of its silhouette shows: the receiving hand
//! comes from beyond the object, which often hides the palm while every
//! fingertip shows), per action and per skin tone. A tool: it joins the
//! simulator and a model.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::config::{Config, SubjectGroup};
use crate::domain::{ActionClass, PixelBox};
use crate::sim::images::{session_frames, Sheet};
use crate::sim::receiver::Subject;
use crate::sim::render::scene::{
    ground_truth, label_regions, tip_digit, GroundTruth, HandLook, HandModel, ObjectChoice, Renderer, ID_HAND,
};
use crate::sim::render::{render, silhouette_pixels, Camera, Frame, Scene, Shape};
use crate::sim::session::Session;
use crate::vision::landmarks::{Crop, LandmarkModel, TIPS};
use crate::vision::{ColorFrame, VisionError};

/// Presence at or above this is "a hand" (MediaPipe's own default).
pub const PRESENCE: f32 = 0.5;

/// Which frames to judge.
#[derive(Clone, Copy, Debug)]
pub struct JudgeOptions {
    pub hands: HandLook,
    pub subjects: SubjectGroup,
    pub repeats: u32,
    pub seed: u64,
    /// Every K-th frame of the session at the vision rate.
    pub every: u64,
    /// Leave the object out of the rendered frames (the hand as posed,
    /// nothing in front of it).
    pub without_object: bool,
    /// Frames kept for the contact sheet (0: none): the first of each
    /// action with four or more tips clear (for pull, pull-up, push and
    /// hold, once the hand holds the object).
    pub sheet: usize,
}

/// A judged frame kept for the contact sheet.
#[derive(Clone, Debug)]
pub struct SheetFrame {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    /// The visible fingertips' true points (pixels), thumb flagged.
    pub truth: Vec<(f64, f64, bool)>,
    /// MediaPipe's five fingertips (thumb first) and its presence.
    pub judged: [(f32, f32); 5],
    pub presence: f32,
}

/// Frames judged and what the model said of them.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Tally {
    pub frames: u32,
    pub present: u32,
    /// Pixel errors of the visible fingertips on frames with a hand present.
    #[serde(skip)]
    pub tip_errors_px: Vec<f64>,
}

impl Tally {
    fn add(&mut self, present: bool, errors: &[f64]) {
        self.frames += 1;
        if present {
            self.present += 1;
            self.tip_errors_px.extend_from_slice(errors);
        }
    }

    /// Share of frames with presence >= 0.5.
    pub fn presence_share(&self) -> f64 {
        if self.frames == 0 {
            0.0
        } else {
            f64::from(self.present) / f64::from(self.frames)
        }
    }

    pub fn median_tip_error_px(&self) -> Option<f64> {
        crate::stats::percentile(&crate::stats::sorted(self.tip_errors_px.clone()), 0.5)
    }
}

/// The judge's figures.
#[derive(Clone, Debug, Serialize)]
pub struct JudgeReport {
    /// The landmark model's file name.
    pub model: String,
    pub hands: &'static str,
    /// Rendered without the object.
    pub without_object: bool,
    /// Every frame with a hand in view (three or more tips visible, any occlusion).
    pub in_view: Tally,
    /// Frames with four or more tips visible, none difficult (the hand's
    /// palm may still be hidden behind the object).
    pub tips_clear: Tally,
    /// Frames whose hand holds the object (the ground truth's grasp): what
    /// the landmarks backend must see for a release.
    pub holding: Tally,
    /// Frames whose hand shows less than [`UNOCCLUDED_SHOWN`] of itself.
    pub occluded: Tally,
    /// Frames whose hand shows at least [`UNOCCLUDED_SHOWN`] of its
    /// silhouette: the targets' denominator; the rows below split it.
    pub unoccluded: Tally,
    pub per_action: BTreeMap<&'static str, Tally>,
    /// By skin tone, 0 (lightest) to 5 (darkest).
    pub per_tone: BTreeMap<usize, Tally>,
    /// By the receiving hand: "left", "right".
    pub per_hand: BTreeMap<&'static str, Tally>,
    /// Every frame in view by the share of the hand shown, in fifths:
    /// 0 (under 20 %) to 4 (80 % or more).
    pub per_shown: BTreeMap<u8, Tally>,
    /// Frames for [`contact_sheet`].
    #[serde(skip)]
    pub sheet: Vec<SheetFrame>,
}

impl JudgeReport {
    /// The table `handover sim judge` prints.
    pub fn text(&self) -> String {
        let row = |name: &str, t: &Tally| {
            let err = t.median_tip_error_px().map_or("-".to_string(), |e| format!("{e:.1}"));
            format!("{name:<22} {:>6} {:>8.1}% {:>10}\n", t.frames, 100.0 * t.presence_share(), err)
        };
        let mut s = format!(
            "MediaPipe {} on {} hands{} (presence >= {PRESENCE}; tip error: median px, visible tips)\n",
            self.model,
            self.hands,
            if self.without_object { ", the object left out" } else { "" }
        );
        s += &format!("{:<22} {:>6} {:>9} {:>10}\n", "frames", "n", "presence", "tip error");
        s += &row("hand in view", &self.in_view);
        s += &row("4+ tips clear", &self.tips_clear);
        s += &row("hand holds the object", &self.holding);
        s += &row("hand < 80% shown", &self.occluded);
        s += &row("hand unoccluded", &self.unoccluded);
        for (a, t) in &self.per_action {
            s += &row(&format!("  action {a}"), t);
        }
        for (tone, t) in &self.per_tone {
            s += &row(&format!("  skin tone {tone}"), t);
        }
        for (side, t) in &self.per_hand {
            s += &row(&format!("  {side} hand"), t);
        }
        for (fifth, t) in &self.per_shown {
            let (lo, hi) = (20 * u32::from(*fifth), 20 * u32::from(*fifth) + 20);
            s += &row(&format!("hand {lo}-{}% shown", hi.min(100)), t);
        }
        s
    }
}

/// A hand is unoccluded when the frame shows at least this share of its
/// silhouette (palm, fingers and thumb).
pub const UNOCCLUDED_SHOWN: f64 = 0.8;

/// The labels of the hand's own pixels (palm, fingers, thumb; not the forearm).
fn is_hand(id: u16) -> bool {
    id == ID_HAND || tip_digit(id).is_some()
}

/// The share of the hand's silhouette that the frame shows: its visible
/// pixels in the ID buffer over the pixels it would cover with nothing in
/// the way. The receiving hand comes from beyond the object, so the object
/// often hides its palm while every fingertip shows.
pub fn hand_shown(scene: &Scene, frame: &Frame) -> f64 {
    let shapes: Vec<Shape> = scene.prims.iter().filter(|p| is_hand(p.id)).map(|p| p.shape).collect();
    let whole = silhouette_pixels(&frame.camera.color, &shapes);
    let seen = frame.ids.iter().filter(|&&id| is_hand(id)).count();
    if whole == 0 {
        0.0
    } else {
        (seen as f64 / f64::from(whole)).min(1.0)
    }
}

/// The bounding box of the hand's pixels (palm, fingers, thumb; not the
/// forearm) in the ID buffer.
fn hand_box(frame: &Frame) -> Option<PixelBox> {
    let regions = label_regions(frame);
    let hand = (0..regions.len()).filter(|&id| u16::try_from(id).is_ok_and(is_hand));
    let r = hand.filter_map(|id| regions[id]).reduce(|a, b| a.union(&b))?;
    let f = |v: u32| v as f32;
    Some(PixelBox { x_min: f(r.xmin), y_min: f(r.ymin), x_max: f(r.xmax), y_max: f(r.ymax) })
}

/// The crop a palm detector would hand the landmark model: 1.5 times the
/// hand's box, turned so that the fingers (box centre to the tips' mean)
/// point up.
pub fn hand_crop(frame: &Frame, gt: &GroundTruth) -> Option<Crop> {
    let b = hand_box(frame)?;
    let k = frame.camera.color;
    let tips: Vec<(f64, f64)> = gt.tips.iter().filter_map(|t| k.project(&t.point)).collect();
    if tips.is_empty() {
        return None;
    }
    let n = tips.len() as f64;
    let (tx, ty) = (tips.iter().map(|t| t.0).sum::<f64>() / n, tips.iter().map(|t| t.1).sum::<f64>() / n);
    let (dx, dy) = (tx - f64::from(b.x_min + b.x_max) / 2.0, ty - f64::from(b.y_min + b.y_max) / 2.0);
    // Quarter turns counter-clockwise that bring the fingers' direction up.
    let rotation = if dx.abs() > dy.abs() {
        if dx > 0.0 {
            90
        } else {
            270
        }
    } else if dy < 0.0 {
        0
    } else {
        180
    };
    // 1.5 and fingers up were the best of 1.2/1.5/2.0/2.6 and the four
    // quarter turns on the mesh hands (2026-12-18, every 30th frame).
    Some(Crop::around(&b, 1.5, rotation))
}

/// Why the judge could not judge.
#[derive(Debug, thiserror::Error)]
pub enum JudgeError {
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    #[error(transparent)]
    Vision(#[from] VisionError),
}

/// Judges the frames of a simulated session with `model`.
pub fn judge(
    config: &Config,
    model: &mut LandmarkModel,
    o: &JudgeOptions,
) -> Result<JudgeReport, JudgeError> {
    let subjects = Subject::group(o.subjects);
    let session = Session::new(&subjects, o.repeats, config.object.mass_kg, o.seed)
        .map_err(crate::sim::SimError::from)?;
    let camera = Camera::from_config(&config.camera);
    let renderer = Renderer {
        hands: o.hands,
        without_object: o.without_object,
        ..Renderer::new(camera, o.seed, ObjectChoice::PerTrial, config.object.mass_kg)
    };
    let hands = match o.hands {
        HandLook::Capsules => "capsule",
        HandLook::Mesh => "mesh",
    };
    let model_name = model.path().file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let mut report = JudgeReport {
        model: model_name,
        hands,
        without_object: o.without_object,
        in_view: Tally::default(),
        tips_clear: Tally::default(),
        holding: Tally::default(),
        occluded: Tally::default(),
        unoccluded: Tally::default(),
        per_action: BTreeMap::new(),
        per_tone: BTreeMap::new(),
        per_hand: BTreeMap::new(),
        per_shown: BTreeMap::new(),
        sheet: Vec::new(),
    };
    // Which actions the sheet holds already.
    let mut sheet_seen = std::collections::BTreeSet::new();
    for f in session_frames(&session, config.vision.rate_hz, o.every) {
        let Some(trial) = f.trial else { continue };
        let (scene, truth) = renderer.scene(Some(trial), f.t_s, f.index);
        let frame = render(&scene, &renderer.camera, renderer.seed, f.index);
        let gt = ground_truth(&frame, &truth);
        let visible: Vec<_> = gt.tips.iter().filter(|t| t.bbox.is_some()).collect();
        if visible.len() < 3 {
            continue;
        }
        let shown = hand_shown(&scene, &frame);
        let Some(crop) = hand_crop(&frame, &gt) else { continue };
        let k = frame.camera.color;
        let image = ColorFrame::rgb8(k.width, k.height, &frame.rgb);
        let hand = model.run(&image, &crop)?;
        let present = hand.presence >= PRESENCE;
        let errors: Vec<f64> = visible
            .iter()
            .filter_map(|t| {
                let (u, v) = k.project(&t.point)?;
                let (x, y) = hand.points[TIPS[t.digit].0];
                Some((f64::from(x) - u).hypot(f64::from(y) - v))
            })
            .collect();
        report.in_view.add(present, &errors);
        if gt.grasped {
            report.holding.add(present, &errors);
        }
        report.per_shown.entry((shown * 5.0).floor().min(4.0) as u8).or_default().add(present, &errors);
        let tips_clear = visible.len() >= 4 && visible.iter().all(|t| !t.difficult());
        if tips_clear {
            report.tips_clear.add(present, &errors);
            // A grasping action's frame once the hand holds the object.
            let grasping = trial.action.is_receiving() || trial.action == ActionClass::Push;
            let wanted = !grasping || gt.grasped;
            if wanted && report.sheet.len() < o.sheet && sheet_seen.insert(trial.action.name()) {
                report.sheet.push(SheetFrame {
                    width: k.width,
                    height: k.height,
                    rgb: frame.rgb.clone(),
                    truth: visible
                        .iter()
                        .filter_map(|t| k.project(&t.point).map(|(u, v)| (u, v, t.digit == 0)))
                        .collect(),
                    judged: std::array::from_fn(|i| hand.points[TIPS[i].0]),
                    presence: hand.presence,
                });
            }
        }
        if shown < UNOCCLUDED_SHOWN {
            report.occluded.add(present, &errors);
        } else {
            report.unoccluded.add(present, &errors);
            report.per_action.entry(trial.action.name()).or_default().add(present, &errors);
            let model = HandModel::of(&trial.subject);
            report.per_tone.entry(model.tone).or_default().add(present, &errors);
            // Only the mesh look draws right hands.
            let side = if o.hands == HandLook::Mesh && model.right_handed { "right" } else { "left" };
            report.per_hand.entry(side).or_default().add(present, &errors);
        }
    }
    Ok(report)
}

/// The kept frames as a grid, each drawn at twice its size, `cols` wide:
/// the true fingertips as crosses (thumb red, fingers green), MediaPipe's
/// as rings (yellow where it saw a hand, presence >= 0.5; magenta where it
/// did not, its guess all the same). RGB bytes, width, height.
pub fn contact_sheet(frames: &[SheetFrame], cols: usize) -> Option<(u32, u32, Vec<u8>)> {
    const SCALE: usize = 2;
    let first = frames.first()?;
    let (w, h) = (first.width, first.height);
    let mut sheet = Sheet::new(w as usize * SCALE, h as usize * SCALE, frames.len(), cols, 6);
    let s = SCALE as f64;
    for (n, f) in frames.iter().enumerate() {
        if (f.width, f.height) != (w, h) {
            continue;
        }
        sheet.blit(n, &f.rgb, SCALE);
        let mut put = |x: f64, y: f64, c: [u8; 3]| sheet.put(n, x.round() as i64, y.round() as i64, c);
        for &(u, v, thumb) in &f.truth {
            let c = if thumb { [255, 30, 30] } else { [30, 230, 30] };
            for d in -5..=5 {
                put(u * s + f64::from(d), v * s, c);
                put(u * s, v * s + f64::from(d), c);
            }
        }
        let ring = if f.presence >= PRESENCE { [255, 230, 0] } else { [230, 0, 230] };
        for &(x, y) in &f.judged {
            for k in 0..32 {
                let a = f64::from(k) * std::f64::consts::TAU / 32.0;
                put(f64::from(x) * s + 5.0 * a.cos(), f64::from(y) * s + 5.0 * a.sin(), ring);
            }
        }
    }
    Some(sheet.into_parts())
}
