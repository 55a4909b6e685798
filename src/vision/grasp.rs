//! The paper's grasp test on detections, and the tips' motion: the
//! object's front plane is its box's robust depth, the back plane that
//! plus `[object] depth_extent_m`; the object counts as grasped when at
//! least 3 fingertips, the thumb among them, lie between the planes (±
//! `[object] plane_tolerance_m`), beside the object in the image, and
//! **still** ([`TipMotion`]).
//!
//! "Beside" = the tip box's centre lies inside the object's box widened on
//! each side by [`LATERAL_MARGIN`] of its width (left and right) and of its
//! height (top and bottom): wrapping fingers sit on the object's sides, a
//! finger's width or two outside its silhouette, while a hand elsewhere in
//! the image at the same depth is not holding it.
//!
//! "Still" = the tip moved at most [`STILL_SPEED_M_S`] since an earlier
//! frame [`STILL_BASELINE_MIN_NS`] to [`STILL_BASELINE_MAX_NS`] before it
//! (camera frame: its box centre deprojected at its depth; the nearest tip
//! of its class there; the slowest over the frames of that window). Closing
//! fingers lie between the planes for a frame or two before they touch, and
//! the plane test alone released vision-only before the receiver held the
//! object (docs/vision.md, "Grasped means touching"); fingers stop when they touch
//! (or when they stop closing on it). The object's depth beside a tip does
//! not tell touching from closing: on the box the pads rest on its side near
//! the back, 5 cm behind the front face the camera sees. A tip without
//! depth, or with no tip of its class in that window (the first frames, a
//! gap, frame times going back), is not still: the hand holds.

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

/// The fastest a counted fingertip may move (m/s, camera frame) and be
/// still. On the mesh evaluation session (shipped SSD, 30 fps, 0.33 m), a
/// tip held on the object measures under 0.03 m/s in 99 % of frames (box
/// jitter, depth noise), a closing one 0.17-0.49 m/s (10th to 99th
/// percentile) in its last three frames before contact.
pub const STILL_SPEED_M_S: f32 = 0.15;

/// A tip's speed is measured against earlier frames at least this much
/// older (ns): two frames at 30 fps, so that a frame's jitter counts half
/// as much as over one, and the last frame before contact, nearly closed,
/// is not yet still.
pub const STILL_BASELINE_MIN_NS: u64 = 50_000_000;

/// ... and at most this much older (ns): a tip whose class no frame of the
/// window shows has no speed, so it is not still.
pub const STILL_BASELINE_MAX_NS: u64 = 200_000_000;

/// Frames [`TipMotion`] remembers: the minimum baseline at up to 240 fps.
const MOTION_FRAMES: usize = 16;

/// Tips remembered per frame, best first (two hands' worth and more).
const MOTION_TIPS: usize = 16;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspParams {
    /// Back plane = front plane + this (m).
    pub depth_extent_m: f32,
    /// Slack around both planes (m).
    pub plane_tolerance_m: f32,
    /// See [`LATERAL_MARGIN`].
    pub lateral_margin: f32,
    /// See [`STILL_SPEED_M_S`].
    pub still_speed_m_s: f32,
}

impl GraspParams {
    pub fn from_config(o: &ObjectConfig) -> Self {
        GraspParams {
            depth_extent_m: o.depth_extent_m as f32,
            plane_tolerance_m: o.plane_tolerance_m as f32,
            lateral_margin: LATERAL_MARGIN,
            still_speed_m_s: STILL_SPEED_M_S,
        }
    }
}

/// Whether one fingertip is placed to count: its depth between the planes
/// and its box centre beside the object (it must also be still, which
/// [`GraspStage::verdict`] checks). No depth reading: it does not count.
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

/// Running count of the tips that pass [`tip_counts`] and are still.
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

/// One remembered frame: its time and its tips with a position.
#[derive(Clone, Copy, Debug)]
struct SeenFrame {
    time: Timestamp,
    len: usize,
    tips: [(FingertipClass, [f64; 3]); MOTION_TIPS],
}

impl SeenFrame {
    const EMPTY: SeenFrame =
        SeenFrame { time: Timestamp::ZERO, len: 0, tips: [(FingertipClass::Thumb, [0.0; 3]); MOTION_TIPS] };
}

/// The last frames' fingertip positions (camera frame), to tell a hand
/// that still closes from one that holds still. Fixed size, no allocation;
/// frames go in by their capture times, and a frame that is not after the
/// newest one remembered clears the memory (a replay started again, a
/// clock that jumped back): what came before is no evidence.
#[derive(Clone, Debug)]
pub struct TipMotion {
    frames: [SeenFrame; MOTION_FRAMES],
    /// Frames held; the newest at `(head + len - 1) % MOTION_FRAMES`.
    len: usize,
    head: usize,
    /// The frame being recorded, remembered by [`TipMotion::commit`].
    current: SeenFrame,
}

impl Default for TipMotion {
    fn default() -> Self {
        TipMotion { frames: [SeenFrame::EMPTY; MOTION_FRAMES], len: 0, head: 0, current: SeenFrame::EMPTY }
    }
}

impl TipMotion {
    /// Forgets every frame.
    pub fn reset(&mut self) {
        self.len = 0;
        self.head = 0;
        self.current = SeenFrame::EMPTY;
    }

    /// Starts recording the frame taken at `time`; clears the memory when
    /// it is not after the newest frame remembered.
    pub fn begin(&mut self, time: Timestamp) {
        if self.newest().is_some_and(|f| time <= f.time) {
            self.reset();
        }
        self.current = SeenFrame { time, ..SeenFrame::EMPTY };
    }

    /// Notes a tip of the frame begun (beyond [`MOTION_TIPS`]: not noted).
    pub fn note(&mut self, class: FingertipClass, at: [f64; 3]) {
        let c = &mut self.current;
        if c.len < MOTION_TIPS {
            c.tips[c.len] = (class, at);
            c.len += 1;
        }
    }

    /// Remembers the frame begun, dropping the oldest when full.
    pub fn commit(&mut self) {
        if self.len == MOTION_FRAMES {
            self.head = (self.head + 1) % MOTION_FRAMES;
            self.len -= 1;
        }
        self.frames[(self.head + self.len) % MOTION_FRAMES] = self.current;
        self.len += 1;
    }

    fn newest(&self) -> Option<&SeenFrame> {
        (self.len > 0).then(|| &self.frames[(self.head + self.len - 1) % MOTION_FRAMES])
    }

    /// The speed (m/s) of a tip of `class` at `at` in the frame begun: the
    /// slowest, over the remembered frames [`STILL_BASELINE_MIN_NS`] to
    /// [`STILL_BASELINE_MAX_NS`] older that show a tip of its class, of its
    /// distance to the nearest such tip over the time between (one frame's
    /// box or depth jitter then does not break a held grasp). `None` when
    /// no frame of the window shows one.
    pub fn speed(&self, class: FingertipClass, at: [f64; 3]) -> Option<f64> {
        let now = self.current.time.as_nanos();
        let mut slowest: Option<f64> = None;
        for k in (0..self.len).rev() {
            let f = &self.frames[(self.head + k) % MOTION_FRAMES];
            let age = now.saturating_sub(f.time.as_nanos());
            if age < STILL_BASELINE_MIN_NS {
                continue;
            }
            if age > STILL_BASELINE_MAX_NS {
                break;
            }
            let nearest = f.tips[..f.len]
                .iter()
                .filter(|(c, _)| *c == class)
                .map(|(_, p)| {
                    ((p[0] - at[0]).powi(2) + (p[1] - at[1]).powi(2) + (p[2] - at[2]).powi(2)).sqrt()
                })
                .min_by(f64::total_cmp);
            if let Some(d) = nearest {
                let v = d / (age as f64 * 1e-9);
                slowest = Some(slowest.map_or(v, |s| s.min(v)));
            }
        }
        slowest
    }
}

/// Depth, deprojection, the plane test and the tips' motion: everything
/// after the detector. Needs no model, so tests and the simulator can feed
/// it boxes directly. It remembers the last frames' tips ([`TipMotion`]):
/// feed it one camera's frames in capture order.
pub struct GraspStage {
    depth: DepthEstimator,
    params: GraspParams,
    intrinsics: Intrinsics,
    motion: TipMotion,
}

impl GraspStage {
    /// `intrinsics`: the colour camera's, at its image size (rescaled per
    /// frame when the image arrives at another size). `depth_capacity`:
    /// see [`DepthEstimator::new`].
    pub fn new(params: GraspParams, intrinsics: Intrinsics, depth_capacity: usize) -> Self {
        GraspStage {
            depth: DepthEstimator::new(depth_capacity),
            params,
            intrinsics,
            motion: TipMotion::default(),
        }
    }

    pub fn params(&self) -> GraspParams {
        self.params
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    /// Replaces the colour intrinsics (a `CameraInfo` from the real camera);
    /// the tips remembered were placed with the old ones and are forgotten.
    pub fn set_intrinsics(&mut self, k: Intrinsics) {
        self.intrinsics = k;
        self.motion.reset();
    }

    /// The verdict for one frame's detections (best first, as
    /// [`Decoder::decode`](super::Decoder::decode) gives them) in a
    /// `color_w` x `color_h` image, with its aligned depth image. The best
    /// object box is the object; without one the frame is "not grasped,
    /// object not seen". The verdict carries the best fingertips it holds.
    /// `frame_time` is the capture time: the tips' speeds are measured
    /// against earlier frames' (see [`TipMotion`]).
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
        self.motion.begin(frame_time);
        for d in detections {
            let class = match d.class {
                DetClass::Thumb => FingertipClass::Thumb,
                DetClass::Finger => FingertipClass::Finger,
                DetClass::Object => continue,
            };
            let z = self.depth.tip_depth(depth, color_w, color_h, &d.bbox);
            let position_m = z.map(|z| {
                let (u, v) = box_centre_px(&d.bbox);
                let p = deproject(&k, u, v, f64::from(z));
                [p.x, p.y, p.z]
            });
            if let (Some(o), Some(front)) = (object, front) {
                let still = position_m
                    .and_then(|p| self.motion.speed(class, p))
                    .is_some_and(|v| v <= f64::from(self.params.still_speed_m_s));
                tally.add(class, still && tip_counts(&d.bbox, z, &o.bbox, front, &self.params));
            }
            if let Some(p) = position_m {
                self.motion.note(class, p);
            }
            // Full after MAX_FINGERTIPS: the rest still counted above.
            verdict.push_fingertip(Fingertip { class, score: d.score, bbox: d.bbox, position_m });
        }
        self.motion.commit();
        verdict.grasped = tally.grasped();
        Ok(verdict)
    }
}
