//! Types shared by all stages: what the sensors give, what the classifiers
//! conclude and what the hand is told.

use crate::time::Timestamp;
use serde::{Deserialize, Serialize};

/// Joints of the Kinova Gen3 7-DOF arm.
pub const JOINTS: usize = 7;

/// One sample of the 7 joint torques (N·m, as the actuators report them),
/// the joint angles they were measured at, and the time it was measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorqueSample {
    pub time: Timestamp,
    pub torques_nm: [f64; JOINTS],
    /// Joint angles (rad; JointState `position`), where the source has them.
    /// Without them the arm model needs a configured fixed pose
    /// (`torque.fixed_pose_deg`).
    pub positions_rad: Option<[f64; JOINTS]>,
    /// The arm's own estimate of the external wrench at the tool (N, then
    /// N·m; Kortex's BaseFeedback `tool_external_wrench_*`), where the source
    /// has it: carried for comparison with the features' force, never read
    /// by a decision.
    pub tool_wrench: Option<[f64; 6]>,
}

/// Why a torque sample cannot be used.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum SampleError {
    #[error("joint {joint} torque is not a number ({value})")]
    NotFinite { joint: usize, value: f64 },
    #[error("joint {joint} torque {value:.3} N·m is beyond the sensor range ±{limit:.1} N·m")]
    OutOfRange { joint: usize, value: f64, limit: f64 },
    #[error("joint {joint} position is not a finite angle within ±{MAX_POSITION_RAD} rad ({value})")]
    BadPosition { joint: usize, value: f64 },
}

/// Joint angles beyond this are no reading (continuous joints may be
/// reported unwrapped, a few turns at most).
pub const MAX_POSITION_RAD: f64 = 64.0;

impl TorqueSample {
    /// Checks every joint against the sensor range. NaN and infinities are
    /// rejected first: they compare false against any limit.
    pub fn validate(&self, range_nm: &[f64; JOINTS]) -> Result<(), SampleError> {
        for (joint, (&value, &limit)) in self.torques_nm.iter().zip(range_nm).enumerate() {
            if !value.is_finite() {
                return Err(SampleError::NotFinite { joint, value });
            }
            if value.abs() > limit {
                return Err(SampleError::OutOfRange { joint, value, limit });
            }
        }
        for (joint, &value) in self.positions_rad.iter().flatten().enumerate() {
            if !(value.is_finite() && value.abs() <= MAX_POSITION_RAD) {
                return Err(SampleError::BadPosition { joint, value });
            }
        }
        Ok(())
    }
}

/// The receiver's action, as the paper names them. The order is the torque
/// classifier's output order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionClass {
    Pull,
    PullUp,
    Push,
    Bump,
    Hold,
    NoAction,
}

impl ActionClass {
    pub const COUNT: usize = 6;
    pub const ALL: [ActionClass; ActionClass::COUNT] = [
        ActionClass::Pull,
        ActionClass::PullUp,
        ActionClass::Push,
        ActionClass::Bump,
        ActionClass::Hold,
        ActionClass::NoAction,
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn from_index(i: usize) -> Option<Self> {
        Self::ALL.get(i).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            ActionClass::Pull => "pull",
            ActionClass::PullUp => "pull-up",
            ActionClass::Push => "push",
            ActionClass::Bump => "bump",
            ActionClass::Hold => "hold",
            ActionClass::NoAction => "no-action",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|c| c.name() == s)
    }

    /// Table I of the paper: the receiver is taking the object (hold, pull,
    /// pull-up), so releasing is the right outcome.
    pub fn is_receiving(self) -> bool {
        matches!(self, ActionClass::Pull | ActionClass::PullUp | ActionClass::Hold)
    }
}

impl std::fmt::Display for ActionClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A still baseline of the torque features, as the FSM weighs evidence on
/// it: from when verdicts may count, and how much a verdict's receiver force
/// scatters on the still arm (the sensor's noise at this pose and load).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorqueBaseline {
    pub since: Timestamp,
    /// Standard deviation of a verdict's receiver force along `away` and
    /// `up` (N) on the still arm; infinite where it is unknown.
    pub force_sd_n: [f32; 2],
    /// The held object's weight (N) by the baseline's payload fit: a hold
    /// is the receiver carrying a share of it. 0 (or not finite) where it
    /// is unknown, and then only the absolute force floor applies.
    pub object_weight_n: f32,
}

impl TorqueBaseline {
    /// The object's weight (N) where the payload fit found one.
    pub fn known_weight_n(&self) -> Option<f32> {
        Some(self.object_weight_n).filter(|w| w.is_finite() && *w > 0.0)
    }
}

/// The torque classifier's conclusion about one window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorqueVerdict {
    /// The most probable class.
    pub class: ActionClass,
    /// Softmax probabilities in [`ActionClass::ALL`] order.
    pub probabilities: [f32; ActionClass::COUNT],
    /// Time of the newest sample in the window.
    pub window_end: Timestamp,
    /// The receiver's force at the window's end along the object's `away`
    /// and `up` axes (N; the mean of the last samples), where the model
    /// reads `torque::features`: the FSM's physical check of the class.
    pub receiver_force_n: Option<[f32; 2]>,
}

impl TorqueVerdict {
    /// Builds a verdict from probabilities, picking the arg-max class.
    pub fn from_probabilities(probabilities: [f32; ActionClass::COUNT], window_end: Timestamp) -> Self {
        let mut best = 0;
        for i in 1..ActionClass::COUNT {
            // `>` keeps the first of equal maxima; NaN never wins.
            if probabilities[i] > probabilities[best] {
                best = i;
            }
        }
        TorqueVerdict { class: ActionClass::ALL[best], probabilities, window_end, receiver_force_n: None }
    }

    pub fn probability(&self, class: ActionClass) -> f32 {
        self.probabilities[class.index()]
    }

    /// Probabilities are finite, within [0, 1] and sum to 1 (within 1e-3).
    pub fn is_well_formed(&self) -> bool {
        let mut sum = 0.0f32;
        for &p in &self.probabilities {
            if !(0.0..=1.0).contains(&p) {
                return false; // also catches NaN
            }
            sum += p;
        }
        (sum - 1.0).abs() <= 1e-3
    }
}

/// What the detector found at a fingertip.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FingertipClass {
    Thumb,
    Finger,
}

/// An axis-aligned box in image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelBox {
    pub x_min: f32,
    pub y_min: f32,
    pub x_max: f32,
    pub y_max: f32,
}

/// One detected fingertip.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fingertip {
    pub class: FingertipClass,
    pub score: f32,
    pub bbox: PixelBox,
    /// Position in the camera frame (m); `None` when depth had no reading.
    pub position_m: Option<[f64; 3]>,
}

/// Most fingertips a verdict carries: two hands' worth. Fixed so verdicts
/// are `Copy` and travel between threads without heap.
pub const MAX_FINGERTIPS: usize = 10;

/// The vision stage's conclusion about one camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisionVerdict {
    /// Capture time of the frame (not the time processing finished), by
    /// the camera's clock.
    pub frame_time: Timestamp,
    /// When the frame reached this process, by the controller's clock
    /// (sources without their own clock: `frame_time`). The two differing
    /// by more than the pairing tolerance means the clocks have drifted.
    pub received: Timestamp,
    /// At least 3 fingertips, the thumb included, between the object's
    /// planes, beside it and still (no longer closing: `vision::grasp`).
    pub grasped: bool,
    /// Whether the held object itself was detected.
    pub object_seen: bool,
    /// Whether the object's box had valid depth (its front plane); false
    /// when it was not seen.
    pub object_depth: bool,
    /// The camera itself is faulty (a frozen image, no depth at all): the
    /// verdict says nothing about the scene and puts the FSM in fault.
    pub camera_fault: Option<CameraFault>,
    fingertips: [Option<Fingertip>; MAX_FINGERTIPS],
}

/// A camera fault the vision stage can see in the frames themselves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraFault {
    /// Frames keep coming with fresh stamps but identical pixels: a real
    /// sensor's noise never repeats a colour and a depth image exactly.
    Frozen,
    /// (Almost) no pixel of the depth image holds a reading.
    DepthInvalid,
}

impl CameraFault {
    pub fn name(self) -> &'static str {
        match self {
            CameraFault::Frozen => "camera-frozen",
            CameraFault::DepthInvalid => "depth-invalid",
        }
    }
}

/// What a frame said about the scene, for the log: a camera that sees no
/// object, or no depth on it, can never say "grasped".
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneCondition {
    /// The object was found and its depth measured.
    Clear,
    NoObject,
    /// The object's box held no valid depth reading (0 / NaN / out of range).
    NoObjectDepth,
    /// The frame showed the camera itself to be faulty.
    Camera(CameraFault),
}

impl VisionVerdict {
    /// A verdict without fingertips; `object_seen` also says its depth was
    /// measured (see [`VisionVerdict::object_depth`]).
    pub fn new(frame_time: Timestamp, grasped: bool, object_seen: bool) -> Self {
        VisionVerdict {
            frame_time,
            received: frame_time,
            grasped,
            object_seen,
            object_depth: object_seen,
            camera_fault: None,
            fingertips: [None; MAX_FINGERTIPS],
        }
    }

    /// The verdict of a frame that reached the process at `received`.
    pub fn received_at(self, received: Timestamp) -> Self {
        VisionVerdict { received, ..self }
    }

    /// A frame that showed the camera itself to be faulty.
    pub fn faulty(frame_time: Timestamp, fault: CameraFault) -> Self {
        VisionVerdict { camera_fault: Some(fault), ..VisionVerdict::new(frame_time, false, false) }
    }

    pub fn condition(&self) -> SceneCondition {
        if let Some(f) = self.camera_fault {
            return SceneCondition::Camera(f);
        }
        match (self.object_seen, self.object_depth) {
            (false, _) => SceneCondition::NoObject,
            (true, false) => SceneCondition::NoObjectDepth,
            (true, true) => SceneCondition::Clear,
        }
    }

    /// Adds a fingertip; returns false (and drops it) when full.
    pub fn push_fingertip(&mut self, tip: Fingertip) -> bool {
        match self.fingertips.iter_mut().find(|slot| slot.is_none()) {
            Some(slot) => {
                *slot = Some(tip);
                true
            }
            None => false,
        }
    }

    pub fn fingertips(&self) -> impl Iterator<Item = &Fingertip> {
        self.fingertips.iter().flatten()
    }
}

/// What the fusion FSM tells the hand to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HandCommand {
    /// Open the fingers to the configured open angles.
    Release,
    /// Stop any finger motion and keep the grip (entered on a fault).
    Hold,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_names_round_trip_in_model_order() {
        for (i, c) in ActionClass::ALL.iter().enumerate() {
            assert_eq!(c.index(), i);
            assert_eq!(ActionClass::from_name(c.name()), Some(*c));
        }
        assert_eq!(ActionClass::from_name("pull_up"), None);
    }

    #[test]
    fn receiving_classes_follow_table_one() {
        let receiving: Vec<_> = ActionClass::ALL.iter().filter(|c| c.is_receiving()).collect();
        assert_eq!(receiving, [&ActionClass::Pull, &ActionClass::PullUp, &ActionClass::Hold]);
    }

    #[test]
    fn sample_validation_rejects_nan_inf_and_range() {
        let range = [39.0, 39.0, 39.0, 39.0, 9.0, 9.0, 9.0];
        let mut s = TorqueSample {
            time: Timestamp::ZERO,
            torques_nm: [0.0; JOINTS],
            positions_rad: None,
            tool_wrench: None,
        };
        assert!(s.validate(&range).is_ok());
        s.torques_nm[2] = f64::NAN;
        assert!(matches!(s.validate(&range), Err(SampleError::NotFinite { joint: 2, .. })));
        s.torques_nm = [0.0; JOINTS];
        s.positions_rad = Some([0.1; JOINTS]);
        assert!(s.validate(&range).is_ok());
        s.positions_rad.as_mut().unwrap()[4] = f64::NAN;
        assert!(matches!(s.validate(&range), Err(SampleError::BadPosition { joint: 4, .. })));
        s.torques_nm[2] = f64::NEG_INFINITY;
        assert!(matches!(s.validate(&range), Err(SampleError::NotFinite { joint: 2, .. })));
        s.torques_nm = [0.0; JOINTS];
        s.positions_rad = Some([0.1; JOINTS]);
        assert!(s.validate(&range).is_ok());
        s.positions_rad.as_mut().unwrap()[4] = f64::NAN;
        assert!(matches!(s.validate(&range), Err(SampleError::BadPosition { joint: 4, .. })));
        s.torques_nm[2] = 0.0;
        s.torques_nm[5] = -9.5;
        assert!(matches!(s.validate(&range), Err(SampleError::OutOfRange { joint: 5, .. })));
    }

    #[test]
    fn verdict_well_formedness() {
        let mut p = [0.0f32; 6];
        p[0] = 0.7;
        p[4] = 0.3;
        let v = TorqueVerdict::from_probabilities(p, Timestamp::ZERO);
        assert_eq!(v.class, ActionClass::Pull);
        assert!(v.is_well_formed());
        p[1] = f32::NAN;
        let v = TorqueVerdict::from_probabilities(p, Timestamp::ZERO);
        assert_eq!(v.class, ActionClass::Pull);
        assert!(!v.is_well_formed());
        let v = TorqueVerdict::from_probabilities([0.5; 6], Timestamp::ZERO);
        assert!(!v.is_well_formed());
    }

    #[test]
    fn vision_verdict_caps_fingertips() {
        let mut v = VisionVerdict::new(Timestamp::ZERO, false, true);
        let tip = Fingertip {
            class: FingertipClass::Finger,
            score: 0.9,
            bbox: PixelBox { x_min: 0.0, y_min: 0.0, x_max: 1.0, y_max: 1.0 },
            position_m: None,
        };
        for _ in 0..MAX_FINGERTIPS {
            assert!(v.push_fingertip(tip));
        }
        assert!(!v.push_fingertip(tip));
        assert_eq!(v.fingertips().count(), MAX_FINGERTIPS);
    }
}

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
    /// When the receiver's hand first touches the object, where the source
    /// knows it (the simulator does; a prompted recording does not). A
    /// release before it (or, unknown, before `action_start`) dropped the
    /// object: an early release.
    pub contact: Option<Timestamp>,
    /// When the trial ends (the next may begin).
    pub end: Timestamp,
}

/// Which evidence may release the object (the paper's three columns).
/// On the command line (`eval --modes`) by the tables' short names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum FusionMode {
    Fusion,
    #[value(name = "torque", alias = "torque-only")]
    TorqueOnly,
    #[value(name = "vision", alias = "vision-only")]
    VisionOnly,
}

impl FusionMode {
    pub fn uses_torque(self) -> bool {
        self != FusionMode::VisionOnly
    }
    pub fn uses_vision(self) -> bool {
        self != FusionMode::TorqueOnly
    }
}
