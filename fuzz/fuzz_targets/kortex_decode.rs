//! Decodes the input as the Kortex API's wire: a UDP datagram (a `Frame`,
//! its header's words, then its payload as a BaseCyclic feedback and as
//! CreateSessionInfo, the feedback as a torque sample) and a TCP stream cut
//! into reads of a size the first byte picks. No input may panic; a frame
//! that decodes re-encodes to one that decodes the same; a sample made of a
//! feedback has wrapped angles.
#![no_main]

use handover::sources::kortex::feedback_sample;
use handover::sources::kortex::wire::{
    decode_frame, decode_payload, encode_frame, CreateSessionInfo, Feedback, StreamDecoder, MAX_FRAME,
};
use handover::time::Timestamp;
use libfuzzer_sys::fuzz_target;

fn datagram(data: &[u8]) {
    let Ok((header, payload)) = decode_frame(data) else { return };
    let (again, same) = decode_frame(&encode_frame(header, payload.clone())).expect("a decoded frame re-encodes");
    assert_eq!((again, &same), (header, &payload), "frame round trip");
    if let Ok(fb) = decode_payload::<Feedback>("Feedback", &payload) {
        if let Ok(s) = feedback_sample(&fb, Timestamp::ZERO, &[4]) {
            let q = s.positions_rad.expect("a feedback has angles");
            for a in q.into_iter().filter(|a| a.is_finite()) {
                assert!(a > -std::f64::consts::PI - 1e-9 && a <= std::f64::consts::PI + 1e-9, "{a} not wrapped");
            }
        }
    }
    let _ = decode_payload::<CreateSessionInfo>("CreateSessionInfo", &payload);
}

fuzz_target!(|data: &[u8]| {
    datagram(data);
    let cut = data.first().map_or(1, |b| usize::from(*b) % 17 + 1);
    let mut stream = StreamDecoder::default();
    for chunk in data.chunks(cut) {
        stream.push(chunk);
        loop {
            match stream.next_frame() {
                Ok(Some(frame)) => {
                    assert!(frame.len() <= MAX_FRAME, "an overlong frame was let through");
                    datagram(&frame);
                }
                Ok(None) => break,
                // The session is dropped on a bad stream: nothing more to read.
                Err(_) => return,
            }
        }
    }
});
