//! A robust depth per detected box and the box centre's 3D point.
//!
//! Boxes are in colour-image pixels with edge coordinates (pixel i spans
//! [i, i + 1)); the depth image is aligned to colour and may be another
//! size with its intrinsics scaled alike (the simulator renders it at half
//! size, see `camera::Intrinsics::scaled`), so a box maps to depth
//! pixels by the size ratio alone. The depth is the median of the valid
//! pixels inside: it ignores holes (0, NaN) and the background showing
//! round a small fingertip as long as the tip covers most of its box.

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
        median(&mut self.scratch)
    }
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
