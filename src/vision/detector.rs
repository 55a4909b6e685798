//! The SSD, run in process with tract: loaded and optimised once, its
//! input fixed to the card's `[1, 3, H, W]`, its two outputs ("boxes"
//! `[1, A, 4]` deltas and "scores" `[1, A, C]` logits) checked against the
//! card before the controller starts. A model is refused, naming the file,
//! when its bytes are not the ones its card vouches for.

use std::path::{Path, PathBuf};

use tract_onnx::prelude::*;

use super::card::{card_path, load_card, SsdCard};
use super::{DetClass, VisionError};
use crate::model_file::{shape_text, ModelError, ModelFile};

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
        let file = ModelFile::new(model, "training/make_models.sh");
        file.present(crate::model_file::MISSING_MODEL)?;
        let card = load_card(&card_path(model))?;
        file.verify(&card.sha256)?;
        let (h, w) = card.input_hw();
        let shape = [1, 3, h, w];
        let state = file.state(checked_graph(&file, shape, card.anchor_count())?)?;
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
        let err = |e| ModelError::inference("vision", e);
        let tensor = Tensor::from_shape(&self.shape, input).map_err(err)?;
        let outputs = self.state.run(tvec!(tensor.into())).map_err(err)?;
        if outputs.len() != 2 {
            return Err(ModelError::inference(
                "vision",
                format!("model produced {} outputs, not 2", outputs.len()),
            )
            .into());
        }
        for (out, dst, name) in
            [(&outputs[0], &mut self.boxes, "boxes"), (&outputs[1], &mut self.scores, "scores")]
        {
            let view = out.to_plain_array_view::<f32>().map_err(err)?;
            if view.len() != dst.len() {
                let message = format!("output {name} has {} values, not {}", view.len(), dst.len());
                return Err(ModelError::Inference { model: "vision", message }.into());
            }
            for (d, &v) in dst.iter_mut().zip(view.iter()) {
                *d = v;
            }
        }
        Ok((&self.boxes, &self.scores))
    }
}

/// The ONNX graph with its declared input, output names and optimised
/// output shapes checked against the card.
fn checked_graph(file: &ModelFile, input: [usize; 4], anchors: usize) -> Result<TypedModel, ModelError> {
    let graph = file.onnx(2..=2, "two outputs (boxes, scores)")?;
    // "boxes" and "scores" have the same shape when C = 4: only the names
    // tell them apart, so a model that swaps them is refused here.
    for (i, name) in ["boxes", "scores"].into_iter().enumerate() {
        if let Some(label) = graph.outlet_label(graph.outputs[i]) {
            if label != name {
                return Err(
                    file.refused(format!("output {i} is named {label:?}, the contract's is {name:?}"))
                );
            }
        }
    }
    file.check_declared_input(&graph, &input, &format!("the card's {input:?}"))?;
    let typed = file.optimised(graph, &input)?;
    let classes = DetClass::COUNT_WITH_BACKGROUND;
    for (i, (name, last)) in [("boxes", 4), ("scores", classes)].into_iter().enumerate() {
        let (dims, f32_out) = file.output(&typed, i)?;
        if dims != [Some(1), Some(anchors), Some(last)] || !f32_out {
            return Err(file.refused(format!(
                "output {name} {} must be [1, {anchors}, {last}] f32 (the card's anchors)",
                shape_text(&dims)
            )));
        }
    }
    Ok(typed)
}
