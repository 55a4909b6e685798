//! tract's time per inference for each shipped model, on one core, as the
//! controller runs it (optimised plan, one kept state): the Rust half of
//! `interop/engine_ratio.py`, which times ONNX Runtime on the same files and
//! inputs in the same run and prints the ratio.
//!
//! Run: `cargo bench --bench engines [-- MODEL.onnx ...]` (default: the two
//! shipped models). The input shape comes from the model's card
//! (`MODEL.json`, `input.shape`); the input is `x[i] = (i mod 251) / 251 -
//! 0.5`, which the Python side builds the same way. `ENGINES_RUNS` sets the
//! timed runs per model (default 300). One JSON line per model on stdout.

use std::path::{Path, PathBuf};
use std::time::Instant;

use tract_onnx::prelude::*;

fn input_shape(model: &Path) -> Result<Vec<usize>, String> {
    let card = model.with_extension("json");
    let text = std::fs::read_to_string(&card).map_err(|e| format!("{}: {e}", card.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", card.display()))?;
    v["input"]["shape"]
        .as_array()
        .and_then(|a| a.iter().map(|d| d.as_u64().map(|d| d as usize)).collect::<Option<Vec<_>>>())
        .ok_or_else(|| format!("{}: no input.shape", card.display()))
}

fn time_model(model: &Path, runs: usize) -> Result<String, String> {
    let shape = input_shape(model)?;
    let err = |e: TractError| format!("{}: {e:#}", model.display());
    let plan = tract_onnx::onnx()
        .model_for_path(model)
        .and_then(|m| m.with_input_fact(0, f32::fact(&shape).into()))
        .and_then(|m| m.into_optimized())
        .and_then(|m| m.into_runnable())
        .map_err(err)?;
    let mut state = TypedSimpleState::new(&plan).map_err(err)?;
    let n: usize = shape.iter().product();
    let data: Vec<f32> = (0..n).map(|i| (i % 251) as f32 / 251.0 - 0.5).collect();
    let input: Tensor =
        tract_ndarray::Array::from_shape_vec(shape.clone(), data).map_err(|e| e.to_string())?.into();
    let mut times = Vec::with_capacity(runs);
    for i in 0..runs + 30 {
        let x: TValue = input.clone().into();
        let t0 = Instant::now();
        let out = state.run(tvec!(x)).map_err(err)?;
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        std::hint::black_box(out);
        if i >= 30 {
            times.push(dt);
        }
    }
    let times = handover::stats::sorted(times);
    let q = |p: f64| handover::stats::percentile(&times, p).unwrap_or(f64::NAN);
    Ok(format!(
        "{{\"engine\":\"tract\",\"model\":{:?},\"input_shape\":{shape:?},\"runs\":{runs},\"p50_ms\":{:.4},\"p99_ms\":{:.4}}}",
        model.display().to_string(),
        q(0.5),
        q(0.99)
    ))
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // `cargo bench` passes `--bench`; anything else not starting with '-' is a model.
    let mut models: Vec<PathBuf> =
        std::env::args().skip(1).filter(|a| !a.starts_with('-')).map(PathBuf::from).collect();
    if models.is_empty() {
        models =
            ["models/torque_cnn.onnx", "models/fingertip_ssd.onnx"].iter().map(|m| root.join(m)).collect();
    }
    let runs = std::env::var("ENGINES_RUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(300usize).max(1);
    let mut failed = false;
    for m in &models {
        match time_model(m, runs) {
            Ok(line) => println!("{line}"),
            Err(e) => {
                eprintln!("engines: {e}");
                failed = true;
            }
        }
    }
    if failed {
        std::process::exit(1);
    }
}
