//! Recorded sensor dumps and decision logs: MCAP files with ROS 2 messages.
//!
//! * [`cdr`], [`ros2`]: the CDR codec and the ROS 2 message types.
//! * [`file`]: MCAP reading and writing with the ROS 2 profile.
//! * [`trial`]: trial annotations and recorded scripted-camera verdicts.
//! * [`record`]: `handover record`, sources into a dump; [`live`]: the ROS 2
//!   topics raw, with [`prompts`] for the receiver.
//! * [`session`]: a simulated session (the simulator's timeline) into a dump.
//!
//! Replaying a dump (`runtime::replay`) and writing the decision log
//! (`runtime::decision_log`) drive the runtime, so they live in it.

pub mod cdr;
pub mod file;
pub mod live;
pub mod log_msgs;
pub mod prompts;
pub mod record;
pub mod ros2;
pub mod session;
pub mod trial;
