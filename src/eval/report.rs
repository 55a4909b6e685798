//! report.html: one self-contained file (inline SVG, no scripts, no
//! network) with the tables, the paper's numbers beside ours, the torque
//! CNN's confusion matrix, the release-latency histogram and per-trial
//! traces of torques and class probabilities with the release mark.

use std::fmt::Write;

use super::svg::{heat_map, histogram, LineChart};
use super::{Evaluation, Summary, Trial};
use crate::config::FusionMode;
use crate::domain::ActionClass;

/// Trials per action whose traces are drawn (the first of each).
const TRACES_PER_ACTION: usize = 3;

pub fn html(eval: &Evaluation, summary: &Summary) -> String {
    let mut s = String::new();
    s.push_str(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>handover evaluation</title><style>\
         body{font-family:sans-serif;margin:24px;max-width:1400px}table{border-collapse:collapse;margin:8px 0}\
         td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}th{background:#f4f4f4}\
         .fail{color:#b00;font-weight:bold}.grid{display:flex;flex-wrap:wrap;gap:8px}</style></head><body>",
    );
    let _ = write!(
        s,
        "<h1>Handover evaluation: {}</h1><p>{} trials, replayed by the controller in each mode and scored by the \
         paper's Table I (no-action, bump, push: success = no release; hold, pull, pull-up: success = \
         release). A release before the receiver's hand touched the object is <em>early</em>: the object was dropped, \
         unsafe and a failure in any trial. A release after contact but before the action began is counted \
         apart (<em>before action</em>) and stays a success where Table I asks for a release. Latencies are \
         signed, from the action's start (negative: the release came first); a release more than {:.0} ms \
         after the action began counts as late.</p>",
        esc(&summary.dump),
        summary.trials,
        summary.late_release_after_ms
    );
    s.push_str("<h2>Table III: success per mode, beside the paper</h2><table><tr><th>mode</th><th>trials</th><th>successes</th><th>rate</th><th>paper</th><th>unsafe releases</th><th>early</th><th>before action</th><th>missed</th><th>late</th><th>faults</th><th>median latency (ms)</th><th>p90 (ms)</th></tr>");
    for (m, r) in &summary.table_iii {
        let _ = write!(
            s,
            "<tr><td>{m}</td><td>{}</td><td>{}</td><td>{:.1}%</td><td>{}</td><td class=\"{}\">{}</td><td class=\"{}\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            r.trials,
            r.successes,
            r.rate * 100.0,
            r.paper_rate.map_or("-".into(), |p| format!("{:.0}%", p * 100.0)),
            if r.unsafe_releases > 0 { "fail" } else { "" },
            r.unsafe_releases,
            if r.early_releases > 0 { "fail" } else { "" },
            r.early_releases,
            r.before_action,
            r.missed_releases,
            r.late_releases,
            r.faults,
            opt(r.latency_ms.median),
            opt(r.latency_ms.p90)
        );
    }
    s.push_str("</table><h2>Table II: per action (successes / failures)</h2><table><tr><th>action</th><th>expected</th><th>trials</th>");
    let modes: Vec<&str> = summary.table_iii.keys().copied().collect();
    for m in &modes {
        let _ = write!(s, "<th>{m}</th>");
    }
    s.push_str("</tr>");
    for r in &summary.table_ii {
        let _ = write!(s, "<tr><td>{}</td><td>{}</td><td>{}</td>", r.action, r.expected, r.trials);
        for m in &modes {
            let (ok, bad) = r.modes.get(m).copied().unwrap_or((0, 0));
            let _ = write!(s, "<td class=\"{}\">{ok} / {bad}</td>", if bad > 0 { "fail" } else { "" });
        }
        s.push_str("</tr>");
    }
    s.push_str("</table>");
    if !summary.table_iv.is_empty() {
        s.push_str("<h2>Table IV: successes by the receiver's peak force and the object's mass</h2><table><tr><th>trials</th><th>bin</th><th>trials</th>");
        for m in &modes {
            let _ = write!(s, "<th>{m}</th>");
        }
        s.push_str("</tr>");
        for r in &summary.table_iv {
            let _ = write!(s, "<tr><td>{}</td><td>{}</td><td>{}</td>", r.group, esc(&r.bin), r.trials);
            for m in &modes {
                let ok = r.successes.get(m).copied().unwrap_or(0);
                let _ = write!(
                    s,
                    "<td class=\"{}\">{ok} / {}</td>",
                    if ok < r.trials { "fail" } else { "" },
                    r.trials
                );
            }
            s.push_str("</tr>");
        }
        s.push_str("</table>");
    }
    s.push_str("<div class=\"grid\">");
    let c = &summary.torque_confusion;
    s.push_str(&heat_map(
        &format!(
            "Torque CNN: true action vs its class 0.5-1.5 s into the action ({} without a verdict)",
            c.no_verdict
        ),
        &c.classes,
        &c.counts,
        "rows: true action",
        "columns: predicted",
    ));
    let fusion: Vec<f64> = eval
        .trials
        .iter()
        .filter(|t| t.action.is_receiving())
        .filter_map(|t| {
            t.results.iter().find(|(m, _)| *m == FusionMode::Fusion).and_then(|(_, r)| r.latency_ms)
        })
        .collect();
    let hi = fusion.iter().copied().fold(500.0, f64::max).ceil();
    // Releases before the action show left of zero, never clamped onto it.
    let lo = fusion.iter().copied().fold(0.0, f64::min).floor();
    s.push_str(&histogram(
        &format!("Release latency, fusion, {} releases", fusion.len()),
        "ms from the start of the receiving action to the release command (negative: before it)",
        &fusion,
        lo,
        hi,
        25,
    ));
    s.push_str("</div><h2>Per-trial traces</h2><p>The first trials of each action: joint torques (N·m) and the torque CNN's class probabilities, with the action's start and the release command marked.</p>");
    for a in ActionClass::ALL {
        for t in eval.trials.iter().filter(|t| t.action == a).take(TRACES_PER_ACTION) {
            trace(&mut s, t);
        }
    }
    s.push_str("</body></html>\n");
    s
}

fn trace(s: &mut String, t: &Trial) {
    let outcome: Vec<String> = t
        .results
        .iter()
        .map(|(m, r)| {
            let verdict = if r.early_release {
                "EARLY RELEASE"
            } else if r.success {
                "ok"
            } else {
                "FAILURE"
            };
            let at = r.latency_ms.map_or(String::new(), |l| format!(" ({l:+.0} ms)"));
            format!("{} {verdict}{at}", super::mode_name(*m))
        })
        .collect();
    let _ = write!(
        s,
        "<h3>trial {} ({}, {}): {}</h3><div class=\"grid\">",
        t.index,
        esc(&t.subject),
        t.action,
        outcome.join(", ")
    );
    let mut marks = vec![(t.trace.action_start_s, "action".to_string())];
    if let Some(c) = t.trace.contact_s {
        marks.push((c, "contact".to_string()));
    }
    if let Some(r) = t.trace.release_s {
        marks.push((r, "RELEASE".to_string()));
    }
    let torques = LineChart {
        title: "joint torques (N·m)",
        width: 460.0,
        height: 200.0,
        x_label: "s from the trial's start",
        y_range: None,
        series: (0..crate::domain::JOINTS)
            .map(|j| (format!("j{}", j + 1), t.trace.torques.iter().map(|(x, v)| (*x, v[j])).collect()))
            .collect(),
        marks: marks.clone(),
    };
    let probs = LineChart {
        title: "torque CNN class probabilities",
        width: 460.0,
        height: 200.0,
        x_label: "s from the trial's start (window end)",
        y_range: Some((0.0, 1.0)),
        series: ActionClass::ALL
            .iter()
            .enumerate()
            .map(|(k, c)| {
                (
                    c.name().to_string(),
                    t.trace.probabilities.iter().map(|(x, p)| (*x, f64::from(p[k]))).collect(),
                )
            })
            .collect(),
        marks,
    };
    s.push_str(&torques.render());
    s.push_str(&probs.render());
    s.push_str("</div>");
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.0}"))
}

fn esc(s: &str) -> std::borrow::Cow<'_, str> {
    quick_xml::escape::partial_escape(s)
}
