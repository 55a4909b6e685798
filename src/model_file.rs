//! What every shipped model shares: its card vouches for its bytes. A card
//! names the sha256 of its `.onnx`; a model whose bytes differ (retrained
//! beside an old card, a truncated copy) is refused before it is loaded.

use std::path::Path;

/// Why a model that is not there is refused, and what makes it.
pub const MISSING_MODEL: &str = "no such file (training/make_models.sh makes the shipped models)";

/// Why a model file does not match its card.
#[derive(Debug, PartialEq, Eq)]
pub enum Mismatch {
    /// The file cannot be read (the message says why, and how to make it).
    Unreadable(String),
    /// The bytes are not the ones the card describes.
    Differs(String),
}

/// Hex SHA-256 of a file's bytes.
pub fn file_sha256(path: &Path) -> std::io::Result<String> {
    use sha2::{Digest, Sha256};
    let bytes = std::fs::read(path)?;
    Ok(Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
}

/// Checks `model` against the sha256 its card (`card`) names; `maker` says
/// what makes the file, for the message when it is missing.
pub fn verify_sha256(model: &Path, expected: &str, card: &Path, maker: &str) -> Result<(), Mismatch> {
    let actual = file_sha256(model).map_err(|e| {
        Mismatch::Unreadable(if e.kind() == std::io::ErrorKind::NotFound {
            format!("no such file ({maker} makes it)")
        } else {
            e.to_string()
        })
    })?;
    if !actual.eq_ignore_ascii_case(expected) {
        return Err(Mismatch::Differs(format!(
            "sha256 {actual} differs from its card's {expected}: the model and {} do not belong together",
            card.display()
        )));
    }
    Ok(())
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
        let card = dir.path().join("m.json");
        assert_eq!(verify_sha256(&f, &abc.to_uppercase(), &card, "x"), Ok(()));
        assert!(
            matches!(verify_sha256(&f, &"0".repeat(64), &card, "x"), Err(Mismatch::Differs(m)) if m.contains("m.json"))
        );
        let missing = verify_sha256(&dir.path().join("none.onnx"), abc, &card, "make.sh");
        assert!(matches!(missing, Err(Mismatch::Unreadable(m)) if m.contains("make.sh")));
    }
}
