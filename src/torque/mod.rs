//! The torque branch: a lock-free window of the latest joint torques and the
//! CNN that classifies it into the receiver's action.

pub mod calibration;
pub mod classifier;
pub mod features;
pub mod ring;

pub use classifier::{ModelCard, ModelError, TorqueClassifier};
pub use ring::{PushOutcome, RingReader, RingWriter, TorqueRing, TorqueWindow, WindowError};
