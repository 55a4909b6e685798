//! The messages live data and dumps share, below both `sources/` and `dump/`:
//!
//! * [`cdr`], [`ros2`]: the CDR codec and the ROS 2 message types (what the
//!   DDS reader decodes and a dump holds).
//! * [`log_msgs`]: the decision log's messages (`handover_msgs` and Foxglove's
//!   `ImageAnnotations`).
//! * [`trial`]: trial annotations and recorded scripted-camera verdicts.

pub mod cdr;
pub mod log_msgs;
pub mod ros2;
pub mod trial;
