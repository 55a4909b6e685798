//! What every shipped model shares, and the one way the three are loaded
//! (the torque CNN, the SSD, the hand-landmark model): the file must be
//! there; its card (the `.json` beside it) must parse and vouch for its
//! bytes (sha256), so that a model retrained beside an old card, or a
//! truncated copy, is refused before it is loaded; then the ONNX graph's
//! declared input and optimised outputs must be what the caller expects.
//! Every refusal is a [`ModelError`] that names the file.

use std::fmt::Display;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use tract_onnx::prelude::*;
use tract_onnx::tract_hir::internal::{DimLike, Factoid};

/// Why a model that is not there is refused, and what makes it.
pub const MISSING_MODEL: &str = "no such file (training/make_models.sh makes the shipped models)";

/// A model that cannot be used, naming the file and what is wrong; or one
/// that failed while running.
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
    #[error("{file}: {field}: {message}")]
    CardRefused { file: PathBuf, field: String, message: String },
    #[error("{file}: model refused: {message}")]
    Refused { file: PathBuf, message: String },
    #[error("{file}: cannot load ONNX model: {message}")]
    Load { file: PathBuf, message: String },
    /// `model` says which: "torque", "vision".
    #[error("{model} model inference failed: {message}")]
    Inference { model: &'static str, message: String },
}

impl ModelError {
    pub fn inference(model: &'static str, e: impl Display) -> Self {
        ModelError::Inference { model, message: format!("{e:#}") }
    }
}

/// The card's path for a model: the same path with `.json`.
pub fn card_path(model: &Path) -> PathBuf {
    model.with_extension("json")
}

/// Reads and parses a card into `C` (its checks are the caller's).
pub fn read_card<C: DeserializeOwned>(path: &Path) -> Result<C, ModelError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ModelError::CardRead { file: path.to_path_buf(), source })?;
    parse_card(&text, path)
}

/// Parses a card's text into `C`; `path` names it in errors, with the line
/// and column of a JSON error.
pub fn parse_card<C: DeserializeOwned>(text: &str, path: &Path) -> Result<C, ModelError> {
    serde_json::from_str(text).map_err(|e| ModelError::CardInvalid {
        file: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })
}

/// Hex SHA-256 of a file's bytes.
pub fn file_sha256(path: &Path) -> std::io::Result<String> {
    use sha2::{Digest, Sha256};
    let bytes = std::fs::read(path)?;
    Ok(Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
}

/// `[1, 7, ?]`: a shape whose unknown dimensions show as `?`.
pub fn shape_text(dims: &[Option<usize>]) -> String {
    let parts: Vec<String> = dims.iter().map(|d| d.map_or("?".to_string(), |d| d.to_string())).collect();
    format!("[{}]", parts.join(", "))
}

/// One model file being loaded; every error it makes names the file.
pub struct ModelFile<'a> {
    path: &'a Path,
    /// What makes the file (for the message when it is missing).
    maker: &'a str,
}

impl<'a> ModelFile<'a> {
    pub fn new(path: &'a Path, maker: &'a str) -> Self {
        ModelFile { path, maker }
    }

    pub fn refused(&self, message: String) -> ModelError {
        ModelError::Refused { file: self.path.to_path_buf(), message }
    }

    pub fn load_error(&self, e: impl Display) -> ModelError {
        ModelError::Load { file: self.path.to_path_buf(), message: format!("{e:#}") }
    }

    /// Refuses a file that is not there, with `missing` as the reason.
    pub fn present(&self, missing: &str) -> Result<(), ModelError> {
        if self.path.is_file() {
            Ok(())
        } else {
            Err(self.load_error(missing))
        }
    }

    /// Refuses a model whose bytes are not the ones its card names.
    pub fn verify(&self, expected_sha256: &str) -> Result<(), ModelError> {
        let actual = file_sha256(self.path).map_err(|e| {
            self.load_error(if e.kind() == std::io::ErrorKind::NotFound {
                format!("no such file ({} makes it)", self.maker)
            } else {
                e.to_string()
            })
        })?;
        if !actual.eq_ignore_ascii_case(expected_sha256) {
            return Err(self.refused(format!(
                "sha256 {actual} differs from its card's {expected_sha256}: the model and {} do not belong \
                 together",
                card_path(self.path).display()
            )));
        }
        Ok(())
    }

    /// The ONNX graph, with its input and output counts checked (`what`
    /// names the outputs for the message).
    pub fn onnx(
        &self,
        outputs: std::ops::RangeInclusive<usize>,
        what: &str,
    ) -> Result<InferenceModel, ModelError> {
        let model = tract_onnx::onnx().model_for_path(self.path).map_err(|e| self.load_error(e))?;
        if model.inputs.len() != 1 || !outputs.contains(&model.outputs.len()) {
            return Err(self.refused(format!(
                "needs exactly one input and {what}, has {} and {}",
                model.inputs.len(),
                model.outputs.len()
            )));
        }
        Ok(model)
    }

    /// Refuses a declared input that is not `expected`, dimension by
    /// dimension (a symbolic batch "N" is fine); `expected_text` says what
    /// was expected and where it comes from.
    pub fn check_declared_input(
        &self,
        model: &InferenceModel,
        expected: &[usize],
        expected_text: &str,
    ) -> Result<(), ModelError> {
        let declared = model.input_fact(0).map_err(|e| self.load_error(e))?.clone();
        let dims: Vec<Option<usize>> =
            declared.shape.dims().map(|d| d.concretize().and_then(|d| d.to_usize().ok())).collect();
        let matches =
            dims.len() == expected.len() && dims.iter().zip(expected).all(|(d, &e)| d.is_none_or(|d| d == e));
        if !matches || declared.shape.is_open() {
            return Err(
                self.refused(format!("input shape {} does not match {expected_text}", shape_text(&dims)))
            );
        }
        Ok(())
    }

    /// The graph with its input fixed to `input`, optimised.
    pub fn optimised(&self, model: InferenceModel, input: &[usize]) -> Result<TypedModel, ModelError> {
        model
            .with_input_fact(0, f32::fact(input).into())
            .and_then(|m| m.into_optimized())
            .map_err(|e| self.load_error(e))
    }

    /// Output `i`'s dimensions (unknown ones as `None`) and whether it is f32.
    pub fn output(&self, typed: &TypedModel, i: usize) -> Result<(Vec<Option<usize>>, bool), ModelError> {
        let out = typed.output_fact(i).map_err(|e| self.load_error(e))?;
        let dims = out.shape.iter().map(|d| d.to_usize().ok()).collect();
        Ok((dims, out.datum_type == f32::datum_type()))
    }

    /// The runnable state, made once at loading.
    pub fn state(&self, typed: TypedModel) -> Result<TypedSimpleState, ModelError> {
        let plan = typed.into_runnable().map_err(|e| self.load_error(e))?;
        TypedSimpleState::new(&plan).map_err(|e| self.load_error(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_matches_its_hash_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("m.onnx");
        std::fs::write(&f, b"abc").unwrap();
        // SHA-256("abc"), FIPS 180-2's first example.
        let abc = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";
        assert_eq!(file_sha256(&f).unwrap(), abc);
        let file = ModelFile::new(&f, "x");
        assert!(file.verify(&abc.to_uppercase()).is_ok());
        let differs = file.verify(&"0".repeat(64)).unwrap_err();
        assert!(matches!(differs, ModelError::Refused { .. }) && differs.to_string().contains("m.json"));
        let none = dir.path().join("none.onnx");
        let missing = ModelFile::new(&none, "make.sh").verify(abc).unwrap_err();
        assert!(matches!(missing, ModelError::Load { .. }) && missing.to_string().contains("make.sh"));
    }

    #[test]
    fn card_errors_name_the_file_line_and_column() {
        let e = parse_card::<serde_json::Value>("{\n  \"a\": ,\n}", Path::new("m.json")).unwrap_err();
        assert!(e.to_string().starts_with("m.json:2:8: invalid model card"), "{e}");
        let e = read_card::<serde_json::Value>(Path::new("/nonexistent/m.json")).unwrap_err();
        assert!(matches!(e, ModelError::CardRead { .. }) && e.to_string().contains("/nonexistent/m.json"));
    }
}
