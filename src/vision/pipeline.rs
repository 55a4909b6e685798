//! The whole per-frame path: preprocess -> SSD -> decode + NMS -> depth +
//! plane test -> [`VisionVerdict`]. Loading reads files; `process` does no
//! I/O and reads no clock. A caller that wants the stages' times passes
//! its clock to [`VisionPipeline::process_timed`]; a benchmark can also run
//! the stages one by one through the accessors.

use std::path::Path;
use std::time::Duration;

use crate::config::Config;
use crate::domain::VisionVerdict;
use crate::sim::render::{Camera, Intrinsics};
use crate::time::{Clock, Timestamp};

use super::decode::{DecodeParams, Decoder};
use super::detector::SsdDetector;
use super::grasp::{GraspParams, GraspStage};
use super::health::CameraHealth;
use super::preprocess::Preprocessor;
use super::{ColorFrame, DepthFrame, VisionError};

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
    pre: Preprocessor,
    detector: SsdDetector,
    decoder: Decoder,
    grasp: GraspStage,
    health: CameraHealth,
}

impl VisionPipeline {
    /// Loads `[vision] detector_model` (resolved against `base_dir`) and
    /// its card, with the `[vision]` thresholds, the `[object]` planes and
    /// the `[camera]` colour intrinsics (replace them with the real
    /// camera's by [`VisionPipeline::set_intrinsics`]).
    pub fn load(config: &Config, base_dir: &Path) -> Result<Self, VisionError> {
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
        let camera = Camera::from_config(&config.camera);
        // A depth image as large as the colour one fits without subsampling.
        let capacity = camera.color.width as usize * camera.color.height as usize;
        let grasp = GraspStage::new(GraspParams::from_config(&config.object), camera.color, capacity);
        Ok(VisionPipeline { pre, detector, decoder, grasp, health: CameraHealth::new(v.frozen_frames) })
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
        let input = self.pre.run(frame)?;
        let (boxes, scores) = self.detector.run(input)?;
        let detections = self.decoder.decode(boxes, scores, frame.width, frame.height)?;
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
        let t0 = clock.now();
        let input = self.pre.run(frame)?;
        let t1 = clock.now();
        let (boxes, scores) = self.detector.run(input)?;
        let t2 = clock.now();
        let detections = self.decoder.decode(boxes, scores, frame.width, frame.height)?;
        let t3 = clock.now();
        let verdict = self.grasp.verdict(detections, frame.width, frame.height, depth, frame_time)?;
        let t4 = clock.now();
        let timings = StageTimings {
            preprocess: t1.saturating_since(t0),
            inference: t2.saturating_since(t1),
            decode: t3.saturating_since(t2),
            depth_grasp: t4.saturating_since(t3),
        };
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

    pub fn detector(&self) -> &SsdDetector {
        &self.detector
    }

    /// The stages, for running them one at a time (benchmarks, tools).
    pub fn stages(&mut self) -> (&mut Preprocessor, &mut SsdDetector, &mut Decoder, &mut GraspStage) {
        (&mut self.pre, &mut self.detector, &mut self.decoder, &mut self.grasp)
    }
}
