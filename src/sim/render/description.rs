//! The scene description: one rendered frame's scene as data a second
//! renderer consumes (`training/blender/render_scene.py`, Blender's
//! Cycles), versioned and documented in `docs/scene-description.md`.
//!
//! A description file is JSON Lines: a [`Header`] (schema, version, the
//! camera, what made it), then one [`FrameDescription`] a frame. A frame
//! holds everything the ray caster draws, as it draws it: the solids in the
//! camera frame (OpenCV: x right, y down, z forward, metres), each with its
//! linear albedo and its ID-buffer label; the mesh hand's posed triangles
//! as one indexed mesh per label and colour (the grasp solver and the
//! skinning stay ours, so both renderers draw one geometry and differ in
//! light transport, materials and sensor); the backdrop, the light and the
//! sensor effects; and what a frame is (trial, subject, action, time) with
//! its 3D truth (grasped, tips, object). Reading a description back gives
//! the same [`Scene`] bit for bit: numbers are written in their shortest
//! round-trip form, mesh vertices are shared only where they are equal.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use super::scene::{Truth3d, ID_DISTRACTOR, ID_FINGER_TIP, ID_FOREARM, ID_HAND, ID_OBJECT, ID_THUMB_TIP};
use super::{Backdrop, Camera, Intrinsics, Light, Pattern, Primitive, Scene, Sensor, Shape, V3};
use nalgebra::Matrix3;

/// The schema's name and the version this build writes and reads.
pub const SCHEMA: &str = "handover-scene";
/// Version 2 added the `noise` backdrop and the `distractor` label; a
/// version 1 file is a version 2 file without them, and is read as one.
pub const VERSION: u32 = 2;

/// The ID-buffer labels, by value: what each solid is.
pub const LABELS: [(u16, &str); 10] = [
    (0, "backdrop"),
    (ID_OBJECT, "object"),
    (ID_THUMB_TIP, "thumb_tip"),
    (ID_FINGER_TIP, "index_tip"),
    (ID_FINGER_TIP + 1, "middle_tip"),
    (ID_FINGER_TIP + 2, "ring_tip"),
    (ID_FINGER_TIP + 3, "little_tip"),
    (ID_HAND, "hand"),
    (ID_FOREARM, "forearm"),
    (ID_DISTRACTOR, "distractor"),
];

/// The first line of a description file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    pub schema: String,
    pub version: u32,
    pub camera: CameraDescription,
    /// What the receivers' hands are made of (`capsules`, `mesh`).
    pub hands: String,
    /// The depth sensor model (`dropouts`, `flying-pixels`).
    pub depth_sensor: String,
    /// The session's seed: the ray caster's noise is drawn from (seed, frame).
    pub seed: u64,
    /// Label value -> name (see [`LABELS`]).
    pub labels: Vec<(u16, String)>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDescription {
    /// Principal points in pixels whose centres are at whole numbers (the
    /// first pixel's centre is 0, 0; Blender's is 0.5, 0.5).
    pub color: Intrinsics,
    /// Depth is aligned to colour: the same camera at another size.
    pub depth: Intrinsics,
    pub min_depth_m: f64,
    pub max_depth_m: f64,
}

/// The trial a frame belongs to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialDescription {
    pub index: u32,
    pub subject: String,
    pub action: String,
}

/// What the frame shows, known before rendering.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthDescription {
    pub grasped: bool,
    /// `bottle`, `box` or `can`; `none` when the object is left out
    /// (`sim images --without-object`: no solid has its label).
    pub object: String,
    pub object_center: [f64; 3],
    /// Thumb, index, middle, ring, little: the ends of the distal phalanges.
    pub tips: Option<[[f64; 3]; 5]>,
}

/// One frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameDescription {
    /// The file stem both renderers write (`frame_000123`).
    pub name: String,
    pub index: u64,
    /// Session time (s).
    pub t_s: f64,
    pub trial: Option<TrialDescription>,
    pub truth: TruthDescription,
    pub backdrop: BackdropDescription,
    pub light: LightDescription,
    /// The ray caster's sensor effects (a second renderer may bring its own).
    pub sensor: Sensor,
    pub solids: Vec<Solid>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackdropDescription {
    /// Unit normal toward the camera; the plane is n . p = -distance_m.
    pub normal: [f64; 3],
    pub distance_m: f64,
    pub pattern: PatternDescription,
    /// Linear albedo of the pattern's two colours.
    pub base: [f64; 3],
    pub second: [f64; 3],
}

/// The backdrop's pattern (`render::Pattern`). `noise` is value noise of two
/// octaves (cells of `cell_m` and 3.1x finer), each lattice point's value
/// hashed from `seed`; a second renderer may draw its own noise of that scale.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PatternDescription {
    Plain,
    Stripes { period_m: f64, angle_rad: f64 },
    Gradient { span_m: f64, angle_rad: f64 },
    Tiles { w_m: f64, h_m: f64 },
    Noise { cell_m: f64, seed: u32 },
}

/// One directional light and an ambient term (the ray caster's Lambert).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightDescription {
    /// Unit vector toward the light, camera frame.
    pub to_light: [f64; 3],
    pub intensity: f64,
    pub ambient: f64,
}

/// One solid, camera frame, metres; `albedo` linear 0..1, `label` an
/// ID-buffer label of [`LABELS`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum Solid {
    Sphere {
        c: [f64; 3],
        r: f64,
        albedo: [f64; 3],
        label: u16,
    },
    /// A cylinder from `a` to `b` with hemispherical ends.
    Capsule {
        a: [f64; 3],
        b: [f64; 3],
        r: f64,
        albedo: [f64; 3],
        label: u16,
    },
    /// A cylinder from `a` to `b` with flat caps.
    Cylinder {
        a: [f64; 3],
        b: [f64; 3],
        r: f64,
        albedo: [f64; 3],
        label: u16,
    },
    /// A box: centre, its axes (the rotation's columns) and half sizes.
    Cuboid {
        c: [f64; 3],
        axes: [[f64; 3]; 3],
        half: [f64; 3],
        albedo: [f64; 3],
        label: u16,
    },
    /// Triangles sharing vertices, each vertex with its shading normal;
    /// `triangles` index `positions` (counter-clockwise seen from outside).
    Mesh {
        positions: Vec<[f64; 3]>,
        normals: Vec<[f64; 3]>,
        triangles: Vec<[u32; 3]>,
        albedo: [f64; 3],
        label: u16,
    },
}

/// Why a description cannot be read. `line` is 1-based.
#[derive(Debug, thiserror::Error)]
pub enum DescriptionError {
    #[error("line {line}: {source}")]
    Json {
        line: usize,
        #[source]
        source: serde_json::Error,
    },
    #[error("line 1: schema {found:?} version {version}, not {SCHEMA:?} version 1 to {VERSION}")]
    Schema { found: String, version: u32 },
    #[error("line {line}: {what}")]
    Invalid { line: usize, what: String },
    #[error("no header line")]
    Empty,
}

fn v3(p: &V3) -> [f64; 3] {
    [p.x, p.y, p.z]
}

fn to_v3(a: &[f64; 3]) -> V3 {
    V3::new(a[0], a[1], a[2])
}

impl CameraDescription {
    pub fn of(c: &Camera) -> Self {
        CameraDescription {
            color: c.color,
            depth: c.depth,
            min_depth_m: c.min_depth_m,
            max_depth_m: c.max_depth_m,
        }
    }
    pub fn camera(&self) -> Camera {
        Camera {
            color: self.color,
            depth: self.depth,
            min_depth_m: self.min_depth_m,
            max_depth_m: self.max_depth_m,
        }
    }
}

impl TruthDescription {
    pub fn of(t: &Truth3d) -> Self {
        TruthDescription {
            grasped: t.grasped,
            object: if t.object_drawn { t.object.name() } else { "none" }.to_string(),
            object_center: v3(&t.object_center),
            tips: t.tips.map(|tips| tips.map(|p| v3(&p))),
        }
    }
}

impl Header {
    pub fn new(camera: &Camera, hands: &str, depth_sensor: &str, seed: u64) -> Self {
        Header {
            schema: SCHEMA.into(),
            version: VERSION,
            camera: CameraDescription::of(camera),
            hands: hands.into(),
            depth_sensor: depth_sensor.into(),
            seed,
            labels: LABELS.iter().map(|(v, n)| (*v, n.to_string())).collect(),
        }
    }
}

impl FrameDescription {
    /// The description of `scene`; `name`, `trial` and `truth` say what it is.
    pub fn of(
        scene: &Scene,
        name: String,
        index: u64,
        t_s: f64,
        trial: Option<TrialDescription>,
        truth: TruthDescription,
    ) -> Self {
        let b = &scene.backdrop;
        let pattern = match b.pattern {
            Pattern::Plain => PatternDescription::Plain,
            Pattern::Stripes { period_m, angle_rad } => PatternDescription::Stripes { period_m, angle_rad },
            Pattern::Gradient { span_m, angle_rad } => PatternDescription::Gradient { span_m, angle_rad },
            Pattern::Tiles { w_m, h_m } => PatternDescription::Tiles { w_m, h_m },
            Pattern::Noise { cell_m, seed } => PatternDescription::Noise { cell_m, seed },
        };
        FrameDescription {
            name,
            index,
            t_s,
            trial,
            truth,
            backdrop: BackdropDescription {
                normal: v3(&b.normal),
                distance_m: b.distance_m,
                pattern,
                base: b.base,
                second: b.second,
            },
            light: LightDescription {
                to_light: v3(&scene.light.to_light),
                intensity: scene.light.intensity,
                ambient: scene.light.ambient,
            },
            sensor: scene.sensor,
            solids: solids_of(&scene.prims),
        }
    }

    /// The scene again, as the ray caster takes it; `line` names the
    /// frame's line in errors.
    pub fn scene(&self, line: usize) -> Result<Scene, DescriptionError> {
        let invalid = |what: String| DescriptionError::Invalid { line, what };
        let finite = |what: &str, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(invalid(format!("frame {}: {what} is not finite", self.name)))
            }
        };
        let b = &self.backdrop;
        finite("backdrop", &[b.normal, b.base, b.second].concat())?;
        finite("backdrop distance", &[b.distance_m])?;
        finite("light", &[&self.light.to_light[..], &[self.light.intensity, self.light.ambient]].concat())?;
        let pattern = match b.pattern {
            PatternDescription::Plain => Pattern::Plain,
            PatternDescription::Stripes { period_m, angle_rad } => Pattern::Stripes { period_m, angle_rad },
            PatternDescription::Gradient { span_m, angle_rad } => Pattern::Gradient { span_m, angle_rad },
            PatternDescription::Tiles { w_m, h_m } => Pattern::Tiles { w_m, h_m },
            PatternDescription::Noise { cell_m, seed } => Pattern::Noise { cell_m, seed },
        };
        let mut prims = Vec::with_capacity(self.solids.len());
        for (k, solid) in self.solids.iter().enumerate() {
            let (label, albedo) = solid.look();
            if !LABELS.iter().any(|(v, _)| *v == label && label != 0) {
                return Err(invalid(format!(
                    "frame {}: solid {k} has label {label}, not a solid's",
                    self.name
                )));
            }
            finite(&format!("solid {k}'s albedo"), &albedo)?;
            let numbers = solid.numbers();
            finite(&format!("solid {k}"), &numbers)?;
            let mut push = |shape: Shape| prims.push(Primitive { shape, albedo, id: label });
            match solid {
                Solid::Sphere { c, r, .. } => push(Shape::Sphere { c: to_v3(c), r: *r }),
                Solid::Capsule { a, b, r, .. } => push(Shape::Capsule { a: to_v3(a), b: to_v3(b), r: *r }),
                Solid::Cylinder { a, b, r, .. } => push(Shape::Cylinder { a: to_v3(a), b: to_v3(b), r: *r }),
                Solid::Cuboid { c, axes, half, .. } => push(Shape::Cuboid {
                    c: to_v3(c),
                    axes: Matrix3::from_columns(&axes.map(|a| to_v3(&a))),
                    half: to_v3(half),
                }),
                Solid::Mesh { positions, normals, triangles, .. } => {
                    if normals.len() != positions.len() {
                        return Err(invalid(format!(
                            "frame {}: solid {k} has {} normals for {} positions",
                            self.name,
                            normals.len(),
                            positions.len()
                        )));
                    }
                    for t in triangles {
                        let Some(i) = t.iter().find(|&&i| i as usize >= positions.len()) else {
                            let vertex =
                                |i: u32| (to_v3(&positions[i as usize]), to_v3(&normals[i as usize]));
                            let [a, b, c] = t.map(vertex);
                            push(Shape::Triangle { p: [a.0, b.0, c.0], n: [a.1, b.1, c.1] });
                            continue;
                        };
                        return Err(invalid(format!(
                            "frame {}: solid {k} indexes vertex {i} of {}",
                            self.name,
                            positions.len()
                        )));
                    }
                }
            }
        }
        Ok(Scene {
            prims,
            backdrop: Backdrop {
                normal: to_v3(&b.normal),
                distance_m: b.distance_m,
                pattern,
                base: b.base,
                second: b.second,
            },
            light: Light {
                to_light: to_v3(&self.light.to_light),
                intensity: self.light.intensity,
                ambient: self.light.ambient,
            },
            sensor: self.sensor,
        })
    }
}

impl Solid {
    fn look(&self) -> (u16, [f64; 3]) {
        match self {
            Solid::Sphere { label, albedo, .. }
            | Solid::Capsule { label, albedo, .. }
            | Solid::Cylinder { label, albedo, .. }
            | Solid::Cuboid { label, albedo, .. }
            | Solid::Mesh { label, albedo, .. } => (*label, *albedo),
        }
    }

    /// Every coordinate, for the finiteness check.
    fn numbers(&self) -> Vec<f64> {
        match self {
            Solid::Sphere { c, r, .. } => [&c[..], &[*r]].concat(),
            Solid::Capsule { a, b, r, .. } | Solid::Cylinder { a, b, r, .. } => {
                [&a[..], &b[..], &[*r]].concat()
            }
            Solid::Cuboid { c, axes, half, .. } => [&c[..], &axes.concat(), &half[..]].concat(),
            Solid::Mesh { positions, normals, .. } => {
                positions.iter().chain(normals).flatten().copied().collect()
            }
        }
    }
}

/// The primitives as solids: each run of triangles with one label and
/// albedo becomes one mesh, its vertices shared where position and normal
/// are the same to the bit.
fn solids_of(prims: &[Primitive]) -> Vec<Solid> {
    let mut out: Vec<Solid> = Vec::new();
    let mut index: HashMap<[u64; 6], u32> = HashMap::new();
    for p in prims {
        let (albedo, label) = (p.albedo, p.id);
        let solid = match p.shape {
            Shape::Sphere { c, r } => Solid::Sphere { c: v3(&c), r, albedo, label },
            Shape::Capsule { a, b, r } => Solid::Capsule { a: v3(&a), b: v3(&b), r, albedo, label },
            Shape::Cylinder { a, b, r } => Solid::Cylinder { a: v3(&a), b: v3(&b), r, albedo, label },
            Shape::Cuboid { c, axes, half } => Solid::Cuboid {
                c: v3(&c),
                axes: [0, 1, 2].map(|k| v3(&axes.column(k).into_owned())),
                half: v3(&half),
                albedo,
                label,
            },
            Shape::Triangle { p: corners, n } => {
                let same = matches!(out.last(), Some(Solid::Mesh { albedo: a, label: l, .. }) if *a == albedo && *l == label);
                if !same {
                    index.clear();
                    out.push(Solid::Mesh {
                        positions: vec![],
                        normals: vec![],
                        triangles: vec![],
                        albedo,
                        label,
                    });
                }
                let Some(Solid::Mesh { positions, normals, triangles, .. }) = out.last_mut() else {
                    unreachable!("a mesh was just pushed")
                };
                let mut t = [0u32; 3];
                for k in 0..3 {
                    let (q, m) = (v3(&corners[k]), v3(&n[k]));
                    let key = [q[0], q[1], q[2], m[0], m[1], m[2]].map(f64::to_bits);
                    t[k] = *index.entry(key).or_insert_with(|| {
                        positions.push(q);
                        normals.push(m);
                        (positions.len() - 1) as u32
                    });
                }
                triangles.push(t);
                continue;
            }
        };
        out.push(solid);
    }
    out
}

/// A whole description file: its header and frames, checked line by line.
pub fn read(text: &str) -> Result<(Header, Vec<FrameDescription>), DescriptionError> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, first) = lines.next().ok_or(DescriptionError::Empty)?;
    // The schema first, so that another schema's or version's file is named
    // as such rather than as a field it lacks.
    #[derive(Deserialize)]
    struct Probe {
        schema: String,
        version: u32,
    }
    let probe: Probe =
        serde_json::from_str(first).map_err(|source| DescriptionError::Json { line: 1, source })?;
    if probe.schema != SCHEMA || !(1..=VERSION).contains(&probe.version) {
        return Err(DescriptionError::Schema { found: probe.schema, version: probe.version });
    }
    let header: Header =
        serde_json::from_str(first).map_err(|source| DescriptionError::Json { line: 1, source })?;
    let mut frames = Vec::new();
    for (i, l) in lines {
        let f: FrameDescription =
            serde_json::from_str(l).map_err(|source| DescriptionError::Json { line: i + 1, source })?;
        f.scene(i + 1)?;
        frames.push(f);
    }
    Ok((header, frames))
}

/// One JSON line (no newline).
pub fn line<T: Serialize>(value: &T) -> String {
    // Serialising plain data with string keys cannot fail.
    serde_json::to_string(value).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::super::scene::{HandLook, Looks, Renderer};
    use super::super::{render, Camera};
    use super::*;
    use crate::sim::receiver::{Group, Subject};
    use crate::sim::session::Session;

    fn renderer(hands: HandLook) -> (Renderer, Session) {
        let subjects = Subject::group(Group::Evaluation);
        let session = Session::new(&subjects[..1], 1, 0.5, 3).unwrap();
        let mut r = Renderer::new(
            Camera::default_320x180(),
            3,
            crate::sim::render::scene::ObjectChoice::PerTrial,
            0.5,
        );
        r.hands = hands;
        (r, session)
    }

    /// Scene -> description -> JSON -> description -> scene is the same
    /// scene, and the ray caster draws it bit for bit, for both hand looks.
    #[test]
    fn a_description_reads_back_as_the_scene_it_describes() {
        for (hands, looks) in [
            (HandLook::Mesh, Looks::Standard),
            (HandLook::Capsules, Looks::Standard),
            (HandLook::Mesh, Looks::Randomised),
        ] {
            let (mut r, session) = renderer(hands);
            r.looks = looks;
            let tr = &session.trials[0];
            let t_s = tr.start_s + tr.timeline.action_start_s() + 0.5;
            // Randomised: the first frame with a noise wall and clutter, so
            // that version 2's additions are written and read back.
            let index = (42..142)
                .find(|&i| {
                    let (scene, _) = r.scene(Some(tr), t_s, i);
                    looks == Looks::Standard
                        || (matches!(scene.backdrop.pattern, Pattern::Noise { .. })
                            && scene.prims.iter().any(|p| p.id == ID_DISTRACTOR))
                })
                .expect("a randomised frame with a noise wall and distractors");
            let (scene, truth) = r.scene(Some(tr), t_s, index);
            let d = FrameDescription::of(
                &scene,
                format!("frame_{index:06}"),
                index,
                t_s,
                None,
                TruthDescription::of(&truth),
            );
            if hands == HandLook::Mesh {
                let meshes = d.solids.iter().filter(|s| matches!(s, Solid::Mesh { .. })).count();
                assert!(meshes >= 5, "the mesh hand, one mesh per label at least: {meshes}");
            }
            let header = Header::new(&r.camera, "mesh", "dropouts", r.seed);
            let text = format!("{}\n{}\n", line(&header), line(&d));
            let (h, frames) = read(&text).unwrap();
            assert_eq!(h, header);
            assert_eq!(h.camera.camera(), r.camera);
            // (Not assert_eq: a mesh frame's Debug is a megabyte.)
            assert!(frames == vec![d], "{hands:?} {looks:?}: the frame reads back as written");
            let back = frames[0].scene(2).unwrap();
            assert!(back == scene, "{hands:?} {looks:?}: the same scene");
            assert!(
                render(&back, &r.camera, r.seed, index) == render(&scene, &r.camera, r.seed, index),
                "{hands:?} {looks:?}: the same frame"
            );
        }
    }

    #[test]
    fn a_bad_description_names_its_line_and_what_is_wrong() {
        let (r, session) = renderer(HandLook::Capsules);
        let (scene, _) = r.scene(Some(&session.trials[0]), session.trials[0].start_s + 3.0, 7);
        let truth =
            TruthDescription { grasped: false, object: "box".into(), object_center: [0.0; 3], tips: None };
        let d = FrameDescription::of(&scene, "f".into(), 7, 0.0, None, truth);
        let header = line(&Header::new(&r.camera, "capsules", "dropouts", 3));
        let err = |frame: &str| read(&format!("{header}\n{frame}\n")).unwrap_err().to_string();
        let mut bad_label = d.clone();
        if let Some(Solid::Capsule { label, .. } | Solid::Cylinder { label, .. }) =
            bad_label.solids.last_mut()
        {
            *label = 99;
        }
        assert!(err(&line(&bad_label)).starts_with("line 2: frame f: solid"), "{}", err(&line(&bad_label)));
        let broken = line(&d).replacen("\"t_s\":0.0", "\"t_s\":\"soon\"", 1);
        assert!(err(&broken).starts_with("line 2:"), "{}", err(&broken));
        // Version 1 (no noise walls, no distractors) is read; a version
        // this build does not know is refused by name.
        let v1 = header.replacen("\"version\":2", "\"version\":1", 1);
        assert_eq!(read(&format!("{v1}\n{}\n", line(&d))).unwrap().0.version, 1);
        let v3 = header.replacen("\"version\":2", "\"version\":3", 1);
        let e = read(&v3).unwrap_err().to_string();
        assert!(e.contains("version 3") && e.contains("version 1 to 2"), "{e}");
        assert!(matches!(read(""), Err(DescriptionError::Empty)));
    }
}
