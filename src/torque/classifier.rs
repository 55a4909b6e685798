//! The torque CNN, run in process with tract.
//!
//! The model is loaded and optimised once at start-up; its input is fixed to
//! `[1, 7, N]` and its output must be `[1, 6]` probabilities. The model card
//! (a JSON sidecar next to the `.onnx`) carries the per-joint normalisation
//! and the class order. Anything that does not match the configuration is
//! refused with a message naming the file, before the controller starts.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use tract_onnx::prelude::*;

use crate::domain::{ActionClass, TorqueVerdict, JOINTS};
use crate::model_file::{shape_text, ModelFile};
use crate::torque::ring::TorqueWindow;

/// The model card fields the controller relies on. Other fields (data,
/// metrics, command, ...) are for people and are kept as free text.
#[derive(Clone, Debug, Deserialize)]
pub struct ModelCard {
    pub name: String,
    /// Hex SHA-256 of the `.onnx` bytes: a card only vouches for its model.
    pub sha256: String,
    pub input: CardInput,
    pub output: CardOutput,
    pub classes: Vec<String>,
    pub normalisation: Normalisation,
    /// What each input channel holds: `raw-torque` (the 7 joint torques,
    /// the default for cards that do not say) or `task-wrench-v1` (the
    /// receiver's wrench at the object, `torque::features`).
    #[serde(default)]
    pub features: InputFeatures,
    #[serde(default)]
    pub description: String,
}

/// The input features a model card names; a name the controller cannot
/// compute is a card error.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
pub enum InputFeatures {
    #[default]
    #[serde(rename = "raw-torque")]
    RawTorque,
    #[serde(rename = "task-wrench-v1")]
    TaskWrench,
}

impl InputFeatures {
    pub fn name(self) -> &'static str {
        match self {
            InputFeatures::RawTorque => "raw-torque",
            InputFeatures::TaskWrench => crate::torque::features::FEATURES,
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
pub struct CardInput {
    pub shape: Vec<usize>,
    pub rate_hz: f64,
}

#[derive(Clone, Debug, Deserialize)]
pub struct CardOutput {
    pub shape: Vec<usize>,
    /// "probabilities" (softmax applied in the model) or "logits".
    pub kind: String,
}

#[derive(Clone, Debug, Deserialize)]
pub struct Normalisation {
    pub mean_nm: Vec<f64>,
    pub std_nm: Vec<f64>,
}

pub use crate::model_file::{card_path, file_sha256, ModelError, MISSING_MODEL};

/// Reads and checks a model card against the expected window length.
pub fn load_card(path: &Path, window: usize, rate_hz: f64) -> Result<ModelCard, ModelError> {
    let card: ModelCard = crate::model_file::read_card(path)?;
    let refuse = |message: String| ModelError::Refused { file: path.to_path_buf(), message };
    if card.input.shape != [1, JOINTS, window] {
        return Err(refuse(format!(
            "card input shape {:?} does not match the configured window [1, {JOINTS}, {window}] \
             (torque.window_s x torque.rate_hz)",
            card.input.shape
        )));
    }
    if (card.input.rate_hz - rate_hz).abs() > 1e-6 {
        return Err(refuse(format!(
            "card sampling rate {} Hz differs from torque.rate_hz = {rate_hz}",
            card.input.rate_hz
        )));
    }
    let expected: Vec<&str> = ActionClass::ALL.iter().map(|c| c.name()).collect();
    if card.classes != expected {
        return Err(refuse(format!(
            "card classes {:?} must be exactly {expected:?} in that order",
            card.classes
        )));
    }
    if card.output.shape != [1, ActionClass::COUNT] {
        return Err(refuse(format!(
            "card output shape {:?} must be [1, {}]",
            card.output.shape,
            ActionClass::COUNT
        )));
    }
    if card.output.kind != "probabilities" && card.output.kind != "logits" {
        return Err(refuse(format!(
            "card output kind {:?} must be \"probabilities\" or \"logits\"",
            card.output.kind
        )));
    }
    let n = &card.normalisation;
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if n.mean_nm.len() != JOINTS || n.std_nm.len() != JOINTS || !finite(&n.mean_nm) || !finite(&n.std_nm) {
        return Err(refuse(format!("normalisation needs {JOINTS} finite means and stds")));
    }
    if n.std_nm.iter().any(|&s| s <= 0.0) {
        return Err(refuse("normalisation std_nm values must be > 0".to_string()));
    }
    Ok(card)
}

/// The loaded torque CNN. One per classifier thread; `classify` reuses its
/// state and input buffer.
pub struct TorqueClassifier {
    state: TypedSimpleState,
    card: ModelCard,
    model_path: PathBuf,
    window: usize,
    scale: [f32; JOINTS],
    offset: [f32; JOINTS],
    input: Vec<f32>,
}

impl TorqueClassifier {
    /// The configured model (`torque.model`, relative to the configuration's
    /// folder), for the configured window and rate.
    pub fn load_configured(loaded: &crate::config::LoadedConfig) -> Result<Self, ModelError> {
        let t = &loaded.config.torque;
        Self::load(&loaded.resolve(&t.model), t.window_len(), t.rate_hz)
    }

    /// Loads `model` (and its card), fixes the input to `[1, 7, window]` and
    /// checks the output is `[1, 6]`. Refuses anything else.
    pub fn load(model: &Path, window: usize, rate_hz: f64) -> Result<Self, ModelError> {
        let file = ModelFile::new(model, "training/make_models.sh");
        file.present(MISSING_MODEL)?;
        let card = load_card(&card_path(model), window, rate_hz)?;
        file.verify(&card.sha256)?;
        let state = file.state(checked_graph(&file, window)?)?;
        let mut scale = [0.0; JOINTS];
        let mut offset = [0.0; JOINTS];
        for j in 0..JOINTS {
            // (x - mean) / std as one multiply-add per value.
            scale[j] = (1.0 / card.normalisation.std_nm[j]) as f32;
            offset[j] = (-card.normalisation.mean_nm[j] / card.normalisation.std_nm[j]) as f32;
        }
        Ok(TorqueClassifier {
            state,
            card,
            model_path: model.to_path_buf(),
            window,
            scale,
            offset,
            input: vec![0.0; JOINTS * window],
        })
    }

    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// Whether the model reads `torque::features` rows, not raw torques.
    pub fn wants_features(&self) -> bool {
        self.card.features == InputFeatures::TaskWrench
    }

    pub fn model_path(&self) -> &Path {
        &self.model_path
    }

    /// Classifies one window (N·m, joint-major). The verdict carries the
    /// window's end time. A model error or malformed output is an error;
    /// the caller treats it as a fault.
    pub fn classify(&mut self, window: &TorqueWindow) -> Result<TorqueVerdict, ModelError> {
        if window.len() != self.window {
            return Err(ModelError::Inference {
                model: "torque",
                message: format!("window of {} samples given to a model of {}", window.len(), self.window),
            });
        }
        let n = self.window;
        for j in 0..JOINTS {
            let (a, b) = (self.scale[j], self.offset[j]);
            for (dst, &src) in self.input[j * n..(j + 1) * n].iter_mut().zip(window.joint(j)) {
                *dst = src * a + b;
            }
        }
        let err = |e| ModelError::inference("torque", e);
        let tensor = Tensor::from_shape(&[1, JOINTS, n], &self.input).map_err(err)?;
        let outputs = self.state.run(tvec!(tensor.into())).map_err(err)?;
        let view = outputs
            .first()
            .ok_or_else(|| ModelError::inference("torque", "model produced no output"))?
            .to_plain_array_view::<f32>()
            .map_err(err)?;
        let mut values = [0.0f32; ActionClass::COUNT];
        if view.len() != ActionClass::COUNT {
            return Err(ModelError::inference("torque", format!("output has {} values", view.len())));
        }
        for (dst, &v) in values.iter_mut().zip(view.iter()) {
            *dst = v;
        }
        if self.card.output.kind == "logits" {
            softmax(&mut values);
        }
        let verdict = TorqueVerdict::from_probabilities(values, window.end());
        if !verdict.is_well_formed() {
            return Err(ModelError::inference("torque", format!("invalid probabilities {values:?}")));
        }
        Ok(verdict)
    }
}

fn softmax(v: &mut [f32; ActionClass::COUNT]) {
    let max = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for x in v.iter_mut() {
        *x = (*x - max).exp();
        sum += *x;
    }
    for x in v.iter_mut() {
        *x /= sum;
    }
}

/// The ONNX graph with its declared input, fixed input and optimised
/// output checked against the configuration.
fn checked_graph(file: &ModelFile, window: usize) -> Result<TypedModel, ModelError> {
    let graph = file.onnx(1..=1, "one output")?;
    let expected = [1usize, JOINTS, window];
    let text = format!("the configured [1, {JOINTS}, {window}] (torque.window_s x torque.rate_hz)");
    file.check_declared_input(&graph, &expected, &text)?;
    let typed = file.optimised(graph, &expected)?;
    let (dims, f32_out) = file.output(&typed, 0)?;
    if dims != [Some(1), Some(ActionClass::COUNT)] || !f32_out {
        return Err(file.refused(format!(
            "output {} must be [1, {}] f32 (one value per action class)",
            shape_text(&dims),
            ActionClass::COUNT
        )));
    }
    Ok(typed)
}

#[cfg(test)]
mod tests;
