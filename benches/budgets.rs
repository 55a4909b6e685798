//! Checks the short benchmark run of `benches/ci.sh` against
//! `benches/budgets.toml`: prints one row per stage (measured median,
//! budget, limit = budget x factor) and exits 1 when any stage is past its
//! limit or was not measured. Over budget but under the limit is printed as
//! a warning only: CI machines are noisy. The keys `[warn_only]` lists are
//! printed against their budgets but never fail (a figure the machine sets
//! more than our code: CI judges the share our code adds instead).
//!
//! Given several runs (`ci.sh` adds one, up to three, while a stage is past
//! its limit), each stage is judged on its best run, the lowest figure (every
//! budget is an upper bound), and the table shows each run's figure.
//!
//! Run: `cargo bench --bench budgets -- DIR [DIR ...]` (each DIR holds
//! vision_latency.json, latency.json and kortex_poll.json; criterion's
//! estimates are read from DIR/criterion, or else from $CRITERION_HOME or
//! target/criterion).

use std::path::{Path, PathBuf};

use serde_json::Value;

fn read_json(p: &Path) -> Result<Value, String> {
    let text = std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))
}

/// A dotted path into a JSON value (`accelerated.release_latency.p99_us`).
fn at<'a>(v: &'a Value, path: &str) -> Option<&'a Value> {
    path.split('.').try_fold(v, |v, k| v.get(k))
}

/// One stage's figure in one run, in the budget's unit; None when that run
/// did not measure it.
fn measure(section: &str, key: &str, dir: &Path, criterion_dir: &Path) -> Option<f64> {
    match section {
        // criterion reports nanoseconds; budgets are microseconds
        "criterion_us" => read_json(&criterion_dir.join(key).join("new/estimates.json"))
            .ok()
            .and_then(|v| at(&v, "median.point_estimate").and_then(Value::as_f64))
            .map(|ns| ns / 1e3),
        "vision_path" => {
            read_json(&dir.join("vision_latency.json")).ok().and_then(|v| v.get(key).and_then(Value::as_f64))
        }
        "latency" => {
            read_json(&dir.join("latency.json")).ok().and_then(|v| at(&v, key).and_then(Value::as_f64))
        }
        "kortex" => {
            read_json(&dir.join("kortex_poll.json")).ok().and_then(|v| v.get(key).and_then(Value::as_f64))
        }
        _ => None,
    }
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut dirs: Vec<PathBuf> =
        std::env::args().skip(1).filter(|a| !a.starts_with('-')).map(PathBuf::from).collect();
    if dirs.is_empty() {
        dirs.push(root.join("target/bench-ci/run-1"));
    }
    let budgets_path = root.join("benches/budgets.toml");
    let budgets: toml::Table = match std::fs::read_to_string(&budgets_path)
        .map_err(|e| e.to_string())
        .and_then(|t| t.parse::<toml::Table>().map_err(|e| e.to_string()))
    {
        Ok(b) => b,
        Err(e) => {
            eprintln!("budgets: {}: {e}", budgets_path.display());
            std::process::exit(1);
        }
    };
    let factor = budgets.get("factor").and_then(|v| v.as_float()).unwrap_or(3.0);
    let fallback_criterion = std::env::var_os("CRITERION_HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("target/criterion"));
    let criterion_dir = |dir: &Path| {
        let own = dir.join("criterion");
        if own.is_dir() {
            own
        } else {
            fallback_criterion.clone()
        }
    };

    let warn_only: Vec<&str> = budgets
        .get("warn_only")
        .and_then(|w| w.get("keys"))
        .and_then(|k| k.as_array())
        .map(|keys| keys.iter().filter_map(|k| k.as_str()).collect())
        .unwrap_or_default();
    // (section, key, each run's figure, budget)
    let mut rows: Vec<(String, String, Vec<Option<f64>>, f64)> = Vec::new();
    let num = |v: &toml::Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
    let sections = budgets.iter().filter(|(k, _)| k.as_str() != "warn_only");
    for (section, table) in sections.filter_map(|(k, v)| v.as_table().map(|t| (k, t))) {
        for (key, budget) in table {
            let Some(budget) = num(budget) else { continue };
            let runs = dirs.iter().map(|dir| measure(section, key, dir, &criterion_dir(dir))).collect();
            rows.push((section.clone(), key.clone(), runs, budget));
        }
    }
    println!(
        "{:<58} {:>12} {:>10} {:>10}  status   (budget x {factor} = limit)",
        "stage", "measured", "budget", "limit"
    );
    let mut failed = 0;
    for (section, key, runs, budget) in &rows {
        let limit = budget * factor;
        let measured = runs.iter().flatten().copied().reduce(f64::min);
        let name = format!("{section}.{key}");
        let status = match measured {
            None => {
                failed += 1;
                "FAIL (not measured)"
            }
            Some(m) if m > limit && warn_only.contains(&name.as_str()) => "over the limit (warn only)",
            Some(m) if m > limit => {
                failed += 1;
                "FAIL"
            }
            Some(m) if m > *budget => "over budget",
            Some(_) => "ok",
        };
        let shown = measured.map_or("-".to_string(), |m| format!("{m:.3}"));
        let each = if runs.len() > 1 {
            let figures: Vec<String> =
                runs.iter().map(|r| r.map_or("-".to_string(), |m| format!("{m:.3}"))).collect();
            format!("  (runs: {})", figures.join(", "))
        } else {
            String::new()
        };
        println!("{name:<58} {shown:>12} {budget:>10.3} {limit:>10.3}  {status}{each}");
    }
    for key in &warn_only {
        if !rows.iter().any(|(section, k, ..)| format!("{section}.{k}") == *key) {
            failed += 1;
            eprintln!("budgets: [warn_only] names {key}, which no budget states");
        }
    }
    if rows.is_empty() {
        eprintln!("budgets: {} states no budget", budgets_path.display());
        std::process::exit(1);
    }
    if failed > 0 {
        eprintln!("budgets: {failed} stage(s) past the limit or not measured");
        std::process::exit(1);
    }
}
