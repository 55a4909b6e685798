//! The physics simulator: how the Gen3's joint torques respond to the
//! held load and to a human receiver, for training data, evaluation
//! sessions and tests without hardware.
//!
//! * [`world`]: where the arm presents (poses by inverse kinematics of the
//!   Gen3 model, `crate::arm`), which object, which sensor model.
//! * [`receiver`]: subjects (two disjoint groups) and the force profiles of
//!   the six receiver actions.
//! * [`session`]: trials on a timeline and the torque sensor model.
//!
//! * [`render`]: the eye-in-hand RGB-D camera: a CPU ray caster, the
//!   object, the receiver's hand, ground-truth boxes and fingertips.
//! * [`images`]: image training sets (PNG + Pascal VOC XML + index.csv).
//!
//! A session is a timeline; `dump::session` writes it as a dump (with the
//! timeline's ground-truth grasp state on the vision-verdict topic, and with
//! frames the rendered images as well). The simulator itself does no
//! recording (tests/layers.rs).

pub mod images;
pub mod receiver;
pub mod render;
pub mod session;
pub mod world;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Arm(#[from] crate::arm::ArmError),
    #[error(transparent)]
    Images(#[from] images::ImagesError),
}
