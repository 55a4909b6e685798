//! What the eye-in-hand camera sees during a trial: the held object, the
//! receiver's hand and forearm, a varied backdrop; and the ground truth
//! (pixel boxes from the ID buffer, fingertip points, the grasp flag).
//!
//! # Camera mount
//! The camera sits on a bracket on the wrist at [`MOUNT_IN_EE`] (0.11 m
//! along the end effector's y, 0.15 m behind the flange along -z), looking
//! along the end effector's z (the URDF's colour frame convention: camera x
//! = -EE x, y = -EE y) and tilted toward the object by [`mount_tilt_rad`]
//! (about 14°) so that the object at `session::OBJECT_IN_EE` appears at the
//! image's centre row, about 0.33 m away. Kinova's own colour frame sits
//! 0.16 m from such an object, inside the D4xx minimum range and too close
//! to see a hand around it; the bracket is this simulator's assumption.
//!
//! # Object and hand
//! The object is held square to the camera, its axis along image -y
//! (upright). The receiver faces the robot: their hand comes from the far
//! side (greater depth), palm toward the camera, fingers wrapping round the
//! object's right side and the thumb round its left. The capsule hand's
//! fingers are chains of three capsules laid on a curve around the object
//! (a circle for the bottle and the can, a superellipse for the box) grown
//! by the hand's opening, so a closing hand keeps its phalanx lengths. The
//! mesh hand's palm lies against the object's back and each digit closes
//! joint by joint until its bones touch the object's exact section
//! (`grasp.rs`), measured by the mesh's own vertices; open hands (bump,
//! no-action, the approach) are relaxed, a little flexed.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::grasp::{Digit, Section};
use super::mesh::{HandMesh, JointTarget, Side, DIGIT_JOINTS};
use super::{
    render, Backdrop, Camera, Frame, Intrinsics, Light, Pattern, Primitive, Scene, Sensor, Shape, V3,
};
use crate::domain::ActionClass;
use crate::rng::SplitMix64;
use crate::sim::receiver::{Subject, TaskFrame};
use crate::sim::session::{Trial, OBJECT_IN_EE};

/// Camera position in the end-effector frame (m).
pub const MOUNT_IN_EE: Vector3<f64> = Vector3::new(0.0, 0.11, -0.15);

/// ID-buffer labels.
pub const ID_OBJECT: u16 = 1;
pub const ID_THUMB_TIP: u16 = 2;
/// Index, middle, ring, little fingertips: 3..=6.
pub const ID_FINGER_TIP: u16 = 3;
pub const ID_HAND: u16 = 7;
pub const ID_FOREARM: u16 = 8;
/// Clutter behind the object (`--looks randomised`): never a box.
pub const ID_DISTRACTOR: u16 = 9;

/// The receivers' skin tones, light to dark (linear albedo).
const SKIN_TONES: [[f64; 3]; 6] = [
    [0.93, 0.76, 0.65],
    [0.87, 0.67, 0.54],
    [0.78, 0.57, 0.42],
    [0.64, 0.45, 0.32],
    [0.48, 0.32, 0.22],
    [0.34, 0.23, 0.16],
];

/// The digit (thumb 0, index 1, .., little 4) whose fingertip label `id` is.
pub fn tip_digit(id: u16) -> Option<usize> {
    match id {
        ID_THUMB_TIP => Some(0),
        id if (ID_FINGER_TIP..ID_FINGER_TIP + 4).contains(&id) => Some(usize::from(id - ID_FINGER_TIP) + 1),
        _ => None,
    }
}

/// A fingertip counts as visible with at least this many pixels at
/// 320x180 (scaled with the image area): about a 3x3 patch, less is a
/// sliver no labeller would box.
pub const MIN_TIP_PIXELS_320X180: u32 = 10;

/// The camera's tilt toward the object about its own x axis (rad): the
/// object direction's angle below the end-effector z, less the angle below
/// the optical axis at which the image centre row lies (full-size Gen3
/// intrinsics, so the mount does not depend on the rendered size).
pub fn mount_tilt_rad() -> f64 {
    let to_object = OBJECT_IN_EE - MOUNT_IN_EE;
    let below = (-to_object.y).atan2(to_object.z);
    let k = Intrinsics::GEN3_COLOR;
    let centre_row = (f64::from(k.height) - 1.0) / 2.0;
    below - ((centre_row - k.cy) / k.fy).atan()
}

/// The camera's pose in the end-effector frame (camera axes in EE axes).
pub fn camera_in_ee() -> Isometry3<f64> {
    // Base orientation: x = -EE x, y = -EE y, z = EE z (URDF rpy (pi, pi, 0)).
    let base = Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&V3::new(-1.0, -1.0, 1.0)));
    // Tilting about camera x by -tilt turns the optical axis toward camera +y (down).
    let tilt = Rotation3::from_axis_angle(&V3::x_axis(), -mount_tilt_rad());
    Isometry3::from_parts(
        Translation3::from(MOUNT_IN_EE),
        UnitQuaternion::from_rotation_matrix(&(base * tilt)),
    )
}

/// The held object's centre in the camera frame.
pub fn object_in_camera() -> V3 {
    camera_in_ee().inverse_transform_point(&OBJECT_IN_EE.into()).coords
}

/// The objects the robot hands over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ObjectKind {
    /// White plastic bottle: 7 cm body, 20 cm tall with shoulder and neck.
    Bottle,
    /// A carton 7.5 cm wide, 14 cm tall, 6.5 cm deep.
    Box,
    /// A drinks can: 6.6 cm diameter, 12.2 cm tall.
    Can,
}

impl ObjectKind {
    pub const ALL: [ObjectKind; 3] = [ObjectKind::Bottle, ObjectKind::Box, ObjectKind::Can];

    pub fn name(self) -> &'static str {
        match self {
            ObjectKind::Bottle => "bottle",
            ObjectKind::Box => "box",
            ObjectKind::Can => "can",
        }
    }

    /// Extent along the camera axis (m): what `[object] depth_extent_m`
    /// describes (bottle and can diameter, box depth).
    pub fn depth_extent_m(self) -> f64 {
        match self {
            ObjectKind::Bottle => 0.070,
            ObjectKind::Box => 0.065,
            ObjectKind::Can => 0.066,
        }
    }

    /// Half width and half depth of the cross-section, and the curve's
    /// exponent (2 round, 4 boxy).
    fn section(self) -> (f64, f64, f64) {
        match self {
            ObjectKind::Bottle => (0.035, 0.035, 2.0),
            ObjectKind::Box => (0.0375, 0.0325, 4.0),
            ObjectKind::Can => (0.033, 0.033, 2.0),
        }
    }

    /// The exact cross-section at the grasp's height, for grasps that
    /// touch (the bottle's body is a cylinder there).
    pub fn exact_section(self) -> Section {
        match self {
            ObjectKind::Bottle => Section::Round { r: 0.035 },
            ObjectKind::Box => Section::Rect { hx: 0.0375, hz: 0.0325 },
            ObjectKind::Can => Section::Round { r: 0.033 },
        }
    }

    /// The solids, centred at `o` (camera axes).
    fn prims(self, o: V3) -> Vec<Primitive> {
        let at = |x: f64, y: f64, z: f64| o + V3::new(x, y, z);
        let p = |shape, albedo| Primitive { shape, albedo, id: ID_OBJECT };
        match self {
            ObjectKind::Bottle => {
                let white = [0.92, 0.92, 0.90];
                vec![
                    p(Shape::Cylinder { a: at(0.0, 0.09, 0.0), b: at(0.0, -0.04, 0.0), r: 0.035 }, white),
                    p(Shape::Sphere { c: at(0.0, -0.04, 0.0), r: 0.035 }, white),
                    p(Shape::Cylinder { a: at(0.0, -0.06, 0.0), b: at(0.0, -0.098, 0.0), r: 0.013 }, white),
                    p(
                        Shape::Cylinder { a: at(0.0, -0.095, 0.0), b: at(0.0, -0.11, 0.0), r: 0.015 },
                        [0.15, 0.3, 0.75],
                    ),
                ]
            }
            ObjectKind::Box => vec![p(
                Shape::Cuboid { c: o, axes: Matrix3::identity(), half: V3::new(0.0375, 0.07, 0.0325) },
                [0.85, 0.55, 0.18],
            )],
            ObjectKind::Can => vec![
                p(
                    Shape::Cylinder { a: at(0.0, 0.061, 0.0), b: at(0.0, -0.055, 0.0), r: 0.033 },
                    [0.75, 0.08, 0.1],
                ),
                p(
                    Shape::Cylinder { a: at(0.0, -0.055, 0.0), b: at(0.0, -0.061, 0.0), r: 0.031 },
                    [0.7, 0.7, 0.72],
                ),
            ],
        }
    }

    /// The 8 corners of the object's bounding box (camera frame).
    pub fn corners(self, o: V3) -> [V3; 8] {
        let (hx, hz, _) = self.section();
        let (top, bottom) = match self {
            ObjectKind::Bottle => (-0.11, 0.09),
            ObjectKind::Box => (-0.07, 0.07),
            ObjectKind::Can => (-0.061, 0.061),
        };
        std::array::from_fn(|k| {
            let x = if k & 1 == 0 { -hx } else { hx };
            let y = if k & 2 == 0 { top } else { bottom };
            let z = if k & 4 == 0 { -hz } else { hz };
            o + V3::new(x, y, z)
        })
    }
}

/// How the object is chosen for a trial.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObjectChoice {
    /// Every trial hands over this object.
    Fixed(ObjectKind),
    /// Each trial draws one, seeded by the scenario seed and trial index.
    PerTrial,
}

/// The five digits, thumb first.
pub const FINGERS: [&str; 5] = ["thumb", "index", "middle", "ring", "little"];

/// A receiver's hand, drawn once per subject.
#[derive(Clone, Debug, PartialEq)]
pub struct HandModel {
    pub skin: [f64; 3],
    /// Which of the six base tones, light (0) to dark (5), the skin is.
    pub tone: usize,
    pub sleeve: Option<[f64; 3]>,
    /// The mesh hand's fingernails' colour, or none to see (short, skin-toned).
    pub nails: Option<[f64; 3]>,
    pub palm_len: f64,
    pub palm_width: f64,
    pub palm_thick: f64,
    /// Phalanx lengths (proximal, middle, distal) and radius, thumb first
    /// (the thumb's are metacarpal, proximal, distal).
    pub fingers: [([f64; 3], f64); 5],
    /// The subject's hand size relative to the nominal one.
    pub scale: f64,
    /// Receives with the right hand (drawn so with the mesh look; the
    /// capsule hand is always the left one, as it always was).
    pub right_handed: bool,
}

impl HandModel {
    pub fn of(subject: &Subject) -> HandModel {
        let mut r = SplitMix64::at(subject.seed, 0x4A4D, 0);
        // Skin tones from light to dark, then varied a little.
        let tone_index = (r.next_u64() % SKIN_TONES.len() as u64) as usize;
        let shade = r.range(0.92, 1.06);
        let skin = SKIN_TONES[tone_index].map(|c| (c * shade).min(1.0));
        let s = r.range(0.88, 1.12);
        let sleeve =
            (r.uniform() < 0.6).then(|| [r.range(0.05, 0.8), r.range(0.05, 0.8), r.range(0.05, 0.8)]);
        let f = |l: [f64; 3], rad: f64| (l.map(|x| x * s), rad * s);
        // Drawn last, so that the looks drawn before keep their values.
        let right_handed = r.uniform() < 0.5;
        // Nails: most a paler pink than the skin, some painted, some unseen.
        let pale = skin.map(|c| (0.55 * c + 0.45).min(1.0));
        let nails = match r.next_u64() % 10 {
            0..=5 => Some([pale[0], pale[1] * 0.93, pale[2] * 0.93]),
            6 | 7 => Some([r.range(0.4, 0.9), r.range(0.05, 0.4), r.range(0.1, 0.5)]),
            _ => None,
        };
        HandModel {
            skin,
            tone: tone_index,
            sleeve,
            palm_len: 0.095 * s,
            palm_width: 0.084 * s,
            palm_thick: 0.028 * s,
            fingers: [
                f([0.046, 0.032, 0.028], 0.0105),
                f([0.042, 0.025, 0.021], 0.0090),
                f([0.046, 0.028, 0.022], 0.0092),
                f([0.043, 0.026, 0.021], 0.0088),
                f([0.034, 0.019, 0.019], 0.0078),
            ],
            scale: s,
            right_handed,
            nails,
        }
    }
}

/// How one trial's receiver grasps and moves, drawn per trial.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Style {
    /// Grasp height along image y from the object's centre (m).
    height: f64,
    /// Wrapped tip angles (rad; 0 = behind the object, pi/2 = its right),
    /// thumb (negative: the left side) then fingers.
    tips: [f64; 5],
    /// Rotation of the whole hand about the object's axis (rad).
    yaw: f64,
    /// Where the hand starts and leaves to (object frame, m).
    far: V3,
    /// Hover place of no-action and bump (object frame, m).
    hover: V3,
    /// The mesh hand's grasp: its mean knuckle's x as a share of the
    /// object's half width (the palm lies against the object's back).
    knuckle_x: f64,
    /// The mesh hand's relaxed flexion of the open hand (rad per joint).
    relaxed: f64,
}

impl Style {
    fn draw(r: &mut SplitMix64, action: ActionClass) -> Style {
        let deg = f64::to_radians;
        let tips = [
            -deg(r.range(98.0, 112.0)),
            deg(r.range(98.0, 112.0)),
            deg(r.range(98.0, 112.0)),
            deg(r.range(96.0, 110.0)),
            deg(r.range(94.0, 108.0)),
        ];
        let hover = if action == ActionClass::NoAction {
            V3::new(r.range(-0.03, 0.06), r.range(-0.03, 0.03), r.range(0.12, 0.22))
        } else {
            V3::new(r.range(0.0, 0.03), r.range(-0.02, 0.02), r.range(0.05, 0.08))
        };
        let (height, yaw) = (r.range(0.0, 0.03), deg(r.range(-8.0, 8.0)));
        let far = V3::new(r.range(0.05, 0.2), r.range(-0.05, 0.1), r.range(0.4, 0.6));
        // Drawn last, so that the capsule look keeps its values.
        let knuckle_x = r.range(-0.1, 0.5);
        let relaxed = deg(r.range(5.0, 20.0));
        Style { height, tips, yaw, far, hover, knuckle_x, relaxed }
    }
}

/// The hand's state at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
struct HandState {
    /// 1 = wrapped at contact, 0 = open.
    closure: f64,
    /// Translation of the whole hand (object frame, m).
    offset: V3,
    /// For a bump: bring the index tip onto the object, times this (0..1).
    touch: f64,
}

fn smooth(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

fn lerp(a: V3, b: V3, s: f64) -> V3 {
    a + (b - a) * s
}

/// Where the hand is at `tau` seconds from the action's start; `None` in
/// the present phase (no one near).
fn hand_state(trial: &Trial, style: &Style, tau: f64, weight_n: f64) -> Option<HandState> {
    let tl = &trial.timeline;
    let (approach, action, rest) = (tl.approach_s, tl.action_s, tl.rest_s.max(1e-3));
    if tau < -approach {
        return None;
    }
    let zero = V3::zeros();
    let leave = smooth((tau - action) / rest);
    let wraps = matches!(
        trial.action,
        ActionClass::Pull | ActionClass::PullUp | ActionClass::Push | ActionClass::Hold
    );
    if wraps {
        // Closing ends 0.15 s before the action starts: when `grasped_at` turns true.
        let close_start = -(0.35f64.min(approach));
        let pre = V3::new(0.0, 0.0, 0.03);
        if tau < close_start {
            let s = smooth((tau + approach) / (approach + close_start).max(1e-3));
            return Some(HandState { closure: 0.0, offset: lerp(style.far, pre, s), touch: 0.0 });
        }
        if tau < -0.15 {
            let s = smooth((tau - close_start) / (-0.15 - close_start));
            return Some(HandState { closure: s, offset: lerp(pre, zero, s), touch: 0.0 });
        }
        if tau <= action {
            // Fingers press and slide a little with the force (at most 3 mm).
            let cam = TaskFrame { away: V3::z(), up: -V3::y(), side: V3::z().cross(&-V3::y()) };
            let f = trial.profile.force(tau, &cam, weight_n) * 2e-4;
            let shift = if f.norm() > 0.003 { f.normalize() * 0.003 } else { f };
            return Some(HandState { closure: 1.0, offset: shift, touch: 0.0 });
        }
        let open = smooth((tau - action) / 0.1);
        return Some(HandState { closure: 1.0 - open, offset: lerp(zero, style.far, leave), touch: 0.0 });
    }
    let arrive = smooth((tau + approach) / (approach - 0.3).max(1e-3));
    let mut offset = lerp(style.far, style.hover, arrive);
    let mut touch = 0.0;
    if trial.action == ActionClass::Bump {
        let d = trial.profile.duration_s.min(action);
        touch = if tau < 0.0 { smooth((tau + 0.3) / 0.3) } else { 1.0 - smooth((tau - d) / 0.25) };
    } else {
        // Hovering hands drift a little.
        offset += V3::new(0.01 * (2.1 * tau).sin(), 0.006 * (1.3 * tau).cos(), 0.0);
    }
    if tau > action {
        offset = lerp(offset, style.far, leave);
        touch = 0.0;
    }
    Some(HandState { closure: 0.0, offset, touch })
}

/// The curve a digit of radius `r` lies on around the object (xz plane of
/// the object frame): angle 0 behind, pi/2 to the right.
#[derive(Clone, Copy)]
struct Curve {
    ax: f64,
    az: f64,
    exp: f64,
}

impl Curve {
    fn at(&self, th: f64) -> (f64, f64) {
        let sp = |v: f64| v.signum() * v.abs().powf(2.0 / self.exp);
        (self.ax * sp(th.sin()), self.az * sp(th.cos()))
    }

    /// The angle one chord of `len` back from `th` (toward `dir`).
    fn back(&self, th: f64, len: f64, dir: f64) -> f64 {
        let p = self.at(th);
        let (mut lo, mut hi) = (0.0, std::f64::consts::PI);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            let q = self.at(th + dir * mid);
            if (q.0 - p.0).hypot(q.1 - p.1) < len {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        th + dir * 0.5 * (lo + hi)
    }
}

/// What the receiver's hand is made of in the picture.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum HandLook {
    /// Capsule phalanges and a box palm: the first look, half the shipped SSD's training frames.
    #[default]
    Capsules,
    /// The WebXR generic hand, a skinned mesh (`render::mesh`), its
    /// digits closed on the object until they touch (`render::grasp`).
    Mesh,
}

/// How much of the world round the hand varies frame to frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Looks {
    /// Grey-ish walls (plain, stripes, gradient, tiles) and one light:
    /// every set before issue 30's randomisation, most of the shipped SSD's.
    #[default]
    Standard,
    /// Domain randomisation (Tobin et al. 2017): half the walls in skin,
    /// sand, ochre and wood tones, stone- and plaster-like noise among the
    /// patterns, and up to six distractor solids behind the object, half of
    /// them skin-toned (a detector that takes any warm patch for a
    /// fingertip meets it here, with no box to find).
    Randomised,
}

/// How the rendered depth camera fails at occlusion borders.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthSensor {
    /// Half the pixels on a depth edge read nothing (stereo matching
    /// fails there): every figure before the second sensor, and training.
    #[default]
    Dropouts,
    /// The same, and half of the edge pixels left are flying pixels, a
    /// blend of the depths on either side (`Sensor::flying_pixels`): a
    /// second sensor model, for evaluations under shift.
    FlyingPixels,
}

impl DepthSensor {
    fn flying_pixels(self) -> f64 {
        match self {
            DepthSensor::Dropouts => 0.0,
            DepthSensor::FlyingPixels => 0.5,
        }
    }
}

/// The hand's solids (object frame, relative to the object's centre) and
/// the five tip points (ends of the distal phalanges).
fn hand_prims(
    m: &HandModel,
    style: &Style,
    kind: ObjectKind,
    st: &HandState,
    look: HandLook,
) -> (Vec<Primitive>, [V3; 5]) {
    if look == HandLook::Mesh {
        let side = if m.right_handed { Side::Right } else { Side::Left };
        if let Ok(mesh) = HandMesh::get(side) {
            // Laid out as a left hand; a right hand's mesh (the left one's
            // mirror image, near enough) lays out so too, and is mirrored
            // back by place_hand.
            let grasp = mesh_grasp(mesh, m, style, kind, st);
            let prims = mesh_hand(mesh, m, &grasp.chains, &grasp.palm);
            let tips = grasp.chains.clone().map(|c| c[3]);
            return place_hand(m, style, kind, st, look, prims, tips, grasp.wrist, grasp.radii[1][2]);
        }
    }
    let (hx, hz, exp) = kind.section();
    let grow = (1.0 - st.closure) * 0.05;
    let open_by = |digit: usize| (1.0 - st.closure) * (50f64 + 10.0 * digit as f64).to_radians();
    let spacing = m.palm_width / 4.0;
    let mut prims = Vec::with_capacity(24);
    let mut tips = [V3::zeros(); 5];
    let mut knuckles = Vec::with_capacity(4);
    let cap =
        |a: V3, b: V3, r: f64, id: u16| Primitive { shape: Shape::Capsule { a, b, r }, albedo: m.skin, id };
    // Fingers: tip first, then back along the curve.
    #[allow(clippy::needless_range_loop)] // `digit` also picks the label and the height
    for digit in 1..5 {
        let (l, r) = m.fingers[digit];
        let curve = Curve { ax: hx + r + grow, az: hz + r + grow, exp };
        let y = style.height + (digit as f64 - 2.5) * spacing;
        let t3 = style.tips[digit] - open_by(digit);
        let t2 = curve.back(t3, l[2], -1.0);
        let t1 = curve.back(t2, l[1], -1.0);
        let t0 = curve.back(t1, l[0], -1.0);
        let pt = |th: f64| {
            let (x, z) = curve.at(th);
            V3::new(x, y, z)
        };
        let (p0, p1, p2, p3) = (pt(t0), pt(t1), pt(t2), pt(t3));
        prims.push(cap(p0, p1, r, ID_HAND));
        prims.push(cap(p1, p2, r * 0.95, ID_HAND));
        prims.push(cap(p2, p3, r * 0.9, ID_FINGER_TIP + digit as u16 - 1));
        tips[digit] = p3;
        knuckles.push(p0);
    }
    // Palm: behind the object, its distal edge at the knuckles, fingers along +x.
    let mean_k = knuckles.iter().sum::<V3>() / knuckles.len() as f64;
    let (f, s, n) = (V3::x(), -V3::y(), -V3::z());
    let palm_c =
        V3::new(mean_k.x - m.palm_len / 2.0, style.height - 0.5 * spacing, mean_k.z + 0.3 * m.palm_thick);
    prims.push(Primitive {
        shape: Shape::Cuboid {
            c: palm_c,
            axes: Matrix3::from_columns(&[f, s, n]),
            half: V3::new(m.palm_len / 2.0, m.palm_width / 2.0, m.palm_thick / 2.0),
        },
        albedo: m.skin,
        id: ID_HAND,
    });
    // Thumb: its own base at the palm's proximal thumb-side corner, opposed:
    // metacarpal toward the object's left, two phalanges round it.
    let (l, r) = m.fingers[0];
    let curve = Curve { ax: hx + r + grow, az: hz + r + grow, exp };
    let base = palm_c - f * (0.3 * m.palm_len) + s * (0.42 * m.palm_width) + n * (0.2 * m.palm_thick);
    let y = style.height - 1.2 * spacing;
    let t3 = style.tips[0] + open_by(0);
    let t2 = curve.back(t3, l[2], 1.0);
    let t1 = curve.back(t2, l[1], 1.0);
    let pt = |th: f64| {
        let (x, z) = curve.at(th);
        V3::new(x, y, z)
    };
    let (p1, p2, p3) = (pt(t1), pt(t2), pt(t3));
    prims.push(cap(palm_c - f * (0.25 * m.palm_len) + s * (0.2 * m.palm_width), base, r * 1.5, ID_HAND));
    prims.push(cap(base, p1, r * 1.1, ID_HAND));
    prims.push(cap(p1, p2, r, ID_HAND));
    prims.push(cap(p2, p3, r * 0.92, ID_THUMB_TIP));
    tips[0] = p3;
    let wrist = palm_c - f * (m.palm_len / 2.0);
    place_hand(m, style, kind, st, look, prims, tips, wrist, m.fingers[1].1)
}

/// Adds the forearm and puts the hand where the trial has it: turned by the
/// style's yaw about the object's axis, moved by the state's offset and the
/// bump's touch (which brings the index tip, of pad radius `index_r`, onto
/// the object), and mirrored for a right hand.
#[allow(clippy::too_many_arguments)] // the hand's parts, laid out by either look
fn place_hand(
    m: &HandModel,
    style: &Style,
    kind: ObjectKind,
    st: &HandState,
    look: HandLook,
    mut prims: Vec<Primitive>,
    tips: [V3; 5],
    wrist: V3,
    index_r: f64,
) -> (Vec<Primitive>, [V3; 5]) {
    let (hx, hz, exp) = kind.section();
    // Forearm: from the wrist away from the camera, toward the receiver.
    let along = V3::new(-0.55, 0.12, 0.83).normalize();
    prims.push(Primitive {
        shape: Shape::Capsule {
            a: wrist + along * 0.02,
            b: wrist + along * 0.28,
            r: 0.5 * m.palm_width * 0.7,
        },
        albedo: m.sleeve.unwrap_or(m.skin),
        id: ID_FOREARM,
    });
    // The whole hand: yaw about the object's axis, then the offset, plus the
    // bump's touch that brings the index tip onto the object.
    let yaw = Rotation3::from_axis_angle(&V3::y_axis(), style.yaw);
    let mut shift = st.offset;
    if st.touch > 0.0 {
        let tip = yaw * tips[1] + st.offset;
        let to = if look == HandLook::Mesh {
            // Along the surface's normal, to the pad's radius off it.
            let section = kind.exact_section();
            let (nx, nz) = section.normal(tip.x, tip.z);
            let d = section.distance(tip.x, tip.z) - index_r;
            V3::new(-nx * d, 0.0, -nz * d)
        } else {
            let c = Curve { ax: hx + index_r, az: hz + index_r, exp };
            let (x, z) = c.at(tip.x.atan2(tip.z));
            V3::new(x - tip.x, 0.0, z - tip.z)
        };
        shift += to * st.touch;
    }
    // A right hand is the left one's mirror image across the object's
    // vertical plane (x = 0 in the object frame; the objects are symmetric).
    let mirror = look == HandLook::Mesh && m.right_handed;
    let flip = |p: V3| if mirror { V3::new(-p.x, p.y, p.z) } else { p };
    let place = |p: V3| flip(yaw * p + shift);
    let turn = |v: V3| flip(yaw * v);
    for p in &mut prims {
        p.shape = match p.shape {
            Shape::Capsule { a, b, r } => Shape::Capsule { a: place(a), b: place(b), r },
            // Never mirrored: only the mesh look has right hands.
            Shape::Cuboid { c, axes, half } => Shape::Cuboid { c: place(c), axes: yaw.matrix() * axes, half },
            Shape::Triangle { p, n } => Shape::Triangle { p: p.map(place), n: n.map(turn) },
            other => other,
        };
    }
    (prims, tips.map(place))
}

/// The mesh hand's joints for one instant, laid out for a left hand in the
/// object frame (before the style's yaw and the state's offset).
struct MeshGrasp {
    /// Per digit, the knuckle (the thumb's base) to the tip.
    chains: [Vec<V3>; 5],
    /// Columns: toward the fingers, toward the thumb, out of the palm.
    palm: Matrix3<f64>,
    wrist: V3,
    /// The bones' pad radii at the subject's scale (m).
    radii: [[f64; 3]; 5],
}

/// One bone of a digit for the grasp search.
struct MeshBone {
    joint: usize,
    /// Its bind direction (joint to child) turned by the palm.
    direction: V3,
    /// Its own vertices relative to its joint, turned by the palm and scaled.
    vertices: Vec<V3>,
}

/// Gap (m) the palm keeps from the object's back.
const PALM_GAP_M: f64 = 0.002;

/// How deep (m) the posed mesh may sink into the object where the search's
/// rigid bones do not see it (a bent joint's crease, skinning's blend).
const CREASE_SINK_M: f64 = 0.0005;

/// How far the thumb's metacarpal stays turned toward the object from the
/// thumb's straight heading (rad): the search closes only its phalanges.
const THUMB_OPPOSITION_RAD: f64 = 0.44;

/// The mesh hand's grasp: the palm against the object's back (fingers
/// along +x, the palm toward the camera), each digit closed on the object
/// until contact ([`Digit::close_with`]) in the plane through its base,
/// and flexed to `closure` of that from the relaxed open hand. A bone's
/// clearance is measured by the mesh's own vertices of that bone, moved as
/// the posed mesh moves them, so the mesh's pads touch. The hand is turned
/// by the style's yaw afterwards, so the search sees the object turned
/// back by it.
fn mesh_grasp(mesh: &HandMesh, m: &HandModel, style: &Style, kind: ObjectKind, st: &HandState) -> MeshGrasp {
    let section = kind.exact_section();
    // A hand point p ends up at yaw * p (place_hand): the search measures there.
    let yaw = Rotation3::from_axis_angle(&V3::y_axis(), style.yaw);
    let distance = move |x: f64, z: f64| {
        let p = yaw * V3::new(x, 0.0, z);
        section.distance(p.x, p.z)
    };
    let palm = Matrix3::from_columns(&[V3::x(), -V3::y(), -V3::z()]);
    let (origin, bind_palm) = mesh.palm_frame();
    let base = palm * bind_palm.transpose();
    let lengths = mesh.bone_lengths().map(|l| l.map(|x| x * m.scale));
    let radii = mesh.bone_radii().map(|r| r.map(|x| x * m.scale));
    let (hx, hz) = match section {
        Section::Round { r } => (r, r),
        Section::Rect { hx, hz } => (hx, hz),
    };
    let joint = |name: &str| mesh.joint(name).unwrap_or(0);
    let rigid = |knuckles: V3, j: usize| knuckles + base * ((mesh.bind_position(j) - origin) * m.scale);
    // Per digit, its three bones (first joint, child joint) and each bone's
    // vertices relative to its joint, turned by the palm and scaled.
    let vertex_joints = mesh.vertex_joints();
    let bind_vertices = mesh.bind_vertices();
    let bones: [[MeshBone; 3]; 5] = std::array::from_fn(|d| {
        let names = DIGIT_JOINTS[d];
        let start = names.len() - 4;
        let tip = joint(names[names.len() - 1]);
        std::array::from_fn(|k| {
            let (j, child) = (joint(names[start + k]), joint(names[start + k + 1]));
            let own = |v: usize| vertex_joints[v] == j || (k == 2 && vertex_joints[v] == tip);
            let vertices = (0..bind_vertices.len())
                .filter(|&v| own(v))
                .map(|v| base * ((bind_vertices[v] - mesh.bind_position(j)) * m.scale))
                .collect();
            MeshBone {
                joint: j,
                direction: base * (mesh.bind_position(child) - mesh.bind_position(j)),
                vertices,
            }
        })
    });
    let deg = f64::to_radians;
    let digit = |d: usize, knuckles: V3| {
        let first = rigid(knuckles, bones[d][0].joint);
        if d == 0 {
            // The thumb's metacarpal is not searched: it stays turned
            // toward the object, and its phalanges close round its left side.
            Digit {
                base: (first.x, first.z),
                heading: deg(205.0),
                sense: 1.0,
                lengths: lengths[0],
                radii: radii[0],
                limits: [THUMB_OPPOSITION_RAD, deg(70.0), deg(80.0)],
                rates: [0.0, 1.0, 1.0],
            }
        } else {
            Digit {
                base: (first.x, first.z),
                heading: 0.0,
                sense: -1.0,
                lengths: lengths[d],
                radii: radii[d],
                limits: [deg(95.0), deg(110.0), deg(90.0)],
                rates: [1.0, 1.0, 0.8],
            }
        }
    };
    // Bone k of digit d at joint points p: its vertices' least distance to
    // the object, the bone turned as mesh_targets turns it.
    let clearance = |d: usize, p: &[(f64, f64); 4], k: usize| -> f64 {
        let bone = &bones[d][k];
        let to = V3::new(p[k + 1].0 - p[k].0, 0.0, p[k + 1].1 - p[k].1);
        let turn = super::mesh::turn_between(&bone.direction, &to);
        bone.vertices
            .iter()
            .map(|u| {
                let v = turn * u;
                distance(p[k].0 + v.x, p[k].1 + v.z)
            })
            .fold(f64::INFINITY, f64::min)
    };
    let open = |relax: f64| -> [[f64; 3]; 5] {
        let r = style.relaxed * relax;
        std::array::from_fn(|d| if d == 0 { [THUMB_OPPOSITION_RAD, r, r] } else { [r, r * 1.2, r * 0.8] })
    };
    // The mean knuckle at the grasp's height, over the object's back; then
    // moved back until neither the palm's vertices nor the straight
    // digits' are nearer the object than the gap.
    let mut knuckles = V3::new(style.knuckle_x * hx, style.height, hz + radii[1][0] + PALM_GAP_M);
    let palm_vertices: Vec<V3> =
        mesh.palm_vertices().iter().map(|p| base * ((p - origin) * m.scale)).collect();
    let straight = open(0.0);
    for _ in 0..6 {
        let digits = (0..5).flat_map(|d| {
            let p = digit(d, knuckles).points(&straight[d]);
            (0..3).map(move |k| clearance(d, &p, k))
        });
        let nearest = palm_vertices
            .iter()
            .map(|v| distance(knuckles.x + v.x, knuckles.z + v.z))
            .chain(digits)
            .fold(f64::INFINITY, f64::min);
        if nearest >= PALM_GAP_M - 1e-5 {
            break;
        }
        knuckles.z += PALM_GAP_M - nearest;
    }
    let chains_at = |knuckles: V3, q: &[[f64; 3]; 5]| -> [Vec<V3>; 5] {
        std::array::from_fn(|d| {
            let y = rigid(knuckles, bones[d][0].joint).y;
            digit(d, knuckles).points(&q[d]).into_iter().map(|(x, z)| V3::new(x, y, z)).collect()
        })
    };
    let relaxed = open(1.0);
    let q: [[f64; 3]; 5] = if st.closure > 0.0 {
        let close = |knuckles: V3| -> [[f64; 3]; 5] {
            std::array::from_fn(|d| {
                let g = digit(d, knuckles);
                g.close_with(&|p: &[(f64, f64); 4], k: usize| clearance(d, p, k), straight[d]).0
            })
        };
        let mut shut = close(knuckles);
        // Skinning blends a bent joint's crease inward, past either bone:
        // where the posed mesh sinks in all the same, the hand moves back
        // by as much and closes again.
        for _ in 0..3 {
            let (targets, _) = mesh_targets(mesh, m, &chains_at(knuckles, &shut), &palm);
            let least = mesh
                .posed_positions(&targets, m.scale)
                .iter()
                .map(|v| distance(v.x, v.z))
                .fold(f64::INFINITY, f64::min);
            if least >= -CREASE_SINK_M {
                break;
            }
            knuckles.z -= least;
            shut = close(knuckles);
        }
        std::array::from_fn(|d| {
            std::array::from_fn(|k| relaxed[d][k] + (shut[d][k] - relaxed[d][k]) * st.closure)
        })
    } else {
        relaxed
    };
    MeshGrasp { chains: chains_at(knuckles, &q), palm, wrist: rigid(knuckles, joint("wrist")), radii }
}

/// The mesh hand's triangles with its joints on `chains` (per digit, the
/// knuckle to the tip; the thumb's metacarpal base first) and its palm
/// turned to `palm` (columns: toward the fingers, toward the thumb, out of
/// the palm). The wrist and the metacarpals' bases follow the palm rigidly.
fn mesh_hand(mesh: &HandMesh, m: &HandModel, chains: &[Vec<V3>; 5], palm: &Matrix3<f64>) -> Vec<Primitive> {
    if mesh.side == Side::Right {
        // The scene lays out a left hand: the right mesh goes on its mirror
        // image, and comes back mirrored (the caller mirrors the whole hand).
        let x = Matrix3::from_diagonal(&V3::new(-1.0, 1.0, 1.0));
        let chains = chains.clone().map(|c| c.into_iter().map(|p| x * p).collect());
        let mut prims = mesh_hand_on(mesh, m, &chains, &(x * palm));
        for p in &mut prims {
            if let Shape::Triangle { p, n } = &mut p.shape {
                *p = p.map(|q| x * q);
                *n = n.map(|v| x * v);
            }
        }
        return prims;
    }
    mesh_hand_on(mesh, m, chains, palm)
}

/// [`mesh_hand`] for a mesh whose palm frame has `palm`'s handedness.
fn mesh_hand_on(
    mesh: &HandMesh,
    m: &HandModel,
    chains: &[Vec<V3>; 5],
    palm: &Matrix3<f64>,
) -> Vec<Primitive> {
    let (targets, ids) = mesh_targets(mesh, m, chains, palm);
    mesh.triangles(&targets, m.scale, |j| ids[j], m.skin, m.nails)
}

/// Every joint's target for [`mesh_hand_on`], and each joint's label.
fn mesh_targets(
    mesh: &HandMesh,
    m: &HandModel,
    chains: &[Vec<V3>; 5],
    palm: &Matrix3<f64>,
) -> (Vec<JointTarget>, Vec<u16>) {
    let (origin, bind_palm) = mesh.palm_frame();
    let base = palm * bind_palm.transpose();
    let knuckle_mean = chains[1..].iter().map(|c| c[0]).sum::<V3>() / 4.0;
    let rigid = |p: V3| knuckle_mean + base * ((p - origin) * m.scale);
    let mut targets: Vec<JointTarget> = (0..mesh.joint_count())
        .map(|j| JointTarget { position: rigid(mesh.bind_position(j)), rotation: base })
        .collect();
    let mut ids = vec![ID_HAND; mesh.joint_count()];
    for (d, chain) in chains.iter().enumerate() {
        let names = DIGIT_JOINTS[d];
        let idx: Vec<usize> = names.iter().map(|n| mesh.joint(n).unwrap_or(0)).collect();
        // The joints the chain places: the last four (the fingers' metacarpal stays rigid).
        let placed = &idx[idx.len() - 4..];
        for (k, &j) in placed.iter().enumerate() {
            targets[j].position = chain[k];
        }
        // Each bone aimed at its child's target, from the metacarpal on.
        for w in idx.windows(2) {
            let to = targets[w[1]].position - targets[w[0]].position;
            targets[w[0]].rotation = mesh.aim(&base, w[0], w[1], &to);
        }
        let tip = idx[idx.len() - 1];
        targets[tip].rotation = targets[idx[idx.len() - 2]].rotation;
        let label = if d == 0 { ID_THUMB_TIP } else { ID_FINGER_TIP + d as u16 - 1 };
        for &j in &idx[idx.len() - 2..] {
            ids[j] = label;
        }
    }
    (targets, ids)
}

/// One label's pixels in the ID buffer: their bounds (inclusive pixel
/// indices, 0-based) and how many there are. (A detection's box, in
/// sub-pixel image coordinates, is `domain::PixelBox`.)
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LabelRegion {
    pub xmin: u32,
    pub ymin: u32,
    pub xmax: u32,
    pub ymax: u32,
    pub pixels: u32,
}

impl LabelRegion {
    /// The region covering both.
    pub fn union(&self, o: &LabelRegion) -> LabelRegion {
        LabelRegion {
            xmin: self.xmin.min(o.xmin),
            ymin: self.ymin.min(o.ymin),
            xmax: self.xmax.max(o.xmax),
            ymax: self.ymax.max(o.ymax),
            pixels: self.pixels + o.pixels,
        }
    }

    /// `[xmin, ymin, xmax, ymax]`.
    pub fn bounds(&self) -> [u32; 4] {
        [self.xmin, self.ymin, self.xmax, self.ymax]
    }
}

/// One fingertip's ground truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fingertip {
    /// 0 thumb .. 4 little (see [`FINGERS`]).
    pub digit: usize,
    /// The distal phalanx's end, camera frame (m).
    pub point: V3,
    /// Its pixels in the ID buffer, when it has enough to count.
    pub bbox: Option<LabelRegion>,
    /// The pixels its distal phalanx would cover with nothing in front of
    /// it (inside the image).
    pub silhouette_pixels: u32,
}

/// Below this visible fraction of its silhouette a labelled fingertip is
/// `difficult` in VOC's sense ("substantially occluded"): mostly a sliver of
/// a far finger between two near ones, which no labeller would box as a tip.
/// VOC scoring neither counts nor penalises difficult boxes.
pub const DIFFICULT_VISIBLE_FRACTION: f64 = 0.3;

impl Fingertip {
    /// Visible pixels over the unoccluded silhouette (0 when not visible).
    pub fn visible_fraction(&self) -> f64 {
        match self.bbox {
            Some(b) if self.silhouette_pixels > 0 => {
                (f64::from(b.pixels) / f64::from(self.silhouette_pixels)).min(1.0)
            }
            _ => 0.0,
        }
    }

    /// Visible, but too occluded to count in a score (see
    /// [`DIFFICULT_VISIBLE_FRACTION`]).
    pub fn difficult(&self) -> bool {
        self.bbox.is_some() && self.visible_fraction() < DIFFICULT_VISIBLE_FRACTION
    }
}

/// Ground truth of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    pub grasped: bool,
    /// The trial's object kind (the hand is shaped round it).
    pub object: ObjectKind,
    /// Whether the object is in the scene (`Renderer::without_object`).
    pub object_drawn: bool,
    pub object_center: V3,
    /// Depth of the object's front and back planes (m).
    pub front_z: f64,
    pub back_z: f64,
    pub object_box: Option<LabelRegion>,
    /// Empty when no hand is near (present phase).
    pub tips: Vec<Fingertip>,
}

/// The 3D part of the ground truth, known before rendering.
#[derive(Clone, Debug, PartialEq)]
pub struct Truth3d {
    pub grasped: bool,
    pub object: ObjectKind,
    pub object_drawn: bool,
    pub object_center: V3,
    pub tips: Option<[V3; 5]>,
    /// Each distal phalanx's unoccluded pixels (0 without a hand).
    pub tip_silhouettes: [u32; 5],
}

/// Renders a session's frames: the camera, the scenario's seed and object
/// choice, and the object's weight (for the hand's small force shift).
#[derive(Clone, Debug, PartialEq)]
pub struct Renderer {
    pub camera: Camera,
    pub seed: u64,
    pub objects: ObjectChoice,
    pub weight_n: f64,
    /// What the receivers' hands are made of.
    pub hands: HandLook,
    /// How the depth camera fails at occlusion borders.
    pub depth_sensor: DepthSensor,
    /// Leave the object out: the same hands, poses, backdrops and light with
    /// nothing in the gripper (frames that teach the detector that an
    /// object box needs an object). `grasped` stays the trial's: the hand
    /// closes round where the object would be.
    pub without_object: bool,
    /// How much of the world round the hand varies.
    pub looks: Looks,
}

const STREAM_TRIAL: u64 = 0x7A1A;
const STREAM_LOOK: u64 = 0x100C;
const STREAM_WALL: u64 = 0x3A11;
const STREAM_CLUTTER: u64 = 0xC1C7;

/// A skin tone, or a sand, ochre or wood tone near one, at any brightness.
fn warm_tone(r: &mut SplitMix64) -> [f64; 3] {
    let tone = SKIN_TONES[(r.next_u64() % SKIN_TONES.len() as u64) as usize];
    let (shade, warmth) = (r.range(0.5, 1.15), r.range(0.85, 1.15));
    [tone[0] * warmth, tone[1], tone[2] / warmth].map(|c| (c * shade).clamp(0.0, 1.0))
}

/// Up to six solids behind the object (centred 0.25-1.2 m farther than
/// its centre, so that none comes in front of a fingertip or the object:
/// the boxes stay the standard look's), half skin-toned.
fn distractors(seed: u64, index: u64, object: V3) -> Vec<Primitive> {
    let mut r = SplitMix64::at(seed, STREAM_CLUTTER, index);
    let count = r.next_u64() % 7;
    (0..count)
        .map(|_| {
            let z = object.z + r.range(0.25, 1.2);
            // Anywhere in a view about 1.2 x 0.7 of the depth wide.
            let c = V3::new(r.range(-0.6, 0.6) * z, r.range(-0.35, 0.35) * z, z);
            let albedo =
                if r.uniform() < 0.5 { warm_tone(&mut r) } else { [r.uniform(), r.uniform(), r.uniform()] };
            let size = r.range(0.015, 0.12);
            let dir = V3::new(r.range(-1.0, 1.0), r.range(-1.0, 1.0), r.range(-0.3, 0.3)).normalize();
            let len = r.range(0.03, 0.3);
            let shape = match r.next_u64() % 3 {
                0 => Shape::Sphere { c, r: size },
                1 => Shape::Capsule { a: c - dir * (0.5 * len), b: c + dir * (0.5 * len), r: size * 0.5 },
                _ => Shape::Cylinder { a: c - dir * (0.5 * len), b: c + dir * (0.5 * len), r: size },
            };
            Primitive { shape, albedo, id: ID_DISTRACTOR }
        })
        .collect()
}

impl Renderer {
    pub fn new(camera: Camera, seed: u64, objects: ObjectChoice, object_mass_kg: f64) -> Renderer {
        Renderer {
            camera,
            seed,
            objects,
            weight_n: object_mass_kg * crate::arm::GRAVITY_MPS2,
            hands: HandLook::Capsules,
            depth_sensor: DepthSensor::Dropouts,
            without_object: false,
            looks: Looks::Standard,
        }
    }

    pub fn object_kind(&self, trial: Option<&Trial>) -> ObjectKind {
        match (self.objects, trial) {
            (ObjectChoice::Fixed(k), _) => k,
            (ObjectChoice::PerTrial, Some(t)) => {
                let mut r = SplitMix64::at(self.seed, STREAM_TRIAL, u64::from(t.index));
                ObjectKind::ALL[(r.next_u64() % 3) as usize]
            }
            (ObjectChoice::PerTrial, None) => ObjectKind::Bottle,
        }
    }

    /// The scene of frame `index` at session time `t_s` within `trial`.
    pub fn scene(&self, trial: Option<&Trial>, t_s: f64, index: u64) -> (Scene, Truth3d) {
        let kind = self.object_kind(trial);
        let o = object_in_camera();
        let mut prims = if self.without_object { Vec::new() } else { kind.prims(o) };
        let mut tips = None;
        if let Some(tr) = trial {
            let mut r = SplitMix64::at(self.seed, STREAM_TRIAL, u64::from(tr.index));
            r.next_u64(); // the object draw
            let style = Style::draw(&mut r, tr.action);
            let tau = t_s - tr.start_s - tr.timeline.action_start_s();
            if let Some(st) = hand_state(tr, &style, tau, self.weight_n) {
                let model = HandModel::of(&tr.subject);
                let (hand, t) = hand_prims(&model, &style, kind, &st, self.hands);
                prims.extend(hand.into_iter().map(|mut p| {
                    p.shape = translate(p.shape, o);
                    p
                }));
                tips = Some(t.map(|p| p + o));
            }
        }
        let grasped = trial.is_some_and(|tr| tr.grasped_at(t_s));
        // Each distal phalanx's solids (one capsule, or the mesh's triangles).
        let mut tip_shapes: [Vec<Shape>; 5] = Default::default();
        for p in &prims {
            let Some(digit) = tip_digit(p.id) else { continue };
            tip_shapes[digit].push(p.shape);
        }
        let tip_silhouettes = tip_shapes.map(|s| super::silhouette_pixels(&self.camera.color, &s));
        let (backdrop, light, sensor) = self.look(index);
        if self.looks == Looks::Randomised {
            prims.extend(distractors(self.seed, index, o));
        }
        let object_drawn = !self.without_object;
        let truth = Truth3d { grasped, object: kind, object_drawn, object_center: o, tips, tip_silhouettes };
        (Scene { prims, backdrop, light, sensor }, truth)
    }

    /// Per-frame backdrop, light and sensor, from (seed, frame index).
    fn look(&self, index: u64) -> (Backdrop, Light, Sensor) {
        let mut r = SplitMix64::at(self.seed, STREAM_LOOK, index);
        let yaw = r.range(-0.35, 0.35);
        let pitch = r.range(-0.2, 0.2);
        let normal = -V3::new(yaw.sin(), pitch.sin(), 1.0).normalize();
        let colour = |r: &mut SplitMix64| {
            let g = r.range(0.2, 0.9);
            [g * r.range(0.7, 1.1), g * r.range(0.7, 1.1), g * r.range(0.7, 1.1)].map(|c: f64| c.min(1.0))
        };
        let (mut base, mut second) = (colour(&mut r), colour(&mut r));
        let angle_rad = r.range(0.0, std::f64::consts::PI);
        let mut pattern = match r.next_u64() % 4 {
            0 => Pattern::Plain,
            1 => Pattern::Stripes { period_m: r.range(0.05, 0.4), angle_rad },
            2 => Pattern::Gradient { span_m: r.range(0.5, 2.5), angle_rad },
            _ => Pattern::Tiles { w_m: r.range(0.1, 0.4), h_m: r.range(0.05, 0.2) },
        };
        if self.looks == Looks::Randomised {
            // A stream of its own, so the standard draws above keep their values.
            let mut d = SplitMix64::at(self.seed, STREAM_WALL, index);
            if d.uniform() < 0.5 {
                (base, second) = (warm_tone(&mut d), warm_tone(&mut d));
            }
            if d.uniform() < 0.5 {
                let seed = (d.next_u64() >> 32) as u32;
                pattern = Pattern::Noise { cell_m: d.range(0.01, 0.3), seed };
            }
        }
        let backdrop = Backdrop { normal, distance_m: r.range(1.0, 3.0), pattern, base, second };
        let to_light = V3::new(r.range(-0.7, 0.7), -r.range(0.2, 1.0), -r.range(0.3, 1.0)).normalize();
        let light = Light { to_light, intensity: r.range(0.5, 0.9), ambient: r.range(0.2, 0.4) };
        let sensor = Sensor {
            color_noise: r.range(1.0, 5.0),
            blur: r.uniform() < 0.25,
            depth_noise_per_m2: 0.0025,
            dropout: 0.01,
            edge_dropout: 0.5,
            flying_pixels: self.depth_sensor.flying_pixels(),
        };
        (backdrop, light, sensor)
    }

    /// Renders frame `index` and reads its ground truth.
    pub fn frame(&self, trial: Option<&Trial>, t_s: f64, index: u64) -> (Frame, GroundTruth) {
        let (scene, truth) = self.scene(trial, t_s, index);
        let frame = render(&scene, &self.camera, self.seed, index);
        let gt = ground_truth(&frame, &truth);
        (frame, gt)
    }
}

fn translate(s: Shape, by: V3) -> Shape {
    match s {
        Shape::Sphere { c, r } => Shape::Sphere { c: c + by, r },
        Shape::Capsule { a, b, r } => Shape::Capsule { a: a + by, b: b + by, r },
        Shape::Cylinder { a, b, r } => Shape::Cylinder { a: a + by, b: b + by, r },
        Shape::Cuboid { c, axes, half } => Shape::Cuboid { c: c + by, axes, half },
        Shape::Triangle { p, n } => Shape::Triangle { p: p.map(|q| q + by), n },
    }
}

/// The region of every label in the ID buffer, by label.
pub fn label_regions(frame: &Frame) -> [Option<LabelRegion>; 9] {
    let w = frame.camera.color.width;
    let mut boxes: [Option<LabelRegion>; 9] = [None; 9];
    for (px, &id) in frame.ids.iter().enumerate() {
        let Some(slot) = boxes.get_mut(id as usize) else { continue };
        let (x, y) = (px as u32 % w, px as u32 / w);
        let b = slot.get_or_insert(LabelRegion { xmin: x, ymin: y, xmax: x, ymax: y, pixels: 0 });
        (b.xmin, b.ymin, b.xmax, b.ymax) = (b.xmin.min(x), b.ymin.min(y), b.xmax.max(x), b.ymax.max(y));
        b.pixels += 1;
    }
    boxes
}

/// The visible-pixel threshold for a fingertip at this image size.
pub fn min_tip_pixels(k: &Intrinsics) -> u32 {
    let area = f64::from(k.width) * f64::from(k.height) / (320.0 * 180.0);
    ((f64::from(MIN_TIP_PIXELS_320X180) * area).round() as u32).max(3)
}

/// Ground truth of a rendered frame.
pub fn ground_truth(frame: &Frame, truth: &Truth3d) -> GroundTruth {
    let boxes = label_regions(frame);
    let min = min_tip_pixels(&frame.camera.color);
    let half = truth.object.depth_extent_m() / 2.0;
    let tips = truth.tips.map_or(Vec::new(), |t| {
        (0..5)
            .map(|digit| {
                let id = if digit == 0 { ID_THUMB_TIP } else { ID_FINGER_TIP + digit as u16 - 1 };
                let bbox = boxes[id as usize].filter(|b| b.pixels >= min);
                Fingertip { digit, point: t[digit], bbox, silhouette_pixels: truth.tip_silhouettes[digit] }
            })
            .collect()
    });
    GroundTruth {
        grasped: truth.grasped,
        object: truth.object,
        object_drawn: truth.object_drawn,
        object_center: truth.object_center,
        front_z: truth.object_center.z - half,
        back_z: truth.object_center.z + half,
        object_box: boxes[ID_OBJECT as usize],
        tips,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::receiver::Group;
    use crate::sim::session::Session;

    fn session() -> Session {
        Session::new(&Subject::group(Group::Collection)[..2], 1, 0.35, 3).unwrap()
    }

    fn renderer(kind: ObjectChoice) -> Renderer {
        Renderer::new(Camera::default_320x180(), 11, kind, 0.35)
    }

    #[test]
    fn the_mount_puts_the_object_mid_image_at_a_third_of_a_metre() {
        let o = object_in_camera();
        assert!((0.25..0.35).contains(&o.z), "{o:?}");
        let (u, v) = Camera::default_320x180().color.project(&o).unwrap();
        assert!((u - 159.5).abs() < 6.0 && (v - 89.5).abs() < 1.0, "({u}, {v})");
    }

    #[test]
    fn a_rendered_box_projects_onto_its_ground_truth() {
        let s = session();
        let r = renderer(ObjectChoice::Fixed(ObjectKind::Box));
        let tr = &s.trials[0];
        // Present phase: the object alone; on a plain backdrop, no dropouts.
        let (mut scene, truth) = r.scene(Some(tr), tr.start_s + 0.1, 4);
        assert!(truth.tips.is_none());
        scene.backdrop = Backdrop::plain([0.5; 3], 2.0);
        scene.sensor.dropout = 0.0;
        let frame = render(&scene, &r.camera, r.seed, 4);
        let gt = ground_truth(&frame, &truth);
        let k = &r.camera.color;
        let corners = ObjectKind::Box.corners(truth.object_center);
        let uv: Vec<(f64, f64)> = corners.iter().map(|c| k.project(c).unwrap()).collect();
        let (u0, u1) = uv.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (v0, v1) = uv.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let b = gt.object_box.unwrap();
        for (px, exact) in [(b.xmin, u0), (b.xmax, u1), (b.ymin, v0), (b.ymax, v1)] {
            assert!((f64::from(px) - exact).abs() <= 1.0, "{px} vs {exact} ({b:?})");
        }
        // The front face centre's depth, at the depth image's own intrinsics.
        let front = truth.object_center - V3::new(0.0, 0.0, 0.0325);
        let (u, v) = r.camera.depth.project(&front).unwrap();
        let d = frame.depth_mm[v.round() as usize * r.camera.depth.width as usize + u.round() as usize];
        let sigma_mm = 1000.0 * scene.sensor.depth_noise_per_m2 * front.z * front.z;
        assert!((f64::from(d) - 1000.0 * front.z).abs() <= 0.5 + 4.0 * sigma_mm, "{d} mm vs {}", front.z);
        // And the centre's pixel sees the box.
        let (uc, vc) = k.project(&truth.object_center).unwrap();
        assert_eq!(frame.ids[vc.round() as usize * k.width as usize + uc.round() as usize], ID_OBJECT);
    }

    fn mid_action(tr: &Trial) -> f64 {
        tr.start_s + tr.timeline.action_start_s() + 0.5 * tr.timeline.action_s
    }

    fn between_planes(gt: &GroundTruth, tol: f64) -> Vec<usize> {
        gt.tips
            .iter()
            .filter(|t| t.point.z >= gt.front_z - tol && t.point.z <= gt.back_z + tol)
            .map(|t| t.digit)
            .collect()
    }

    /// Per digit (thumb first), the mesh hand's least distance to the
    /// object's side (m, negative: sunk in) over the digit's distal
    /// triangles' corners, and the least over every hand corner.
    fn mesh_contact(r: &Renderer, tr: &Trial, t: f64) -> ([f64; 5], f64, [V3; 5]) {
        let (scene, truth) = r.scene(Some(tr), t, 0);
        let section = truth.object.exact_section();
        let mut tips = [f64::INFINITY; 5];
        let mut all = f64::INFINITY;
        for p in &scene.prims {
            let Shape::Triangle { p: corners, .. } = p.shape else { continue };
            for c in corners {
                let q = c - truth.object_center;
                // The side only: the can's and box's straight walls, the bottle's body.
                if !(-0.04..0.055).contains(&q.y) {
                    continue;
                }
                let d = section.distance(q.x, q.z);
                all = all.min(d);
                let Some(digit) = tip_digit(p.id) else { continue };
                tips[digit] = tips[digit].min(d);
            }
        }
        let points = truth.tips.unwrap().map(|p| p - truth.object_center);
        (tips, all, points)
    }

    #[test]
    fn a_mesh_grasp_touches_the_object_with_every_pad_and_the_thumb_opposed() {
        let s = session();
        for kind in ObjectKind::ALL {
            let r = Renderer { hands: HandLook::Mesh, ..renderer(ObjectChoice::Fixed(kind)) };
            let wraps = |a| {
                matches!(a, ActionClass::Pull | ActionClass::PullUp | ActionClass::Push | ActionClass::Hold)
            };
            for tr in s.trials.iter().filter(|t| wraps(t.action)) {
                // Closed (grasped_at is true), before the action's force slides the fingers.
                let t = tr.start_s + tr.timeline.action_start_s() - 0.05;
                assert!(tr.grasped_at(t));
                let (pads, least, tips) = mesh_contact(&r, tr, t);
                let what =
                    format!("{kind:?} trial {} {}: pads {pads:?} least {least}", tr.index, tr.action.name());
                // Nothing sinks in more than a skin's give (1 mm).
                assert!(least > -0.001, "{what}");
                // Every pad rests on the object: within 1 mm (the search's
                // step is 0.25 degree); the little finger, the shortest, may
                // end at its joints' limits a little off (within 3 mm).
                for (d, pad) in pads.iter().enumerate() {
                    let within = if d == 4 { 0.003 } else { 0.001 };
                    assert!(*pad < within, "{what}: digit {d}");
                }
                // The thumb opposes the fingers: on the object's other side.
                let right = HandModel::of(&tr.subject).right_handed;
                let side = if right { -1.0 } else { 1.0 };
                assert!(tips[0].x * side < 0.0 && tips[1].x * side > 0.0, "{what}: tips {tips:?}");
            }
        }
    }

    #[test]
    fn wrapping_hands_put_three_visible_tips_beside_the_object_and_no_action_none() {
        let s = session();
        for (kind, hands) in
            ObjectKind::ALL.into_iter().flat_map(|k| [(k, HandLook::Capsules), (k, HandLook::Mesh)])
        {
            let r = Renderer { hands, ..renderer(ObjectChoice::Fixed(kind)) };
            // One subject's six actions per object keeps the debug test short.
            for tr in &s.trials[..6] {
                let t = mid_action(tr);
                let (_, gt) = r.frame(Some(tr), t, (t * 30.0) as u64);
                assert_eq!(gt.grasped, tr.grasped_at(t));
                let beside = between_planes(&gt, 0.01);
                // Capsule tips show at least 7x7 px; the mesh's finger pads
                // rest on the box's side, seen nearly edge-on, so there a
                // labelled tip (10 px or more, as the image sets count) is enough.
                let side = if hands == HandLook::Mesh { 1 } else { 7 };
                let visible: Vec<usize> = gt
                    .tips
                    .iter()
                    .filter(|t| t.bbox.is_some_and(|b| b.xmax - b.xmin >= side && b.ymax - b.ymin >= side))
                    .map(|t| t.digit)
                    .collect();
                match tr.action {
                    ActionClass::NoAction => assert!(beside.is_empty(), "{kind:?} {hands:?} {beside:?}"),
                    ActionClass::Bump => {}
                    _ => {
                        let both: Vec<usize> =
                            beside.iter().copied().filter(|d| visible.contains(d)).collect();
                        assert!(
                            both.len() >= 3 && both.contains(&0),
                            "{kind:?} {hands:?} {}: {both:?}",
                            tr.action
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn without_the_object_the_hand_and_look_stay_and_no_pixel_is_the_object() {
        let s = session();
        let tr = s.trials.iter().find(|t| t.action == ActionClass::Hold).unwrap();
        let t = mid_action(tr);
        let with = Renderer { hands: HandLook::Mesh, ..renderer(ObjectChoice::PerTrial) };
        let without = Renderer { without_object: true, ..with.clone() };
        let ((a, ta), (b, tb)) = (with.scene(Some(tr), t, 9), without.scene(Some(tr), t, 9));
        assert!(a.prims.iter().any(|p| p.id == ID_OBJECT));
        assert!(b.prims.iter().all(|p| p.id != ID_OBJECT), "no object solid");
        // The hand is the same hand in the same grasp; backdrop and light too.
        let hand = |sc: &Scene| sc.prims.iter().filter(|p| p.id != ID_OBJECT).cloned().collect::<Vec<_>>();
        assert_eq!(hand(&a), hand(&b));
        assert_eq!((a.backdrop, a.light), (b.backdrop, b.light));
        assert_eq!((ta.tips, ta.grasped, ta.object), (tb.tips, tb.grasped, tb.object));
        assert!(ta.object_drawn && !tb.object_drawn);
        let (frame, gt) = without.frame(Some(tr), t, 9);
        assert!(frame.ids.iter().all(|&id| id != ID_OBJECT));
        assert!(gt.object_box.is_none() && !gt.object_drawn);
        assert!(with.frame(Some(tr), t, 9).1.object_box.is_some());
        // Tips the object hid are seen now: never fewer boxes than with it.
        let boxes = |g: &GroundTruth| g.tips.iter().filter(|t| t.bbox.is_some()).count();
        assert!(boxes(&gt) >= boxes(&with.frame(Some(tr), t, 9).1) && boxes(&gt) >= 3, "{gt:?}");
    }

    /// Randomised looks change the world round the hand, never the hand,
    /// the object or a box: the clutter stands behind the object.
    #[test]
    fn randomised_looks_add_warm_walls_and_clutter_but_keep_every_box() {
        let s = session();
        let standard = Renderer { hands: HandLook::Mesh, ..renderer(ObjectChoice::PerTrial) };
        let randomised = Renderer { looks: Looks::Randomised, ..standard.clone() };
        let tr = s.trials.iter().find(|t| t.action == ActionClass::Hold).unwrap();
        let t = mid_action(tr);
        let (mut clutter, mut noise, mut warm) = (0, 0, 0);
        for index in 0..24 {
            let (a, ta) = standard.scene(Some(tr), t, index);
            let (b, tb) = randomised.scene(Some(tr), t, index);
            let (ga, gb) = (standard.frame(Some(tr), t, index).1, randomised.frame(Some(tr), t, index).1);
            assert_eq!((ta.tips, ta.grasped), (tb.tips, tb.grasped));
            assert_eq!(ga, gb, "frame {index}: the same boxes and truth");
            assert_eq!(a.light, b.light);
            let own: Vec<_> = b.prims.iter().filter(|p| p.id != ID_DISTRACTOR).cloned().collect();
            assert_eq!(a.prims, own, "frame {index}: the same hand and object");
            let extra: Vec<_> = b.prims.iter().filter(|p| p.id == ID_DISTRACTOR).collect();
            assert!(extra.len() <= 6);
            for p in &extra {
                let near_z = match p.shape {
                    Shape::Sphere { c, r } => c.z - r,
                    Shape::Capsule { a, b, r } | Shape::Cylinder { a, b, r } => a.z.min(b.z) - r,
                    other => panic!("a distractor is a sphere, capsule or cylinder: {other:?}"),
                };
                assert!(
                    near_z > tb.object_center.z + 0.05,
                    "frame {index}: clutter in front at {near_z:.3} m"
                );
            }
            clutter += usize::from(!extra.is_empty());
            noise += usize::from(matches!(b.backdrop.pattern, Pattern::Noise { .. }));
            // A wall redrawn in warm tones: more red than blue, as skin.
            if b.backdrop.base != a.backdrop.base {
                assert!(b.backdrop.base[0] > b.backdrop.base[2], "frame {index}: {:?}", b.backdrop.base);
                warm += 1;
            }
        }
        assert!(
            clutter >= 12 && noise >= 6 && warm >= 6,
            "clutter {clutter}, noise {noise}, warm {warm} of 24"
        );
    }

    #[test]
    fn the_mesh_hand_is_drawn_where_its_tips_are_and_the_same_twice() {
        let s = session();
        let r = Renderer { hands: HandLook::Mesh, ..renderer(ObjectChoice::Fixed(ObjectKind::Box)) };
        let tr = s.trials.iter().find(|t| t.action == ActionClass::Pull).unwrap();
        let t = mid_action(tr);
        let (scene, truth) = r.scene(Some(tr), t, 9);
        let triangles = scene.prims.iter().filter(|p| matches!(p.shape, Shape::Triangle { .. })).count();
        assert_eq!(triangles, 2314, "the whole mesh, no capsules");
        let (frame, gt) = r.frame(Some(tr), t, 9);
        assert_eq!(r.frame(Some(tr), t, 9).0, frame, "deterministic per (seed, frame)");
        // Each visible tip's box holds the projection of its tip point, within a few pixels.
        let k = r.camera.color;
        for tip in gt.tips.iter().filter(|t| t.bbox.is_some()) {
            let b = tip.bbox.unwrap();
            let (u, v) = k.project(&tip.point).unwrap();
            let near = |x: f64, lo: u32, hi: u32| x >= f64::from(lo) - 4.0 && x <= f64::from(hi) + 4.0;
            assert!(
                near(u, b.xmin, b.xmax) && near(v, b.ymin, b.ymax),
                "digit {}: ({u:.0}, {v:.0}) {b:?}",
                tip.digit
            );
            assert!(tip.silhouette_pixels >= b.pixels, "the unoccluded silhouette holds the visible pixels");
        }
        assert!(truth.tips.is_some());
        // Right-handed receivers hold with the right mesh, mirrored: the
        // thumb on the object's other side.
        let thumb_x = |right: bool| {
            let tr = s
                .trials
                .iter()
                .find(|t| t.action == ActionClass::Hold && HandModel::of(&t.subject).right_handed == right);
            let tr = tr.expect("both hands among the subjects");
            let (_, truth) = r.scene(Some(tr), mid_action(tr), 1);
            truth.tips.unwrap()[0].x - truth.object_center.x
        };
        assert!(thumb_x(false) < 0.0 && thumb_x(true) > 0.0, "{} {}", thumb_x(false), thumb_x(true));
    }

    #[test]
    fn no_hand_while_presenting_and_the_grasp_agrees_with_the_timeline() {
        let s = session();
        let r = renderer(ObjectChoice::PerTrial);
        let tr = s.trials.iter().find(|t| t.action == ActionClass::Pull).unwrap();
        let (scene, truth) = r.scene(Some(tr), tr.start_s + 0.2, 0);
        assert!(truth.tips.is_none() && scene.prims.iter().all(|p| p.id == ID_OBJECT));
        let a = tr.start_s + tr.timeline.action_start_s();
        for (t, wrapped) in [(a - 0.3, false), (a - 0.1, true), (a + 1.9, true), (a + 2.1, false)] {
            let (_, truth) = r.scene(Some(tr), t, 0);
            assert_eq!(truth.grasped, wrapped, "t = {t}");
            let tips = truth.tips.unwrap();
            let o = truth.object_center;
            let near = tips.iter().filter(|p| ((p.x - o.x).hypot(p.z - o.z)) < 0.06).count();
            assert_eq!(near >= 4, wrapped, "t = {t}: {near} tips near the object");
        }
    }

    #[test]
    fn a_sphere_covers_its_projected_disc_and_an_occluded_tip_is_difficult() {
        let k = Camera::default_320x180().color;
        let (z, r) = (0.3, 0.01);
        let disc = std::f64::consts::PI * (k.fx * r / z).powi(2);
        let n = f64::from(crate::sim::render::silhouette_pixels(
            &k,
            &[Shape::Sphere { c: V3::new(0.0, 0.0, z), r }],
        ));
        assert!((n - disc).abs() <= 0.1 * disc, "{n} pixels, the disc {disc:.1}");
        let behind_camera = Shape::Sphere { c: V3::new(0.0, 0.0, -1.0), r };
        assert_eq!(crate::sim::render::silhouette_pixels(&k, &[behind_camera]), 0);
        // Two overlapping solids of one label count their union once.
        let near = Shape::Sphere { c: V3::new(0.0, 0.0, z), r };
        assert_eq!(crate::sim::render::silhouette_pixels(&k, &[near, near]) as f64, n);

        // The same hold frame with nothing in front of a tip, then with the
        // tip's own silhouette almost covered.
        let s = session();
        let r = renderer(ObjectChoice::Fixed(ObjectKind::Bottle));
        let tr = s.trials.iter().find(|t| t.action == ActionClass::Hold).unwrap();
        let t = mid_action(tr);
        let (_, gt) = r.frame(Some(tr), t, 7);
        for tip in &gt.tips {
            let f = tip.visible_fraction();
            assert!((0.0..=1.0).contains(&f), "{tip:?}");
            assert_eq!(tip.difficult(), tip.bbox.is_some() && f < DIFFICULT_VISIBLE_FRACTION);
        }
        let clear = gt.tips.iter().find(|t| t.visible_fraction() > 0.9).expect("a tip in full view");
        let covered = Fingertip {
            bbox: clear.bbox.map(|b| LabelRegion { pixels: clear.silhouette_pixels / 5, ..b }),
            ..*clear
        };
        assert!(!clear.difficult() && covered.difficult());
        let voc = crate::sim::images::voc_objects(&gt, 320, 180);
        let hard = gt.tips.iter().filter(|t| t.difficult()).count();
        assert_eq!(
            voc.iter().filter(|o| o.difficult).count(),
            hard,
            "difficult tips are marked in the VOC XML"
        );
    }

    #[test]
    fn a_frame_renders_the_same_twice() {
        let s = session();
        let r = renderer(ObjectChoice::PerTrial);
        let tr = &s.trials[3];
        let t = mid_action(tr);
        let (a, ga) = r.frame(Some(tr), t, 77);
        let (b, gb) = r.frame(Some(tr), t, 77);
        assert_eq!((a.rgb == b.rgb, a.depth_mm == b.depth_mm, ga == gb), (true, true, true));
        let (c, _) = r.frame(Some(tr), t, 78);
        assert_ne!(a.rgb, c.rgb, "another frame index draws another look");
    }
}
