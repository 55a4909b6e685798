//! The simulator's RGB-D camera: a per-pixel ray caster of analytic
//! primitives (spheres, capsules, capped cylinders, oriented boxes) in pure
//! Rust, no GPU.
//!
//! Everything is in the camera frame, OpenCV convention (x right, y down, z
//! forward, the camera at the origin). A pixel's ray is `((u - cx) / fx,
//! (v - cy) / fy, 1)`: with z = 1 the ray parameter of a hit *is* its depth.
//! Each primitive is only tested inside the screen rectangle of its
//! bounding sphere, so a frame costs about one test per covered pixel.
//!
//! The output is what a RealSense-like module delivers: rgb8 colour (Lambert
//! plus ambient under one directional light, a procedural backdrop, optional
//! blur, Gaussian sensor noise) and 16UC1 depth in millimetres aligned to
//! colour, optionally at another size, with depth-dependent noise and
//! missing pixels (0). Plus the noise-free ID buffer the ground truth comes
//! from. Every random draw comes from `SplitMix64::at(seed, stream, frame)`,
//! so a frame can be reproduced alone.

pub mod description;
pub mod grasp;
pub mod mesh;
pub mod scene;

use nalgebra::{Matrix3, Vector3};

use crate::rng::SplitMix64;

pub type V3 = Vector3<f64>;

// The pinhole model is the live camera's too: it lives below the simulator.
pub use crate::camera::{Camera, Intrinsics};

/// An analytic solid, camera frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    Sphere {
        c: V3,
        r: f64,
    },
    /// A cylinder from `a` to `b` with hemispherical ends.
    Capsule {
        a: V3,
        b: V3,
        r: f64,
    },
    /// A cylinder from `a` to `b` with flat caps.
    Cylinder {
        a: V3,
        b: V3,
        r: f64,
    },
    /// A box: centre, unit axes as the matrix's columns, half extents.
    Cuboid {
        c: V3,
        axes: Matrix3<f64>,
        half: V3,
    },
    /// One triangle of a mesh, with its vertices' normals (interpolated
    /// over the face: smooth shading).
    Triangle {
        p: [V3; 3],
        n: [V3; 3],
    },
}

/// Ray hits closer than this are ignored (self-intersection guard).
const T_MIN: f64 = 1e-6;

impl Shape {
    /// Nearest hit of the ray `o + t d` (t > 0): (t, outward unit normal).
    pub fn intersect(&self, o: &V3, d: &V3) -> Option<(f64, V3)> {
        match *self {
            Shape::Sphere { c, r } => sphere(o, d, &c, r),
            Shape::Capsule { a, b, r } => {
                let mut best = cylinder_side(o, d, &a, &b, r);
                for c in [a, b] {
                    if let Some(h) = sphere(o, d, &c, r) {
                        if best.is_none_or(|b| h.0 < b.0) {
                            best = Some(h);
                        }
                    }
                }
                best
            }
            Shape::Cylinder { a, b, r } => {
                let mut best = cylinder_side(o, d, &a, &b, r);
                let Some(axis) = (b - a).try_normalize(1e-12) else { return best };
                for (p, n) in [(a, -axis), (b, axis)] {
                    let dn = d.dot(&n);
                    if dn.abs() < 1e-12 {
                        continue;
                    }
                    let t = (p - o).dot(&n) / dn;
                    let q = o + d * t - p;
                    if t > T_MIN && q.norm_squared() <= r * r && best.is_none_or(|b| t < b.0) {
                        best = Some((t, n));
                    }
                }
                best
            }
            Shape::Cuboid { c, axes, half } => {
                let ol = axes.transpose() * (o - c);
                let dl = axes.transpose() * d;
                let (mut t0, mut t1, mut axis, mut sign) = (f64::NEG_INFINITY, f64::INFINITY, 0, 0.0);
                for k in 0..3 {
                    if dl[k].abs() < 1e-12 {
                        if ol[k].abs() > half[k] {
                            return None;
                        }
                        continue;
                    }
                    let (mut ta, mut tb) = ((-half[k] - ol[k]) / dl[k], (half[k] - ol[k]) / dl[k]);
                    let mut s = -1.0;
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                        s = 1.0;
                    }
                    if ta > t0 {
                        (t0, axis, sign) = (ta, k, s);
                    }
                    t1 = t1.min(tb);
                }
                (t0 <= t1 && t0 > T_MIN).then(|| (t0, axes.column(axis) * sign))
            }
            Shape::Triangle { p, n } => triangle(o, d, &p, &n),
        }
    }

    /// A sphere around the solid, for screen-space culling.
    pub fn bounds(&self) -> (V3, f64) {
        match *self {
            Shape::Sphere { c, r } => (c, r),
            Shape::Capsule { a, b, r } => ((a + b) / 2.0, (b - a).norm() / 2.0 + r),
            Shape::Cylinder { a, b, r } => ((a + b) / 2.0, ((b - a).norm() / 2.0).hypot(r)),
            Shape::Cuboid { c, half, .. } => (c, half.norm()),
            Shape::Triangle { p, .. } => {
                let c = (p[0] + p[1] + p[2]) / 3.0;
                (c, p.iter().map(|q| (q - c).norm()).fold(0.0, f64::max))
            }
        }
    }
}

/// Möller-Trumbore: the ray's hit on the triangle, both faces, with the
/// normal interpolated from the vertices' and turned toward the ray.
fn triangle(o: &V3, d: &V3, p: &[V3; 3], n: &[V3; 3]) -> Option<(f64, V3)> {
    let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
    let q = d.cross(&e2);
    let det = e1.dot(&q);
    if det.abs() < 1e-15 {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - p[0];
    let u = s.dot(&q) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let r = s.cross(&e1);
    let v = d.dot(&r) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(&r) * inv;
    if t <= T_MIN {
        return None;
    }
    let normal = (n[0] * (1.0 - u - v) + n[1] * u + n[2] * v)
        .try_normalize(1e-12)
        .unwrap_or_else(|| e1.cross(&e2).normalize());
    Some((t, if normal.dot(d) > 0.0 { -normal } else { normal }))
}

fn sphere(o: &V3, d: &V3, c: &V3, r: f64) -> Option<(f64, V3)> {
    let oc = o - c;
    let (a, b, cc) = (d.norm_squared(), oc.dot(d), oc.norm_squared() - r * r);
    let disc = b * b - a * cc;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let t = [(-b - s) / a, (-b + s) / a].into_iter().find(|&t| t > T_MIN)?;
    Some((t, (o + d * t - c) / r))
}

/// The open tube of a cylinder from `a` to `b` (no caps).
fn cylinder_side(o: &V3, d: &V3, a: &V3, b: &V3, r: f64) -> Option<(f64, V3)> {
    let axis = b - a;
    let len = axis.norm();
    let u = axis.try_normalize(1e-12)?;
    let w = o - a;
    let dp = d - u * d.dot(&u);
    let wp = w - u * w.dot(&u);
    let (qa, qb, qc) = (dp.norm_squared(), dp.dot(&wp), wp.norm_squared() - r * r);
    if qa < 1e-18 {
        return None;
    }
    let disc = qb * qb - qa * qc;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    for t in [(-qb - s) / qa, (-qb + s) / qa] {
        let h = (w + d * t).dot(&u);
        if t > T_MIN && (0.0..=len).contains(&h) {
            let n = (w + d * t - u * h) / r;
            return Some((t, n));
        }
    }
    None
}

/// A solid with its colour and its label in the ID buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    /// Linear albedo, 0..1 per channel.
    pub albedo: [f64; 3],
    /// ID-buffer label (0 is the backdrop).
    pub id: u16,
}

/// What lies behind the scene: a plane facing the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Backdrop {
    /// Unit normal toward the camera, and the plane's distance: points p
    /// with n . p = -distance.
    pub normal: V3,
    pub distance_m: f64,
    pub pattern: Pattern,
    pub base: [f64; 3],
    pub second: [f64; 3],
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pattern {
    Plain,
    /// Stripes of `period_m` across the direction `angle_rad` in the plane.
    Stripes {
        period_m: f64,
        angle_rad: f64,
    },
    /// From `base` to `second` over `span_m` along `angle_rad`.
    Gradient {
        span_m: f64,
        angle_rad: f64,
    },
    /// A tiled wall (bricks) `w_m` x `h_m` with mortar lines.
    Tiles {
        w_m: f64,
        h_m: f64,
    },
    /// Stone, plaster or wood grain: value noise of cells `cell_m` wide
    /// (two octaves) between `base` and `second`, its lattice drawn from
    /// `seed` (domain randomisation, `--looks randomised`).
    Noise {
        cell_m: f64,
        seed: u32,
    },
}

impl Backdrop {
    /// A plain grey wall square to the camera at `distance_m`.
    pub fn plain(rgb: [f64; 3], distance_m: f64) -> Backdrop {
        Backdrop { normal: -V3::z(), distance_m, pattern: Pattern::Plain, base: rgb, second: rgb }
    }

    fn hit(&self, d: &V3) -> Option<(f64, [f64; 3])> {
        let dn = d.dot(&self.normal);
        if dn > -1e-9 {
            return None;
        }
        let t = self.distance_m / -dn;
        let p = d * t;
        // In-plane coordinates: x and y made orthogonal to the normal.
        let ex = (V3::x() - self.normal * self.normal.x).normalize();
        let ey = self.normal.cross(&ex);
        let (x, y) = (p.dot(&ex), p.dot(&ey));
        let mix = |k: f64| std::array::from_fn(|c| self.base[c] * (1.0 - k) + self.second[c] * k);
        let rgb = match self.pattern {
            Pattern::Plain => self.base,
            Pattern::Stripes { period_m, angle_rad } => {
                let s = x * angle_rad.cos() + y * angle_rad.sin();
                mix(f64::from((s / period_m).rem_euclid(1.0) < 0.5))
            }
            Pattern::Gradient { span_m, angle_rad } => {
                let s = x * angle_rad.cos() + y * angle_rad.sin();
                mix((s / span_m + 0.5).clamp(0.0, 1.0))
            }
            Pattern::Tiles { w_m, h_m } => {
                let row = (y / h_m).floor();
                let fx = (x / w_m + 0.5 * row.rem_euclid(2.0)).rem_euclid(1.0);
                let fy = (y / h_m).rem_euclid(1.0);
                let mortar = fx < 0.04 || fy < 0.06;
                mix(f64::from(mortar))
            }
            Pattern::Noise { cell_m, seed } => {
                let n = value_noise(x / cell_m, y / cell_m, seed) * 0.65
                    + value_noise(x / cell_m * 3.1, y / cell_m * 3.1, seed ^ 0x5bd1) * 0.35;
                mix(n)
            }
        };
        Some((t, rgb))
    }
}

/// Smooth noise in 0..1 at (x, y) in lattice units: each lattice point's
/// value hashed from (seed, point), blended with smoothstep.
fn value_noise(x: f64, y: f64, seed: u32) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let at = |i: f64, j: f64| {
        // Lattice coordinates fit i32 for any wall in view (metres / cm).
        let key = (u64::from((i as i32) as u32) << 32) | u64::from((j as i32) as u32);
        crate::rng::SplitMix64::at(u64::from(seed), 0x0015_E000, key).uniform()
    };
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (tx, ty) = (s(x - fx), s(y - fy));
    let top = at(fx, fy) * (1.0 - tx) + at(fx + 1.0, fy) * tx;
    let bottom = at(fx, fy + 1.0) * (1.0 - tx) + at(fx + 1.0, fy + 1.0) * tx;
    top * (1.0 - ty) + bottom * ty
}

/// One directional light plus ambient.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Unit vector toward the light.
    pub to_light: V3,
    pub intensity: f64,
    pub ambient: f64,
}

/// Sensor effects applied after shading (a scene description carries them
/// as they are).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    /// Standard deviation of the colour noise (8-bit levels).
    pub color_noise: f64,
    /// A [1 2 1]² blur over the colour image (defocus, slight motion).
    pub blur: bool,
    /// Depth noise sigma = `depth_noise_per_m2` x z² (metres), as stereo
    /// depth error grows with the square of the distance.
    pub depth_noise_per_m2: f64,
    /// Probability that a depth pixel is missing at random.
    pub dropout: f64,
    /// Probability that a pixel on a depth edge (a neighbour over 2 cm
    /// away) is missing, as stereo matching fails at occlusion borders.
    pub edge_dropout: f64,
    /// Probability that an edge pixel that is not missing is a *flying
    /// pixel* instead: a uniform blend of its depth and that of the
    /// neighbour across the largest jump, as stereo and time-of-flight
    /// cameras smear occlusion borders. 0 draws nothing (the frames are
    /// those of a sensor without the effect, bit for bit).
    pub flying_pixels: f64,
}

impl Sensor {
    /// Ideal: no noise, no blur, no dropouts (tests).
    pub const IDEAL: Sensor = Sensor {
        color_noise: 0.0,
        blur: false,
        depth_noise_per_m2: 0.0,
        dropout: 0.0,
        edge_dropout: 0.0,
        flying_pixels: 0.0,
    };
}

/// Everything one frame shows.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub prims: Vec<Primitive>,
    pub backdrop: Backdrop,
    pub light: Light,
    pub sensor: Sensor,
}

/// A rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub camera: Camera,
    /// rgb8, row-major, colour size.
    pub rgb: Vec<u8>,
    /// Millimetres (0 = no reading), row-major, depth size.
    pub depth_mm: Vec<u16>,
    /// The label of the solid each colour pixel sees (0 = backdrop).
    pub ids: Vec<u16>,
}

impl Frame {
    /// The depth image as 16UC1 little-endian bytes.
    pub fn depth_le_bytes(&self) -> Vec<u8> {
        self.depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect()
    }
}

/// RNG streams of one frame.
const STREAM_COLOR_NOISE: u64 = 0xC010;
const STREAM_DEPTH_NOISE: u64 = 0xDE97;
const STREAM_DEPTH_FLYING: u64 = 0xF1E5;

/// Nearest hit per pixel: depth (m, infinite = backdrop) and primitive.
struct Cast {
    t: Vec<f64>,
    prim: Vec<u32>,
    normal: Vec<V3>,
}

const NONE: u32 = u32::MAX;

fn cast(k: &Intrinsics, prims: &[Primitive], normals: bool) -> Cast {
    let n = k.pixels();
    let mut c = Cast {
        t: vec![f64::INFINITY; n],
        prim: vec![NONE; n],
        normal: if normals { vec![V3::zeros(); n] } else { Vec::new() },
    };
    let o = V3::zeros();
    for (pi, p) in prims.iter().enumerate() {
        let Some((i0, i1, j0, j1)) = screen_rect(k, &p.shape) else { continue };
        for j in j0..j1 {
            for i in i0..i1 {
                let d = k.ray(i, j);
                let px = j as usize * k.width as usize + i as usize;
                if let Some((t, nrm)) = p.shape.intersect(&o, &d) {
                    if t < c.t[px] {
                        c.t[px] = t;
                        c.prim[px] = pi as u32;
                        if normals {
                            c.normal[px] = nrm;
                        }
                    }
                }
            }
        }
    }
    c
}

/// How many of the image's pixels see any of `shapes` when nothing else is
/// in the way: the denominator of a label's visible fraction (a label may
/// be one solid or many triangles).
pub fn silhouette_pixels(k: &Intrinsics, shapes: &[Shape]) -> u32 {
    let o = V3::zeros();
    // One flag per pixel: a whole hand's thousands of triangles overlap.
    let mut seen = vec![false; k.width as usize * k.height as usize];
    let mut count = 0;
    for shape in shapes {
        let Some((i0, i1, j0, j1)) = screen_rect(k, shape) else { continue };
        for j in j0..j1 {
            for i in i0..i1 {
                let px = j as usize * k.width as usize + i as usize;
                if !seen[px] && shape.intersect(&o, &k.ray(i, j)).is_some() {
                    seen[px] = true;
                    count += 1;
                }
            }
        }
    }
    count
}

/// Pixel range [i0, i1) x [j0, j1) that can see the shape: the projected
/// corners of its bounding sphere's box (conservative under perspective).
fn screen_rect(k: &Intrinsics, s: &Shape) -> Option<(u32, u32, u32, u32)> {
    let (c, r) = s.bounds();
    if c.z + r <= 1e-6 {
        return None;
    }
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let (mut u0, mut u1, mut v0, mut v1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    if c.z - r <= 1e-3 {
        (u0, u1, v0, v1) = (0.0, w, 0.0, h);
    } else {
        for corner in 0..8 {
            let p = c + V3::new(
                if corner & 1 == 0 { -r } else { r },
                if corner & 2 == 0 { -r } else { r },
                if corner & 4 == 0 { -r } else { r },
            );
            let (u, v) = k.project(&p)?;
            (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
        }
    }
    let clamp = |x: f64, hi: f64| x.clamp(0.0, hi) as u32;
    let (i0, i1) = (clamp(u0.floor(), w), clamp(u1.ceil() + 1.0, w));
    let (j0, j1) = (clamp(v0.floor(), h), clamp(v1.ceil() + 1.0, h));
    (i0 < i1 && j0 < j1).then_some((i0, i1, j0, j1))
}

/// Approximately standard normal from one u64 (sum of four 16-bit
/// uniforms, Irwin-Hall): a quarter of the cost of Box-Muller per pixel.
fn fast_gaussian(r: &mut SplitMix64) -> f64 {
    let x = r.next_u64();
    let s: u64 = (0..4).map(|k| (x >> (16 * k)) & 0xFFFF).sum();
    (s as f64 / 65535.0 - 2.0) * 3f64.sqrt()
}

/// Renders one frame. `seed` and `index` seed the sensor noise.
pub fn render(scene: &Scene, camera: &Camera, seed: u64, index: u64) -> Frame {
    let k = &camera.color;
    let c = cast(k, &scene.prims, true);
    let n = k.pixels();
    let l = &scene.light;
    let mut lin = vec![[0.0f64; 3]; n];
    let mut ids = vec![0u16; n];
    for j in 0..k.height {
        for i in 0..k.width {
            let px = j as usize * k.width as usize + i as usize;
            let (albedo, normal) = if c.prim[px] != NONE {
                let p = &scene.prims[c.prim[px] as usize];
                ids[px] = p.id;
                (p.albedo, c.normal[px])
            } else {
                match scene.backdrop.hit(&k.ray(i, j)) {
                    Some((_, rgb)) => (rgb, scene.backdrop.normal),
                    None => ([0.0; 3], -V3::z()),
                }
            };
            let shade = l.ambient + l.intensity * normal.dot(&l.to_light).max(0.0);
            lin[px] = albedo.map(|a| a * shade);
        }
    }
    if scene.sensor.blur {
        lin = blur(&lin, k.width as usize, k.height as usize);
    }
    let mut r = SplitMix64::at(seed, STREAM_COLOR_NOISE, index);
    let sigma = scene.sensor.color_noise;
    let mut rgb = Vec::with_capacity(n * 3);
    for px in lin {
        for ch in px {
            let noise = if sigma > 0.0 { sigma * fast_gaussian(&mut r) } else { 0.0 };
            rgb.push((ch * 255.0 + noise).round().clamp(0.0, 255.0) as u8);
        }
    }
    Frame { camera: *camera, rgb, depth_mm: depth(scene, camera, seed, index), ids }
}

/// The depth image: its own cast at the depth intrinsics (aligned to
/// colour: same viewpoint), noise, dropouts and the range limits.
fn depth(scene: &Scene, camera: &Camera, seed: u64, index: u64) -> Vec<u16> {
    let k = &camera.depth;
    let c = cast(k, &scene.prims, false);
    let (w, h) = (k.width as usize, k.height as usize);
    let mut z = c.t;
    for j in 0..h {
        for i in 0..w {
            let px = j * w + i;
            if z[px].is_infinite() {
                z[px] = scene.backdrop.hit(&k.ray(i as u32, j as u32)).map_or(0.0, |(t, _)| t);
            }
        }
    }
    let s = &scene.sensor;
    let mut r = SplitMix64::at(seed, STREAM_DEPTH_NOISE, index);
    // Its own stream, drawn only when the effect is on: without it every
    // frame renders as before, and with it no other draw moves.
    let mut rf = (s.flying_pixels > 0.0).then(|| SplitMix64::at(seed, STREAM_DEPTH_FLYING, index));
    let mut out = vec![0u16; w * h];
    for j in 0..h {
        for i in 0..w {
            let px = j * w + i;
            let zm = z[px];
            // Drawn for every pixel, so one pixel's draws never depend on another's.
            let (g, u_drop, u_edge) = (fast_gaussian(&mut r), r.uniform(), r.uniform());
            let (u_fly, u_blend) = rf.as_mut().map_or((1.0, 0.0), |rf| (rf.uniform(), rf.uniform()));
            if !(zm >= camera.min_depth_m && zm <= camera.max_depth_m) || u_drop < s.dropout {
                continue;
            }
            let neighbours = [
                (i > 0, px.wrapping_sub(1)),
                (i + 1 < w, px + 1),
                (j > 0, px.wrapping_sub(w)),
                (j + 1 < h, px + w),
            ];
            let edge = neighbours.iter().any(|&(ok, q)| ok && (z[q] - zm).abs() > 0.02);
            if edge && u_edge < s.edge_dropout {
                continue;
            }
            let zm = if edge && u_fly < s.flying_pixels {
                // Toward the neighbour across the largest jump that has a
                // depth (none: the pixel stays).
                let jump = neighbours
                    .iter()
                    .filter(|&&(ok, q)| ok && z[q] > 0.0)
                    .map(|&(_, q)| z[q] - zm)
                    .fold(0.0f64, |a, d| if d.abs() > a.abs() { d } else { a });
                zm + u_blend * jump
            } else {
                zm
            };
            if !(zm >= camera.min_depth_m && zm <= camera.max_depth_m) {
                continue;
            }
            let noisy = zm + s.depth_noise_per_m2 * zm * zm * g;
            out[px] = (noisy * 1000.0).round().clamp(1.0, f64::from(u16::MAX)) as u16;
        }
    }
    out
}

fn blur(src: &[[f64; 3]], w: usize, h: usize) -> Vec<[f64; 3]> {
    let pass = |src: &[[f64; 3]], dx: usize, dy: usize| -> Vec<[f64; 3]> {
        let mut out = vec![[0.0; 3]; src.len()];
        for j in 0..h {
            for i in 0..w {
                let at = |i: usize, j: usize| src[j.min(h - 1) * w + i.min(w - 1)];
                let (a, b, c) =
                    (at(i.saturating_sub(dx), j.saturating_sub(dy)), at(i, j), at(i + dx, j + dy));
                out[j * w + i] = std::array::from_fn(|k| 0.25 * a[k] + 0.5 * b[k] + 0.25 * c[k]);
            }
        }
        out
    };
    pass(&pass(src, 1, 0), 0, 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn a_triangle_is_hit_inside_from_either_side_and_missed_outside() {
        let p = [V3::new(-0.1, -0.1, 1.0), V3::new(0.1, -0.1, 1.0), V3::new(0.0, 0.1, 1.0)];
        let n = [V3::new(0.0, 0.0, 1.0); 3];
        let tri = Shape::Triangle { p, n };
        let (t, nrm) = tri.intersect(&V3::zeros(), &V3::new(0.0, 0.0, 1.0)).unwrap();
        assert!((t - 1.0).abs() < 1e-12);
        assert!((nrm - V3::new(0.0, 0.0, -1.0)).norm() < 1e-12, "the normal faces the ray");
        let (t, _) = tri.intersect(&V3::new(0.0, 0.0, 2.0), &V3::new(0.0, 0.0, -1.0)).unwrap();
        assert!((t - 1.0).abs() < 1e-12, "the back face is hit too");
        assert!(tri.intersect(&V3::zeros(), &V3::new(0.2, 0.0, 1.0)).is_none());
        let (c, r) = tri.bounds();
        assert!(p.iter().all(|q| (q - c).norm() <= r + 1e-12));
    }

    #[test]
    fn sphere_hits_front_and_misses_beside() {
        let s = Shape::Sphere { c: V3::new(0.0, 0.0, 2.0), r: 0.5 };
        let (t, n) = s.intersect(&V3::zeros(), &V3::z()).unwrap();
        assert!(close(t, 1.5, 1e-12) && close(n.z, -1.0, 1e-12));
        assert!(s.intersect(&V3::zeros(), &V3::new(0.3, 0.0, 1.0)).is_none());
        // From inside, the far wall.
        let (t, _) = s.intersect(&V3::new(0.0, 0.0, 2.0), &V3::z()).unwrap();
        assert!(close(t, 0.5, 1e-12));
    }

    #[test]
    fn cylinder_has_side_and_caps_and_capsule_round_ends() {
        let (a, b) = (V3::new(-0.5, 0.0, 2.0), V3::new(0.5, 0.0, 2.0));
        let cyl = Shape::Cylinder { a, b, r: 0.1 };
        let (t, n) = cyl.intersect(&V3::zeros(), &V3::z()).unwrap();
        assert!(close(t, 1.9, 1e-12) && close(n.z, -1.0, 1e-12), "side");
        // Along the axis: the cap at a, normal -x.
        let (t, n) = cyl.intersect(&V3::new(-1.0, 0.0, 2.0), &V3::x()).unwrap();
        assert!(close(t, 0.5, 1e-12) && close(n.x, -1.0, 1e-12), "cap");
        assert!(cyl.intersect(&V3::new(-1.0, 0.2, 2.0), &V3::x()).is_none(), "beside the cap");
        let cap = Shape::Capsule { a, b, r: 0.1 };
        let (t, _) = cap.intersect(&V3::new(-1.0, 0.0, 2.0), &V3::x()).unwrap();
        assert!(close(t, 0.4, 1e-12), "hemisphere end reaches 0.1 beyond a");
        // Slanted ray onto the tube agrees with the implicit surface.
        let d = V3::new(0.1, 0.02, 1.0);
        let (t, n) = cyl.intersect(&V3::zeros(), &d).unwrap();
        let p = d * t;
        assert!(close((p.y).hypot(p.z - 2.0), 0.1, 1e-9) && close(n.norm(), 1.0, 1e-9));
    }

    #[test]
    fn rotated_box_hits_its_faces() {
        let rot = nalgebra::Rotation3::from_axis_angle(&V3::y_axis(), 0.3).into_inner();
        let bx = Shape::Cuboid { c: V3::new(0.0, 0.0, 1.0), axes: rot, half: V3::new(0.1, 0.2, 0.05) };
        let (t, n) = bx.intersect(&V3::zeros(), &V3::z()).unwrap();
        // The front face: local z = -0.05, normal the rotated -z.
        let face_n = -(rot * V3::z());
        assert!(close(n.dot(&face_n), 1.0, 1e-12));
        assert!(close((V3::z() * t - V3::new(0.0, 0.0, 1.0)).dot(&face_n), 0.05, 1e-12));
        assert!(bx.intersect(&V3::zeros(), &V3::new(0.0, 0.3, 1.0)).is_none());
        assert!(bx.intersect(&V3::new(0.0, 0.0, 2.0), &V3::z()).is_none(), "behind the ray");
    }

    #[test]
    fn intrinsics_scale_and_project_consistently() {
        let k = Intrinsics::GEN3_COLOR.scaled(320, 180);
        assert!(close(k.fx, 1297.67 / 4.0, 1e-9) && close(k.cy, (238.28 + 0.5) / 4.0 - 0.5, 1e-9));
        let (u, v) = k.project(&(k.ray(17, 99) * 0.7)).unwrap();
        assert!(close(u, 17.0, 1e-9) && close(v, 99.0, 1e-9));
    }

    #[test]
    fn flying_pixels_blend_edge_pixels_across_the_jump_and_touch_nothing_else() {
        // A sphere 0.5 m away before a wall at 2 m: no noise, no dropouts,
        // so the sensor without the effect reads the true depth.
        let camera = Camera::default_320x180();
        let ball = Primitive {
            shape: Shape::Sphere { c: V3::new(0.0, 0.0, 0.5), r: 0.05 },
            albedo: [0.8; 3],
            id: 1,
        };
        let light = Light { to_light: -V3::z(), intensity: 0.7, ambient: 0.3 };
        let scene = |flying_pixels| Scene {
            prims: vec![ball],
            backdrop: Backdrop::plain([0.5; 3], 2.0),
            light,
            sensor: Sensor { flying_pixels, ..Sensor::IDEAL },
        };
        let truth = render(&scene(0.0), &camera, 7, 3);
        let flying = render(&scene(1.0), &camera, 7, 3);
        assert_eq!(truth.rgb, flying.rgb, "colour untouched");
        let (w, h) = (camera.depth.width as usize, camera.depth.height as usize);
        let mut changed = 0;
        for j in 0..h {
            for i in 0..w {
                let at = |i: usize, j: usize| f64::from(truth.depth_mm[j * w + i]);
                let own = at(i, j);
                let mut near = vec![own];
                if i > 0 {
                    near.push(at(i - 1, j));
                }
                if i + 1 < w {
                    near.push(at(i + 1, j));
                }
                if j > 0 {
                    near.push(at(i, j - 1));
                }
                if j + 1 < h {
                    near.push(at(i, j + 1));
                }
                // 2 cm is the renderer's edge, on depths before rounding.
                let maybe_edge = near.iter().any(|&d| (d - own).abs() > 18.0);
                let got = f64::from(flying.depth_mm[j * w + i]);
                if !maybe_edge {
                    assert_eq!(got, own, "pixel {i},{j} is off the edge");
                    continue;
                }
                let (lo, hi) = near.iter().fold((own, own), |(lo, hi), &d| (lo.min(d), hi.max(d)));
                assert!(got >= lo - 1.0 && got <= hi + 1.0, "pixel {i},{j}: {got} outside {lo}..{hi}");
                changed += usize::from((got - own).abs() > 1.0);
            }
        }
        // Both sides of the ball's rim (about 2 x 110 pixels) blend.
        assert!(changed > 100, "{changed} pixels blended");
    }

    #[test]
    fn culling_keeps_every_hit_pixel() {
        // A capsule crossing the image: culled and brute-force casts agree.
        let k = Intrinsics::GEN3_COLOR.scaled(64, 36);
        let p = Primitive {
            shape: Shape::Capsule { a: V3::new(-0.2, -0.1, 0.5), b: V3::new(0.15, 0.12, 0.9), r: 0.03 },
            albedo: [1.0; 3],
            id: 3,
        };
        let c = cast(&k, &[p], false);
        for j in 0..k.height {
            for i in 0..k.width {
                let hit = p.shape.intersect(&V3::zeros(), &k.ray(i, j)).is_some();
                assert_eq!(hit, c.prim[(j * k.width + i) as usize] == 0, "pixel {i},{j}");
            }
        }
    }
}
