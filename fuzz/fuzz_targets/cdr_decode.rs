//! Decodes the input as every ROS 2 message type the dump reader knows. No
//! input may panic; whatever decodes must re-encode and decode to the same
//! bytes (floats compared bit for bit through the encoding).
#![no_main]

use handover::msgs::cdr::CdrDecode;
use handover::msgs::ros2::{
    CameraInfo, Header, Image, JointState, RegionOfInterest, RosMessage, StringMsg, Time,
};
use libfuzzer_sys::fuzz_target;

/// Decode; if that works, encode -> decode -> encode must be a fixed point.
fn check<M: RosMessage + for<'b> CdrDecode<'b>>(data: &[u8]) {
    let Ok(msg) = M::decode(data) else { return };
    let bytes = msg.encode().expect("a decoded message re-encodes");
    let again = M::decode(&bytes).expect("an encoded message decodes");
    assert_eq!(again.encode().expect("re-encodes"), bytes, "{} round trip", M::NAME);
}

fn image_round_trip(img: &Image<'_>) {
    let bytes = img.encode().expect("a decoded image re-encodes");
    let again = Image::decode(&bytes).expect("an encoded image decodes");
    assert_eq!(&again, img);
}

fuzz_target!(|data: &[u8]| {
    check::<Time>(data);
    check::<Header>(data);
    check::<StringMsg>(data);
    check::<RegionOfInterest>(data);
    check::<JointState>(data);
    check::<CameraInfo>(data);
    if let Ok(img) = Image::decode(data) {
        image_round_trip(&img);
        let valid = img.validate().is_ok();
        for (x, y) in
            [(0, 0), (img.width / 2, img.height / 2), (img.width.wrapping_sub(1), img.height.wrapping_sub(1))]
        {
            if let Some(d) = img.depth_m(x, y) {
                assert!(d.is_finite() && d > 0.0);
            }
            if valid && x < img.width && y < img.height {
                assert!(img.pixel(x, y).is_some(), "a valid image has every pixel");
            }
        }
    }
});
