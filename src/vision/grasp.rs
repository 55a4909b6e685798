//! The paper's grasp test on detections: the object's front plane is its
//! box's robust depth, the back plane that plus `[object] depth_extent_m`;
//! the object counts as grasped when at least 3 fingertips, the thumb among
//! them, lie between the planes (± `[object] plane_tolerance_m`) and beside
//! the object in the image.
//!
//! "Beside" = the tip box's centre lies inside the object's box widened on
//! each side by [`LATERAL_MARGIN`] of its width (left and right) and of its
//! height (top and bottom): wrapping fingers sit on the object's sides, a
//! finger's width or two outside its silhouette, while a hand elsewhere in
//! the image at the same depth is not holding it.

use crate::camera::Intrinsics;
use crate::config::ObjectConfig;
use crate::domain::{Fingertip, FingertipClass, PixelBox, VisionVerdict};
use crate::time::Timestamp;

use super::decode::Detection;
use super::depth::{box_centre_px, deproject, DepthEstimator};
use super::{DepthFrame, DetClass, VisionError};

/// How far beside the object's box a fingertip's centre may be, as a
/// fraction of the box's width (horizontally) and height (vertically).
pub const LATERAL_MARGIN: f32 = 0.5;

/// Fingertips needed, the thumb among them (the paper's rule).
pub const MIN_TIPS: usize = 3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspParams {
    /// Back plane = front plane + this (m).
    pub depth_extent_m: f32,
    /// Slack around both planes (m).
    pub plane_tolerance_m: f32,
    /// See [`LATERAL_MARGIN`].
    pub lateral_margin: f32,
}

impl GraspParams {
    pub fn from_config(o: &ObjectConfig) -> Self {
        GraspParams {
            depth_extent_m: o.depth_extent_m as f32,
            plane_tolerance_m: o.plane_tolerance_m as f32,
            lateral_margin: LATERAL_MARGIN,
        }
    }
}

/// Whether one fingertip counts: its depth between the planes and its box
/// centre beside the object. No depth reading: it does not count.
pub fn tip_counts(
    tip: &PixelBox,
    tip_depth_m: Option<f32>,
    object: &PixelBox,
    front_m: f32,
    p: &GraspParams,
) -> bool {
    let Some(z) = tip_depth_m else { return false };
    let back_m = front_m + p.depth_extent_m;
    let between = z >= front_m - p.plane_tolerance_m && z <= back_m + p.plane_tolerance_m;
    let (mx, my) =
        (p.lateral_margin * (object.x_max - object.x_min), p.lateral_margin * (object.y_max - object.y_min));
    let (cx, cy) = ((tip.x_min + tip.x_max) / 2.0, (tip.y_min + tip.y_max) / 2.0);
    let beside = cx >= object.x_min - mx
        && cx <= object.x_max + mx
        && cy >= object.y_min - my
        && cy <= object.y_max + my;
    between && beside
}

/// Running count of the tips that pass [`tip_counts`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TipTally {
    pub counted: usize,
    pub thumb: bool,
}

impl TipTally {
    pub fn add(&mut self, class: FingertipClass, counts: bool) {
        if counts {
            self.counted += 1;
            self.thumb |= class == FingertipClass::Thumb;
        }
    }

    pub fn grasped(&self) -> bool {
        self.counted >= MIN_TIPS && self.thumb
    }
}

/// Depth, deprojection and the plane test: everything after the detector.
/// Needs no model, so tests and the simulator can feed it boxes directly.
pub struct GraspStage {
    depth: DepthEstimator,
    params: GraspParams,
    intrinsics: Intrinsics,
}

impl GraspStage {
    /// `intrinsics`: the colour camera's, at its image size (rescaled per
    /// frame when the image arrives at another size). `depth_capacity`:
    /// see [`DepthEstimator::new`].
    pub fn new(params: GraspParams, intrinsics: Intrinsics, depth_capacity: usize) -> Self {
        GraspStage { depth: DepthEstimator::new(depth_capacity), params, intrinsics }
    }

    pub fn params(&self) -> GraspParams {
        self.params
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    /// Replaces the colour intrinsics (a `CameraInfo` from the real camera).
    pub fn set_intrinsics(&mut self, k: Intrinsics) {
        self.intrinsics = k;
    }

    /// The verdict for one frame's detections (best first, as
    /// [`Decoder::decode`](super::Decoder::decode) gives them) in a
    /// `color_w` x `color_h` image, with its aligned depth image. The best
    /// object box is the object; without one the frame is "not grasped,
    /// object not seen". The verdict carries the best fingertips it holds.
    pub fn verdict(
        &mut self,
        detections: &[Detection],
        color_w: u32,
        color_h: u32,
        depth: &DepthFrame,
        frame_time: Timestamp,
    ) -> Result<VisionVerdict, VisionError> {
        depth.check()?;
        let k = if (self.intrinsics.width, self.intrinsics.height) == (color_w, color_h) {
            self.intrinsics
        } else {
            self.intrinsics.scaled(color_w, color_h)
        };
        let object = detections.iter().find(|d| d.class == DetClass::Object);
        let front = object.and_then(|o| self.depth.box_depth(depth, color_w, color_h, &o.bbox));
        let mut tally = TipTally::default();
        let mut verdict = VisionVerdict::new(frame_time, false, object.is_some());
        verdict.object_depth = front.is_some();
        for d in detections {
            let class = match d.class {
                DetClass::Thumb => FingertipClass::Thumb,
                DetClass::Finger => FingertipClass::Finger,
                DetClass::Object => continue,
            };
            let z = self.depth.tip_depth(depth, color_w, color_h, &d.bbox);
            if let (Some(o), Some(front)) = (object, front) {
                tally.add(class, tip_counts(&d.bbox, z, &o.bbox, front, &self.params));
            }
            let position_m = z.map(|z| {
                let (u, v) = box_centre_px(&d.bbox);
                let p = deproject(&k, u, v, f64::from(z));
                [p.x, p.y, p.z]
            });
            // Full after MAX_FINGERTIPS: the rest still counted above.
            verdict.push_fingertip(Fingertip { class, score: d.score, bbox: d.bbox, position_m });
        }
        verdict.grasped = tally.grasped();
        Ok(verdict)
    }
}
