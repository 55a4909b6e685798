//! The whole per-frame path: preprocess -> SSD -> decode + NMS -> depth +
//! plane test -> [`VisionVerdict`]. Loading reads files; `process` does no
//! I/O and reads no clock. A caller that wants the stages' times passes
//! its clock to [`VisionPipeline::process_timed`]; a benchmark can also run
//! the stages one by one through the accessors.

use std::path::Path;
use std::time::Duration;

use crate::camera::{Camera, Intrinsics};
use crate::config::{Config, FingertipBackend, ObjectFrom};
use crate::domain::VisionVerdict;
use crate::time::{Clock, Timestamp};

use super::decode::{DecodeParams, Decoder, Detection};
use super::detector::SsdDetector;
use super::grasp::{GraspParams, GraspStage};
use super::health::CameraHealth;
use super::landmarks::LandmarkFinder;
use super::preprocess::Preprocessor;
use super::{ColorFrame, DepthFrame, DetClass, VisionError};

/// How long each stage of one frame took, by the caller's clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StageTimings {
    pub preprocess: Duration,
    pub inference: Duration,
    pub decode: Duration,
    pub depth_grasp: Duration,
}

impl StageTimings {
    pub fn total(&self) -> Duration {
        self.preprocess + self.inference + self.decode + self.depth_grasp
    }
}

/// The loaded vision stage: one per camera thread.
pub struct VisionPipeline {
    fingertips: Fingertips,
    grasp: GraspStage,
    health: CameraHealth,
    /// The configured camera size (the landmarks' object box is given at it).
    camera_size: (u32, u32),
}

/// What finds the fingertips (`vision.detector`). One per pipeline, made
/// once: the size difference costs nothing.
#[allow(clippy::large_enum_variant)]
enum Fingertips {
    Ssd(Ssd),
    /// With the SSD when it gives the object (`object_from = "ssd"`).
    Landmarks {
        finder: LandmarkFinder,
        objects: Option<Ssd>,
    },
}

impl Fingertips {
    /// The backend's detections; with a clock, the stages' times.
    fn detect(
        &mut self,
        frame: &ColorFrame,
        camera_size: (u32, u32),
        clock: Option<&dyn Clock>,
    ) -> Result<(&[Detection], StageTimings), VisionError> {
        let mut timings = StageTimings::default();
        let detections = match self {
            Fingertips::Ssd(ssd) => ssd.detect(frame, clock, &mut timings)?,
            Fingertips::Landmarks { finder, objects } => {
                let object = match objects {
                    Some(ssd) => best_object(ssd.detect(frame, clock, &mut timings)?),
                    None => Some(finder.configured_object(frame, camera_size)),
                };
                // The landmark model (and its crop, sampled into its
                // input) counts as inference, beside the SSD's.
                let t = clock.map(|c| c.now());
                let d = finder.detect(frame, object)?;
                if let (Some(c), Some(t)) = (clock, t) {
                    timings.inference += c.now().saturating_since(t);
                }
                d
            }
        };
        Ok((detections, timings))
    }
}

/// The SSD's three stages.
struct Ssd {
    pre: Preprocessor,
    detector: SsdDetector,
    decoder: Decoder,
}

impl Ssd {
    /// The frame's detections; with a clock, each stage's time into
    /// `timings`.
    fn detect(
        &mut self,
        frame: &ColorFrame,
        clock: Option<&dyn Clock>,
        timings: &mut StageTimings,
    ) -> Result<&[Detection], VisionError> {
        let now = || clock.map(|c| c.now());
        let t0 = now();
        let input = self.pre.run(frame)?;
        let t1 = now();
        let (boxes, scores) = self.detector.run(input)?;
        let t2 = now();
        let d = self.decoder.decode(boxes, scores, frame.width, frame.height)?;
        if let (Some(t0), Some(t1), Some(t2), Some(t3)) = (t0, t1, t2, now()) {
            timings.preprocess = t1.saturating_since(t0);
            timings.inference = t2.saturating_since(t1);
            timings.decode = t3.saturating_since(t2);
        }
        Ok(d)
    }
}

/// The surest object box among `detections`.
fn best_object(detections: &[Detection]) -> Option<Detection> {
    detections
        .iter()
        .filter(|d| d.class == DetClass::Object)
        .max_by(|a, b| a.score.total_cmp(&b.score))
        .copied()
}

impl VisionPipeline {
    /// Loads `[vision] detector_model` (resolved against `base_dir`) and
    /// its card, with the `[vision]` thresholds, the `[object]` planes and
    /// the `[camera]` colour intrinsics (replace them with the real
    /// camera's by [`VisionPipeline::set_intrinsics`]).
    pub fn load(config: &Config, base_dir: &Path) -> Result<Self, VisionError> {
        let v = &config.vision;
        let camera = Camera::from_config(&config.camera);
        // A depth image as large as the colour one fits without subsampling.
        let capacity = camera.color.width as usize * camera.color.height as usize;
        let grasp = GraspStage::new(GraspParams::from_config(&config.object), camera.color, capacity);
        let fingertips = match v.detector {
            FingertipBackend::Ssd => Fingertips::Ssd(Self::load_ssd(config, base_dir)?),
            FingertipBackend::Landmarks => Fingertips::Landmarks {
                finder: LandmarkFinder::load(&v.landmarks, base_dir)?,
                objects: match v.landmarks.object_from {
                    ObjectFrom::Ssd => Some(Self::load_ssd(config, base_dir)?),
                    ObjectFrom::ObjectBox => None,
                },
            },
        };
        Ok(VisionPipeline {
            fingertips,
            grasp,
            health: CameraHealth::new(v.frozen_frames),
            camera_size: (camera.color.width, camera.color.height),
        })
    }

    fn load_ssd(config: &Config, base_dir: &Path) -> Result<Ssd, VisionError> {
        let v = &config.vision;
        let model = if v.detector_model.is_absolute() {
            v.detector_model.clone()
        } else {
            base_dir.join(&v.detector_model)
        };
        let detector = SsdDetector::load(&model)?;
        let card = detector.card();
        let params = DecodeParams {
            score_threshold: v.score_threshold,
            nms_iou: v.nms_iou,
            max_detections: v.max_detections as usize,
        };
        let decoder = Decoder::new(card.anchor_rows(), card.variance_array(), params);
        let pre = Preprocessor::new(card);
        Ok(Ssd { pre, detector, decoder })
    }

    /// Replaces the colour camera's intrinsics (from its `CameraInfo`).
    pub fn set_intrinsics(&mut self, k: Intrinsics) {
        self.grasp.set_intrinsics(k);
    }

    /// One frame's verdict; `frame_time` is its capture time.
    pub fn process(
        &mut self,
        frame: &ColorFrame,
        depth: &DepthFrame,
        frame_time: Timestamp,
    ) -> Result<VisionVerdict, VisionError> {
        if let Some(faulty) = self.camera_fault(frame, depth, frame_time)? {
            return Ok(faulty);
        }
        let (detections, _) = self.fingertips.detect(frame, self.camera_size, None)?;
        self.grasp.verdict(detections, frame.width, frame.height, depth, frame_time)
    }

    /// As [`VisionPipeline::process`], timing each stage by `clock`.
    pub fn process_timed(
        &mut self,
        frame: &ColorFrame,
        depth: &DepthFrame,
        frame_time: Timestamp,
        clock: &dyn Clock,
    ) -> Result<(VisionVerdict, StageTimings), VisionError> {
        if let Some(faulty) = self.camera_fault(frame, depth, frame_time)? {
            return Ok((faulty, StageTimings::default()));
        }
        let (detections, mut timings) = self.fingertips.detect(frame, self.camera_size, Some(clock))?;
        let t = clock.now();
        let verdict = self.grasp.verdict(detections, frame.width, frame.height, depth, frame_time)?;
        timings.depth_grasp = clock.now().saturating_since(t);
        Ok((verdict, timings))
    }

    /// A verdict of "the camera is faulty" when the frames show it
    /// (`vision/health.rs`); the detector is not run on such frames.
    fn camera_fault(
        &mut self,
        frame: &ColorFrame,
        depth: &DepthFrame,
        frame_time: Timestamp,
    ) -> Result<Option<VisionVerdict>, VisionError> {
        frame.check()?;
        depth.check()?;
        Ok(self.health.check(frame, depth).map(|fault| VisionVerdict::faulty(frame_time, fault)))
    }

    /// The SSD, when it is the fingertip backend.
    pub fn detector(&self) -> Option<&SsdDetector> {
        match &self.fingertips {
            Fingertips::Ssd(ssd) => Some(&ssd.detector),
            Fingertips::Landmarks { .. } => None,
        }
    }

    /// The fingertip model's file, whichever backend.
    pub fn model_path(&self) -> &Path {
        match &self.fingertips {
            Fingertips::Ssd(ssd) => ssd.detector.model_path(),
            Fingertips::Landmarks { finder, .. } => finder.model().path(),
        }
    }

    /// The SSD path's stages, for running them one at a time (benchmarks,
    /// tools); `None` with the landmarks backend.
    #[allow(clippy::type_complexity)]
    pub fn stages(&mut self) -> Option<(&mut Preprocessor, &mut SsdDetector, &mut Decoder, &mut GraspStage)> {
        match &mut self.fingertips {
            Fingertips::Ssd(Ssd { pre, detector, decoder }) => {
                Some((pre, detector, decoder, &mut self.grasp))
            }
            Fingertips::Landmarks { .. } => None,
        }
    }
}
