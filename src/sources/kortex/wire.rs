//! The Kortex API's wire format, as far as this controller speaks it
//! (`../shared/reference/FACTS.md`, "Kortex API transport"): protobuf
//! messages declared here with `prost` derives (no protoc, no .proto
//! files), the `Frame` header's packed words, and the TCP stream framing.
//!
//! - TCP (port 10000): 8 magic bytes `07 78 45 74 52 6F 4B 07`, a big-endian
//!   u32 length, one serialized `Frame`. UDP (10001): one `Frame` per
//!   datagram, no prefix.
//! - `Frame { Header header = 1; bytes payload = 2; }`, `Header { fixed32
//!   frame_info = 1; fixed32 message_info = 2; fixed32 service_info = 3;
//!   fixed32 payload_info = 4; }`.
//! - Field numbers of `Session.CreateSessionInfo`, `BaseCyclic.Feedback`,
//!   `BaseFeedback` and `ActuatorFeedback` as FACTS.md gives them. Where it
//!   gives no wire type (`Feedback.frame_id`, the base's fault banks) the
//!   cyclic messages' fixed32 is assumed: confirmed on the emulator only.
//!
//! Decoding never panics: prost checks every length against the bytes
//! left, and [`StreamDecoder`] refuses a length over [`MAX_FRAME`] before
//! buffering it.

use prost::Message;

/// The TCP stream's frame prefix.
pub const MAGIC: [u8; 8] = [0x07, 0x78, 0x45, 0x74, 0x52, 0x6F, 0x4B, 0x07];
/// The largest frame accepted (a feedback of 7 actuators is about 600 bytes).
pub const MAX_FRAME: usize = 64 * 1024;

/// Function UIDs: service id in the upper 16 bits, function id in the lower.
pub const CREATE_SESSION: u32 = 0x10001;
pub const CLOSE_SESSION: u32 = 0x10002;
pub const KEEP_ALIVE: u32 = 0x10003;
pub const REFRESH_FEEDBACK: u32 = 0x30003;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameType {
    Request = 1,
    Response = 3,
    Notification = 5,
}

impl FrameType {
    fn from_bits(b: u32) -> Option<FrameType> {
        match b {
            1 => Some(FrameType::Request),
            3 => Some(FrameType::Response),
            5 => Some(FrameType::Notification),
            _ => None,
        }
    }
}

/// `Kinova.Api.Frame`.
#[derive(Clone, PartialEq, Message)]
pub struct Frame {
    #[prost(message, optional, tag = "1")]
    pub header: Option<Header>,
    #[prost(bytes = "vec", tag = "2")]
    pub payload: Vec<u8>,
}

/// `Kinova.Api.Header`: four packed words.
#[derive(Clone, Copy, PartialEq, Message)]
pub struct Header {
    #[prost(fixed32, tag = "1")]
    pub frame_info: u32,
    #[prost(fixed32, tag = "2")]
    pub message_info: u32,
    #[prost(fixed32, tag = "3")]
    pub service_info: u32,
    #[prost(fixed32, tag = "4")]
    pub payload_info: u32,
}

/// `Kinova.Api.Session.CreateSessionInfo` (timeouts in ms).
#[derive(Clone, PartialEq, Message)]
pub struct CreateSessionInfo {
    #[prost(string, tag = "1")]
    pub username: String,
    #[prost(uint32, tag = "2")]
    pub session_inactivity_timeout: u32,
    #[prost(string, tag = "3")]
    pub password: String,
    #[prost(uint32, tag = "4")]
    pub connection_inactivity_timeout: u32,
}

/// `Kinova.Api.BaseCyclic.Feedback` (the fields read here).
#[derive(Clone, PartialEq, Message)]
pub struct Feedback {
    #[prost(fixed32, tag = "1")]
    pub frame_id: u32,
    #[prost(message, optional, tag = "2")]
    pub base: Option<BaseFeedback>,
    #[prost(message, repeated, tag = "3")]
    pub actuators: Vec<ActuatorFeedback>,
}

/// `Kinova.Api.BaseCyclic.BaseFeedback` (the fields read here).
#[derive(Clone, PartialEq, Message)]
pub struct BaseFeedback {
    #[prost(uint32, tag = "2")]
    pub active_state: u32,
    #[prost(float, tag = "25")]
    pub tool_external_wrench_force_x: f32,
    #[prost(float, tag = "26")]
    pub tool_external_wrench_force_y: f32,
    #[prost(float, tag = "27")]
    pub tool_external_wrench_force_z: f32,
    #[prost(float, tag = "28")]
    pub tool_external_wrench_torque_x: f32,
    #[prost(float, tag = "29")]
    pub tool_external_wrench_torque_y: f32,
    #[prost(float, tag = "30")]
    pub tool_external_wrench_torque_z: f32,
    #[prost(fixed32, tag = "31")]
    pub fault_bank_a: u32,
    #[prost(fixed32, tag = "32")]
    pub fault_bank_b: u32,
}

/// `Kinova.Api.BaseCyclic.ActuatorFeedback` (the fields read here).
#[derive(Clone, PartialEq, Message)]
pub struct ActuatorFeedback {
    #[prost(fixed32, tag = "1")]
    pub command_id: u32,
    #[prost(fixed32, tag = "2")]
    pub status_flags: u32,
    /// Degrees.
    #[prost(float, tag = "4")]
    pub position: f32,
    /// Degrees per second.
    #[prost(float, tag = "5")]
    pub velocity: f32,
    /// N·m.
    #[prost(float, tag = "6")]
    pub torque: f32,
    #[prost(float, tag = "7")]
    pub current_motor: f32,
    #[prost(float, tag = "8")]
    pub voltage: f32,
    #[prost(float, tag = "9")]
    pub temperature_motor: f32,
    #[prost(fixed32, tag = "11")]
    pub fault_bank_a: u32,
    #[prost(fixed32, tag = "12")]
    pub fault_bank_b: u32,
}

/// A header's words, unpacked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeaderFields {
    pub frame_type: FrameType,
    pub device_id: u8,
    pub error_code: u8,
    pub error_sub_code: u16,
    /// Service id (upper 16 bits) and function id (lower 16).
    pub function_uid: u32,
    pub session_id: u16,
    pub message_id: u16,
    pub payload_len: u32,
}

/// Why a frame is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("undecodable {what}: {message}")]
    Decode { what: &'static str, message: String },
    #[error("frame without a header")]
    NoHeader,
    #[error("header version {0}, not 1")]
    Version(u32),
    #[error("frame type {0} (1 request, 3 response, 5 notification)")]
    FrameType(u32),
    #[error("payload of {got} bytes, the header says {said}")]
    PayloadLength { got: usize, said: u32 },
    #[error("bad stream magic {0:02x?}")]
    Magic([u8; 8]),
    #[error("frame of {0} bytes over the {MAX_FRAME}-byte limit")]
    TooLong(usize),
}

impl HeaderFields {
    /// A request or response of `uid` on `session`, message `id`.
    pub fn new(frame_type: FrameType, function_uid: u32, session_id: u16, message_id: u16) -> Self {
        HeaderFields {
            frame_type,
            device_id: 0,
            error_code: 0,
            error_sub_code: 0,
            function_uid,
            session_id,
            message_id,
            payload_len: 0,
        }
    }

    pub fn pack(&self) -> Header {
        Header {
            frame_info: (1 << 28)
                | ((self.frame_type as u32) << 24)
                | (u32::from(self.device_id) << 16)
                | ((u32::from(self.error_code) & 0xF) << 12)
                | (u32::from(self.error_sub_code) & 0xFFF),
            message_info: (u32::from(self.session_id) << 16) | u32::from(self.message_id),
            // Service version 1 in the top four bits.
            service_info: (1 << 28) | (self.function_uid & 0x0FFF_FFFF),
            payload_info: self.payload_len & 0x00FF_FFFF,
        }
    }

    pub fn unpack(h: &Header) -> Result<Self, WireError> {
        let version = h.frame_info >> 28;
        if version != 1 {
            return Err(WireError::Version(version));
        }
        let t = (h.frame_info >> 24) & 0xF;
        Ok(HeaderFields {
            frame_type: FrameType::from_bits(t).ok_or(WireError::FrameType(t))?,
            device_id: ((h.frame_info >> 16) & 0xFF) as u8,
            error_code: ((h.frame_info >> 12) & 0xF) as u8,
            error_sub_code: (h.frame_info & 0xFFF) as u16,
            function_uid: h.service_info & 0x0FFF_FFFF,
            session_id: (h.message_info >> 16) as u16,
            message_id: (h.message_info & 0xFFFF) as u16,
            payload_len: h.payload_info & 0x00FF_FFFF,
        })
    }
}

/// A frame's bytes: `fields` (its payload length filled in) and `payload`.
pub fn encode_frame(mut fields: HeaderFields, payload: Vec<u8>) -> Vec<u8> {
    fields.payload_len = payload.len() as u32;
    Frame { header: Some(fields.pack()), payload }.encode_to_vec()
}

/// A frame from its bytes, header checked.
pub fn decode_frame(bytes: &[u8]) -> Result<(HeaderFields, Vec<u8>), WireError> {
    let f = Frame::decode(bytes).map_err(|e| WireError::Decode { what: "Frame", message: e.to_string() })?;
    let fields = HeaderFields::unpack(&f.header.ok_or(WireError::NoHeader)?)?;
    if f.payload.len() != fields.payload_len as usize {
        return Err(WireError::PayloadLength { got: f.payload.len(), said: fields.payload_len });
    }
    Ok((fields, f.payload))
}

/// A payload message of type `M`.
pub fn decode_payload<M: Message + Default>(what: &'static str, payload: &[u8]) -> Result<M, WireError> {
    M::decode(payload).map_err(|e| WireError::Decode { what, message: e.to_string() })
}

/// A frame for the TCP stream: magic, big-endian length, the frame.
pub fn stream_bytes(frame: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(12 + frame.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&(frame.len() as u32).to_be_bytes());
    out.extend_from_slice(frame);
    out
}

/// Cuts the TCP stream into frames, whatever the reads' sizes.
#[derive(Default)]
pub struct StreamDecoder {
    buf: Vec<u8>,
}

impl StreamDecoder {
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next whole frame's bytes, `None` while it is incomplete. A bad
    /// magic or an overlong length is an error: the stream cannot be
    /// resynchronised and the session must be dropped.
    pub fn next_frame(&mut self) -> Result<Option<Vec<u8>>, WireError> {
        if self.buf.len() < 12 {
            return Ok(None);
        }
        let mut magic = [0u8; 8];
        magic.copy_from_slice(&self.buf[..8]);
        if magic != MAGIC {
            return Err(WireError::Magic(magic));
        }
        let len = u32::from_be_bytes([self.buf[8], self.buf[9], self.buf[10], self.buf[11]]) as usize;
        if len > MAX_FRAME {
            return Err(WireError::TooLong(len));
        }
        if self.buf.len() < 12 + len {
            return Ok(None);
        }
        let frame = self.buf[12..12 + len].to_vec();
        self.buf.drain(..12 + len);
        Ok(Some(frame))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_words_pack_and_unpack() {
        let f = HeaderFields {
            payload_len: 37,
            ..HeaderFields::new(FrameType::Response, REFRESH_FEEDBACK, 7, 0xFFFF)
        };
        let h = f.pack();
        assert_eq!(h.frame_info >> 28, 1, "version 1");
        assert_eq!((h.frame_info >> 24) & 0xF, 3, "response");
        assert_eq!(h.service_info, 0x1003_0003);
        assert_eq!(h.message_info, 0x0007_FFFF);
        assert_eq!(HeaderFields::unpack(&h), Ok(f));
        assert_eq!(HeaderFields::unpack(&Header { frame_info: 2 << 28, ..h }), Err(WireError::Version(2)));
        assert_eq!(
            HeaderFields::unpack(&Header { frame_info: (1 << 28) | (2 << 24), ..h }),
            Err(WireError::FrameType(2))
        );
    }

    #[test]
    fn a_feedback_round_trips_and_field_numbers_are_the_facts() {
        let fb = Feedback {
            frame_id: 42,
            base: Some(BaseFeedback {
                active_state: 7,
                tool_external_wrench_force_z: -3.5,
                ..Default::default()
            }),
            actuators: (0..7)
                .map(|j| ActuatorFeedback {
                    position: j as f32 * 10.0,
                    torque: -(j as f32),
                    ..Default::default()
                })
                .collect(),
        };
        let bytes = fb.encode_to_vec();
        assert_eq!(decode_payload::<Feedback>("Feedback", &bytes).unwrap(), fb);
        // frame_id: field 1, fixed32 (tag byte 1 << 3 | 5).
        assert_eq!(&bytes[..5], &[0x0D, 42, 0, 0, 0]);
        // An actuator's torque: field 6, fixed32 float (6 << 3 | 5 = 0x35).
        let a = ActuatorFeedback { torque: 1.0, ..Default::default() }.encode_to_vec();
        assert_eq!(a, [0x35, 0x00, 0x00, 0x80, 0x3F]);
    }

    #[test]
    fn the_stream_is_cut_into_frames_and_garbage_is_refused() {
        let frame = encode_frame(HeaderFields::new(FrameType::Request, KEEP_ALIVE, 1, 2), vec![]);
        let mut bytes = stream_bytes(&frame);
        bytes.extend(stream_bytes(&frame));
        let mut d = StreamDecoder::default();
        for chunk in bytes.chunks(5) {
            d.push(chunk);
        }
        assert_eq!(d.next_frame().unwrap().as_deref(), Some(&frame[..]));
        assert_eq!(d.next_frame().unwrap().as_deref(), Some(&frame[..]));
        assert_eq!(d.next_frame().unwrap(), None);
        let mut bad = StreamDecoder::default();
        bad.push(&[0u8; 12]);
        assert!(matches!(bad.next_frame(), Err(WireError::Magic(_))));
        let mut long = StreamDecoder::default();
        long.push(&MAGIC);
        long.push(&(MAX_FRAME as u32 + 1).to_be_bytes());
        assert!(matches!(long.next_frame(), Err(WireError::TooLong(_))));
        // A frame whose payload disagrees with its header.
        let mut f = Frame::decode(&frame[..]).unwrap();
        f.payload = vec![1, 2, 3];
        assert!(matches!(decode_frame(&f.encode_to_vec()), Err(WireError::PayloadLength { .. })));
    }

    #[test]
    fn hostile_bytes_never_panic() {
        let mut r = crate::rng::SplitMix64::new(7);
        for _ in 0..2000 {
            let len = (r.next_u64() % 64) as usize;
            let bytes: Vec<u8> = (0..len).map(|_| r.next_u64() as u8).collect();
            let _ = decode_frame(&bytes);
            let _ = decode_payload::<Feedback>("Feedback", &bytes);
            let _ = decode_payload::<CreateSessionInfo>("CreateSessionInfo", &bytes);
        }
    }
}
