//! The ROS 2 (Humble) messages we record and replay, their CDR codec and
//! their `ros2msg` schema texts for MCAP.
//!
//! Field order is exactly that of the ROS 2 `.msg` files; CDR has no field
//! tags, so order is the format. Decoding checks everything (see
//! [`super::cdr`]); [`Image`] borrows its pixel data and encoding from the
//! message buffer, so a camera frame is never copied on replay, and is
//! encoded from borrowed data on record.
//!
//! Images follow REP 118 for depth: `16UC1` in millimetres with 0 for no
//! reading, `32FC1` in metres with NaN for no reading.

use super::cdr::{self, CdrDecode, CdrEncode, CdrEncodeError, CdrError, CdrReader, CdrWriter};
use crate::domain::JOINTS;

/// MCAP `schema.encoding` for [`RosMessage::SCHEMA`].
pub const SCHEMA_ENCODING: &str = "ros2msg";

/// MCAP `channel.message_encoding` for [`RosMessage::encode_into`] output.
pub const MESSAGE_ENCODING: &str = "cdr";

/// A top-level ROS 2 message type: its MCAP schema name and text, and its CDR
/// encoding. Decoding comes from [`CdrDecode`], so borrowing types work too:
/// `Image::decode(&bytes)` returns an `Image<'_>` that borrows `bytes`.
pub trait RosMessage: CdrEncode {
    /// The schema name, e.g. `sensor_msgs/msg/JointState`.
    const NAME: &'static str;
    /// The `ros2msg` schema text: this type's fields, then each dependency
    /// once, after a line of 80 `=` and a `MSG: pkg/Name` line.
    const SCHEMA: &'static str;

    /// Appends the message as little-endian CDR (header, fields, padding to
    /// a multiple of 4); returns the bytes appended. `out` is unchanged on
    /// error.
    fn encode_into(&self, out: &mut Vec<u8>) -> Result<usize, CdrEncodeError> {
        cdr::encode_into(self, out)
    }

    /// [`Self::encode_into`] into a new vector.
    fn encode(&self) -> Result<Vec<u8>, CdrEncodeError> {
        cdr::to_vec(self)
    }

    /// Decodes one complete message; trailing bytes are ignored.
    fn decode<'a>(bytes: &'a [u8]) -> Result<Self, CdrError>
    where
        Self: CdrDecode<'a>,
    {
        cdr::from_bytes(bytes)
    }
}

// ---------------------------------------------------------------------------
// Schema texts
// ---------------------------------------------------------------------------

// Macros rather than consts so `concat!` can assemble the full schemas at
// compile time. Comments are omitted; the field lines are exact ROS 2 syntax.

macro_rules! separator {
    ($name:literal) => {
        concat!(
            "================================================================================\nMSG: ",
            $name,
            "\n"
        )
    };
}

macro_rules! time_msg {
    () => {
        "int32 sec\nuint32 nanosec\n"
    };
}

macro_rules! header_msg {
    () => {
        "builtin_interfaces/Time stamp\nstring frame_id\n"
    };
}

macro_rules! header_deps {
    () => {
        concat!(
            separator!("std_msgs/Header"),
            header_msg!(),
            separator!("builtin_interfaces/Time"),
            time_msg!()
        )
    };
}

macro_rules! roi_msg {
    () => {
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    };
}

// ---------------------------------------------------------------------------
// builtin_interfaces/msg/Time, std_msgs/msg/Header
// ---------------------------------------------------------------------------

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    const NANOS_PER_SEC: i64 = 1_000_000_000;

    /// Nanoseconds since the epoch -> `Time`; `None` when the seconds do not
    /// fit an `i32`.
    pub fn from_nanos(ns: i64) -> Option<Time> {
        let sec = i32::try_from(ns.div_euclid(Self::NANOS_PER_SEC)).ok()?;
        let nanosec = u32::try_from(ns.rem_euclid(Self::NANOS_PER_SEC)).ok()?;
        Some(Time { sec, nanosec })
    }

    /// Nanoseconds since the epoch. Cannot overflow: |sec| * 1e9 + u32::MAX
    /// is far below i64::MAX, even for a `nanosec` out of range on the wire.
    pub fn as_nanos(self) -> i64 {
        i64::from(self.sec) * Self::NANOS_PER_SEC + i64::from(self.nanosec)
    }
}

impl CdrEncode for Time {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.i32(self.sec);
        w.u32(self.nanosec);
        Ok(())
    }
}

impl<'a> CdrDecode<'a> for Time {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(Time { sec: r.i32("Time.sec")?, nanosec: r.u32("Time.nanosec")? })
    }
}

impl RosMessage for Time {
    const NAME: &'static str = "builtin_interfaces/msg/Time";
    const SCHEMA: &'static str = time_msg!();
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl CdrEncode for Header {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.encode(&self.stamp)?;
        w.string(&self.frame_id, "Header.frame_id")
    }
}

impl<'a> CdrDecode<'a> for Header {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(Header { stamp: r.decode()?, frame_id: r.string("Header.frame_id")?.to_owned() })
    }
}

impl RosMessage for Header {
    const NAME: &'static str = "std_msgs/msg/Header";
    const SCHEMA: &'static str = concat!(header_msg!(), separator!("builtin_interfaces/Time"), time_msg!());
}

// ---------------------------------------------------------------------------
// std_msgs/msg/String
// ---------------------------------------------------------------------------

/// `std_msgs/msg/String` (named so it does not shadow `std::string::String`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct StringMsg {
    pub data: String,
}

impl CdrEncode for StringMsg {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.string(&self.data, "String.data")
    }
}

impl<'a> CdrDecode<'a> for StringMsg {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(StringMsg { data: r.string("String.data")?.to_owned() })
    }
}

impl RosMessage for StringMsg {
    const NAME: &'static str = "std_msgs/msg/String";
    const SCHEMA: &'static str = "string data\n";
}

// ---------------------------------------------------------------------------
// sensor_msgs/msg/JointState
// ---------------------------------------------------------------------------

/// `sensor_msgs/msg/JointState`. The arrays may be empty or as long as
/// `name`; nothing here enforces that (a replay check can).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

impl JointState {
    /// The configured joints' efforts (N·m) and, where the message fills
    /// `position`, their angles (rad), matched by name. A `position` that is
    /// neither empty nor one per name is malformed.
    pub fn joints_by_name(&self, names: &[String; JOINTS]) -> Result<JointReading, String> {
        if self.effort.len() != self.name.len() {
            return Err(format!("{} names but {} efforts", self.name.len(), self.effort.len()));
        }
        let with_positions = match self.position.len() {
            0 => false,
            n if n == self.name.len() => true,
            n => return Err(format!("{} names but {n} positions", self.name.len())),
        };
        let mut torques_nm = [0.0; JOINTS];
        let mut positions = [0.0; JOINTS];
        for (j, want) in names.iter().enumerate() {
            let Some(i) = self.name.iter().position(|n| n == want) else {
                return Err(format!("no joint named {want:?} (has {:?}); see torque.joint_names", self.name));
            };
            torques_nm[j] = self.effort[i];
            if with_positions {
                positions[j] = self.position[i];
            }
        }
        Ok(JointReading { torques_nm, positions_rad: with_positions.then_some(positions) })
    }
}

/// What one JointState says of the configured joints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointReading {
    pub torques_nm: [f64; JOINTS],
    pub positions_rad: Option<[f64; JOINTS]>,
}

impl CdrEncode for JointState {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.encode(&self.header)?;
        w.string_sequence(&self.name, "JointState.name")?;
        w.f64_sequence(&self.position, "JointState.position")?;
        w.f64_sequence(&self.velocity, "JointState.velocity")?;
        w.f64_sequence(&self.effort, "JointState.effort")
    }
}

impl<'a> CdrDecode<'a> for JointState {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(JointState {
            header: r.decode()?,
            name: r.string_sequence("JointState.name")?,
            position: r.f64_sequence("JointState.position")?,
            velocity: r.f64_sequence("JointState.velocity")?,
            effort: r.f64_sequence("JointState.effort")?,
        })
    }
}

impl RosMessage for JointState {
    const NAME: &'static str = "sensor_msgs/msg/JointState";
    const SCHEMA: &'static str = concat!(
        "std_msgs/Header header\n",
        "string[] name\n",
        "float64[] position\n",
        "float64[] velocity\n",
        "float64[] effort\n",
        header_deps!()
    );
}

// ---------------------------------------------------------------------------
// sensor_msgs/msg/Image
// ---------------------------------------------------------------------------

/// Encoding names (`sensor_msgs/image_encodings.hpp`) that [`Image`] knows.
pub mod encodings {
    pub const RGB8: &str = "rgb8";
    pub const BGR8: &str = "bgr8";
    pub const MONO8: &str = "mono8";
    pub const MONO16: &str = "mono16";
    /// Depth in millimetres, 0 = no reading (REP 118).
    pub const DEPTH_16UC1: &str = "16UC1";
    /// Depth in metres, NaN = no reading (REP 118).
    pub const DEPTH_32FC1: &str = "32FC1";
}

/// `sensor_msgs/msg/Image`, borrowing `encoding` and `data` from the message
/// buffer (decode) or from the caller's frame (encode). Decoding does not
/// check the geometry; call [`Image::validate`] before using the pixels.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Image<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: &'a str,
    pub is_bigendian: u8,
    /// Row length in bytes.
    pub step: u32,
    pub data: &'a [u8],
}

/// Why an [`Image`]'s fields do not describe its data.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    #[error("unknown image encoding {encoding:?} (known: rgb8, bgr8, mono8, mono16, 16UC1, 32FC1)")]
    UnknownEncoding { encoding: String },
    #[error("is_bigendian is {value}, not 0 or 1")]
    BadEndianFlag { value: u8 },
    #[error("step {step} is shorter than a row: width {width} x {bpp} bytes per pixel needs {needed}")]
    StepTooShort { step: u32, width: u32, bpp: usize, needed: u64 },
    #[error("data is {len} bytes, height {height} x step {step} needs {needed}")]
    DataSize { len: usize, height: u32, step: u32, needed: u64 },
}

impl<'a> Image<'a> {
    /// Bytes per pixel of the encodings we handle; `None` for any other.
    pub fn bytes_per_pixel(encoding: &str) -> Option<usize> {
        match encoding {
            encodings::RGB8 | encodings::BGR8 => Some(3),
            encodings::MONO8 => Some(1),
            encodings::DEPTH_16UC1 | encodings::MONO16 => Some(2),
            encodings::DEPTH_32FC1 => Some(4),
            _ => None,
        }
    }

    /// Checks that the encoding is known, `is_bigendian` is a flag, rows fit
    /// in `step`, and `data` is exactly `height` rows.
    pub fn validate(&self) -> Result<(), ImageError> {
        let bpp = Self::bytes_per_pixel(self.encoding)
            .ok_or_else(|| ImageError::UnknownEncoding { encoding: self.encoding.to_owned() })?;
        if self.is_bigendian > 1 {
            return Err(ImageError::BadEndianFlag { value: self.is_bigendian });
        }
        // u32 x (1..=4) and u32 x u32 both fit u64, so these products cannot
        // overflow; the checked form keeps that true if a wider encoding is added.
        let row = u64::from(self.width).checked_mul(bpp as u64);
        if row.is_none_or(|row| u64::from(self.step) < row) {
            return Err(ImageError::StepTooShort {
                step: self.step,
                width: self.width,
                bpp,
                needed: row.unwrap_or(u64::MAX),
            });
        }
        let needed = u64::from(self.height).checked_mul(u64::from(self.step));
        if needed != Some(self.data.len() as u64) {
            return Err(ImageError::DataSize {
                len: self.data.len(),
                height: self.height,
                step: self.step,
                needed: needed.unwrap_or(u64::MAX),
            });
        }
        Ok(())
    }

    /// The bytes of pixel (`x`, `y`), or `None` when it is outside the image,
    /// outside its row's `step`, or past the end of `data`.
    pub fn pixel(&self, x: u32, y: u32) -> Option<&'a [u8]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let bpp = Self::bytes_per_pixel(self.encoding)?;
        let in_row = usize::try_from(x).ok()?.checked_mul(bpp)?;
        let in_row_end = in_row.checked_add(bpp)?;
        if in_row_end > usize::try_from(self.step).ok()? {
            return None;
        }
        let start =
            usize::try_from(y).ok()?.checked_mul(usize::try_from(self.step).ok()?)?.checked_add(in_row)?;
        self.data.get(start..start.checked_add(bpp)?)
    }

    /// Depth at (`x`, `y`) in metres for `16UC1` (mm) and `32FC1` (m) images,
    /// honouring `is_bigendian`. `None` for no reading (0 mm, NaN, and also
    /// infinities and non-positive values, which are no usable distance), for
    /// other encodings, an invalid endian flag, or a pixel outside the data.
    pub fn depth_m(&self, x: u32, y: u32) -> Option<f32> {
        let big = match self.is_bigendian {
            0 => false,
            1 => true,
            _ => return None,
        };
        let px = self.pixel(x, y)?;
        let metres = match self.encoding {
            encodings::DEPTH_16UC1 => {
                let raw = *px.first_chunk::<2>()?;
                let mm = if big { u16::from_be_bytes(raw) } else { u16::from_le_bytes(raw) };
                f32::from(mm) / 1000.0
            }
            encodings::DEPTH_32FC1 => {
                let raw = *px.first_chunk::<4>()?;
                if big {
                    f32::from_be_bytes(raw)
                } else {
                    f32::from_le_bytes(raw)
                }
            }
            _ => return None,
        };
        (metres.is_finite() && metres > 0.0).then_some(metres)
    }
}

impl CdrEncode for Image<'_> {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.encode(&self.header)?;
        w.u32(self.height);
        w.u32(self.width);
        w.string(self.encoding, "Image.encoding")?;
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.byte_sequence(self.data, "Image.data")
    }
}

impl<'a> CdrDecode<'a> for Image<'a> {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(Image {
            header: r.decode()?,
            height: r.u32("Image.height")?,
            width: r.u32("Image.width")?,
            encoding: r.string("Image.encoding")?,
            is_bigendian: r.u8("Image.is_bigendian")?,
            step: r.u32("Image.step")?,
            data: r.byte_sequence("Image.data")?,
        })
    }
}

impl RosMessage for Image<'_> {
    const NAME: &'static str = "sensor_msgs/msg/Image";
    const SCHEMA: &'static str = concat!(
        "std_msgs/Header header\n",
        "uint32 height\n",
        "uint32 width\n",
        "string encoding\n",
        "uint8 is_bigendian\n",
        "uint32 step\n",
        "uint8[] data\n",
        header_deps!()
    );
}

// ---------------------------------------------------------------------------
// sensor_msgs/msg/RegionOfInterest, sensor_msgs/msg/CameraInfo
// ---------------------------------------------------------------------------

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

impl CdrEncode for RegionOfInterest {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.u32(self.x_offset);
        w.u32(self.y_offset);
        w.u32(self.height);
        w.u32(self.width);
        w.bool(self.do_rectify);
        Ok(())
    }
}

impl<'a> CdrDecode<'a> for RegionOfInterest {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(RegionOfInterest {
            x_offset: r.u32("RegionOfInterest.x_offset")?,
            y_offset: r.u32("RegionOfInterest.y_offset")?,
            height: r.u32("RegionOfInterest.height")?,
            width: r.u32("RegionOfInterest.width")?,
            do_rectify: r.bool("RegionOfInterest.do_rectify")?,
        })
    }
}

impl RosMessage for RegionOfInterest {
    const NAME: &'static str = "sensor_msgs/msg/RegionOfInterest";
    const SCHEMA: &'static str = roi_msg!();
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    /// Distortion parameters; their number depends on `distortion_model`.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major 3x3.
    pub k: [f64; 9],
    /// Rectification matrix, row-major 3x3.
    pub r: [f64; 9],
    /// Projection matrix, row-major 3x4.
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

impl CameraInfo {
    /// The pinhole intrinsics in `k`, for the live camera and replay alike;
    /// `None` for an unset message (zero size or focal length).
    pub fn intrinsics(&self) -> Option<crate::camera::Intrinsics> {
        let k = &self.k;
        (self.width > 0 && self.height > 0 && k[0] > 0.0 && k[4] > 0.0).then_some(crate::camera::Intrinsics {
            width: self.width,
            height: self.height,
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
        })
    }
}

impl CdrEncode for CameraInfo {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
        w.encode(&self.header)?;
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model, "CameraInfo.distortion_model")?;
        w.f64_sequence(&self.d, "CameraInfo.d")?;
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        w.encode(&self.roi)
    }
}

impl<'a> CdrDecode<'a> for CameraInfo {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(CameraInfo {
            header: r.decode()?,
            height: r.u32("CameraInfo.height")?,
            width: r.u32("CameraInfo.width")?,
            distortion_model: r.string("CameraInfo.distortion_model")?.to_owned(),
            d: r.f64_sequence("CameraInfo.d")?,
            k: r.f64_array("CameraInfo.k")?,
            r: r.f64_array("CameraInfo.r")?,
            p: r.f64_array("CameraInfo.p")?,
            binning_x: r.u32("CameraInfo.binning_x")?,
            binning_y: r.u32("CameraInfo.binning_y")?,
            roi: r.decode()?,
        })
    }
}

impl RosMessage for CameraInfo {
    const NAME: &'static str = "sensor_msgs/msg/CameraInfo";
    const SCHEMA: &'static str = concat!(
        "std_msgs/Header header\n",
        "uint32 height\n",
        "uint32 width\n",
        "string distortion_model\n",
        "float64[] d\n",
        "float64[9] k\n",
        "float64[9] r\n",
        "float64[12] p\n",
        "uint32 binning_x\n",
        "uint32 binning_y\n",
        "sensor_msgs/RegionOfInterest roi\n",
        header_deps!(),
        separator!("sensor_msgs/RegionOfInterest"),
        roi_msg!()
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::cdr::{encode_into_with, Endianness};
    use proptest::prelude::*;

    fn joint_state() -> JointState {
        JointState {
            header: Header { stamp: Time { sec: 1, nanosec: 500_000_000 }, frame_id: "base".into() },
            name: vec!["j1".into(), "j2".into()],
            position: vec![],
            velocity: vec![],
            effort: vec![1.0, -2.5],
        }
    }

    #[rustfmt::skip]
    const JOINT_STATE_LE: &[u8] = &[
        0x00, 0x01, 0x00, 0x00,                         // CDR_LE, options 0
        0x01, 0x00, 0x00, 0x00,                         // body 0: stamp.sec = 1
        0x00, 0x65, 0xCD, 0x1D,                         // body 4: stamp.nanosec = 500_000_000
        0x05, 0x00, 0x00, 0x00, b'b', b'a', b's', b'e', // body 8: frame_id, length 5 with NUL
        0x00, 0x00, 0x00, 0x00,                         // NUL, pad to 4
        0x02, 0x00, 0x00, 0x00,                         // body 20: name count 2
        0x03, 0x00, 0x00, 0x00, b'j', b'1', 0x00, 0x00, // body 24: "j1", NUL, pad
        0x03, 0x00, 0x00, 0x00, b'j', b'2', 0x00, 0x00, // body 32: "j2", NUL, pad
        0x00, 0x00, 0x00, 0x00,                         // body 40: position count 0 (no padding)
        0x00, 0x00, 0x00, 0x00,                         // body 44: velocity count 0
        0x02, 0x00, 0x00, 0x00,                         // body 48: effort count 2
        0x00, 0x00, 0x00, 0x00,                         // pad to 8
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xF0, 0x3F, // body 56: 1.0
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x04, 0xC0, // body 64: -2.5
    ];

    #[rustfmt::skip]
    const JOINT_STATE_BE: &[u8] = &[
        0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x01,
        0x1D, 0xCD, 0x65, 0x00,
        0x00, 0x00, 0x00, 0x05, b'b', b'a', b's', b'e',
        0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x02,
        0x00, 0x00, 0x00, 0x03, b'j', b'1', 0x00, 0x00,
        0x00, 0x00, 0x00, 0x03, b'j', b'2', 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x02,
        0x00, 0x00, 0x00, 0x00,
        0x3F, 0xF0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0xC0, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    ];

    #[test]
    fn joint_state_golden_bytes() {
        assert_eq!(joint_state().encode().unwrap(), JOINT_STATE_LE);
        assert_eq!(JointState::decode(JOINT_STATE_LE).unwrap(), joint_state());
        let mut be = Vec::new();
        encode_into_with(&joint_state(), &mut be, Endianness::Big).unwrap();
        assert_eq!(be, JOINT_STATE_BE);
    }

    #[test]
    fn joint_state_big_endian_decodes_to_the_same_struct() {
        assert_eq!(JointState::decode(JOINT_STATE_BE).unwrap(), joint_state());
    }

    #[test]
    fn trailing_bytes_are_accepted() {
        for tail in [&[0u8, 0, 0, 0][..], &[0xAA; 13][..]] {
            let mut bytes = JOINT_STATE_LE.to_vec();
            bytes.extend_from_slice(tail);
            assert_eq!(JointState::decode(&bytes).unwrap(), joint_state());
        }
    }

    #[test]
    fn header_options_are_ignored() {
        for options in [[0x00, 0x03], [0xFF, 0xFF], [0x80, 0x00]] {
            let mut bytes = JOINT_STATE_LE.to_vec();
            bytes[2..4].copy_from_slice(&options);
            assert_eq!(JointState::decode(&bytes).unwrap(), joint_state());
            let mut bytes = JOINT_STATE_BE.to_vec();
            bytes[2..4].copy_from_slice(&options);
            assert_eq!(JointState::decode(&bytes).unwrap(), joint_state());
        }
    }

    #[test]
    fn unknown_representation_ids_are_rejected() {
        for id in [[0x00, 0x02], [0x00, 0x03], [0x00, 0x06], [0x00, 0x07], [0x00, 0x0a], [0x01, 0x00]] {
            let mut bytes = JOINT_STATE_LE.to_vec();
            bytes[0..2].copy_from_slice(&id);
            let err = JointState::decode(&bytes).unwrap_err();
            assert!(matches!(err, CdrError::UnsupportedRepresentation { .. }), "{err}");
        }
    }

    #[test]
    fn truncated_joint_state_reports_the_field_and_offset() {
        let cut = |n: usize| JointState::decode(&JOINT_STATE_LE[..n]).unwrap_err();
        assert_eq!(cut(3), CdrError::NoHeader { len: 3 });
        assert_eq!(cut(4), CdrError::Truncated { field: "Time.sec", offset: 4, needed: 4, len: 4 });
        assert_eq!(cut(10), CdrError::Truncated { field: "Time.nanosec", offset: 8, needed: 4, len: 10 });
        assert_eq!(
            cut(20),
            CdrError::StringTooLong { field: "Header.frame_id", offset: 12, length: 5, left: 4 }
        );
        // The padding after "base" is missing: the count would start at 24.
        assert_eq!(cut(22), CdrError::Truncated { field: "JointState.name", offset: 24, needed: 4, len: 22 });
        assert_eq!(
            cut(60),
            CdrError::SequenceTooLong {
                field: "JointState.effort",
                offset: 52,
                count: 2,
                elem_size: 8,
                left: 4
            }
        );
        assert_eq!(
            cut(75),
            CdrError::Truncated { field: "JointState.effort", offset: 68, needed: 8, len: 75 }
        );
        assert_eq!(
            cut(75).to_string(),
            "JointState.effort: 8 bytes needed at offset 68 but the message ends at 75"
        );
        // Every cut fails, and the error points at or before the cut.
        for n in 0..JOINT_STATE_LE.len() {
            let err = cut(n);
            match err {
                CdrError::Truncated { offset, needed, len, .. } => {
                    assert_eq!(len, n);
                    assert!(offset + needed > n, "cut {n}: {err}");
                }
                CdrError::NoHeader { len } => assert!(len < 4),
                ref e => assert!(e.offset() < n, "cut {n}: {err}"),
            }
        }
    }

    fn image() -> Image<'static> {
        // Two rows of two 16UC1 pixels and 2 bytes of row padding each.
        static DATA: [u8; 12] = [0x10, 0x27, 0, 0, 0xAA, 0xAA, 0xE8, 0x03, 0xFF, 0xFF, 0xAA, 0xAA];
        Image {
            header: Header { stamp: Time { sec: 7, nanosec: 9 }, frame_id: "camera_depth".into() },
            height: 2,
            width: 2,
            encoding: encodings::DEPTH_16UC1,
            is_bigendian: 0,
            step: 6,
            data: &DATA,
        }
    }

    fn camera_info() -> CameraInfo {
        CameraInfo {
            header: Header { stamp: Time { sec: -1, nanosec: 1 }, frame_id: "cam".into() },
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.0, 0.0, 0.05],
            k: [600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [600.0, 0.0, 320.0, 0.0, 0.0, 600.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 1,
            binning_y: 2,
            roi: RegionOfInterest { x_offset: 3, y_offset: 4, height: 5, width: 6, do_rectify: true },
        }
    }

    #[test]
    fn camera_info_gives_the_intrinsics_and_an_unset_one_none() {
        let k = camera_info().intrinsics().unwrap();
        assert_eq!((k.width, k.height, k.fx, k.fy, k.cx, k.cy), (640, 480, 600.0, 600.0, 320.0, 240.0));
        let unset = CameraInfo { k: [0.0; 9], ..camera_info() };
        assert_eq!(unset.intrinsics(), None);
        assert_eq!(CameraInfo { width: 0, ..camera_info() }.intrinsics(), None);
    }

    fn round_trip<M>(msg: &M) -> M
    where
        M: RosMessage + for<'a> CdrDecode<'a> + PartialEq + core::fmt::Debug,
    {
        let bytes = msg.encode().unwrap();
        assert_eq!(bytes.len() % 4, 0, "padded to a multiple of 4");
        let mut be = Vec::new();
        encode_into_with(msg, &mut be, Endianness::Big).unwrap();
        assert_eq!(M::decode(&be).unwrap(), *msg);
        M::decode(&bytes).unwrap()
    }

    #[test]
    fn round_trips() {
        let t = Time { sec: -5, nanosec: 999_999_999 };
        assert_eq!(round_trip(&t), t);
        let h = Header { stamp: t, frame_id: "".into() };
        assert_eq!(round_trip(&h), h);
        let s = StringMsg { data: "trial 3: receiver pulls".into() };
        assert_eq!(round_trip(&s), s);
        assert_eq!(round_trip(&joint_state()), joint_state());
        assert_eq!(round_trip(&JointState::default()), JointState::default());
        let roi = camera_info().roi;
        assert_eq!(round_trip(&roi), roi);
        assert_eq!(round_trip(&camera_info()), camera_info());

        let img = image();
        let bytes = img.encode().unwrap();
        let back = Image::decode(&bytes).unwrap();
        assert_eq!(back, img);
        // Zero-copy: the decoded data lies inside the message buffer.
        let range = bytes.as_ptr_range();
        assert!(range.contains(&back.data.as_ptr()) && range.contains(&back.encoding.as_ptr()));
    }

    #[test]
    fn string_msg_golden_bytes() {
        let bytes = StringMsg { data: "hi".into() }.encode().unwrap();
        assert_eq!(bytes, [0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0, 0]);
    }

    #[test]
    fn camera_info_layout() {
        let bytes = camera_info().encode().unwrap();
        // header 4 + stamp 8 + "cam" 8 + height/width 8 + "plumb_bob" 14 -> body 38,
        // d count at 40, d elements at 48, then k, r, p (30 f64), binning, roi.
        assert_eq!(&bytes[44..48], &5u32.to_le_bytes(), "d count at body offset 40");
        assert_eq!(&bytes[52..60], &0.1f64.to_le_bytes(), "d[0] at body offset 48");
        let after_p = 4 + 48 + 8 * 5 + 8 * 30;
        assert_eq!(&bytes[after_p..after_p + 8], &[1, 0, 0, 0, 2, 0, 0, 0], "binning");
        assert_eq!(bytes[after_p + 24], 1, "roi.do_rectify");
        assert_eq!(bytes.len(), after_p + 28, "padded to 4");
    }

    #[test]
    fn roi_bool_is_checked() {
        let mut bytes = camera_info().encode().unwrap();
        let at = bytes.len() - 4;
        bytes[at] = 7;
        let err = CameraInfo::decode(&bytes).unwrap_err();
        assert_eq!(err, CdrError::InvalidBool { field: "RegionOfInterest.do_rectify", offset: at, value: 7 });
    }

    #[test]
    fn time_nanos() {
        assert_eq!(Time::from_nanos(1_500_000_000), Some(Time { sec: 1, nanosec: 500_000_000 }));
        assert_eq!(Time::from_nanos(-1), Some(Time { sec: -1, nanosec: 999_999_999 }));
        assert_eq!(Time::from_nanos(i64::MAX), None);
        assert_eq!(Time { sec: -1, nanosec: 999_999_999 }.as_nanos(), -1);
        assert_eq!(Time { sec: i32::MAX, nanosec: u32::MAX }.as_nanos(), 2_147_483_651_294_967_295);
    }

    // -- schemas ------------------------------------------------------------

    const PRIMITIVES: &[&str] = &[
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
        "int64", "uint64", "string", "wstring",
    ];

    /// Splits a schema into (type name, field lines) sections, checking the
    /// separators; returns the sections and the field types they reference.
    fn parse_schema(top: &str, schema: &str) -> Vec<(String, Vec<(String, String)>)> {
        let mut sections = vec![(top.to_owned(), Vec::new())];
        let mut lines = schema.lines();
        while let Some(line) = lines.next() {
            if line.starts_with('=') {
                assert_eq!(line, "=".repeat(80), "separator must be exactly 80 '='");
                let msg = lines.next().expect("MSG: line after the separator");
                let name = msg.strip_prefix("MSG: ").expect("MSG: line");
                sections.push((name.to_owned(), Vec::new()));
                continue;
            }
            let line = line.split('#').next().unwrap().trim();
            if line.is_empty() {
                continue;
            }
            let (ty, name) = line.split_once(' ').expect("field line is `type name`");
            assert!(
                name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'),
                "field name {name:?}"
            );
            let base = ty.split('[').next().unwrap();
            if let Some(bound) = ty.strip_prefix(base) {
                let inner = bound.strip_prefix('[').and_then(|b| b.strip_suffix(']'));
                assert!(
                    bound.is_empty() || inner.is_some_and(|n| n.chars().all(|c| c.is_ascii_digit())),
                    "array syntax in {ty:?}"
                );
            }
            sections.last_mut().unwrap().1.push((base.to_owned(), name.to_owned()));
        }
        sections
    }

    fn check_schema<M: RosMessage>(top: &str, expected_deps: &[&str], fields: &[&str]) {
        let sections = parse_schema(top, M::SCHEMA);
        let names: Vec<&str> = sections.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(&names[1..], expected_deps, "{}: dependencies in order, each once", M::NAME);
        // Every non-primitive field type is defined exactly once, and nothing else is.
        let mut referenced: Vec<&str> = sections
            .iter()
            .flat_map(|(_, f)| f.iter().map(|(t, _)| t.as_str()))
            .filter(|t| !PRIMITIVES.contains(t))
            .collect();
        referenced.sort_unstable();
        referenced.dedup();
        let mut defined = names[1..].to_vec();
        defined.sort_unstable();
        assert_eq!(referenced, defined, "{}", M::NAME);
        let top_fields: Vec<&str> = sections[0].1.iter().map(|(_, n)| n.as_str()).collect();
        assert_eq!(top_fields, fields, "{}", M::NAME);
        assert!(M::SCHEMA.ends_with('\n'));
        assert_eq!(M::NAME.split('/').collect::<Vec<_>>(), {
            let (pkg, name) = top.split_once('/').unwrap();
            vec![pkg, "msg", name]
        });
    }

    #[test]
    fn schemas() {
        let header = ["std_msgs/Header", "builtin_interfaces/Time"];
        check_schema::<JointState>(
            "sensor_msgs/JointState",
            &header,
            &["header", "name", "position", "velocity", "effort"],
        );
        check_schema::<Image>(
            "sensor_msgs/Image",
            &header,
            &["header", "height", "width", "encoding", "is_bigendian", "step", "data"],
        );
        check_schema::<CameraInfo>(
            "sensor_msgs/CameraInfo",
            &["std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/RegionOfInterest"],
            &[
                "header",
                "height",
                "width",
                "distortion_model",
                "d",
                "k",
                "r",
                "p",
                "binning_x",
                "binning_y",
                "roi",
            ],
        );
        check_schema::<StringMsg>("std_msgs/String", &[], &["data"]);
        check_schema::<Header>("std_msgs/Header", &["builtin_interfaces/Time"], &["stamp", "frame_id"]);
        check_schema::<Time>("builtin_interfaces/Time", &[], &["sec", "nanosec"]);
        check_schema::<RegionOfInterest>(
            "sensor_msgs/RegionOfInterest",
            &[],
            &["x_offset", "y_offset", "height", "width", "do_rectify"],
        );
        assert_eq!(
            JointState::SCHEMA,
            "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n\
             float64[] effort\n\
             ================================================================================\n\
             MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
             ================================================================================\n\
             MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
        );
        assert!(CameraInfo::SCHEMA.contains("\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n"));
    }

    // -- images -------------------------------------------------------------

    #[test]
    fn bytes_per_pixel() {
        for (enc, bpp) in [("rgb8", 3), ("bgr8", 3), ("mono8", 1), ("16UC1", 2), ("mono16", 2), ("32FC1", 4)]
        {
            assert_eq!(Image::bytes_per_pixel(enc), Some(bpp), "{enc}");
        }
        assert_eq!(Image::bytes_per_pixel("RGB8"), None);
        assert_eq!(Image::bytes_per_pixel("yuv422"), None);
    }

    #[test]
    fn validate_accepts_a_consistent_image() {
        image().validate().unwrap();
        let empty = Image { height: 0, width: 0, step: 0, data: &[], ..image() };
        empty.validate().unwrap();
    }

    #[test]
    fn validate_names_the_mismatch() {
        let data = [0u8; 1000];
        let img = Image { height: 10, width: 300, step: 900, encoding: "rgb8", data: &data, ..image() };
        let err = img.validate().unwrap_err();
        assert_eq!(err, ImageError::DataSize { len: 1000, height: 10, step: 900, needed: 9000 });
        assert_eq!(err.to_string(), "data is 1000 bytes, height 10 x step 900 needs 9000");

        let short = Image { step: 899, ..img.clone() };
        assert_eq!(
            short.validate().unwrap_err().to_string(),
            "step 899 is shorter than a row: width 300 x 3 bytes per pixel needs 900"
        );
        let unknown = Image { encoding: "yuv422", ..img.clone() };
        assert!(
            matches!(unknown.validate(), Err(ImageError::UnknownEncoding { encoding }) if encoding == "yuv422")
        );
        let flag = Image { is_bigendian: 2, ..image() };
        assert_eq!(flag.validate().unwrap_err(), ImageError::BadEndianFlag { value: 2 });
        // Products that would overflow u32 are computed in u64.
        let huge = Image { height: u32::MAX, width: u32::MAX, step: u32::MAX, encoding: "mono8", ..image() };
        assert_eq!(
            huge.validate().unwrap_err(),
            ImageError::DataSize {
                len: 12,
                height: u32::MAX,
                step: u32::MAX,
                needed: u64::from(u32::MAX) * u64::from(u32::MAX)
            }
        );
        let wide = Image { width: u32::MAX, step: u32::MAX, encoding: "32FC1", ..image() };
        assert!(matches!(wide.validate(), Err(ImageError::StepTooShort { needed: 17_179_869_180, .. })));
    }

    #[test]
    fn depth_16uc1_is_millimetres() {
        let img = image(); // rows: [10000 mm, 0 mm, pad 2], [1000 mm, 65535 mm, pad 2]
        assert_eq!(img.depth_m(0, 0), Some(10.0));
        assert_eq!(img.depth_m(1, 0), None, "0 = no reading");
        assert_eq!(img.depth_m(0, 1), Some(1.0));
        assert_eq!(img.depth_m(1, 1), Some(65.535));
        assert_eq!(img.depth_m(2, 0), None, "x outside");
        assert_eq!(img.depth_m(0, 2), None, "y outside");
        let be = Image { is_bigendian: 1, ..image() };
        assert_eq!(be.depth_m(0, 1), Some(f32::from(0xE803u16) / 1000.0));
        let bad_flag = Image { is_bigendian: 2, ..image() };
        assert_eq!(bad_flag.depth_m(0, 0), None);
        let colour = Image { encoding: "mono16", ..image() };
        assert_eq!(colour.depth_m(0, 0), None, "not a depth encoding");
        // Data shorter than the geometry says: no panic, no reading.
        let short = Image { data: &[0x10, 0x27], ..image() };
        assert_eq!(short.depth_m(0, 0), Some(10.0));
        assert_eq!(short.depth_m(0, 1), None);
        // A step too short for the row: the pixel is not read from the next row.
        let narrow = Image { step: 2, ..image() };
        assert_eq!(narrow.depth_m(1, 0), None);
    }

    #[test]
    fn depth_32fc1_is_metres() {
        let mut data = Vec::new();
        for v in [1.25f32, f32::NAN, 0.0, f32::INFINITY, -1.0, 0.5] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        let img = Image { height: 2, width: 3, step: 12, encoding: "32FC1", data: &data, ..image() };
        img.validate().unwrap();
        assert_eq!(img.depth_m(0, 0), Some(1.25));
        assert_eq!(img.depth_m(1, 0), None, "NaN = no reading");
        assert_eq!(img.depth_m(2, 0), None, "0 is no distance");
        assert_eq!(img.depth_m(0, 1), None, "inf is no distance");
        assert_eq!(img.depth_m(1, 1), None, "negative is no distance");
        assert_eq!(img.depth_m(2, 1), Some(0.5));
        let be_data: Vec<u8> = [2.0f32, 3.0].iter().flat_map(|v| v.to_be_bytes()).collect();
        let be = Image {
            height: 1,
            width: 2,
            step: 8,
            encoding: "32FC1",
            is_bigendian: 1,
            data: &be_data,
            ..image()
        };
        assert_eq!(be.depth_m(1, 0), Some(3.0));
    }

    // -- properties ---------------------------------------------------------

    fn float() -> impl Strategy<Value = f64> {
        // Every bit pattern, NaN payloads included.
        any::<u64>().prop_map(f64::from_bits)
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|f| f.to_bits()).collect()
    }

    fn header_strategy() -> impl Strategy<Value = Header> {
        (any::<i32>(), any::<u32>(), any::<String>())
            .prop_map(|(sec, nanosec, frame_id)| Header { stamp: Time { sec, nanosec }, frame_id })
    }

    fn joint_state_strategy() -> impl Strategy<Value = JointState> {
        let seq = || prop::collection::vec(float(), 0..8);
        (header_strategy(), prop::collection::vec(any::<String>(), 0..8), seq(), seq(), seq()).prop_map(
            |(header, name, position, velocity, effort)| JointState {
                header,
                name,
                position,
                velocity,
                effort,
            },
        )
    }

    fn camera_info_strategy() -> impl Strategy<Value = CameraInfo> {
        (
            header_strategy(),
            any::<(u32, u32, String)>(),
            prop::collection::vec(float(), 0..14),
            prop::collection::vec(float(), 30),
            any::<(u32, u32, u32, u32, u32, u32, bool)>(),
        )
            .prop_map(
                |(header, (height, width, distortion_model), d, krp, (bx, by, x, y, h, w, rect))| {
                    let mut k = [0.0; 9];
                    let mut r = [0.0; 9];
                    let mut p = [0.0; 12];
                    k.copy_from_slice(&krp[..9]);
                    r.copy_from_slice(&krp[9..18]);
                    p.copy_from_slice(&krp[18..]);
                    CameraInfo {
                        header,
                        height,
                        width,
                        distortion_model,
                        d,
                        k,
                        r,
                        p,
                        binning_x: bx,
                        binning_y: by,
                        roi: RegionOfInterest {
                            x_offset: x,
                            y_offset: y,
                            height: h,
                            width: w,
                            do_rectify: rect,
                        },
                    }
                },
            )
    }

    fn endianness() -> impl Strategy<Value = Endianness> {
        prop_oneof![Just(Endianness::Little), Just(Endianness::Big)]
    }

    fn encode_with<M: CdrEncode>(msg: &M, e: Endianness) -> Vec<u8> {
        let mut out = Vec::new();
        encode_into_with(msg, &mut out, e).unwrap();
        out
    }

    /// Decodes `bytes` as every type; must never panic.
    fn decode_all(bytes: &[u8]) {
        let _ = Time::decode(bytes);
        let _ = Header::decode(bytes);
        let _ = StringMsg::decode(bytes);
        let _ = JointState::decode(bytes);
        let _ = RegionOfInterest::decode(bytes);
        let _ = CameraInfo::decode(bytes);
        if let Ok(img) = Image::decode(bytes) {
            let _ = img.validate();
            let _ = img.depth_m(0, 0);
            let _ = img.depth_m(img.width.saturating_sub(1), img.height.saturating_sub(1));
        }
    }

    proptest! {
        #[test]
        fn joint_state_round_trip(msg in joint_state_strategy(), e in endianness()) {
            let bytes = encode_with(&msg, e);
            let back = JointState::decode(&bytes).unwrap();
            prop_assert_eq!(&back.header, &msg.header);
            prop_assert_eq!(&back.name, &msg.name);
            prop_assert_eq!(bits(&back.position), bits(&msg.position));
            prop_assert_eq!(bits(&back.velocity), bits(&msg.velocity));
            prop_assert_eq!(bits(&back.effort), bits(&msg.effort));
            prop_assert_eq!(encode_with(&back, e), bytes);
        }

        #[test]
        fn image_round_trip(
            header in header_strategy(),
            (height, width, step, is_bigendian) in any::<(u32, u32, u32, u8)>(),
            encoding in "[a-zA-Z0-9_]{0,12}",
            data in prop::collection::vec(any::<u8>(), 0..256),
            e in endianness(),
        ) {
            let msg = Image { header, height, width, encoding: &encoding, is_bigendian, step, data: &data };
            let bytes = encode_with(&msg, e);
            prop_assert_eq!(Image::decode(&bytes).unwrap(), msg);
        }

        #[test]
        fn camera_info_round_trip(msg in camera_info_strategy(), e in endianness()) {
            let bytes = encode_with(&msg, e);
            let back = CameraInfo::decode(&bytes).unwrap();
            prop_assert_eq!(&back.header, &msg.header);
            prop_assert_eq!(&back.distortion_model, &msg.distortion_model);
            prop_assert_eq!((back.height, back.width, back.binning_x, back.binning_y), (msg.height, msg.width, msg.binning_x, msg.binning_y));
            prop_assert_eq!(back.roi, msg.roi);
            prop_assert_eq!(bits(&back.d), bits(&msg.d));
            prop_assert_eq!(bits(&back.k), bits(&msg.k));
            prop_assert_eq!(bits(&back.r), bits(&msg.r));
            prop_assert_eq!(bits(&back.p), bits(&msg.p));
            prop_assert_eq!(encode_with(&back, e), bytes);
        }

        #[test]
        fn decoding_arbitrary_bytes_never_panics(
            id in prop_oneof![Just([0u8, 0]), Just([0, 1]), any::<[u8; 2]>()],
            body in prop::collection::vec(any::<u8>(), 0..512),
        ) {
            let mut bytes = vec![id[0], id[1], 0, 0];
            bytes.extend_from_slice(&body);
            decode_all(&bytes);
            decode_all(&body);
        }

        #[test]
        fn decoding_mutated_messages_never_panics(
            which in 0usize..3,
            e in endianness(),
            flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
            cut in any::<prop::sample::Index>(),
        ) {
            let mut bytes = match which {
                0 => encode_with(&joint_state(), e),
                1 => encode_with(&image(), e),
                _ => encode_with(&camera_info(), e),
            };
            for (at, value) in flips {
                let i = at.index(bytes.len());
                bytes[i] = value;
            }
            decode_all(&bytes);
            let n = cut.index(bytes.len() + 1);
            decode_all(&bytes[..n]);
        }
    }
}
