//! Grasps that touch: a digit closes on the object until contact, as a
//! planar chain of three capsules flexed joint by joint against the
//! object's exact cross-section (a circle or a rectangle). Each joint
//! turns at its own rate; when a bone would sink into the object, it and
//! the joints before it stop, the joints after it go on (the way grasp
//! planners close a hand), so the pad of each bone that reaches the object
//! rests on its surface. A bone is a capsule here; the scene's mesh hand
//! measures its bones by their own vertices instead
//! ([`Digit::close_with`]). Pure geometry: no clock, no randomness.

/// The object's cross-section at the grasp's height, in the object frame's
/// xz plane (x to the right, z away from the camera).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Section {
    Round { r: f64 },
    Rect { hx: f64, hz: f64 },
}

impl Section {
    /// Signed distance (m) from (x, z) to the outline: negative inside.
    pub fn distance(&self, x: f64, z: f64) -> f64 {
        match *self {
            Section::Round { r } => x.hypot(z) - r,
            Section::Rect { hx, hz } => {
                let (dx, dz) = (x.abs() - hx, z.abs() - hz);
                dx.max(0.0).hypot(dz.max(0.0)) + dx.max(dz).min(0.0)
            }
        }
    }

    /// The outward unit normal at (x, z) (the distance's gradient).
    pub fn normal(&self, x: f64, z: f64) -> (f64, f64) {
        const H: f64 = 1e-6;
        let gx = self.distance(x + H, z) - self.distance(x - H, z);
        let gz = self.distance(x, z + H) - self.distance(x, z - H);
        let n = gx.hypot(gz);
        if n > 0.0 {
            (gx / n, gz / n)
        } else {
            (0.0, 1.0)
        }
    }
}

/// One digit as a planar chain: its base joint, its bones' lengths and
/// radii, and how it flexes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Digit {
    /// The first joint (a finger's knuckle, the thumb's base), (x, z) in m.
    pub base: (f64, f64),
    /// The straight digit's direction in the plane (rad, atan2(z, x)).
    pub heading: f64,
    /// +1 or -1: which way flexion turns the digit (toward the object).
    pub sense: f64,
    pub lengths: [f64; 3],
    pub radii: [f64; 3],
    /// Each joint's largest flexion (rad).
    pub limits: [f64; 3],
    /// Each joint's closing speed relative to the others.
    pub rates: [f64; 3],
}

/// Closing step of the fastest joint: 0.25 degree, so a bone stops within
/// 0.25 mm of the surface.
const STEP_RAD: f64 = 0.25 * std::f64::consts::PI / 180.0;

impl Digit {
    /// The joint points, base to tip, at flexion `q`.
    pub fn points(&self, q: &[f64; 3]) -> [(f64, f64); 4] {
        let mut p = [self.base; 4];
        let mut angle = self.heading;
        for k in 0..3 {
            angle += self.sense * q[k];
            p[k + 1] = (p[k].0 + self.lengths[k] * angle.cos(), p[k].1 + self.lengths[k] * angle.sin());
        }
        p
    }

    /// How far bone `k`'s capsule stays off the object (m; negative: it
    /// sinks in), sampled along its axis.
    pub fn clearance(&self, distance: &impl Fn(f64, f64) -> f64, p: &[(f64, f64); 4], k: usize) -> f64 {
        const SAMPLES: usize = 12;
        let (a, b) = (p[k], p[k + 1]);
        (0..=SAMPLES)
            .map(|i| {
                let t = i as f64 / SAMPLES as f64;
                distance(a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)
            })
            .fold(f64::INFINITY, f64::min)
            - self.radii[k]
    }

    /// Closes from `open` against the object whose signed distance is
    /// `distance`, the bones as capsules: see [`close_with`](Self::close_with).
    pub fn close(&self, distance: &impl Fn(f64, f64) -> f64, open: [f64; 3]) -> ([f64; 3], [bool; 3]) {
        self.close_with(&|p: &[(f64, f64); 4], k: usize| self.clearance(distance, p, k), open)
    }

    /// Closes from `open`, `clearance(points, k)` saying how far bone k
    /// stays off the object at those joint points (negative: sunk in):
    /// every joint turns at its rate; a step that would sink bone k in is
    /// undone and stops joints 0..=k. Ends when every joint has stopped or
    /// reached its limit. Returns the flexion and which bones touch.
    pub fn close_with(
        &self,
        clearance: &impl Fn(&[(f64, f64); 4], usize) -> f64,
        open: [f64; 3],
    ) -> ([f64; 3], [bool; 3]) {
        let mut q = open;
        let mut moving = [true; 3];
        let mut touching = [false; 3];
        let fastest = self.rates.iter().copied().fold(0.0, f64::max).max(1e-9);
        // A bone that starts inside the object stops at once, and may stay
        // as deep as it started while the joints after it close.
        let start = self.points(&q);
        let mut floor = [0.0; 3];
        for k in 0..3 {
            let c = clearance(&start, k);
            if c < 0.0 {
                for m in moving.iter_mut().take(k + 1) {
                    *m = false;
                }
                touching[k] = true;
                floor[k] = c - 1e-12;
            }
        }
        // Bounded: each step moves a joint toward its limit or stops it (a
        // joint with no rate stops at once).
        for k in 0..3 {
            if self.rates[k] <= 0.0 || q[k] >= self.limits[k] {
                moving[k] = false;
            }
        }
        let steps = (self.limits.iter().copied().fold(0.0, f64::max) / STEP_RAD).ceil() as usize * 2 + 8;
        for _ in 0..steps {
            if !moving.contains(&true) {
                break;
            }
            let mut next = q;
            for k in 0..3 {
                if moving[k] {
                    next[k] = (q[k] + STEP_RAD * self.rates[k] / fastest).min(self.limits[k]);
                }
            }
            let p = self.points(&next);
            let sunk = (0..3).rev().find(|&k| clearance(&p, k) < floor[k]);
            match sunk {
                Some(k) => {
                    for m in moving.iter_mut().take(k + 1) {
                        *m = false;
                    }
                    touching[k] = true;
                }
                None => {
                    q = next;
                    for k in 0..3 {
                        if q[k] >= self.limits[k] {
                            moving[k] = false;
                        }
                    }
                }
            }
        }
        (q, touching)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn finger(base: (f64, f64)) -> Digit {
        Digit {
            base,
            heading: 0.0,
            sense: -1.0,
            lengths: [0.045, 0.027, 0.022],
            radii: [0.009, 0.008, 0.007],
            limits: [1.6, 1.9, 1.5],
            rates: [1.0, 1.0, 0.8],
        }
    }

    #[test]
    fn the_section_distances_are_exact() {
        let round = Section::Round { r: 0.033 };
        assert!((round.distance(0.0, 0.05) - 0.017).abs() < 1e-12);
        assert!((round.distance(0.0, 0.0) + 0.033).abs() < 1e-12);
        let rect = Section::Rect { hx: 0.0375, hz: 0.0325 };
        assert!((rect.distance(0.0, 0.04) - 0.0075).abs() < 1e-12);
        assert!((rect.distance(0.0475, 0.0425) - 0.01f64.hypot(0.01)).abs() < 1e-12);
        assert!((rect.distance(0.0, 0.0) + 0.0325).abs() < 1e-12);
        let (nx, nz) = rect.normal(0.05, 0.0);
        assert!((nx - 1.0).abs() < 1e-6 && nz.abs() < 1e-6);
    }

    #[test]
    fn a_finger_wraps_a_can_and_every_bone_rests_on_it() {
        for section in [Section::Round { r: 0.033 }, Section::Rect { hx: 0.0375, hz: 0.0325 }] {
            let d = |x: f64, z: f64| section.distance(x, z);
            let f = finger((0.005, 0.045));
            let (q, touching) = f.close(&d, [0.1, 0.1, 0.1]);
            let p = f.points(&q);
            for k in 0..3 {
                let c = f.clearance(&d, &p, k);
                assert!(c >= 0.0, "{section:?} bone {k} sinks in by {c}");
            }
            // The distal bone's pad is on the surface, and the tip has come
            // round to the object's near half (z < 0.01: wrapped, not hooked behind).
            let pad = f.clearance(&d, &p, 2);
            assert!(touching[2] && pad < 5e-4, "{section:?}: pad {pad} m off, {touching:?}");
            assert!(p[3].1 < 0.01 && p[3].0 > 0.0, "{section:?} tip {:?}", p[3]);
        }
    }

    #[test]
    fn a_finger_that_finds_nothing_stops_at_its_limits() {
        let far = |x: f64, z: f64| Section::Round { r: 0.033 }.distance(x, z - 1.0);
        let f = finger((0.0, 0.05));
        let (q, touching) = f.close(&far, [0.0; 3]);
        assert_eq!(q, f.limits);
        assert_eq!(touching, [false; 3]);
    }

    #[test]
    fn a_bone_that_starts_inside_stops_and_the_rest_still_close() {
        let section = Section::Round { r: 0.033 };
        let d = |x: f64, z: f64| section.distance(x, z);
        // The knuckle 2 mm too near: the first bone starts sunk in.
        let f = finger((0.0, 0.033 + 0.007));
        let (q, touching) = f.close(&d, [0.0; 3]);
        assert!(touching[0] && q[0] == 0.0, "{q:?}");
        assert!(q[1] > 0.3 && touching[2], "{q:?} {touching:?}");
    }

    #[test]
    fn a_bone_stopped_by_the_object_lets_the_later_joints_close() {
        // The knuckle right over a flat back: the first bone touches at
        // once, the rest curl round the edge.
        let section = Section::Rect { hx: 0.0375, hz: 0.0325 };
        let d = |x: f64, z: f64| section.distance(x, z);
        let f = finger((0.0, 0.0325 + 0.009));
        let (q, touching) = f.close(&d, [0.0; 3]);
        assert!(touching[0] && q[0] < 0.02, "{q:?}");
        assert!(q[1] > 0.5 && q[2] > 0.3, "{q:?}");
    }
}
