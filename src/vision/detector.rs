//! The SSD, run in process with tract: loaded and optimised once, its
//! input fixed to the card's `[1, 3, H, W]`, its two outputs ("boxes"
//! `[1, A, 4]` deltas and "scores" `[1, A, C]` logits) checked against the
//! card before the controller starts. A model is refused, naming the file,
//! when its bytes are not the ones its card vouches for.

use std::path::{Path, PathBuf};

use tract_onnx::prelude::*;
use tract_onnx::tract_hir::internal::{DimLike, Factoid};

use super::card::{card_path, load_card, SsdCard};
use super::{DetClass, VisionError};

type Plan = TypedSimplePlan;

/// The loaded detector. `run` copies the outputs into buffers owned since
/// loading.
pub struct SsdDetector {
    state: TypedSimpleState,
    card: SsdCard,
    model_path: PathBuf,
    shape: [usize; 4],
    boxes: Vec<f32>,
    scores: Vec<f32>,
}

impl SsdDetector {
    /// Loads `model` and its card (`model` with `.json`).
    pub fn load(model: &Path) -> Result<Self, VisionError> {
        if !model.is_file() {
            let message = crate::model_file::MISSING_MODEL.to_string();
            return Err(VisionError::Load { file: model.to_path_buf(), message });
        }
        let card = load_card(&card_path(model))?;
        check_sha256(model, &card.sha256)?;
        let (h, w) = card.input_hw();
        let shape = [1, 3, h, w];
        let plan = load_plan(model, shape, card.anchor_count())?;
        let state = TypedSimpleState::new(&plan)
            .map_err(|e| VisionError::Load { file: model.to_path_buf(), message: format!("{e:#}") })?;
        let a = card.anchor_count();
        Ok(SsdDetector {
            state,
            card,
            model_path: model.to_path_buf(),
            shape,
            boxes: vec![0.0; a * 4],
            scores: vec![0.0; a * DetClass::COUNT_WITH_BACKGROUND],
        })
    }

    pub fn card(&self) -> &SsdCard {
        &self.card
    }

    pub fn model_path(&self) -> &Path {
        &self.model_path
    }

    /// Runs the network on one `[1, 3, H, W]` input; returns the raw
    /// `boxes` and `scores`, row-major.
    pub fn run(&mut self, input: &[f32]) -> Result<(&[f32], &[f32]), VisionError> {
        let tensor =
            Tensor::from_shape(&self.shape, input).map_err(|e| VisionError::Inference(format!("{e:#}")))?;
        let outputs =
            self.state.run(tvec!(tensor.into())).map_err(|e| VisionError::Inference(format!("{e:#}")))?;
        if outputs.len() != 2 {
            return Err(VisionError::Inference(format!("model produced {} outputs, not 2", outputs.len())));
        }
        for (out, dst, name) in
            [(&outputs[0], &mut self.boxes, "boxes"), (&outputs[1], &mut self.scores, "scores")]
        {
            let view =
                out.to_plain_array_view::<f32>().map_err(|e| VisionError::Inference(format!("{e:#}")))?;
            if view.len() != dst.len() {
                return Err(VisionError::Inference(format!(
                    "output {name} has {} values, not {}",
                    view.len(),
                    dst.len()
                )));
            }
            for (d, &v) in dst.iter_mut().zip(view.iter()) {
                *d = v;
            }
        }
        Ok((&self.boxes, &self.scores))
    }
}

/// Refuses a model whose bytes are not the ones its card describes.
fn check_sha256(model: &Path, expected: &str) -> Result<(), VisionError> {
    use crate::model_file::{verify_sha256, Mismatch};
    let file = model.to_path_buf();
    verify_sha256(model, expected, &card_path(model), "training/make_models.sh").map_err(|m| match m {
        Mismatch::Unreadable(message) => VisionError::Load { file, message },
        Mismatch::Differs(message) => VisionError::Refused { file, message },
    })
}

/// Loads the ONNX file and checks its declared and optimised shapes.
fn load_plan(model: &Path, input: [usize; 4], anchors: usize) -> Result<std::sync::Arc<Plan>, VisionError> {
    let load_err = |e: TractError| VisionError::Load { file: model.to_path_buf(), message: format!("{e:#}") };
    let refuse = |message: String| VisionError::Refused { file: model.to_path_buf(), message };
    let inference = tract_onnx::onnx().model_for_path(model).map_err(load_err)?;
    if inference.inputs.len() != 1 || inference.outputs.len() != 2 {
        return Err(refuse(format!(
            "needs exactly one input and two outputs (boxes, scores), has {} and {}",
            inference.inputs.len(),
            inference.outputs.len()
        )));
    }
    // "boxes" and "scores" have the same shape when C = 4: only the names
    // tell them apart, so a model that swaps them is refused here.
    for (i, name) in ["boxes", "scores"].into_iter().enumerate() {
        if let Some(label) = inference.outlet_label(inference.outputs[i]) {
            if label != name {
                return Err(refuse(format!("output {i} is named {label:?}, the contract's is {name:?}")));
            }
        }
    }
    let declared = inference.input_fact(0).map_err(load_err)?.clone();
    let dims: Vec<Option<usize>> =
        declared.shape.dims().map(|d| d.concretize().and_then(|d| d.to_usize().ok())).collect();
    let matches = dims.len() == input.len() && dims.iter().zip(input).all(|(d, e)| d.is_none_or(|d| d == e));
    if !matches || declared.shape.is_open() {
        return Err(refuse(format!("input shape {} does not match the card's {input:?}", shape_text(&dims))));
    }
    let typed = inference
        .with_input_fact(0, f32::fact(input).into())
        .and_then(|m| m.into_optimized())
        .map_err(load_err)?;
    let classes = DetClass::COUNT_WITH_BACKGROUND;
    for (i, (name, last)) in [("boxes", 4), ("scores", classes)].into_iter().enumerate() {
        let out = typed.output_fact(i).map_err(load_err)?;
        let out_dims: Vec<Option<usize>> = out.shape.iter().map(|d| d.to_usize().ok()).collect();
        if out_dims != [Some(1), Some(anchors), Some(last)] || out.datum_type != f32::datum_type() {
            return Err(refuse(format!(
                "output {name} {} {:?} must be [1, {anchors}, {last}] f32 (the card's anchors)",
                shape_text(&out_dims),
                out.datum_type
            )));
        }
    }
    typed.into_runnable().map_err(load_err)
}

fn shape_text(dims: &[Option<usize>]) -> String {
    let parts: Vec<String> = dims.iter().map(|d| d.map_or("?".to_string(), |d| d.to_string())).collect();
    format!("[{}]", parts.join(", "))
}
