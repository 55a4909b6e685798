//! Bakes the shipped models' sha256 (from their cards in models/) into the
//! binary, so that `handover --version` names the models it was built with.

use std::path::Path;

/// The cards whose model hashes `--version` names.
const CARDS: [&str; 3] =
    ["models/torque_cnn.json", "models/fingertip_ssd.json", "models/torque_fixture.json"];

fn main() {
    let mut parts = Vec::new();
    for card in CARDS {
        println!("cargo:rerun-if-changed={card}");
        let model = Path::new(card).with_extension("onnx");
        let name = model.file_name().and_then(|n| n.to_str()).unwrap_or(card).to_string();
        // The card's own hash is its first "sha256" key (the cards write it
        // before any nested one; tests/cli.rs checks the baked value against
        // the parsed card). A card that is missing bakes "unknown".
        let sha = std::fs::read_to_string(card)
            .ok()
            .and_then(|text| {
                let at = text.find("\"sha256\"")?;
                let rest = &text[at + "\"sha256\"".len()..];
                let start = rest.find('"')? + 1;
                let len = rest[start..].find('"')?;
                Some(rest[start..start + len].to_string())
            })
            .unwrap_or_else(|| "unknown".to_string());
        parts.push(format!("{name} sha256 {sha}"));
    }
    // A file rather than an environment variable: a value may not span lines.
    let out = Path::new(&std::env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("model_hashes.txt");
    std::fs::write(&out, parts.join("\n")).expect("OUT_DIR is writable");
}
