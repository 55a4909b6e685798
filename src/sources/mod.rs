//! Where torque samples and camera verdicts come from.
//!
//! A source blocks until its next item, as a DDS subscriber or a serial
//! reader would, and returns `None` when its stream ends. The runtime owns
//! one thread per source. Built in: [`scripted`], a repeating script of
//! receiver actions (the physics simulator, dumps and ROS 2 come later).

pub mod scripted;
pub mod sim;

use std::sync::atomic::AtomicBool;

use crate::domain::{ActionClass, TorqueSample, VisionVerdict};
use crate::time::Timestamp;

/// A trial boundary: the robot presents a fresh object to a receiver who
/// will perform `action` (known to scripted and simulated sources only).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrialMarker {
    pub trial: u32,
    pub action: ActionClass,
    /// When the object is presented.
    pub start: Timestamp,
    /// When the receiver's action begins (for release latency).
    pub action_start: Timestamp,
    /// When the trial ends (the next may begin).
    pub end: Timestamp,
}

/// One item of a torque stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TorqueItem {
    Sample(TorqueSample),
    Trial(TrialMarker),
}

pub trait TorqueSource: Send {
    /// Blocks until the next item; `None` when the stream ends or `stop` is set.
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem>;
}

pub trait VisionSource: Send {
    /// Blocks until the next verdict; `None` when the stream ends or `stop` is set.
    fn next(&mut self, stop: &AtomicBool) -> Option<VisionVerdict>;
}
