//! The SSD's raw outputs -> detections in camera-image pixels: center_size
//! box decoding with the card's anchors and variances, softmax over the
//! classes, a score threshold, per-class greedy NMS and a cap on the count.
//!
//! Candidates and kept detections live in buffers sized at construction
//! (every anchor x every foreground class), and sorting is unstable (in
//! place), so a frame allocates nothing.

use crate::domain::PixelBox;

use super::{DetClass, VisionError};

/// Thresholds of the decoding (the `[vision]` section).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecodeParams {
    /// Keep a class at an anchor when its softmax probability is >= this.
    pub score_threshold: f32,
    /// Suppress a box whose IoU with a kept box of its class is > this.
    pub nms_iou: f32,
    /// Most detections kept, all classes together, best first.
    pub max_detections: usize,
}

/// One detection, in camera-image pixels (edges: pixel i spans [i, i + 1)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    pub class: DetClass,
    pub score: f32,
    pub bbox: PixelBox,
    /// The anchor it came from (ties between equal scores break on it).
    pub anchor: u32,
}

/// Decodes one anchor's deltas `(dx, dy, dw, dh)` to a normalised
/// `(x_min, y_min, x_max, y_max)` box, as torchvision's SSD box coder.
pub fn decode_box(anchor: &[f32; 4], delta: &[f32], variances: &[f32; 4]) -> [f32; 4] {
    let [acx, acy, aw, ah] = *anchor;
    let cx = acx + delta[0] * variances[0] * aw;
    let cy = acy + delta[1] * variances[1] * ah;
    let w = aw * (delta[2] * variances[2]).exp();
    let h = ah * (delta[3] * variances[3]).exp();
    [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0]
}

/// Intersection over union; 0 for empty or degenerate boxes.
pub fn iou(a: &PixelBox, b: &PixelBox) -> f32 {
    let iw = a.x_max.min(b.x_max) - a.x_min.max(b.x_min);
    let ih = a.y_max.min(b.y_max) - a.y_min.max(b.y_min);
    // NaN fails too.
    let overlap = iw > 0.0 && ih > 0.0;
    if !overlap {
        return 0.0;
    }
    let inter = iw * ih;
    let area = |p: &PixelBox| (p.x_max - p.x_min) * (p.y_max - p.y_min);
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Best first; equal scores by anchor, then class, so the order is total.
fn order(a: &Detection, b: &Detection) -> std::cmp::Ordering {
    b.score.total_cmp(&a.score).then(a.anchor.cmp(&b.anchor)).then(a.class.index().cmp(&b.class.index()))
}

/// Greedy per-class NMS of `candidates` (sorted here, best first) into
/// `kept`: a box survives when no better box of its class overlaps it by
/// more than `iou_threshold`; at most `max` survive. Boxes of different
/// classes never suppress each other. `kept` must have room for `max`.
pub fn nms(candidates: &mut [Detection], iou_threshold: f32, max: usize, kept: &mut Vec<Detection>) {
    kept.clear();
    candidates.sort_unstable_by(order);
    for c in candidates.iter() {
        if kept.len() >= max {
            break;
        }
        let suppressed = kept.iter().any(|k| k.class == c.class && iou(&k.bbox, &c.bbox) > iou_threshold);
        if !suppressed {
            kept.push(*c);
        }
    }
}

/// The decoder of one model: its anchors, variances and buffers.
pub struct Decoder {
    anchors: Vec<[f32; 4]>,
    variances: [f32; 4],
    params: DecodeParams,
    candidates: Vec<Detection>,
    kept: Vec<Detection>,
}

const CLASSES: usize = DetClass::COUNT_WITH_BACKGROUND;

impl Decoder {
    pub fn new(anchors: Vec<[f32; 4]>, variances: [f32; 4], params: DecodeParams) -> Self {
        let n = anchors.len() * (CLASSES - 1);
        Decoder {
            candidates: Vec::with_capacity(n),
            kept: Vec::with_capacity(params.max_detections.min(n)),
            anchors,
            variances,
            params,
        }
    }

    pub fn params(&self) -> DecodeParams {
        self.params
    }

    pub fn anchor_count(&self) -> usize {
        self.anchors.len()
    }

    /// Decodes `boxes` `[A, 4]` deltas and `scores` `[A, C]` logits (both
    /// row-major) to detections in a `width` x `height` camera image.
    /// Non-finite logits or boxes drop that anchor; they never panic.
    pub fn decode(
        &mut self,
        boxes: &[f32],
        scores: &[f32],
        width: u32,
        height: u32,
    ) -> Result<&[Detection], VisionError> {
        let a = self.anchors.len();
        if boxes.len() != a * 4 || scores.len() != a * CLASSES {
            let message = format!(
                "outputs hold {} box and {} score values; the card's {a} anchors need {} and {}",
                boxes.len(),
                scores.len(),
                a * 4,
                a * CLASSES
            );
            return Err(crate::model_file::ModelError::Inference { model: "vision", message }.into());
        }
        let (sw, sh) = (width as f32, height as f32);
        // p_c >= t needs exp(l_j - l_c) <= 1 / t for every class j, so a
        // class whose logit trails the best by more than ln(1 / t) cannot
        // pass: most anchors (confident background) end here without exp.
        let margin = (1.0 / self.params.score_threshold).ln();
        self.candidates.clear();
        for (k, anchor) in self.anchors.iter().enumerate() {
            let mut p = [0.0f32; CLASSES];
            p.copy_from_slice(&scores[k * CLASSES..(k + 1) * CLASSES]);
            let best = p.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            // Written so that NaN goes on to the softmax (and fails there).
            let hopeless = p[1..].iter().all(|&l| best - l > margin);
            if hopeless {
                continue;
            }
            softmax(&mut p);
            let mut bbox = None;
            for (ci, &score) in p.iter().enumerate().skip(1) {
                // Written so that NaN fails.
                let passes = score >= self.params.score_threshold;
                if !passes {
                    continue;
                }
                let b = *bbox.get_or_insert_with(|| {
                    let n = decode_box(anchor, &boxes[k * 4..k * 4 + 4], &self.variances);
                    PixelBox { x_min: n[0] * sw, y_min: n[1] * sh, x_max: n[2] * sw, y_max: n[3] * sh }
                });
                let finite = [b.x_min, b.y_min, b.x_max, b.y_max].iter().all(|v| v.is_finite());
                let Some(class) = DetClass::from_index(ci) else { continue };
                if finite {
                    self.candidates.push(Detection { class, score, bbox: b, anchor: k as u32 });
                }
            }
        }
        nms(&mut self.candidates, self.params.nms_iou, self.params.max_detections, &mut self.kept);
        Ok(&self.kept)
    }
}

/// In place; a row with a NaN stays NaN (and then fails every threshold).
/// A term below exp(-87) (1.6e-38, the smallest normal f32) is 0: subnormal
/// floats run about a hundred times slower on x86, and a probability that
/// small is 0 for every threshold.
fn softmax(v: &mut [f32; CLASSES]) {
    let max = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for x in v.iter_mut() {
        let d = *x - max;
        // Written so that NaN stays NaN.
        *x = if d < -87.0 { 0.0 } else { d.exp() };
        sum += *x;
    }
    for x in v.iter_mut() {
        *x /= sum;
    }
}
