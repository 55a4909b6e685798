//! Per-node time of an ONNX model in tract, one core: where a plan spends its time.
//! Run: `cargo run --release --example onnx_profile -- MODEL.onnx 1,3,180,320 [RUNS]`.

use std::collections::BTreeMap;
use std::time::Instant;

use anyhow::{bail, Context};
use tract_onnx::prelude::*;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: onnx_profile MODEL.onnx N,C,H,W [RUNS]";
    let (Some(path), Some(shape)) = (args.get(1), args.get(2)) else { bail!(usage) };
    let shape: Vec<usize> = shape.split(',').map(|s| s.parse()).collect::<Result<_, _>>().context(usage)?;
    let runs: usize = args.get(3).map(|s| s.parse()).transpose().context(usage)?.unwrap_or(200).max(1);
    let model = tract_onnx::onnx()
        .model_for_path(path)?
        .with_input_fact(0, f32::fact(&shape).into())?
        .into_optimized()?;
    let plan = model.into_runnable()?;
    let mut state = TypedSimpleState::new(&plan)?;
    let n: usize = shape.iter().product();
    let input: Tensor = tract_ndarray::Array::from_shape_vec(
        shape.clone(),
        (0..n).map(|i| ((i % 251) as f32) / 251.0 - 0.5).collect(),
    )?
    .into();
    let mut per_node: BTreeMap<usize, (String, String, f64)> = BTreeMap::new();
    let mut totals = Vec::new();
    for r in 0..runs + 20 {
        let t0 = Instant::now();
        let mut times: Vec<(usize, String, String, f64)> = Vec::new();
        state.run_plan_with_eval(tvec!(input.clone().into()), |ctx, st, node, inp| {
            let t = Instant::now();
            let out = tract_onnx::tract_core::plan::eval(ctx, st, node, inp);
            times.push((
                node.id,
                node.op().name().to_string(),
                node.name.to_string(),
                t.elapsed().as_secs_f64(),
            ));
            out
        })?;
        let total = t0.elapsed().as_secs_f64();
        if r >= 20 {
            totals.push(total);
            for (id, op, name, t) in times {
                let e = per_node.entry(id).or_insert((op, name, 0.0));
                e.2 += t;
            }
        }
    }
    totals.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("median total {:.3} ms over {runs} runs", totals[runs / 2] * 1e3);
    let mut by_op: BTreeMap<String, f64> = BTreeMap::new();
    let mut rows: Vec<_> = per_node.into_iter().collect();
    for (_, (op, _, t)) in &rows {
        *by_op.entry(op.clone()).or_default() += t / runs as f64;
    }
    rows.sort_by(|a, b| b.1 .2.partial_cmp(&a.1 .2).unwrap());
    for (id, (op, name, t)) in rows.iter().take(25) {
        println!("{:8.3} ms  #{id:<4} {op:<24} {name}", t / runs as f64 * 1e3);
    }
    println!("by op:");
    let mut ops: Vec<_> = by_op.into_iter().collect();
    ops.sort_by(|a, b| b.1.partial_cmp(&a.1).unwrap());
    for (op, t) in ops {
        println!("{:8.3} ms  {op}", t * 1e3);
    }
    Ok(())
}
