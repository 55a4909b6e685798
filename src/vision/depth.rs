//! A robust depth per detected box and the box centre's 3D point.
//!
//! Boxes are in colour-image pixels with edge coordinates (pixel i spans
//! [i, i + 1)); the depth image is aligned to colour and may be another
//! size with its intrinsics scaled alike (the simulator renders it at half
//! size, see `camera::Intrinsics::scaled`), so a box maps to depth
//! pixels by the size ratio alone. Holes (0, NaN) are never readings.
//!
//! The object's depth is the median of its box's readings. A fingertip's
//! is the median of the *nearest cluster* that holds a fair share of its
//! box's readings ([`nearest_cluster`]): a fingertip is in front of what
//! shows round it, and at the object's edge a tip's box is often more
//! background than finger (a 6 px box is 3 depth pixels wide at half
//! size), where a median reads the wall behind. On the training subjects'
//! SSD boxes (mesh hands) the median was off by over 10 cm for 3.0 % of the
//! tips, the cluster for 0.1 % (docs/vision.md, "Fingertip depth").

use nalgebra::Vector3;

use crate::camera::Intrinsics;
use crate::domain::PixelBox;

use super::DepthFrame;

/// Depth pixels `[x0, x1) x [y0, y1)` under a colour box; `None` when the
/// box is not finite or misses the image.
pub fn depth_window(b: &PixelBox, color_w: u32, color_h: u32, depth: &DepthFrame) -> Option<[usize; 4]> {
    if ![b.x_min, b.y_min, b.x_max, b.y_max].iter().all(|v| v.is_finite()) || color_w == 0 || color_h == 0 {
        return None;
    }
    let sx = f64::from(depth.width) / f64::from(color_w);
    let sy = f64::from(depth.height) / f64::from(color_h);
    let clamp = |v: f64, hi: u32| v.clamp(0.0, f64::from(hi)) as usize;
    let x0 = clamp((f64::from(b.x_min) * sx).floor(), depth.width);
    let x1 = clamp((f64::from(b.x_max) * sx).ceil(), depth.width);
    let y0 = clamp((f64::from(b.y_min) * sy).floor(), depth.height);
    let y1 = clamp((f64::from(b.y_max) * sy).ceil(), depth.height);
    (x0 < x1 && y0 < y1).then_some([x0, x1, y0, y1])
}

/// The box centre in OpenCV pixel coordinates (pixel i's centre at u = i).
pub fn box_centre_px(b: &PixelBox) -> (f64, f64) {
    (f64::from(b.x_min + b.x_max) / 2.0 - 0.5, f64::from(b.y_min + b.y_max) / 2.0 - 0.5)
}

/// The camera-frame point (m, OpenCV: x right, y down, z forward) at pixel
/// (u, v) and depth z, with the colour camera's intrinsics.
pub fn deproject(k: &Intrinsics, u: f64, v: f64, z: f64) -> Vector3<f64> {
    Vector3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z)
}

/// Medians of box depths in a scratch buffer allocated once.
pub struct DepthEstimator {
    scratch: Vec<f32>,
}

impl DepthEstimator {
    /// `capacity` is the most depth pixels one box reads; a larger box is
    /// read on a regular sub-grid that fits (the median barely changes).
    pub fn new(capacity: usize) -> Self {
        DepthEstimator { scratch: Vec::with_capacity(capacity.max(1)) }
    }

    pub fn capacity(&self) -> usize {
        self.scratch.capacity()
    }

    /// Median depth (m) of the valid pixels under a colour box of a
    /// `color_w` x `color_h` image; `None` when no pixel has a reading or
    /// the depth frame fails [`DepthFrame::check`].
    pub fn box_depth(&mut self, depth: &DepthFrame, color_w: u32, color_h: u32, b: &PixelBox) -> Option<f32> {
        self.read(depth, color_w, color_h, b)?;
        median(&mut self.scratch)
    }

    /// A fingertip's depth (m): the median of the [`nearest_cluster`] of
    /// the valid pixels under its box; `None` as for [`Self::box_depth`].
    pub fn tip_depth(&mut self, depth: &DepthFrame, color_w: u32, color_h: u32, b: &PixelBox) -> Option<f32> {
        self.read(depth, color_w, color_h, b)?;
        nearest_cluster(&mut self.scratch, TIP_CLUSTER_GAP_M, TIP_CLUSTER_SHARE)
    }

    /// Fills the scratch with the box's valid readings; `None` when the
    /// frame is malformed or the box misses the image.
    fn read(&mut self, depth: &DepthFrame, color_w: u32, color_h: u32, b: &PixelBox) -> Option<()> {
        // Cheap next to the median; keeps a malformed frame from indexing out.
        depth.check().ok()?;
        let [x0, x1, y0, y1] = depth_window(b, color_w, color_h, depth)?;
        let cap = self.scratch.capacity();
        // Same stride in both directions, the smallest whose grid fits.
        let grid = |s: usize| (x1 - x0).div_ceil(s) * (y1 - y0).div_ceil(s);
        let mut stride = 1;
        while grid(stride) > cap {
            stride += 1;
        }
        self.scratch.clear();
        for j in (y0..y1).step_by(stride) {
            for i in (x0..x1).step_by(stride) {
                if let Some(m) = depth.metres(i, j) {
                    self.scratch.push(m);
                }
            }
        }
        Some(())
    }
}

/// Readings closer than this (m) to their neighbour, in depth order, are
/// one surface: well above a depth camera's noise at arm's length (a few
/// mm) and below the gap between a hand at the object and the room.
pub const TIP_CLUSTER_GAP_M: f32 = 0.05;

/// The share of a box's readings the nearest cluster must hold to be the
/// tip: a fifth, so that an edge pixel or a speck of noise in front is
/// not the tip, while a sliver of finger over the wall is.
pub const TIP_CLUSTER_SHARE: f32 = 0.2;

/// The median of the nearest cluster of `v` (sorted in place; clusters
/// split where consecutive readings differ by more than `gap`) holding at
/// least `share` of the readings and at least two; the median of all when
/// no cluster does (a single reading is its own median). `None` when
/// empty. No allocation: it sorts the caller's buffer.
pub fn nearest_cluster(v: &mut [f32], gap: f32, share: f32) -> Option<f32> {
    let n = v.len();
    if n == 0 {
        return None;
    }
    v.sort_unstable_by(f32::total_cmp);
    let need = ((share * n as f32).ceil() as usize).max(2);
    let mut start = 0;
    while start < n {
        let mut end = start + 1;
        while end < n && v[end] - v[end - 1] <= gap {
            end += 1;
        }
        if end - start >= need {
            return median(&mut v[start..end]);
        }
        start = end;
    }
    median(v)
}

/// Median of finite values (reorders them); the mean of the two middle
/// values for an even count.
pub fn median(v: &mut [f32]) -> Option<f32> {
    let n = v.len();
    if n == 0 {
        return None;
    }
    let (lower, mid, _) = v.select_nth_unstable_by(n / 2, f32::total_cmp);
    let hi = *mid;
    if n % 2 == 1 {
        return Some(hi);
    }
    let lo = lower.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    Some((lo + hi) / 2.0)
}
