//! Helpers shared by the integration tests that run the binary.
#![allow(dead_code)] // each test binary uses its own subset

use std::path::Path;
use std::process::{Command, Output};

pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `handover ARGS` in the repository root with warnings-only logging.
pub fn handover(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_handover"))
        .args(args)
        .current_dir(root())
        .env("RUST_LOG", "warn")
        .output()
        .expect("binary runs")
}

/// A test that cannot do its real check (a model or photograph missing)
/// says "skipped: why" on a developer's machine; under `.ci/run`, which
/// sets `HANDOVER_CI` and makes those files first, it fails instead.
pub fn skip(why: &str) {
    if std::env::var_os("HANDOVER_CI").is_some() {
        panic!("HANDOVER_CI is set and this test cannot do its check: {why}");
    }
    println!("skipped: {why}");
}

pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The default config turned to the scripted source, the fixture model it
/// pairs with and recorded vision verdicts (the default is the simulator,
/// the trained CNN and the detector).
pub fn scripted_toml() -> String {
    let text = handover::config::DEFAULT_CONFIG_TOML;
    let mut out = text.to_string();
    for (from, to) in [
        ("\nkind = \"sim\"\n", "\nkind = \"scripted\"\n".to_string()),
        (
            "\nmodel = \"models/torque_cnn.onnx\"\n",
            format!("\nmodel = \"{}\"\n", root().join("models/torque_fixture.onnx").display()),
        ),
    ] {
        assert_eq!(out.matches(from).count(), 1, "{from}");
        out = out.replacen(from, &to, 1);
    }
    // Scripted dumps carry recorded verdicts, not pixels.
    out.replace("\nverdicts = \"detector\"\n", "\nverdicts = \"ground-truth\"\n")
}

/// [`scripted_toml`] written to `dir/scripted.toml`.
pub fn scripted_config(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("scripted.toml");
    std::fs::write(&path, scripted_toml()).unwrap();
    path
}
