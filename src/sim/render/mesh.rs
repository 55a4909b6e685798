//! A real hand's mesh in the ray caster: the WebXR generic hand
//! (`assets/hands/*.glb`, MIT, © 2019 Amazon), a skinned mesh of 1360
//! vertices and 2314 triangles on WebXR's 25 hand joints, posed per frame
//! by linear-blend skinning and drawn as triangles.
//!
//! Posing is retargeting: the scene says where each joint must be (the
//! wrist, per finger the knuckle, the two finger joints and the tip) and
//! the palm's frame; each bone is then turned from its bind direction onto
//! the direction to its child's target and placed at its own target, and
//! every vertex follows its joints by their weights. Bones keep their bind
//! lengths times the hand's scale, so the scene lays the fingers out with
//! [`HandMesh::bone_lengths`].
//!
//! Each triangle is one primitive of the caster (its screen rectangle is
//! tested, so the caster rasterises the mesh: no BVH is needed for a few
//! thousand small triangles). Its ID-buffer label is that of the joint
//! that carries most of its weight: the distal phalanges are the
//! fingertips' labels, as the capsule hand's distal capsules are.

use std::sync::OnceLock;

use nalgebra::{Matrix3, Matrix4, Rotation3};

use super::{Primitive, Shape, V3};

/// The two hands, as committed.
const LEFT_GLB: &[u8] = include_bytes!("../../../assets/hands/left.glb");
const RIGHT_GLB: &[u8] = include_bytes!("../../../assets/hands/right.glb");

/// WebXR's joint names per digit, thumb first: the chain from the
/// metacarpal's base to the tip (the thumb has no intermediate phalanx).
pub const DIGIT_JOINTS: [&[&str]; 5] = [
    &["thumb-metacarpal", "thumb-phalanx-proximal", "thumb-phalanx-distal", "thumb-tip"],
    &[
        "index-finger-metacarpal",
        "index-finger-phalanx-proximal",
        "index-finger-phalanx-intermediate",
        "index-finger-phalanx-distal",
        "index-finger-tip",
    ],
    &[
        "middle-finger-metacarpal",
        "middle-finger-phalanx-proximal",
        "middle-finger-phalanx-intermediate",
        "middle-finger-phalanx-distal",
        "middle-finger-tip",
    ],
    &[
        "ring-finger-metacarpal",
        "ring-finger-phalanx-proximal",
        "ring-finger-phalanx-intermediate",
        "ring-finger-phalanx-distal",
        "ring-finger-tip",
    ],
    &[
        "pinky-finger-metacarpal",
        "pinky-finger-phalanx-proximal",
        "pinky-finger-phalanx-intermediate",
        "pinky-finger-phalanx-distal",
        "pinky-finger-tip",
    ],
];

/// Which hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

/// Why a hand asset cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("hand mesh {side:?}: {message}")]
pub struct MeshError {
    pub side: Side,
    pub message: String,
}

/// The bind-pose mesh and its skeleton.
#[derive(Debug)]
pub struct HandMesh {
    pub side: Side,
    positions: Vec<V3>,
    normals: Vec<V3>,
    joints: Vec<[usize; 4]>,
    weights: Vec<[f64; 4]>,
    triangles: Vec<[u32; 3]>,
    /// Each joint's bind-pose position (the inverse bind matrices' inverse).
    joint_pos: Vec<V3>,
    joint_names: Vec<String>,
    /// The joint carrying most of each triangle's weight.
    triangle_joint: Vec<usize>,
    /// Whether each triangle is on a fingernail (`nail_triangles`).
    nail: Vec<bool>,
    /// The joint carrying most of each vertex's weight.
    vertex_joint: Vec<usize>,
}

/// Where the scene wants a posed joint, by joint index.
#[derive(Clone, Copy, Debug)]
pub struct JointTarget {
    pub position: V3,
    /// The bone's rotation from bind pose (world frame) and the hand's scale.
    pub rotation: Matrix3<f64>,
}

impl HandMesh {
    /// The committed hand of `side`, parsed once.
    pub fn get(side: Side) -> Result<&'static HandMesh, &'static MeshError> {
        static LEFT: OnceLock<Result<HandMesh, MeshError>> = OnceLock::new();
        static RIGHT: OnceLock<Result<HandMesh, MeshError>> = OnceLock::new();
        let (cell, bytes) = match side {
            Side::Left => (&LEFT, LEFT_GLB),
            Side::Right => (&RIGHT, RIGHT_GLB),
        };
        cell.get_or_init(|| HandMesh::parse(side, bytes)).as_ref()
    }

    /// Reads a GLB holding one skinned triangle mesh.
    pub fn parse(side: Side, bytes: &[u8]) -> Result<HandMesh, MeshError> {
        let err = |message: String| MeshError { side, message };
        let g = gltf::Gltf::from_slice(bytes).map_err(|e| err(e.to_string()))?;
        let blob = g.blob.as_deref().ok_or_else(|| err("no binary chunk".into()))?;
        let node = g.nodes().find(|n| n.mesh().is_some() && n.skin().is_some());
        let node = node.ok_or_else(|| err("no skinned mesh node".into()))?;
        let (Some(mesh), Some(skin)) = (node.mesh(), node.skin()) else { unreachable!("found by both") };
        let joint_names: Vec<String> =
            skin.joints().map(|j| j.name().unwrap_or_default().to_string()).collect();
        let inverse_bind: Vec<[[f32; 4]; 4]> = skin
            .reader(|_| Some(blob))
            .read_inverse_bind_matrices()
            .ok_or_else(|| err("no inverse bind matrices".into()))?
            .collect();
        if inverse_bind.len() != joint_names.len() {
            return Err(err("inverse bind matrices and joints differ in number".into()));
        }
        let joint_pos = inverse_bind
            .iter()
            .map(|m| {
                let m = Matrix4::from_fn(|r, c| f64::from(m[c][r]));
                let bind = m.try_inverse().ok_or_else(|| err("a singular inverse bind matrix".into()))?;
                Ok(V3::new(bind[(0, 3)], bind[(1, 3)], bind[(2, 3)]))
            })
            .collect::<Result<Vec<_>, MeshError>>()?;
        let prim = mesh.primitives().next().ok_or_else(|| err("an empty mesh".into()))?;
        if prim.mode() != gltf::mesh::Mode::Triangles {
            return Err(err(format!("mode {:?}, not triangles", prim.mode())));
        }
        let r = prim.reader(|_| Some(blob));
        let v3 = |p: [f32; 3]| V3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let positions: Vec<V3> =
            r.read_positions().ok_or_else(|| err("no positions".into()))?.map(v3).collect();
        let normals: Vec<V3> = r.read_normals().ok_or_else(|| err("no normals".into()))?.map(v3).collect();
        let joints: Vec<[usize; 4]> = r
            .read_joints(0)
            .ok_or_else(|| err("no JOINTS_0".into()))?
            .into_u16()
            .map(|j| j.map(usize::from))
            .collect();
        let weights: Vec<[f64; 4]> = r
            .read_weights(0)
            .ok_or_else(|| err("no WEIGHTS_0".into()))?
            .into_f32()
            .map(|w| w.map(f64::from))
            .collect();
        let indices: Vec<u32> =
            r.read_indices().ok_or_else(|| err("no indices".into()))?.into_u32().collect();
        let n = positions.len();
        if normals.len() != n || joints.len() != n || weights.len() != n || !indices.len().is_multiple_of(3) {
            return Err(err("vertex attributes of different lengths".into()));
        }
        if indices.iter().any(|&i| i as usize >= n)
            || joints.iter().flatten().any(|&j| j >= joint_names.len())
        {
            return Err(err("an index out of range".into()));
        }
        let triangles: Vec<[u32; 3]> = indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        let triangle_joint = triangles
            .iter()
            .map(|t| {
                let mut sum = vec![0.0; joint_names.len()];
                for &v in t {
                    for k in 0..4 {
                        sum[joints[v as usize][k]] += weights[v as usize][k];
                    }
                }
                (0..sum.len()).max_by(|&a, &b| sum[a].total_cmp(&sum[b])).unwrap_or(0)
            })
            .collect();
        let mesh = HandMesh {
            side,
            positions,
            normals,
            joints,
            weights,
            triangles,
            joint_pos,
            joint_names,
            triangle_joint,
            nail: Vec::new(),
            vertex_joint: Vec::new(),
        };
        let mut mesh = mesh;
        mesh.vertex_joint = (0..mesh.positions.len())
            .map(|v| {
                let (j, w) = (mesh.joints[v], mesh.weights[v]);
                (0..4).max_by(|&a, &b| w[a].total_cmp(&w[b])).map_or(0, |k| j[k])
            })
            .collect();
        mesh.nail = mesh.nail_triangles();
        for chain in DIGIT_JOINTS {
            for name in chain.iter().chain(&["wrist"]) {
                mesh.joint(name).ok_or_else(|| err(format!("no joint {name:?}")))?;
            }
        }
        Ok(mesh)
    }

    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joint_names.iter().position(|n| n == name)
    }

    pub fn joint_count(&self) -> usize {
        self.joint_names.len()
    }

    /// A joint's bind position (m).
    pub fn bind_position(&self, joint: usize) -> V3 {
        self.joint_pos[joint]
    }

    fn named(&self, name: &str) -> V3 {
        self.joint(name).map_or_else(V3::zeros, |j| self.joint_pos[j])
    }

    /// The bind pose's palm frame: origin at the mean knuckle (the four
    /// fingers' proximal joints), `f` from the wrist to it, `s` across the
    /// knuckles toward the thumb, `n` out of the palm (the side the thumb
    /// curls to).
    pub fn palm_frame(&self) -> (V3, Matrix3<f64>) {
        let knuckles: Vec<V3> = DIGIT_JOINTS[1..].iter().map(|c| self.named(c[1])).collect();
        let origin = knuckles.iter().sum::<V3>() / 4.0;
        let f = (origin - self.named("wrist")).normalize();
        let across = knuckles[0] - knuckles[3];
        let s = (across - f * across.dot(&f)).normalize();
        let mut n = f.cross(&s);
        if (self.named("thumb-tip") - self.named("wrist")).dot(&n) < 0.0 {
            n = -n;
        }
        (origin, Matrix3::from_columns(&[f, s, n]))
    }

    /// Each digit's bone lengths in bind pose (m), from the knuckle on:
    /// the fingers' proximal, intermediate and distal phalanges; the
    /// thumb's metacarpal, proximal and distal.
    pub fn bone_lengths(&self) -> [[f64; 3]; 5] {
        std::array::from_fn(|d| {
            let c = DIGIT_JOINTS[d];
            let start = c.len() - 4;
            std::array::from_fn(|k| (self.named(c[start + k + 1]) - self.named(c[start + k])).norm())
        })
    }

    /// The fingernails: triangles of a digit's distal phalanx (or its tip)
    /// facing the back of the digit, on its outer 70 %. The back of a
    /// finger is the palm frame's -n; the thumb's nail faces half away from
    /// the palm and half out to the thumb's side.
    fn nail_triangles(&self) -> Vec<bool> {
        let (_, palm) = self.palm_frame();
        let (s, n) = (palm.column(1).into_owned(), palm.column(2).into_owned());
        let digits: Vec<(usize, usize, V3)> = DIGIT_JOINTS
            .iter()
            .enumerate()
            .filter_map(|(d, c)| {
                let (distal, tip) = (self.joint(c[c.len() - 2])?, self.joint(c[c.len() - 1])?);
                let back = if d == 0 { (s - n).normalize() } else { -n };
                Some((distal, tip, back))
            })
            .collect();
        self.triangles
            .iter()
            .zip(&self.triangle_joint)
            .map(|(t, &j)| {
                let Some(&(distal, tip, back)) = digits.iter().find(|g| g.0 == j || g.1 == j) else {
                    return false;
                };
                let c = t.iter().map(|&i| self.positions[i as usize]).sum::<V3>() / 3.0;
                let normal = t.iter().map(|&i| self.normals[i as usize]).sum::<V3>().normalize();
                let (a, b) = (self.joint_pos[distal], self.joint_pos[tip]);
                let along = (c - a).dot(&(b - a)) / (b - a).norm_squared();
                normal.dot(&back) > 0.5 && along > 0.3
            })
            .collect()
    }

    /// How many triangles are on fingernails.
    pub fn nail_count(&self) -> usize {
        self.nail.iter().filter(|&&n| n).count()
    }

    /// Each digit's bones as capsules, in bind pose (m, before the hand's
    /// scale), from the knuckle on as [`bone_lengths`](Self::bone_lengths):
    /// the 80th percentile of the bone's own vertices' distances from its
    /// axis, so that a bone laid at this distance from a surface touches it
    /// with its pad and hardly sinks in.
    pub fn bone_radii(&self) -> [[f64; 3]; 5] {
        std::array::from_fn(|d| {
            let c = DIGIT_JOINTS[d];
            let start = c.len() - 4;
            std::array::from_fn(|k| {
                let (Some(j), Some(child)) = (self.joint(c[start + k]), self.joint(c[start + k + 1])) else {
                    return 0.0;
                };
                // The distal bone's vertices belong to its tip joint too.
                let tip = (k == 2).then(|| self.joint(c[start + 3]).unwrap_or(j));
                let (a, b) = (self.joint_pos[j], self.joint_pos[child]);
                let mut dist: Vec<f64> = (0..self.positions.len())
                    .filter(|&v| {
                        let dj = self.vertex_joint[v];
                        dj == j || Some(dj) == tip
                    })
                    .map(|v| distance_to_segment(&self.positions[v], &a, &b))
                    .collect();
                dist.sort_by(f64::total_cmp);
                dist.get(dist.len() * 4 / 5).copied().unwrap_or(0.0)
            })
        })
    }

    /// The bind positions of the vertices that move with the palm (their
    /// dominant joint the wrist or a finger's metacarpal; the thumb's
    /// metacarpal moves with the thumb).
    pub fn palm_vertices(&self) -> Vec<V3> {
        let palm: Vec<usize> = std::iter::once("wrist")
            .chain(DIGIT_JOINTS[1..].iter().map(|c| c[0]))
            .filter_map(|n| self.joint(n))
            .collect();
        (0..self.positions.len())
            .filter(|&v| palm.contains(&self.vertex_joint[v]))
            .map(|v| self.positions[v])
            .collect()
    }

    /// The rotation that turns the bone from `joint` to `child` (bind pose)
    /// onto `to` after the hand's rotation `base`.
    pub fn aim(&self, base: &Matrix3<f64>, joint: usize, child: usize, to: &V3) -> Matrix3<f64> {
        let from = base * (self.joint_pos[child] - self.joint_pos[joint]);
        turn_between(&from, to).matrix() * base
    }

    /// Each vertex's dominant joint (the one carrying most of its weight), by vertex.
    pub fn vertex_joints(&self) -> &[usize] {
        &self.vertex_joint
    }

    /// The bind-pose vertices' positions, by vertex.
    pub fn bind_vertices(&self) -> &[V3] {
        &self.positions
    }

    /// The posed vertices' positions (linear-blend skinning), by vertex.
    pub fn posed_positions(&self, targets: &[JointTarget], scale: f64) -> Vec<V3> {
        (0..self.positions.len()).map(|v| self.pose_vertex(targets, scale, v).0).collect()
    }

    /// One vertex posed: position and unit normal.
    fn pose_vertex(&self, targets: &[JointTarget], scale: f64, v: usize) -> (V3, V3) {
        let (mut p, mut n) = (V3::zeros(), V3::zeros());
        for k in 0..4 {
            let (j, w) = (self.joints[v][k], self.weights[v][k]);
            if w == 0.0 {
                continue;
            }
            let t = &targets[j];
            p += (t.position + t.rotation * ((self.positions[v] - self.joint_pos[j]) * scale)) * w;
            n += t.rotation * self.normals[v] * w;
        }
        (p, n.try_normalize(1e-12).unwrap_or_else(V3::z))
    }

    /// The posed mesh as triangles: `targets[j]` places joint `j` (every
    /// joint needs one), `scale` the hand's size, `id_of_joint` each
    /// triangle's label, `albedo` its colour, `nails` the fingernails'
    /// (`None`: the skin's).
    pub fn triangles(
        &self,
        targets: &[JointTarget],
        scale: f64,
        id_of_joint: impl Fn(usize) -> u16,
        albedo: [f64; 3],
        nails: Option<[f64; 3]>,
    ) -> Vec<Primitive> {
        assert_eq!(targets.len(), self.joint_names.len(), "one target per joint");
        let posed: Vec<(V3, V3)> =
            (0..self.positions.len()).map(|v| self.pose_vertex(targets, scale, v)).collect();
        self.triangles
            .iter()
            .zip(&self.triangle_joint)
            .zip(&self.nail)
            .map(|((t, &j), &nail)| {
                let [a, b, c] = t.map(|i| posed[i as usize]);
                Primitive {
                    shape: Shape::Triangle { p: [a.0, b.0, c.0], n: [a.1, b.1, c.1] },
                    albedo: if nail { nails.unwrap_or(albedo) } else { albedo },
                    id: id_of_joint(j),
                }
            })
            .collect()
    }
}

/// The smallest rotation taking direction `a` to `b`; the identity where
/// they are (nearly) parallel or either is zero. nalgebra's
/// `rotation_between` takes the acos of a dot product that rounding can put
/// just above 1 for nearly parallel vectors, a NaN rotation: it posed one
/// vertex of the mesh hand at NaN in some frames (the ray caster skipped
/// its triangles; the scene description carried the NaN).
pub fn turn_between(a: &V3, b: &V3) -> Rotation3<f64> {
    Rotation3::rotation_between(a, b)
        .filter(|r| r.matrix().iter().all(|v| v.is_finite()))
        .unwrap_or_else(Rotation3::identity)
}

/// Distance from `p` to the segment `a`-`b`.
fn distance_to_segment(p: &V3, a: &V3, b: &V3) -> f64 {
    let ab = b - a;
    let t =
        if ab.norm_squared() > 0.0 { ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + ab * t)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_hands_load_with_every_webxr_joint() {
        for side in [Side::Left, Side::Right] {
            let m = HandMesh::get(side).unwrap();
            assert_eq!((m.positions.len(), m.triangles.len(), m.joint_count()), (1360, 2314, 25), "{side:?}");
            // A hand's size: the index finger 6-10 cm from knuckle to tip.
            let l: f64 = m.bone_lengths()[1].iter().sum();
            assert!((0.06..0.10).contains(&l), "{side:?} index {l}");
            // The palm frame is right-handed for one hand and mirrored for the other.
            let (_, axes) = m.palm_frame();
            let handed = axes.column(0).cross(&axes.column(1)).dot(&axes.column(2));
            assert!((handed.abs() - 1.0).abs() < 1e-9);
            assert_eq!(handed > 0.0, side == Side::Left, "{side:?}");
        }
    }

    #[test]
    fn the_bind_pose_reproduces_the_mesh_and_a_moved_hand_moves_rigidly() {
        let m = HandMesh::get(Side::Left).unwrap();
        let rest: Vec<JointTarget> = (0..m.joint_count())
            .map(|j| JointTarget { position: m.bind_position(j), rotation: Matrix3::identity() })
            .collect();
        let tris = m.triangles(&rest, 1.0, |_| 7, [1.0; 3], None);
        let Shape::Triangle { p, .. } = tris[0].shape else { panic!() };
        let first = m.triangles[0].map(|i| m.positions[i as usize]);
        for k in 0..3 {
            assert!((p[k] - first[k]).norm() < 1e-9);
        }
        // Every joint turned and moved alike: the whole mesh is moved so.
        let r = *Rotation3::from_axis_angle(&V3::y_axis(), 0.7).matrix();
        let shift = V3::new(0.1, -0.2, 0.4);
        let moved: Vec<JointTarget> = (0..m.joint_count())
            .map(|j| JointTarget { position: r * m.bind_position(j) + shift, rotation: r })
            .collect();
        let tris = m.triangles(&moved, 1.0, |_| 7, [1.0; 3], None);
        let Shape::Triangle { p, .. } = tris[100].shape else { panic!() };
        let want = m.triangles[100].map(|i| r * m.positions[i as usize] + shift);
        for k in 0..3 {
            assert!((p[k] - want[k]).norm() < 1e-9);
        }
    }

    #[test]
    fn each_digit_has_a_nail_on_its_back_near_its_tip() {
        for side in [Side::Left, Side::Right] {
            let m = HandMesh::get(side).unwrap();
            let (_, palm) = m.palm_frame();
            let n = palm.column(2).into_owned();
            for (d, chain) in DIGIT_JOINTS.iter().enumerate() {
                let (distal, tip) =
                    (m.joint(chain[chain.len() - 2]).unwrap(), m.joint(chain[chain.len() - 1]).unwrap());
                let nails: Vec<usize> = (0..m.triangles.len())
                    .filter(|&t| m.nail[t] && (m.triangle_joint[t] == distal || m.triangle_joint[t] == tip))
                    .collect();
                assert!(nails.len() >= 3, "{side:?} digit {d}: {} nail triangles", nails.len());
                if d > 0 {
                    // A finger's nail faces away from the palm.
                    let facing: f64 = nails
                        .iter()
                        .map(|&t| {
                            m.triangles[t]
                                .iter()
                                .map(|&i| m.normals[i as usize])
                                .sum::<V3>()
                                .normalize()
                                .dot(&n)
                        })
                        .sum::<f64>()
                        / nails.len() as f64;
                    assert!(facing < -0.5, "{side:?} digit {d}: {facing}");
                }
            }
            // Nails are a small part of the hand.
            assert!(m.nail_count() * 20 < m.triangles.len(), "{side:?}: {}", m.nail_count());
        }
    }

    #[test]
    fn a_truncated_asset_is_an_error_not_a_panic() {
        for n in [0, 11, 100, 5000] {
            assert!(HandMesh::parse(Side::Left, &LEFT_GLB[..n]).is_err());
        }
    }
}
