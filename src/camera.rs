//! The eye-in-hand RGB-D camera's geometry: pinhole intrinsics and the
//! colour/depth pair with its depth range. Shared by the live camera path
//! (`vision/`, `sources/ros2.rs`) and the simulator's renderer, so neither
//! needs the other.

use nalgebra::Vector3;

use crate::config::CameraConfig;

type V3 = Vector3<f64>;

/// Pinhole intrinsics (pixels), OpenCV convention: pixel `(i, j)` has its
/// centre at `u = i, v = j`; zero distortion.
/// (Serialised in scene descriptions, `sim::render::description`, as its
/// six fields; `cx`, `cy` in pixels whose centres are at whole numbers.)
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The Gen3 vision module's colour camera, 1280x720 (Kinova's defaults).
    pub const GEN3_COLOR: Intrinsics =
        Intrinsics { width: 1280, height: 720, fx: 1297.67, fy: 1298.63, cx: 620.91, cy: 238.28 };

    /// The same camera at `width` x `height` (pixel centres kept aligned).
    pub fn scaled(&self, width: u32, height: u32) -> Intrinsics {
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        Intrinsics {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }

    /// Pixel coordinates of a camera-frame point in front of the camera.
    pub fn project(&self, p: &V3) -> Option<(f64, f64)> {
        (p.z > 1e-9).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// The ray through pixel (i, j), scaled to z = 1.
    pub fn ray(&self, i: u32, j: u32) -> V3 {
        V3::new((f64::from(i) - self.cx) / self.fx, (f64::from(j) - self.cy) / self.fy, 1.0)
    }

    /// Row-major K, for CameraInfo.
    pub fn k(&self) -> [f64; 9] {
        [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }

    /// Pixels in one image.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// The rendered camera: colour and depth intrinsics and the depth range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub color: Intrinsics,
    pub depth: Intrinsics,
    /// Closer than this the sensor reads nothing (0), as a D4xx below its
    /// minimum range.
    pub min_depth_m: f64,
    pub max_depth_m: f64,
}

impl Camera {
    /// From the `[camera]` section (validated there).
    pub fn from_config(c: &CameraConfig) -> Camera {
        let full = Intrinsics {
            width: c.calibration_width,
            height: c.calibration_height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
        };
        let dw = ((f64::from(c.width) * c.depth_scale).round() as u32).max(1);
        let dh = ((f64::from(c.height) * c.depth_scale).round() as u32).max(1);
        Camera {
            color: full.scaled(c.width, c.height),
            depth: full.scaled(dw, dh),
            min_depth_m: c.min_depth_m,
            max_depth_m: c.max_depth_m,
        }
    }

    /// The default: Gen3 colour intrinsics at 320x180, depth at half size.
    pub fn default_320x180() -> Camera {
        Camera {
            color: Intrinsics::GEN3_COLOR.scaled(320, 180),
            depth: Intrinsics::GEN3_COLOR.scaled(160, 90),
            min_depth_m: 0.17,
            max_depth_m: 6.0,
        }
    }
}
