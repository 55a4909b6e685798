//! Where torque samples and camera verdicts come from.
//!
//! A source blocks until its next item, as a DDS subscriber or a serial
//! reader would, and returns `None` when its stream ends. The runtime owns
//! one thread per source. Built in: [`scripted`], a repeating script of
//! receiver actions (the physics simulator, dumps and ROS 2 come later).

pub mod ingest;
pub mod inject;
pub mod kortex;
pub mod pacer;
pub mod pairing;
pub mod ros2;
pub mod scripted;
pub mod sim;
pub mod stamps;

use std::sync::atomic::AtomicBool;

use crate::domain::{TorqueSample, VisionVerdict};

// Trial boundaries are a core type; sources carry them.
pub use crate::domain::TrialMarker;

/// One item of a torque stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TorqueItem {
    Sample(TorqueSample),
    Trial(TrialMarker),
    /// Nothing arrived for one sample period or more: the source is alive
    /// but its sensor is silent (the thread beats; the FSM's staleness
    /// check sees the silence). A source blocked without returning this
    /// is a stalled thread.
    Idle,
    /// The arm reports itself in fault (a Kortex feedback's arm state or
    /// fault banks), at this time on the controller's clock: no data to
    /// trust, a fault of its own (`arm-fault`), not a gap to wait out.
    ArmFault(crate::time::Timestamp),
}

/// One item of a camera stream.
// Copied across one channel at 30-60 fps; boxing would allocate per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum VisionItem {
    Verdict(VisionVerdict),
    /// No frame for a frame period or more (see [`TorqueItem::Idle`]).
    Idle,
}

/// The next sample or marker, past any `Idle` (for consumers that want data only).
pub fn next_torque_data(src: &mut dyn TorqueSource, stop: &AtomicBool) -> Option<TorqueItem> {
    loop {
        match src.next(stop)? {
            TorqueItem::Idle => continue,
            item => return Some(item),
        }
    }
}

/// The next verdict, past any `Idle`.
pub fn next_verdict(src: &mut dyn VisionSource, stop: &AtomicBool) -> Option<VisionVerdict> {
    loop {
        if let VisionItem::Verdict(v) = src.next(stop)? {
            return Some(v);
        }
    }
}

pub trait TorqueSource: Send {
    /// Blocks until the next item, or returns `Idle` when the sensor has
    /// been silent a while; `None` when the stream ends or `stop` is set.
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem>;
}

pub trait VisionSource: Send {
    /// Blocks until the next verdict, or returns `Idle` when the camera
    /// has been silent a while; `None` when the stream ends or `stop` is set.
    fn next(&mut self, stop: &AtomicBool) -> Option<VisionItem>;
}
