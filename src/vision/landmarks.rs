//! The `landmarks` fingertip backend: MediaPipe's hand-landmark model
//! (hand_landmark_lite, Apache-2.0; converted to ONNX and checked against
//! TensorFlow Lite by training/landmarks/setup.sh) on a square crop around
//! the held object. It predicts 21 landmarks of one hand and a presence
//! score; the five fingertips (thumb 4; index, middle, ring, little 8, 12,
//! 16, 20) become fingertip detections in image pixels. The object is the
//! SSD's object box (`vision.landmarks.object_from = "ssd"`, the crop
//! follows it; no box, no object) or a configured fixed box, so the grasp
//! test downstream is the SSD path's.
//!
//! The crop is sampled bilinearly straight from the camera image into the
//! model's input buffer (black outside the image, as MediaPipe pads), turned
//! by a multiple of 90 degrees so the receiver's fingers point up.

use std::path::{Path, PathBuf};

use tract_onnx::prelude::*;

use crate::config::LandmarksConfig;
use crate::domain::PixelBox;

use super::decode::Detection;
use super::{ColorEncoding, ColorFrame, DetClass, VisionError};
use crate::model_file::{ModelError, ModelFile};

/// The model's input side (pixels).
pub const SIDE: usize = 224;
/// Landmarks per hand.
pub const LANDMARKS: usize = 21;
/// The fingertips among the landmarks, thumb first.
pub const TIPS: [(usize, DetClass); 5] = [
    (4, DetClass::Thumb),
    (8, DetClass::Finger),
    (12, DetClass::Finger),
    (16, DetClass::Finger),
    (20, DetClass::Finger),
];

/// How to get the model when it is missing.
pub const MISSING: &str = "not found: the hand-landmark weights are Google's and not shipped; \
    training/landmarks/setup.sh fetches and converts them (about 40 MB from PyPI), or set \
    vision.detector = \"ssd\"";

/// The square region of the image the model sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Crop {
    /// Centre and side, image pixels.
    pub cx: f32,
    pub cy: f32,
    pub side: f32,
    /// Quarter turns counter-clockwise (0..=3) from image to model.
    pub quarter_turns: u8,
}

impl Crop {
    /// A square `scale` times the box's larger side, centred on it.
    pub fn around(b: &PixelBox, scale: f32, rotation_deg: u32) -> Crop {
        let side = scale * (b.x_max - b.x_min).max(b.y_max - b.y_min);
        Crop {
            cx: (b.x_min + b.x_max) / 2.0,
            cy: (b.y_min + b.y_max) / 2.0,
            side,
            quarter_turns: quarter_turns(rotation_deg),
        }
    }

    /// The whole image, letterboxed (for photographs, and the labeller).
    pub fn whole(width: u32, height: u32, rotation_deg: u32) -> Crop {
        Crop {
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
            side: width.max(height) as f32,
            quarter_turns: quarter_turns(rotation_deg),
        }
    }

    /// The image point a model-input point shows (both in pixels, the
    /// model's 0..224 with pixel centres at +0.5).
    pub fn to_image(&self, u: f32, v: f32) -> (f32, f32) {
        let s = self.side / SIDE as f32;
        let (du, dv) = ((u - SIDE as f32 / 2.0) * s, (v - SIDE as f32 / 2.0) * s);
        // The model's view is the image turned counter-clockwise; undo it.
        let (dx, dy) = match self.quarter_turns % 4 {
            0 => (du, dv),
            1 => (-dv, du),
            2 => (-du, -dv),
            _ => (dv, -du),
        };
        (self.cx + dx, self.cy + dy)
    }
}

fn quarter_turns(rotation_deg: u32) -> u8 {
    ((rotation_deg / 90) % 4) as u8
}

/// One hand as the model saw it, in image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hand {
    pub presence: f32,
    pub points: [(f32, f32); LANDMARKS],
}

impl Hand {
    /// Fingertip boxes over the fingertip's pad: half the last finger bone
    /// wide (at least 4 px), so they scale with the hand, centred a quarter
    /// of that bone back from the tip landmark (which sits at the very end
    /// of the finger).
    pub fn tip_detections(&self) -> impl Iterator<Item = Detection> + '_ {
        TIPS.iter().enumerate().map(move |(k, &(i, class))| {
            let (tx, ty) = self.points[i];
            let (px, py) = self.points[i - 1];
            let bone = ((tx - px).powi(2) + (ty - py).powi(2)).sqrt();
            let (x, y) = (tx + 0.25 * (px - tx), ty + 0.25 * (py - ty));
            let half = (0.5 * bone).max(4.0) / 2.0;
            Detection {
                class,
                score: self.presence,
                bbox: PixelBox { x_min: x - half, y_min: y - half, x_max: x + half, y_max: y + half },
                anchor: k as u32,
            }
        })
    }
}

/// The loaded model and its input buffer.
pub struct LandmarkModel {
    state: TypedSimpleState,
    path: PathBuf,
    /// `[1, 3, 224, 224]`, refilled per frame.
    input: Vec<f32>,
}

impl LandmarkModel {
    /// Loads `model`, checking its bytes against its card (`.json` beside
    /// it, written by the setup script) and its interface.
    pub fn load(model: &Path) -> Result<Self, VisionError> {
        let file = ModelFile::new(model, "training/landmarks/setup.sh");
        file.present(MISSING)?;
        let card = crate::model_file::card_path(model);
        let json: serde_json::Value = crate::model_file::read_card(&card)?;
        let sha = json.get("sha256").and_then(|v| v.as_str()).ok_or_else(|| ModelError::CardRefused {
            file: card.clone(),
            field: "sha256".into(),
            message: "missing (re-run training/landmarks/setup.sh)".into(),
        })?;
        file.verify(sha)?;
        let shape = [1, 3, SIDE, SIDE];
        let graph = file.onnx(2..=usize::MAX, "at least two outputs (landmarks, presence)")?;
        let typed = file.optimised(graph, &shape)?;
        for (i, want) in [LANDMARKS * 3, 1].into_iter().enumerate() {
            let (dims, f32_out) = file.output(&typed, i)?;
            let n: Option<usize> = dims.iter().copied().product();
            if n != Some(want) || !f32_out {
                return Err(file
                    .refused(format!("output {i} must hold {want} f32 values, has {dims:?}"))
                    .into());
            }
        }
        let state = file.state(typed)?;
        Ok(LandmarkModel { state, path: model.to_path_buf(), input: vec![0.0; 3 * SIDE * SIDE] })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The hand in `crop` of `frame`.
    pub fn run(&mut self, frame: &ColorFrame, crop: &Crop) -> Result<Hand, VisionError> {
        frame.check()?;
        sample_crop(frame, crop, &mut self.input);
        let err = |e: TractError| ModelError::inference("vision", e);
        let tensor = Tensor::from_shape(&[1, 3, SIDE, SIDE], &self.input).map_err(err)?;
        let outputs = self.state.run(tvec!(tensor.into())).map_err(err)?;
        let view = |i: usize| {
            outputs[i].to_plain_array_view::<f32>().map_err(|e| ModelError::inference("vision", e))
        };
        let (points, presence) = (view(0)?, view(1)?);
        let presence = presence.iter().next().copied().unwrap_or(0.0);
        let mut hand = Hand { presence, points: [(0.0, 0.0); LANDMARKS] };
        // (x, y, z) per landmark; the load checked there are 21. A short
        // output would read NaN and be refused below.
        let mut xyz = points.iter().copied();
        for p in hand.points.iter_mut() {
            let (u, v) = (xyz.next().unwrap_or(f32::NAN), xyz.next().unwrap_or(f32::NAN));
            xyz.next(); // z, relative depth: unused
            *p = crop.to_image(u, v);
        }
        if !presence.is_finite() || hand.points.iter().any(|(x, y)| !x.is_finite() || !y.is_finite()) {
            return Err(
                ModelError::inference("vision", "hand-landmark model gave NaN or infinite values").into()
            );
        }
        Ok(hand)
    }
}

/// Fills `out` (`[3, 224, 224]`, RGB in 0..1) with the crop, bilinear,
/// black outside the image.
fn sample_crop(frame: &ColorFrame, crop: &Crop, out: &mut [f32]) {
    let plane = SIDE * SIDE;
    let (w, h) = (frame.width as i64, frame.height as i64);
    let (ri, bi) = match frame.encoding {
        ColorEncoding::Rgb8 => (0, 2),
        ColorEncoding::Bgr8 => (2, 0),
    };
    let px = |x: i64, y: i64, c: usize| -> f32 {
        if x < 0 || y < 0 || x >= w || y >= h {
            return 0.0;
        }
        f32::from(frame.data[y as usize * frame.step + x as usize * 3 + c])
    };
    for v in 0..SIDE {
        for u in 0..SIDE {
            let (x, y) = crop.to_image(u as f32 + 0.5, v as f32 + 0.5);
            // Pixel centres at +0.5: (x - 0.5) is the continuous index.
            let (fx, fy) = (x - 0.5, y - 0.5);
            let (x0, y0) = (fx.floor() as i64, fy.floor() as i64);
            let (ax, ay) = (fx - x0 as f32, fy - y0 as f32);
            for (k, c) in [ri, 1, bi].into_iter().enumerate() {
                let top = px(x0, y0, c) * (1.0 - ax) + px(x0 + 1, y0, c) * ax;
                let bottom = px(x0, y0 + 1, c) * (1.0 - ax) + px(x0 + 1, y0 + 1, c) * ax;
                out[k * plane + v * SIDE + u] = (top * (1.0 - ay) + bottom * ay) / 255.0;
            }
        }
    }
}

/// The backend as the pipeline runs it: model, crop, threshold. The
/// object around which it crops is the caller's: the SSD's box frame by
/// frame, or the configured one ([`LandmarkFinder::configured_object`]).
pub struct LandmarkFinder {
    model: LandmarkModel,
    object_box: PixelBox,
    crop_scale: f32,
    rotation_deg: u32,
    presence_threshold: f32,
    detections: Vec<Detection>,
}

impl LandmarkFinder {
    pub fn load(config: &LandmarksConfig, base_dir: &Path) -> Result<Self, VisionError> {
        let path =
            if config.model.is_absolute() { config.model.clone() } else { base_dir.join(&config.model) };
        let [x_min, y_min, x_max, y_max] = config.object_box;
        Ok(LandmarkFinder {
            model: LandmarkModel::load(&path)?,
            object_box: PixelBox { x_min, y_min, x_max, y_max },
            crop_scale: config.crop_scale,
            rotation_deg: config.rotation_deg,
            presence_threshold: config.presence_threshold,
            detections: Vec::with_capacity(TIPS.len() + 1),
        })
    }

    pub fn model(&self) -> &LandmarkModel {
        &self.model
    }

    /// The configured object box (given at the configured camera size),
    /// scaled to `frame`'s size, as a detection that is always there.
    pub fn configured_object(&self, frame: &ColorFrame, configured: (u32, u32)) -> Detection {
        let (sx, sy) = (frame.width as f32 / configured.0 as f32, frame.height as f32 / configured.1 as f32);
        let b = &self.object_box;
        let bbox =
            PixelBox { x_min: b.x_min * sx, y_min: b.y_min * sy, x_max: b.x_max * sx, y_max: b.y_max * sy };
        Detection { class: DetClass::Object, score: 1.0, bbox, anchor: 0 }
    }

    /// The object and, when a hand is present in the crop around it, its
    /// five fingertips. No object: no detections, and the model is not run
    /// (the grasp test says "object not seen").
    pub fn detect(
        &mut self,
        frame: &ColorFrame,
        object: Option<Detection>,
    ) -> Result<&[Detection], VisionError> {
        self.detections.clear();
        let Some(object) = object else { return Ok(&self.detections) };
        let crop = Crop::around(&object.bbox, self.crop_scale, self.rotation_deg);
        let hand = self.model.run(frame, &crop)?;
        self.detections.push(object);
        if hand.presence >= self.presence_threshold {
            self.detections.extend(hand.tip_detections());
        }
        Ok(&self.detections)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_points_map_back_through_each_quarter_turn() {
        let b = PixelBox { x_min: 100.0, y_min: 50.0, x_max: 140.0, y_max: 130.0 };
        for deg in [0, 90, 180, 270] {
            let c = Crop::around(&b, 2.0, deg);
            assert_eq!(c.side, 160.0);
            // The model's centre is the box's centre whatever the turn.
            assert_eq!(c.to_image(112.0, 112.0), (120.0, 90.0));
        }
        // Up in the model (v smaller) is, turned 90 ccw, right in the image:
        // fingers pointing right come out pointing up.
        let c = Crop::around(&b, 2.0, 90);
        let (x, y) = c.to_image(112.0, 0.0);
        assert!((x - 200.0).abs() < 1e-3 && (y - 90.0).abs() < 1e-3, "{x} {y}");
        let c = Crop::around(&b, 2.0, 0);
        assert_eq!(c.to_image(0.0, 0.0), (40.0, 10.0));
        let c = Crop::whole(640, 480, 0);
        assert_eq!((c.side, c.to_image(0.0, 0.0)), (640.0, (0.0, -80.0)));
    }

    #[test]
    fn sampling_is_black_outside_the_image_and_keeps_the_channels() {
        // A 4x2 image: red left half, blue right half.
        let mut data = Vec::new();
        for _y in 0..2 {
            for x in 0..4 {
                data.extend_from_slice(if x < 2 { &[255, 0, 0] } else { &[0, 0, 255] });
            }
        }
        let frame = ColorFrame::rgb8(4, 2, &data);
        let mut out = vec![0.0; 3 * SIDE * SIDE];
        sample_crop(&frame, &Crop::whole(4, 2, 0), &mut out);
        let at = |out: &[f32], c: usize, u: usize, v: usize| out[c * SIDE * SIDE + v * SIDE + u];
        // Letterbox: the top quarter is padding.
        assert_eq!((at(&out, 0, 20, 10), at(&out, 2, 20, 10)), (0.0, 0.0));
        assert!(at(&out, 0, 40, 112) > 0.99 && at(&out, 2, 40, 112) < 0.01, "red on the left");
        assert!(at(&out, 2, 180, 112) > 0.99 && at(&out, 0, 180, 112) < 0.01, "blue on the right");
        let bgr = ColorFrame { encoding: ColorEncoding::Bgr8, ..frame };
        sample_crop(&bgr, &Crop::whole(4, 2, 0), &mut out);
        assert!(at(&out, 2, 40, 112) > 0.99, "bgr8 swaps red and blue");
    }

    #[test]
    fn tips_become_boxes_scaled_by_the_last_bone() {
        let mut points = [(0.0, 0.0); LANDMARKS];
        for (i, p) in points.iter_mut().enumerate() {
            *p = (10.0 * i as f32, 0.0);
        }
        let hand = Hand { presence: 0.9, points };
        let d: Vec<_> = hand.tip_detections().collect();
        assert_eq!(d.len(), 5);
        assert_eq!(d[0].class, DetClass::Thumb);
        assert!(d[1..].iter().all(|d| d.class == DetClass::Finger));
        // Thumb tip at x = 40, its last bone 20 px from x = 20: a 10 px box
        // centred at x = 35.
        points[3] = (20.0, 0.0);
        let hand = Hand { presence: 0.9, points };
        let d: Vec<_> = hand.tip_detections().collect();
        assert_eq!((d[0].bbox.x_min, d[0].bbox.x_max, d[0].score), (30.0, 40.0, 0.9));
        // A 10 px bone: a 5 px box.
        assert_eq!(d[1].bbox.x_max - d[1].bbox.x_min, 5.0);
    }

    #[test]
    fn a_missing_model_says_how_to_get_it() {
        let err = LandmarkModel::load(Path::new("/nonexistent/hand_landmark_lite.onnx")).err().unwrap();
        let text = err.to_string();
        assert!(
            text.contains("hand_landmark_lite.onnx") && text.contains("training/landmarks/setup.sh"),
            "{text}"
        );
    }
}
