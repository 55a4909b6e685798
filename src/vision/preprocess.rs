//! Camera image -> the model's float NCHW input: bilinear resize to the
//! model's W x H and `(v / 255 - mean) / std` per channel.
//!
//! The resize samples at pixel centres (`src = (dst + 0.5) * in / out -
//! 0.5`, clamped at the borders), as torch's `interpolate(mode="bilinear",
//! align_corners=False)` without antialiasing, on the 8-bit values before
//! normalisation (the two commute: both are affine). Equal sizes copy
//! exactly, by a pass of their own. The taps are recomputed only when the
//! camera size changes.

use super::card::SsdCard;
use super::{ColorEncoding, ColorFrame, VisionError};

/// One output coordinate's two source indices and the second's weight.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Tap {
    i0: usize,
    i1: usize,
    w1: f32,
}

/// Writes the model input for one frame into a buffer owned since
/// construction.
pub struct Preprocessor {
    width: usize,
    height: usize,
    /// `v * scale + offset` = `(v / 255 - mean) / std`, in model channel order.
    scale: [f32; 3],
    offset: [f32; 3],
    model_bgr: bool,
    xs: Vec<Tap>,
    ys: Vec<Tap>,
    /// Camera size the taps were made for.
    taps_for: (u32, u32),
    input: Vec<f32>,
}

impl Preprocessor {
    /// For a checked card.
    pub fn new(card: &SsdCard) -> Self {
        let (h, w) = card.input_hw();
        Self::with_size(w, h, card.input.mean_array(), card.input.std_array(), card.wants_bgr())
    }

    /// For a model input of `width` x `height` with this normalisation (std > 0).
    pub fn with_size(width: usize, height: usize, mean: [f32; 3], std: [f32; 3], model_bgr: bool) -> Self {
        let scale = std::array::from_fn(|c| 1.0 / (255.0 * std[c]));
        let offset = std::array::from_fn(|c| -mean[c] / std[c]);
        Preprocessor {
            width,
            height,
            scale,
            offset,
            model_bgr,
            xs: vec![Tap::default(); width],
            ys: vec![Tap::default(); height],
            taps_for: (0, 0),
            input: vec![0.0; 3 * width * height],
        }
    }

    /// Model input width and height.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The last input written.
    pub fn input(&self) -> &[f32] {
        &self.input
    }

    /// Converts one frame; returns the `[1, 3, H, W]` input, row-major.
    pub fn run(&mut self, frame: &ColorFrame) -> Result<&[f32], VisionError> {
        frame.check()?;
        if self.taps_for != (frame.width, frame.height) {
            fill_taps(&mut self.xs, frame.width as usize);
            fill_taps(&mut self.ys, frame.height as usize);
            self.taps_for = (frame.width, frame.height);
        }
        // Model channel c reads byte `src_channel[c]` of a pixel.
        let swap = self.model_bgr != (frame.encoding == ColorEncoding::Bgr8);
        let src_channel = if swap { [2, 1, 0] } else { [0, 1, 2] };
        let plane = self.width * self.height;
        let (data, step) = (frame.data, frame.step);
        if (frame.width as usize, frame.height as usize) == (self.width, self.height) {
            // Equal sizes: a straight per-channel pass over each row (what the
            // taps give with every weight 0, exactly, without four reads and
            // three blends a value: 1.2 ms a 320x180 frame on CI that way).
            let w = self.width;
            for y in 0..self.height {
                let row = &data[y * step..y * step + 3 * w];
                for (c, &sc) in src_channel.iter().enumerate() {
                    let (scale, offset) = (self.scale[c], self.offset[c]);
                    let out = &mut self.input[c * plane + y * w..c * plane + (y + 1) * w];
                    for (o, px) in out.iter_mut().zip(row.chunks_exact(3)) {
                        *o = f32::from(px[sc]) * scale + offset;
                    }
                }
            }
            return Ok(&self.input);
        }
        for (y, ty) in self.ys.iter().enumerate() {
            let (r0, r1) = (ty.i0 * step, ty.i1 * step);
            let wy = ty.w1;
            for (x, tx) in self.xs.iter().enumerate() {
                let (c0, c1) = (tx.i0 * 3, tx.i1 * 3);
                let wx = tx.w1;
                for (c, &sc) in src_channel.iter().enumerate() {
                    let p = |o: usize| f32::from(data[o + sc]);
                    let top = lerp(p(r0 + c0), p(r0 + c1), wx);
                    let bottom = lerp(p(r1 + c0), p(r1 + c1), wx);
                    let v = lerp(top, bottom, wy);
                    self.input[c * plane + y * self.width + x] = v * self.scale[c] + self.offset[c];
                }
            }
        }
        Ok(&self.input)
    }
}

/// `a` when `w` is 0 exactly, so equal sizes copy.
#[inline]
fn lerp(a: f32, b: f32, w: f32) -> f32 {
    if w == 0.0 {
        a
    } else {
        a + (b - a) * w
    }
}

/// Taps for resampling `src` samples onto `taps.len()` samples.
fn fill_taps(taps: &mut [Tap], src: usize) {
    let out = taps.len();
    if out == src {
        for (i, t) in taps.iter_mut().enumerate() {
            *t = Tap { i0: i, i1: i, w1: 0.0 };
        }
        return;
    }
    let ratio = src as f64 / out as f64;
    let last = src - 1;
    for (i, t) in taps.iter_mut().enumerate() {
        let s = ((i as f64 + 0.5) * ratio - 0.5).max(0.0);
        let i0 = (s.floor() as usize).min(last);
        let i1 = (i0 + 1).min(last);
        let w1 = if i1 == i0 { 0.0 } else { (s - i0 as f64) as f32 };
        *t = Tap { i0, i1, w1 };
    }
}
