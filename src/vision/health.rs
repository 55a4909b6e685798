//! Is the camera itself healthy? Two faults show in the frames alone:
//! a frozen driver that keeps sending its last image with fresh stamps
//! (a real sensor's noise never repeats a colour and a depth image
//! exactly, so identical pixels mean nobody is looking), and a depth
//! sensor that returns no readings at all (unplugged projector, blinded
//! stereo pair). Either makes the verdict a [`CameraFault`], which the FSM
//! treats as a fault; neither can be told from "nothing there" by the
//! detector. No allocation, no clock.

use crate::domain::CameraFault;

use super::{ColorFrame, DepthEncoding, DepthFrame};

/// Below this fraction of depth pixels with a reading, the depth image is
/// declared invalid: a scene in range returns far more (the worst of the
/// simulator's 1260 evaluation frames keeps 95%), a dead sensor none.
pub const MIN_VALID_DEPTH_FRACTION: f64 = 0.01;

/// Frame-to-frame camera checks, one per camera stream.
#[derive(Clone, Debug)]
pub struct CameraHealth {
    /// Identical frames in a row that mean "frozen" (0 = no check).
    frozen_frames: u32,
    last: Option<u64>,
    identical: u32,
}

impl CameraHealth {
    /// `frozen_frames`: this many consecutive identical frames (the first
    /// and its repeats) are a frozen camera; 0 turns the check off.
    pub fn new(frozen_frames: u32) -> Self {
        CameraHealth { frozen_frames, last: None, identical: 0 }
    }

    /// The fault this frame shows, if any. Frames must have passed their
    /// layout checks.
    pub fn check(&mut self, color: &ColorFrame, depth: &DepthFrame) -> Option<CameraFault> {
        let print = fingerprint(color.data, fingerprint(depth.data, 0));
        if self.last == Some(print) {
            self.identical = self.identical.saturating_add(1);
        } else {
            self.identical = 1;
        }
        self.last = Some(print);
        if self.frozen_frames >= 2 && self.identical >= self.frozen_frames {
            return Some(CameraFault::Frozen);
        }
        (valid_depth_fraction(depth) < MIN_VALID_DEPTH_FRACTION).then_some(CameraFault::DepthInvalid)
    }
}

/// A 64-bit hash of every byte, eight at a time (FxHash's mix): about
/// 0.05 ms for a 320x180 colour and 160x90 depth frame. Not cryptographic;
/// two different noisy frames colliding is a 2^-64 event.
fn fingerprint(bytes: &[u8], seed: u64) -> u64 {
    const K: u64 = 0x517c_c1b7_2722_0a95;
    let mix = |h: u64, w: u64| (h.rotate_left(5) ^ w).wrapping_mul(K);
    let mut chunks = bytes.chunks_exact(8);
    let mut h = mix(seed, bytes.len() as u64);
    for c in &mut chunks {
        let mut w = [0u8; 8];
        w.copy_from_slice(c);
        h = mix(h, u64::from_le_bytes(w));
    }
    let mut tail = [0u8; 8];
    let rest = chunks.remainder();
    tail[..rest.len()].copy_from_slice(rest);
    mix(h, u64::from_le_bytes(tail))
}

/// Fraction of the depth image's pixels that hold a reading.
pub fn valid_depth_fraction(depth: &DepthFrame) -> f64 {
    let (w, h) = (depth.width as usize, depth.height as usize);
    if w == 0 || h == 0 {
        return 0.0;
    }
    let mut valid = 0usize;
    for row in depth.data.chunks(depth.step).take(h) {
        match depth.encoding {
            DepthEncoding::Mono16Mm => {
                valid += row.chunks_exact(2).take(w).filter(|p| p[0] != 0 || p[1] != 0).count();
            }
            DepthEncoding::Float32M => {
                valid += row
                    .chunks_exact(4)
                    .take(w)
                    .filter(|p| {
                        let m = f32::from_le_bytes([p[0], p[1], p[2], p[3]]);
                        m.is_finite() && m > 0.0
                    })
                    .count();
            }
        }
    }
    valid as f64 / (w * h) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(seed: u8) -> (Vec<u8>, Vec<u8>) {
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|i| (i as u8).wrapping_mul(seed)).collect();
        let depth: Vec<u8> = (0..4 * 3).flat_map(|i| (500u16 + i + u16::from(seed)).to_le_bytes()).collect();
        (rgb, depth)
    }

    #[test]
    fn identical_frames_in_a_row_are_a_frozen_camera() {
        let mut h = CameraHealth::new(3);
        let (rgb, depth) = frames(3);
        let (rgb2, depth2) = frames(5);
        let c = ColorFrame::rgb8(4, 3, &rgb);
        let d = DepthFrame::mono16_le(4, 3, &depth);
        let c2 = ColorFrame::rgb8(4, 3, &rgb2);
        let d2 = DepthFrame::mono16_le(4, 3, &depth2);
        assert_eq!(h.check(&c, &d), None);
        assert_eq!(h.check(&c, &d), None, "one repeat is not yet a freeze");
        assert_eq!(h.check(&c, &d), Some(CameraFault::Frozen));
        assert_eq!(h.check(&c, &d), Some(CameraFault::Frozen));
        assert_eq!(h.check(&c2, &d2), None, "a new image clears it");
        // A change in the depth image alone is a new frame.
        let mut depth3 = depth2.clone();
        depth3[0] ^= 1;
        assert_eq!(h.check(&c2, &DepthFrame::mono16_le(4, 3, &depth3)), None);
        assert_eq!(h.check(&c2, &d2), None);
        let mut off = CameraHealth::new(0);
        for _ in 0..10 {
            assert_eq!(off.check(&c, &d), None);
        }
    }

    #[test]
    fn a_depth_image_without_readings_is_invalid() {
        let mut h = CameraHealth::new(3);
        let (rgb, _) = frames(1);
        let c = ColorFrame::rgb8(4, 3, &rgb);
        let zeros = vec![0u8; 4 * 3 * 2];
        assert_eq!(h.check(&c, &DepthFrame::mono16_le(4, 3, &zeros)), Some(CameraFault::DepthInvalid));
        let nans: Vec<u8> = (0..12).flat_map(|_| f32::NAN.to_le_bytes()).collect();
        let (rgb2, _) = frames(2);
        let c2 = ColorFrame::rgb8(4, 3, &rgb2);
        assert_eq!(h.check(&c2, &DepthFrame::float32_le(4, 3, &nans)), Some(CameraFault::DepthInvalid));
        let mut one = zeros.clone();
        one[0] = 1;
        assert!((valid_depth_fraction(&DepthFrame::mono16_le(4, 3, &one)) - 1.0 / 12.0).abs() < 1e-12);
        // Padded rows: the padding is not counted.
        let padded: Vec<u8> = (0..3).flat_map(|_| [1u8, 0, 1, 0, 1, 0, 1, 0, 0, 0]).collect();
        let d =
            DepthFrame { width: 4, height: 3, step: 10, encoding: DepthEncoding::Mono16Mm, data: &padded };
        assert_eq!(valid_depth_fraction(&d), 1.0);
    }
}
