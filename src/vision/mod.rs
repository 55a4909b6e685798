//! The vision branch's per-frame path: camera image -> SSD fingertip and
//! object detector (tract) -> boxes -> robust depth per box -> the paper's
//! plane test, on tips that have stopped moving (`grasp.rs`) -> a
//! [`VisionVerdict`](crate::domain::VisionVerdict).
//!
//! The model's contract (input, outputs, card, decoding) is
//! `docs/ssd-contract.md`: the network gives raw deltas and logits;
//! anchors, softmax, thresholds and NMS are done here.
//!
//! Like the rest of the core, nothing here reads a clock or does I/O after
//! loading, and the per-frame stages work in buffers sized at construction.
//! Only tract's own `run` allocates (its input and output tensors).

pub mod card;
pub mod decode;
pub mod depth;
pub mod detector;
pub mod grasp;
pub mod health;
pub mod label;
pub mod landmarks;
pub mod pipeline;
pub mod preprocess;

pub use card::SsdCard;
pub use decode::{DecodeParams, Decoder, Detection};
pub use depth::DepthEstimator;
pub use detector::SsdDetector;
pub use grasp::{GraspParams, GraspStage};
pub use pipeline::{StageTimings, VisionPipeline};
pub use preprocess::Preprocessor;

/// What the detector's classes are, in the card's order after background.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DetClass {
    Thumb,
    Finger,
    Object,
}

impl DetClass {
    /// The card's class names, index 0 the background.
    pub const CARD_NAMES: [&'static str; 4] = ["background", "thumb_tip", "finger_tip", "object"];
    /// Classes including the background.
    pub const COUNT_WITH_BACKGROUND: usize = 4;

    /// The class of a model output index; `None` for the background and
    /// anything out of range.
    pub fn from_index(i: usize) -> Option<DetClass> {
        match i {
            1 => Some(DetClass::Thumb),
            2 => Some(DetClass::Finger),
            3 => Some(DetClass::Object),
            _ => None,
        }
    }

    pub fn index(self) -> usize {
        match self {
            DetClass::Thumb => 1,
            DetClass::Finger => 2,
            DetClass::Object => 3,
        }
    }

    pub fn name(self) -> &'static str {
        Self::CARD_NAMES[self.index()]
    }
}

/// Channel order of an 8-bit colour image (ROS `rgb8` / `bgr8`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColorEncoding {
    Rgb8,
    Bgr8,
}

impl ColorEncoding {
    /// From a ROS `sensor_msgs/Image` encoding string.
    pub fn from_ros(encoding: &str) -> Option<ColorEncoding> {
        match encoding {
            "rgb8" => Some(ColorEncoding::Rgb8),
            "bgr8" => Some(ColorEncoding::Bgr8),
            _ => None,
        }
    }
}

/// A borrowed colour image: `height` rows of `step` bytes, 3 bytes a pixel.
#[derive(Clone, Copy, Debug)]
pub struct ColorFrame<'a> {
    pub width: u32,
    pub height: u32,
    /// Bytes per row (at least `3 * width`; ROS images may pad rows).
    pub step: usize,
    pub encoding: ColorEncoding,
    pub data: &'a [u8],
}

impl<'a> ColorFrame<'a> {
    /// A tightly packed rgb8 image (the simulator's `Frame::rgb`).
    pub fn rgb8(width: u32, height: u32, data: &'a [u8]) -> Self {
        ColorFrame { width, height, step: width as usize * 3, encoding: ColorEncoding::Rgb8, data }
    }

    /// Refuses an image whose buffer cannot hold its declared size.
    pub fn check(&self) -> Result<(), VisionError> {
        check_layout("colour image", self.width, self.height, self.step, 3, self.data.len())
    }
}

/// How depth pixels are stored (little-endian, as ROS images on x86/ARM).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthEncoding {
    /// `16UC1`: millimetres, 0 = no reading.
    Mono16Mm,
    /// `32FC1`: metres, NaN or 0 = no reading.
    Float32M,
}

impl DepthEncoding {
    /// From a ROS `sensor_msgs/Image` encoding string.
    pub fn from_ros(encoding: &str) -> Option<DepthEncoding> {
        match encoding {
            "16UC1" | "mono16" => Some(DepthEncoding::Mono16Mm),
            "32FC1" => Some(DepthEncoding::Float32M),
            _ => None,
        }
    }

    pub fn bytes_per_pixel(self) -> usize {
        match self {
            DepthEncoding::Mono16Mm => 2,
            DepthEncoding::Float32M => 4,
        }
    }
}

/// A borrowed depth image aligned to the colour image (same viewpoint; it
/// may be smaller, its intrinsics scaled alike), little-endian pixels.
#[derive(Clone, Copy, Debug)]
pub struct DepthFrame<'a> {
    pub width: u32,
    pub height: u32,
    /// Bytes per row (at least `width` x bytes per pixel).
    pub step: usize,
    pub encoding: DepthEncoding,
    pub data: &'a [u8],
}

impl<'a> DepthFrame<'a> {
    /// Tightly packed 16UC1 little-endian bytes (`Frame::depth_le_bytes`).
    pub fn mono16_le(width: u32, height: u32, data: &'a [u8]) -> Self {
        DepthFrame { width, height, step: width as usize * 2, encoding: DepthEncoding::Mono16Mm, data }
    }

    /// Tightly packed 32FC1 little-endian bytes.
    pub fn float32_le(width: u32, height: u32, data: &'a [u8]) -> Self {
        DepthFrame { width, height, step: width as usize * 4, encoding: DepthEncoding::Float32M, data }
    }

    /// Refuses an image whose buffer cannot hold its declared size.
    pub fn check(&self) -> Result<(), VisionError> {
        let bpp = self.encoding.bytes_per_pixel();
        check_layout("depth image", self.width, self.height, self.step, bpp, self.data.len())
    }

    /// Depth in metres at pixel (i, j) (in range, checked by the caller);
    /// `None` for no reading.
    #[inline]
    fn metres(&self, i: usize, j: usize) -> Option<f32> {
        let d = self.data;
        match self.encoding {
            DepthEncoding::Mono16Mm => {
                let o = j * self.step + i * 2;
                let mm = u16::from_le_bytes([d[o], d[o + 1]]);
                (mm != 0).then(|| f32::from(mm) / 1000.0)
            }
            DepthEncoding::Float32M => {
                let o = j * self.step + i * 4;
                let m = f32::from_le_bytes([d[o], d[o + 1], d[o + 2], d[o + 3]]);
                // NaN, 0, negative and infinite readings all mean "no reading".
                (m.is_finite() && m > 0.0).then_some(m)
            }
        }
    }
}

fn check_layout(
    what: &'static str,
    width: u32,
    height: u32,
    step: usize,
    bpp: usize,
    len: usize,
) -> Result<(), VisionError> {
    let row = width as usize * bpp;
    if width == 0 || height == 0 {
        return Err(VisionError::BadFrame { what, message: format!("empty ({width}x{height})") });
    }
    if step < row {
        return Err(VisionError::BadFrame {
            what,
            message: format!("step {step} is shorter than a row of {width} pixels ({row} bytes)"),
        });
    }
    let need = step * (height as usize - 1) + row;
    if len < need {
        return Err(VisionError::BadFrame {
            what,
            message: format!("{len} bytes cannot hold {width}x{height} with step {step} ({need} needed)"),
        });
    }
    Ok(())
}

/// Why the vision stage cannot load its model (naming the file and the
/// field) or cannot process a frame (naming the image and what is wrong).
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    #[error(transparent)]
    Model(#[from] crate::model_file::ModelError),
    #[error("{what}: {message}")]
    BadFrame { what: &'static str, message: String },
}

#[cfg(test)]
mod tests;
