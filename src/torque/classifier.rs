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
use tract_onnx::tract_hir::internal::{DimLike, Factoid};

use crate::domain::{ActionClass, TorqueVerdict, JOINTS};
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

/// A model that cannot be used, naming the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{file}: cannot read model card: {source}")]
    CardRead {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}:{line}:{column}: invalid model card: {message}")]
    CardInvalid { file: PathBuf, line: usize, column: usize, message: String },
    #[error("{file}: model refused: {message}")]
    Refused { file: PathBuf, message: String },
    #[error("{file}: cannot load ONNX model: {message}")]
    Load { file: PathBuf, message: String },
    #[error("torque model inference failed: {0}")]
    Inference(String),
    #[error("torque model returned invalid probabilities {0:?}")]
    BadOutput([f32; ActionClass::COUNT]),
}

pub use crate::model_file::MISSING_MODEL;

/// The card's path for a model: the same path with `.json`.
pub fn card_path(model: &Path) -> PathBuf {
    model.with_extension("json")
}

/// Reads and checks a model card against the expected window length.
pub fn load_card(path: &Path, window: usize, rate_hz: f64) -> Result<ModelCard, ModelError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ModelError::CardRead { file: path.to_path_buf(), source })?;
    let card: ModelCard = serde_json::from_str(&text).map_err(|e| ModelError::CardInvalid {
        file: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })?;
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

type Plan = TypedSimplePlan;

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
        if !model.is_file() {
            return Err(ModelError::Load { file: model.to_path_buf(), message: MISSING_MODEL.to_string() });
        }
        let card = load_card(&card_path(model), window, rate_hz)?;
        check_sha256(model, &card.sha256)?;
        let plan = load_plan(model, window)?;
        let state = TypedSimpleState::new(&plan)
            .map_err(|e| ModelError::Load { file: model.to_path_buf(), message: format!("{e:#}") })?;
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
            return Err(ModelError::Inference(format!(
                "window of {} samples given to a model of {}",
                window.len(),
                self.window
            )));
        }
        let n = self.window;
        for j in 0..JOINTS {
            let (a, b) = (self.scale[j], self.offset[j]);
            for (dst, &src) in self.input[j * n..(j + 1) * n].iter_mut().zip(window.joint(j)) {
                *dst = src * a + b;
            }
        }
        let tensor = Tensor::from_shape(&[1, JOINTS, n], &self.input)
            .map_err(|e| ModelError::Inference(format!("{e:#}")))?;
        let outputs =
            self.state.run(tvec!(tensor.into())).map_err(|e| ModelError::Inference(format!("{e:#}")))?;
        let view = outputs
            .first()
            .ok_or_else(|| ModelError::Inference("model produced no output".to_string()))?
            .to_plain_array_view::<f32>()
            .map_err(|e| ModelError::Inference(format!("{e:#}")))?;
        let mut values = [0.0f32; ActionClass::COUNT];
        if view.len() != ActionClass::COUNT {
            return Err(ModelError::Inference(format!("output has {} values", view.len())));
        }
        for (dst, &v) in values.iter_mut().zip(view.iter()) {
            *dst = v;
        }
        if self.card.output.kind == "logits" {
            softmax(&mut values);
        }
        let verdict = TorqueVerdict::from_probabilities(values, window.end());
        if !verdict.is_well_formed() {
            return Err(ModelError::BadOutput(values));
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

pub use crate::model_file::file_sha256;

/// Refuses a model whose bytes are not the ones its card describes.
fn check_sha256(model: &Path, expected: &str) -> Result<(), ModelError> {
    use crate::model_file::{verify_sha256, Mismatch};
    let file = model.to_path_buf();
    verify_sha256(model, expected, &card_path(model), "training/make_models.sh").map_err(|m| match m {
        Mismatch::Unreadable(message) => ModelError::Load { file, message },
        Mismatch::Differs(message) => ModelError::Refused { file, message },
    })
}

/// Loads the ONNX file and checks its declared and optimised shapes.
fn load_plan(model: &Path, window: usize) -> Result<std::sync::Arc<Plan>, ModelError> {
    let load_err = |e: TractError| ModelError::Load { file: model.to_path_buf(), message: format!("{e:#}") };
    let refuse = |message: String| ModelError::Refused { file: model.to_path_buf(), message };
    if !model.is_file() {
        return Err(ModelError::Load {
            file: model.to_path_buf(),
            message: "no such file (see training/ for the script that makes it)".to_string(),
        });
    }
    let inference = tract_onnx::onnx().model_for_path(model).map_err(load_err)?;
    if inference.inputs.len() != 1 || inference.outputs.len() != 1 {
        return Err(refuse(format!(
            "needs exactly one input and one output, has {} and {}",
            inference.inputs.len(),
            inference.outputs.len()
        )));
    }
    // Compare what the file declares with what the configuration expects,
    // dimension by dimension; symbolic dimensions (a batch "N") are fine.
    let expected = [1usize, JOINTS, window];
    let declared = inference.input_fact(0).map_err(load_err)?.clone();
    let dims: Vec<Option<usize>> =
        declared.shape.dims().map(|d| d.concretize().and_then(|d| d.to_usize().ok())).collect();
    let matches =
        dims.len() == expected.len() && dims.iter().zip(expected).all(|(d, e)| d.is_none_or(|d| d == e));
    if !matches || declared.shape.is_open() {
        return Err(refuse(format!(
            "input shape {} does not match the configured [1, {JOINTS}, {window}] \
             (torque.window_s x torque.rate_hz)",
            shape_text(&dims)
        )));
    }
    let typed = inference
        .with_input_fact(0, f32::fact(expected).into())
        .and_then(|m| m.into_optimized())
        .map_err(load_err)?;
    let out = typed.output_fact(0).map_err(load_err)?;
    let out_dims: Vec<Option<usize>> = out.shape.iter().map(|d| d.to_usize().ok()).collect();
    if out_dims != [Some(1), Some(ActionClass::COUNT)] || out.datum_type != f32::datum_type() {
        return Err(refuse(format!(
            "output {} {:?} must be [1, {}] f32 (one value per action class)",
            shape_text(&out_dims),
            out.datum_type,
            ActionClass::COUNT
        )));
    }
    typed.into_runnable().map_err(load_err)
}

fn shape_text(dims: &[Option<usize>]) -> String {
    let parts: Vec<String> = dims.iter().map(|d| d.map_or("?".to_string(), |d| d.to_string())).collect();
    format!("[{}]", parts.join(", "))
}

#[cfg(test)]
mod tests;
