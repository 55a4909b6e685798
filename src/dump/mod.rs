//! Recorded sensor dumps and decision logs: MCAP files with ROS 2 messages.
//!
//! * [`cdr`], [`ros2`]: the CDR codec and the ROS 2 message types.
//! * [`file`]: MCAP reading and writing with the ROS 2 profile.
//! * [`trial`]: trial annotations and recorded scripted-camera verdicts.
//! * [`record`]: `handover record`, sources into a dump; [`live`]: the ROS 2
//!   topics raw, with [`prompts`] for the receiver.
//! * [`replay`]: `handover replay`, a dump through the lock-step runtime.
//! * [`log`]: the decision log.

pub mod cdr;
pub mod file;
pub mod live;
pub mod log;
pub mod log_msgs;
pub mod prompts;
pub mod record;
pub mod replay;
pub mod ros2;
pub mod trial;
