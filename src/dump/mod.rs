//! Recorded sensor dumps and decision logs: MCAP files with ROS 2 messages.
//!
//! * [`file`]: MCAP reading and writing with the ROS 2 profile (the
//!   messages themselves, their CDR and the trial annotations are in
//!   `msgs/`, below both this and `sources/`).
//! * [`record`]: `handover record`, sources into a dump; [`live`]: the ROS 2
//!   topics raw, with [`prompts`] for the receiver.
//! * [`session`]: a simulated session (the simulator's timeline) into a dump.
//!
//! Replaying a dump (`runtime::replay`) and writing the decision log
//! (`runtime::decision_log`) drive the runtime, so they live in it.

pub mod file;
pub mod live;
pub mod prompts;
pub mod record;
pub mod session;
