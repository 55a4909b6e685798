//! The SSD model card (`models/fingertip_ssd.json`): the input size and
//! normalisation, the class order, the anchors and the box coder's
//! variances. Checked field by field at start-up; fields for people (data,
//! metrics, speed, ...) are ignored.

use std::path::Path;

use serde::Deserialize;

use super::DetClass;
use crate::model_file::ModelError;

#[derive(Clone, Debug, Deserialize)]
pub struct SsdCard {
    pub name: String,
    pub kind: String,
    /// Hex SHA-256 of the `.onnx` bytes.
    pub sha256: String,
    pub input: SsdInput,
    pub source_image: SourceImage,
    pub outputs: SsdOutputs,
    pub classes: Vec<String>,
    /// `[cx, cy, w, h]` per anchor, normalised to the input, in output order.
    pub anchors: Vec<Vec<f32>>,
    pub variances: Vec<f32>,
    pub decode: String,
}

#[derive(Clone, Debug, Deserialize)]
pub struct SsdInput {
    pub name: String,
    /// `[1, 3, H, W]`.
    pub shape: Vec<usize>,
    pub layout: String,
    /// Channel order the model expects: "rgb" or "bgr".
    pub color: String,
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl SsdInput {
    pub fn mean_array(&self) -> [f32; 3] {
        [self.mean[0], self.mean[1], self.mean[2]]
    }

    pub fn std_array(&self) -> [f32; 3] {
        [self.std[0], self.std[1], self.std[2]]
    }
}

/// The camera image size the model was trained on.
#[derive(Clone, Copy, Debug, Deserialize)]
pub struct SourceImage {
    pub width: u32,
    pub height: u32,
}

#[derive(Clone, Debug, Deserialize)]
pub struct SsdOutputs {
    pub boxes: OutputSpec,
    pub scores: OutputSpec,
}

#[derive(Clone, Debug, Deserialize)]
pub struct OutputSpec {
    pub name: String,
    pub shape: Vec<usize>,
    #[serde(default)]
    pub kind: Option<String>,
}

/// Largest input side accepted: a guard against a card that would make the
/// preallocated buffers absurd.
const MAX_INPUT_SIDE: usize = 4096;

impl SsdCard {
    /// Input height and width.
    pub fn input_hw(&self) -> (usize, usize) {
        (self.input.shape[2], self.input.shape[3])
    }

    pub fn anchor_count(&self) -> usize {
        self.anchors.len()
    }

    /// The anchors as fixed rows (valid after [`load_card`]).
    pub fn anchor_rows(&self) -> Vec<[f32; 4]> {
        self.anchors.iter().map(|a| [a[0], a[1], a[2], a[3]]).collect()
    }

    pub fn variance_array(&self) -> [f32; 4] {
        [self.variances[0], self.variances[1], self.variances[2], self.variances[3]]
    }

    /// Whether the model wants BGR channel order.
    pub fn wants_bgr(&self) -> bool {
        self.input.color == "bgr"
    }
}

pub use crate::model_file::card_path;

/// Reads and checks a card.
pub fn load_card(path: &Path) -> Result<SsdCard, ModelError> {
    checked(crate::model_file::read_card(path)?, path)
}

/// Parses and checks a card's text; `path` names it in errors.
pub fn parse_card(text: &str, path: &Path) -> Result<SsdCard, ModelError> {
    checked(crate::model_file::parse_card(text, path)?, path)
}

/// The card if it keeps the contract's rules, else the first it breaks.
fn checked(card: SsdCard, path: &Path) -> Result<SsdCard, ModelError> {
    check(&card).map_err(|(field, message)| ModelError::CardRefused {
        file: path.to_path_buf(),
        field,
        message,
    })?;
    Ok(card)
}

/// The first violated rule as (field, message).
fn check(c: &SsdCard) -> Result<(), (String, String)> {
    let fail = |field: &str, message: String| Err((field.to_string(), message));
    if c.kind != "ssd" {
        return fail("kind", format!("{:?} must be \"ssd\"", c.kind));
    }
    if c.sha256.len() != 64 || !c.sha256.chars().all(|ch| ch.is_ascii_hexdigit()) {
        return fail("sha256", format!("{:?} is not a hex SHA-256", c.sha256));
    }
    let i = &c.input;
    if i.name != "image" {
        return fail("input.name", format!("{:?} must be \"image\"", i.name));
    }
    let s = &i.shape;
    let side_ok = |d: usize| (1..=MAX_INPUT_SIDE).contains(&d);
    if s.len() != 4 || s[0] != 1 || s[1] != 3 || !side_ok(s[2]) || !side_ok(s[3]) {
        return fail("input.shape", format!("{s:?} must be [1, 3, H, W] with H, W in 1..={MAX_INPUT_SIDE}"));
    }
    if i.layout != "NCHW" {
        return fail("input.layout", format!("{:?} must be \"NCHW\"", i.layout));
    }
    if i.color != "rgb" && i.color != "bgr" {
        return fail("input.color", format!("{:?} must be \"rgb\" or \"bgr\"", i.color));
    }
    if i.mean.len() != 3 || !i.mean.iter().all(|m| m.is_finite()) {
        return fail("input.mean", format!("{:?} must be 3 finite values", i.mean));
    }
    if i.std.len() != 3 || !i.std.iter().all(|s| s.is_finite() && *s > 0.0) {
        return fail("input.std", format!("{:?} must be 3 finite values > 0", i.std));
    }
    let src = c.source_image;
    if src.width == 0 || src.height == 0 {
        return fail("source_image", format!("{}x{} must be a non-empty size", src.width, src.height));
    }
    let expected: Vec<&str> = DetClass::CARD_NAMES.to_vec();
    if c.classes != expected {
        return fail("classes", format!("{:?} must be exactly {expected:?} in that order", c.classes));
    }
    let a = c.anchors.len();
    if a == 0 {
        return fail("anchors", "must list at least one anchor".to_string());
    }
    for (k, row) in c.anchors.iter().enumerate() {
        let ok = row.len() == 4 && row.iter().all(|v| v.is_finite()) && row[2] > 0.0 && row[3] > 0.0;
        if !ok {
            return fail(
                &format!("anchors[{k}]"),
                format!("{row:?} must be [cx, cy, w, h], finite, with w, h > 0"),
            );
        }
    }
    if c.variances.len() != 4 || !c.variances.iter().all(|v| v.is_finite() && *v > 0.0) {
        return fail("variances", format!("{:?} must be 4 finite values > 0", c.variances));
    }
    if c.decode != "center_size" {
        return fail("decode", format!("{:?} must be \"center_size\"", c.decode));
    }
    let nc = DetClass::COUNT_WITH_BACKGROUND;
    let o = &c.outputs;
    if o.boxes.name != "boxes" {
        return fail("outputs.boxes.name", format!("{:?} must be \"boxes\"", o.boxes.name));
    }
    if o.boxes.shape != [1, a, 4] {
        return fail("outputs.boxes.shape", format!("{:?} must be [1, {a}, 4] ({a} anchors)", o.boxes.shape));
    }
    if o.scores.name != "scores" {
        return fail("outputs.scores.name", format!("{:?} must be \"scores\"", o.scores.name));
    }
    if o.scores.shape != [1, a, nc] {
        return fail(
            "outputs.scores.shape",
            format!("{:?} must be [1, {a}, {nc}] ({a} anchors, {nc} classes)", o.scores.shape),
        );
    }
    if o.scores.kind.as_deref().is_some_and(|k| k != "logits") {
        return fail("outputs.scores.kind", format!("{:?} must be \"logits\"", o.scores.kind));
    }
    Ok(())
}
