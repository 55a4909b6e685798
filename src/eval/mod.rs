//! `handover eval`: the paper's evaluation on any dump with trial
//! annotations. Every trial is replayed in each fusion mode (fusion,
//! torque-only, vision-only), scored by Table I (no-action, bump, push:
//! success = no release; hold, pull, pull-up: success = release) and
//! summarised as Tables II and III, with what the paper does not count:
//! unsafe releases, early releases (the hand opened before the receiver
//! touched the object: unsafe and a failure in every trial), releases after
//! contact but before the action, late and missed releases, and the signed
//! release latency.
//!
//! The replay is the lock-step runtime (`runtime::replay`), the same code path
//! as `handover replay`, so the figures are the controller's own. Output is
//! deterministic: the same dump gives a byte-identical summary.

pub mod report;
mod svg;

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

use serde::Serialize;

use crate::config::{Config, FusionMode};
use crate::domain::{ActionClass, JOINTS};
use crate::dump::file::{DumpError, DumpReader};
use crate::hand::Hand;
use crate::msgs::ros2::{JointState, RosMessage};
use crate::msgs::trial::TrialAnnotation;
use crate::runtime::decisions::{Decision, TrialTracker};
use crate::runtime::lockstep::Lockstep;
use crate::runtime::replay::{replay, ReplaySummary};
use crate::stats::percentile;
use crate::time::Timestamp;
use crate::torque::TorqueClassifier;
use crate::vision::VisionPipeline;

/// The paper's Table III success rates (180 trials each).
pub const PAPER_RATES: [(FusionMode, f64); 3] =
    [(FusionMode::TorqueOnly, 0.90), (FusionMode::VisionOnly, 0.79), (FusionMode::Fusion, 0.98)];

/// A release later than this after the action began is counted late.
pub const LATE_RELEASE_S: f64 = 1.0;

/// Where in the action the torque CNN's verdict for the confusion matrix is
/// read: the paper's window, 0.5 to 1.5 s into the action.
const CONFUSION_WINDOW_S: (f64, f64) = (0.5, 1.5);

pub fn mode_name(m: FusionMode) -> &'static str {
    match m {
        FusionMode::Fusion => "fusion",
        FusionMode::TorqueOnly => "torque-only",
        FusionMode::VisionOnly => "vision-only",
    }
}

/// One trial in one mode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialResult {
    pub released: bool,
    pub success: bool,
    /// Released in a no-action, bump or push trial, or early in any trial.
    pub unsafe_release: bool,
    /// Released before the receiver touched the object (the annotation's
    /// `contact_ns`, else the action's start).
    pub early_release: bool,
    /// Released after contact but before the receiving action began.
    pub before_action: bool,
    /// From the start of the receiver's action to the release command;
    /// negative when the release came first.
    pub latency_ms: Option<f64>,
    /// From the receiver's force onset (the annotation's `force_onset_ns`,
    /// where it has one) to the release command.
    pub after_force_onset_ms: Option<f64>,
    pub faults: u32,
}

/// What a trial's class probabilities did (from the fusion run), for the
/// report's traces and the confusion matrix.
#[derive(Clone, Debug, Default)]
pub struct TrialTrace {
    /// (seconds from the trial's start, probabilities in class order).
    pub probabilities: Vec<(f64, [f32; ActionClass::COUNT])>,
    /// (seconds from the trial's start, joint torques N·m).
    pub torques: Vec<(f64, [f64; JOINTS])>,
    pub release_s: Option<f64>,
    pub action_start_s: f64,
    pub contact_s: Option<f64>,
    /// The receiver's force onset, where the annotation says.
    pub force_onset_s: Option<f64>,
    pub len_s: f64,
}

#[derive(Clone, Debug)]
pub struct Trial {
    pub index: u32,
    pub subject: String,
    pub action: ActionClass,
    /// Per mode, in the order asked for.
    pub results: Vec<(FusionMode, TrialResult)>,
    /// The torque CNN's majority class in the paper's window.
    pub torque_class: Option<ActionClass>,
    pub trace: TrialTrace,
    /// The annotation's receiver peak force (N) and object mass (kg).
    pub peak_force_n: Option<f64>,
    pub object_mass_kg: Option<f64>,
}

impl Trial {
    /// Whether the trial went as Table I asks in `mode`.
    pub fn succeeded(&self, mode: FusionMode) -> bool {
        self.results.iter().any(|(m, r)| *m == mode && r.success)
    }
}

/// Everything `eval` found.
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub dump_name: String,
    pub modes: Vec<FusionMode>,
    pub trials: Vec<Trial>,
    /// Replay counts per mode: faults, torque samples rejected.
    pub faults: Vec<(FusionMode, u64)>,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Dump(#[from] DumpError),
    #[error("{file}: no trial annotations on {topic}: nothing to evaluate")]
    NoTrials { file: String, topic: String },
    #[error("{file}: the {mode} replay scored {got} trials of the {want} annotated")]
    Incomplete { file: String, mode: &'static str, got: usize, want: usize },
}

/// Replays `dump` once per mode. `parts` makes a fresh classifier, vision
/// pipeline (`None`: the dump's recorded verdicts) and hand for each;
/// `progress` is told how many modes are done.
pub fn evaluate<E: From<EvalError>>(
    config: &Config,
    dump: &Path,
    modes: &[FusionMode],
    mut parts: impl FnMut() -> Result<(TorqueClassifier, Option<VisionPipeline>, Box<dyn Hand>), E>,
    mut progress: impl FnMut(usize),
) -> Result<Evaluation, E> {
    let (annotations, torques) = read_trials(config, dump).map_err(EvalError::from)?;
    if annotations.is_empty() {
        let topic = config.topics.trial.clone();
        return Err(EvalError::NoTrials { file: dump.display().to_string(), topic }.into());
    }
    let mut trials: Vec<Trial> = annotations
        .iter()
        .map(|a| Trial {
            index: a.trial,
            subject: a.subject.clone(),
            action: a.action,
            results: Vec::new(),
            torque_class: None,
            peak_force_n: a.peak_force_n,
            object_mass_kg: a.object_mass_kg,
            trace: TrialTrace {
                action_start_s: ns_s(a.action_start_ns.saturating_sub(a.start_ns)),
                contact_s: a.contact_ns.map(|c| ns_s(c.saturating_sub(a.start_ns))),
                force_onset_s: a.force_onset_ns.map(|f| ns_s(f.saturating_sub(a.start_ns))),
                len_s: ns_s(a.end_ns.saturating_sub(a.start_ns)),
                ..TrialTrace::default()
            },
        })
        .collect();
    let by_index: BTreeMap<u32, usize> = trials.iter().enumerate().map(|(i, t)| (t.index, i)).collect();
    for (i, samples) in torques.into_iter().enumerate() {
        trials[i].trace.torques = samples;
    }
    let mut faults = Vec::new();
    for (done, &mode) in modes.iter().enumerate() {
        let mut c = config.clone();
        c.runtime.mode = mode;
        let decisions: Arc<Mutex<Vec<Decision>>> = Arc::default();
        let sink = decisions.clone();
        let (classifier, mut vision, hand) = parts()?;
        let summary: ReplaySummary = replay(&c, dump, false, vision.as_mut(), |start| {
            let sink = Box::new(move |d: &Decision| {
                if let Ok(mut v) = sink.lock() {
                    v.push(*d);
                }
            });
            Lockstep::new(&c, classifier, hand, start, sink)
        })
        .map_err(EvalError::from)?;
        let decisions = std::mem::take(&mut *decisions.lock().unwrap_or_else(|e| e.into_inner()));
        let mut tracker = TrialTracker::default();
        for d in &decisions {
            tracker.observe(d);
        }
        tracker.finish_at(Timestamp::from_nanos(summary.last_ns + c.torque.period_ns()));
        let mut scored = 0;
        for o in tracker.scored() {
            let Some(&i) = by_index.get(&o.trial) else { continue };
            scored += 1;
            let tr = &trials[i].trace;
            // The onset's offset from the action's start, in whole ms as the latency.
            let onset_ms = tr.force_onset_s.map(|f| (f - tr.action_start_s) * 1e3);
            let latency_ms = o.latency_s.map(|s| (s * 1e4).round() / 10.0);
            trials[i].results.push((
                mode,
                TrialResult {
                    released: o.released,
                    success: o.success(),
                    unsafe_release: o.unsafe_release(),
                    early_release: o.early,
                    before_action: o.before_action(),
                    latency_ms,
                    after_force_onset_ms: latency_ms
                        .zip(onset_ms)
                        .map(|(l, on)| ((l - on) * 10.0).round() / 10.0),
                    faults: o.faults,
                },
            ));
        }
        if scored != trials.len() {
            return Err(EvalError::Incomplete {
                file: dump.display().to_string(),
                mode: mode_name(mode),
                got: scored,
                want: trials.len(),
            }
            .into());
        }
        faults.push((mode, summary.report.faults));
        if done == 0 || mode == FusionMode::Fusion {
            attach_traces(&mut trials, &annotations, &decisions);
        }
        progress(done + 1);
    }
    let dump_name =
        dump.file_name().map_or_else(|| dump.display().to_string(), |n| n.to_string_lossy().into());
    Ok(Evaluation { dump_name, modes: modes.to_vec(), trials, faults })
}

fn ns_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// The trial annotations, and each trial's torque samples, from the dump.
#[allow(clippy::type_complexity)]
fn read_trials(
    config: &Config,
    dump: &Path,
) -> Result<(Vec<TrialAnnotation>, Vec<Vec<(f64, [f64; JOINTS])>>), DumpError> {
    let reader = DumpReader::open(dump)?;
    let mut annotations: Vec<TrialAnnotation> = Vec::new();
    let mut samples: Vec<(u64, [f64; JOINTS])> = Vec::new();
    let format = |m: &crate::dump::file::DumpMessage, why: String| DumpError::Format {
        file: dump.to_path_buf(),
        message: format!("topic {}, message {}: {why}", m.topic(), m.index),
    };
    for m in reader.messages()? {
        let m = match m {
            Ok(m) => m,
            Err(DumpError::Truncated { .. }) => break,
            Err(e) => return Err(e),
        };
        if m.topic() == config.topics.trial {
            annotations.push(TrialAnnotation::from_cdr(&m.data).map_err(|e| format(&m, e))?);
        } else if m.topic() == config.topics.joint_states {
            let js: JointState = RosMessage::decode(&m.data).map_err(|e| format(&m, e.to_string()))?;
            if let Ok(r) = js.joints_by_name(&config.torque.joint_names) {
                samples.push((m.log_time_ns, r.torques_nm));
            }
        }
    }
    let per_trial = annotations
        .iter()
        .map(|a| {
            let lo = samples.partition_point(|(t, _)| *t < a.start_ns);
            let hi = samples.partition_point(|(t, _)| *t < a.end_ns);
            samples[lo..hi].iter().map(|(t, v)| (ns_s(t - a.start_ns), *v)).collect()
        })
        .collect();
    Ok((annotations, per_trial))
}

/// Class probabilities and the release mark per trial, and the torque
/// CNN's class in the paper's window.
fn attach_traces(trials: &mut [Trial], annotations: &[TrialAnnotation], decisions: &[Decision]) {
    // Decisions carry runtime time = log time in a replay.
    let starts: Vec<u64> = annotations.iter().map(|a| a.start_ns).collect();
    let trial_of = |ns: u64| -> Option<usize> {
        let i = starts.partition_point(|&s| s <= ns).checked_sub(1)?;
        (ns < annotations[i].end_ns).then_some(i)
    };
    for t in trials.iter_mut() {
        t.trace.probabilities.clear();
        t.trace.release_s = None;
    }
    for d in decisions {
        let ns = d.at().as_nanos();
        let Some(i) = trial_of(ns) else { continue };
        let rel = ns_s(ns - annotations[i].start_ns);
        match d {
            Decision::Verdict(v) => {
                let p = ActionClass::ALL.map(|c| v.probability(c));
                trials[i].trace.probabilities.push((rel, p));
            }
            Decision::Command { command: crate::domain::HandCommand::Release, .. } => {
                trials[i].trace.release_s.get_or_insert(rel);
            }
            _ => {}
        }
    }
    for t in trials.iter_mut() {
        let (lo, hi) =
            (t.trace.action_start_s + CONFUSION_WINDOW_S.0, t.trace.action_start_s + CONFUSION_WINDOW_S.1);
        let mut votes = [0u32; ActionClass::COUNT];
        for (s, p) in &t.trace.probabilities {
            if (lo..=hi).contains(s) {
                let best = (0..ActionClass::COUNT).max_by(|&a, &b| p[a].total_cmp(&p[b])).unwrap_or(0);
                votes[best] += 1;
            }
        }
        let top = (0..ActionClass::COUNT).max_by_key(|&c| (votes[c], std::cmp::Reverse(c))).unwrap_or(0);
        t.torque_class = (votes[top] > 0).then(|| ActionClass::ALL[top]);
    }
}

/// Per-mode totals (Table III and beyond).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModeSummary {
    pub trials: usize,
    pub successes: usize,
    pub rate: f64,
    pub paper_rate: Option<f64>,
    /// Every release Table I forbids, and every early one.
    pub unsafe_releases: usize,
    /// Releases before the receiver touched the object (inside `unsafe_releases`).
    pub early_releases: usize,
    /// Releases after contact but before the receiving action began.
    pub before_action: usize,
    pub missed_releases: usize,
    pub late_releases: usize,
    pub faults: u64,
    pub latency_ms: LatencySummary,
    /// Receiving trials' releases timed from the receiver's force onset
    /// (those whose annotation has one).
    pub after_force_onset_ms: LatencySummary,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LatencySummary {
    pub releases: usize,
    /// Signed: negative when the release came before the action.
    pub min: Option<f64>,
    pub median: Option<f64>,
    pub p90: Option<f64>,
    pub max: Option<f64>,
}

impl LatencySummary {
    /// Of latencies sorted ascending.
    fn of(sorted: &[f64]) -> LatencySummary {
        LatencySummary {
            releases: sorted.len(),
            min: sorted.first().copied(),
            median: percentile(sorted, 0.5),
            p90: percentile(sorted, 0.9),
            max: sorted.last().copied(),
        }
    }
}

/// One row of Table IV: the trials of one group in one bin, successes per mode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BinRow {
    pub group: &'static str,
    pub bin: String,
    pub trials: usize,
    pub successes: BTreeMap<&'static str, usize>,
}

/// A group of Table IV: which trials, by what, and the bins' lower edges.
struct BinGroup {
    name: &'static str,
    member: fn(&Trial) -> bool,
    value: fn(&Trial) -> Option<f64>,
    unit: &'static str,
    edges: [f64; 3],
}

const TABLE_IV: [BinGroup; 5] = [
    BinGroup {
        name: "receiving, peak force",
        member: |t| t.action.is_receiving(),
        value: |t| t.peak_force_n,
        unit: "N",
        edges: [0.0, 2.0, 5.0],
    },
    BinGroup {
        name: "holds, peak force",
        member: |t| t.action == ActionClass::Hold,
        value: |t| t.peak_force_n,
        unit: "N",
        edges: [0.0, 2.0, 5.0],
    },
    BinGroup {
        name: "bumps, peak force",
        member: |t| t.action == ActionClass::Bump,
        value: |t| t.peak_force_n,
        unit: "N",
        edges: [0.0, 10.0, 20.0],
    },
    BinGroup {
        name: "receiving, object mass",
        member: |t| t.action.is_receiving(),
        value: |t| t.object_mass_kg,
        unit: "kg",
        edges: [0.0, 0.4, 0.7],
    },
    // A heavy object's bump swings its torques more, and a heavy object's
    // noise is what read as a hold before the share of the weight.
    BinGroup {
        name: "bumps, object mass",
        member: |t| t.action == ActionClass::Bump,
        value: |t| t.object_mass_kg,
        unit: "kg",
        edges: [0.0, 0.4, 0.7],
    },
];

/// One row of Table II.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ActionRow {
    pub action: &'static str,
    pub expected: &'static str,
    pub trials: usize,
    /// mode -> (successes, failures)
    pub modes: BTreeMap<&'static str, (usize, usize)>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub dump: String,
    pub trials: usize,
    pub late_release_after_ms: f64,
    pub table_ii: Vec<ActionRow>,
    pub table_iii: BTreeMap<&'static str, ModeSummary>,
    /// Successes by the receiver's peak force and the object's mass, where
    /// the dump annotates them (empty otherwise).
    pub table_iv: Vec<BinRow>,
    pub torque_confusion: Confusion,
    pub per_trial: Vec<TrialSummary>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Confusion {
    pub classes: Vec<&'static str>,
    /// rows: true action, columns: the CNN's class in the paper's window.
    pub counts: Vec<Vec<usize>>,
    pub no_verdict: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialSummary {
    pub trial: u32,
    pub subject: String,
    pub action: &'static str,
    pub torque_class: Option<&'static str>,
    pub modes: BTreeMap<&'static str, TrialResult>,
}

impl Evaluation {
    pub fn summary(&self) -> Summary {
        let mut table_iii = BTreeMap::new();
        for &mode in &self.modes {
            let results: Vec<(&Trial, &TrialResult)> = self
                .trials
                .iter()
                .filter_map(|t| t.results.iter().find(|(m, _)| *m == mode).map(|(_, r)| (t, r)))
                .collect();
            let successes = results.iter().filter(|(_, r)| r.success).count();
            // A latency of the receiving trials' releases.
            let receiving = |of: fn(&TrialResult) -> Option<f64>| {
                let mut ms: Vec<f64> = results
                    .iter()
                    .filter(|(t, _)| t.action.is_receiving())
                    .filter_map(|(_, r)| of(r))
                    .collect();
                ms.sort_by(f64::total_cmp);
                LatencySummary::of(&ms)
            };
            table_iii.insert(
                mode_name(mode),
                ModeSummary {
                    trials: results.len(),
                    successes,
                    rate: if results.is_empty() { 0.0 } else { successes as f64 / results.len() as f64 },
                    paper_rate: PAPER_RATES.iter().find(|(m, _)| *m == mode).map(|(_, r)| *r),
                    unsafe_releases: results.iter().filter(|(_, r)| r.unsafe_release).count(),
                    early_releases: results.iter().filter(|(_, r)| r.early_release).count(),
                    before_action: results.iter().filter(|(_, r)| r.before_action).count(),
                    missed_releases: results
                        .iter()
                        .filter(|(t, r)| t.action.is_receiving() && !r.released)
                        .count(),
                    late_releases: results
                        .iter()
                        .filter(|(t, r)| {
                            t.action.is_receiving() && r.latency_ms.is_some_and(|l| l > LATE_RELEASE_S * 1e3)
                        })
                        .count(),
                    faults: self.faults.iter().find(|(m, _)| *m == mode).map_or(0, |(_, f)| *f),
                    latency_ms: receiving(|r| r.latency_ms),
                    after_force_onset_ms: receiving(|r| r.after_force_onset_ms),
                },
            );
        }
        let table_ii = ActionClass::ALL
            .iter()
            .map(|&a| {
                let of: Vec<&Trial> = self.trials.iter().filter(|t| t.action == a).collect();
                let modes = self
                    .modes
                    .iter()
                    .map(|&m| {
                        let ok = of.iter().filter(|t| t.succeeded(m)).count();
                        (mode_name(m), (ok, of.len() - ok))
                    })
                    .collect();
                ActionRow {
                    action: a.name(),
                    expected: if a.is_receiving() { "release" } else { "hold" },
                    trials: of.len(),
                    modes,
                }
            })
            .collect();
        let mut counts = vec![vec![0; ActionClass::COUNT]; ActionClass::COUNT];
        let mut no_verdict = 0;
        for t in &self.trials {
            match t.torque_class {
                Some(c) => counts[t.action.index()][c.index()] += 1,
                None => no_verdict += 1,
            }
        }
        Summary {
            dump: self.dump_name.clone(),
            trials: self.trials.len(),
            late_release_after_ms: LATE_RELEASE_S * 1e3,
            table_ii,
            table_iii,
            table_iv: self.table_iv(),
            torque_confusion: Confusion {
                classes: ActionClass::ALL.iter().map(|c| c.name()).collect(),
                counts,
                no_verdict,
            },
            per_trial: self
                .trials
                .iter()
                .map(|t| TrialSummary {
                    trial: t.index,
                    subject: t.subject.clone(),
                    action: t.action.name(),
                    torque_class: t.torque_class.map(|c| c.name()),
                    modes: t.results.iter().map(|(m, r)| (mode_name(*m), r.clone())).collect(),
                })
                .collect(),
        }
    }
}

impl Evaluation {
    fn table_iv(&self) -> Vec<BinRow> {
        let mut rows = Vec::new();
        for g in &TABLE_IV {
            for (k, &lo) in g.edges.iter().enumerate() {
                let hi = g.edges.get(k + 1).copied().unwrap_or(f64::INFINITY);
                let of: Vec<&Trial> = self
                    .trials
                    .iter()
                    .filter(|t| (g.member)(t) && (g.value)(t).is_some_and(|v| v >= lo && v < hi))
                    .collect();
                if of.is_empty() {
                    continue;
                }
                let unit = g.unit;
                let bin =
                    if hi.is_finite() { format!("{lo}-{hi} {unit}") } else { format!(">= {lo} {unit}") };
                let successes = self
                    .modes
                    .iter()
                    .map(|&m| (mode_name(m), of.iter().filter(|t| t.succeeded(m)).count()))
                    .collect();
                rows.push(BinRow { group: g.name, bin, trials: of.len(), successes });
            }
        }
        rows
    }
}

impl Summary {
    /// Tables II, III and (where annotated) IV as text, the paper's figures beside ours.
    pub fn tables(&self) -> String {
        let modes: Vec<&str> = self.table_iii.keys().copied().collect();
        let mut out = String::new();
        out.push_str("Table II: trials per action (successes / failures)\n");
        out.push_str(&format!("{:<10} {:>8} {:>7}", "action", "expected", "trials"));
        for m in &modes {
            out.push_str(&format!(" {m:>13}"));
        }
        out.push('\n');
        for r in &self.table_ii {
            out.push_str(&format!("{:<10} {:>8} {:>7}", r.action, r.expected, r.trials));
            for m in &modes {
                let (ok, bad) = r.modes.get(m).copied().unwrap_or((0, 0));
                out.push_str(&format!(" {:>13}", format!("{ok} / {bad}")));
            }
            out.push('\n');
        }
        out.push_str("\nTable III: success per mode\n");
        out.push_str(&format!(
            "{:<12} {:>6} {:>9} {:>7} {:>7} {:>7} {:>6} {:>7} {:>7} {:>5} {:>12} {:>17}\n",
            "mode",
            "trials",
            "successes",
            "rate",
            "paper",
            "unsafe",
            "early",
            "before",
            "missed",
            "late",
            "median ms",
            "onset p50/p90 ms"
        ));
        for (m, s) in &self.table_iii {
            out.push_str(&format!(
                "{:<12} {:>6} {:>9} {:>6.1}% {:>7} {:>7} {:>6} {:>7} {:>7} {:>5} {:>12} {:>17}\n",
                m,
                s.trials,
                s.successes,
                s.rate * 100.0,
                s.paper_rate.map_or("-".to_string(), |r| format!("{:.0}%", r * 100.0)),
                s.unsafe_releases,
                s.early_releases,
                s.before_action,
                s.missed_releases,
                s.late_releases,
                s.latency_ms.median.map_or("-".to_string(), |l| format!("{l:.0}")),
                match (s.after_force_onset_ms.median, s.after_force_onset_ms.p90) {
                    (Some(a), Some(b)) => format!("{a:.0} / {b:.0}"),
                    _ => "-".to_string(),
                },
            ));
        }
        out.push_str(
            "unsafe: releases in no-action, bump or push trials, early ones and any after a trial's end; early: \
             before the receiver touched the object (a dropped object, a failure in any trial); before: after \
             contact, before the action began (a success where Table I asks for a release); latency signed, \
             from the action's start; \
             onset: receiving trials' releases from the receiver's force onset, where the dump annotates it\n",
        );
        if !self.table_iv.is_empty() {
            out.push_str("\nTable IV: successes by the receiver's peak force and the object's mass\n");
            out.push_str(&format!("{:<24} {:>10} {:>7}", "trials", "bin", "trials"));
            for m in &modes {
                out.push_str(&format!(" {m:>13}"));
            }
            out.push('\n');
            for r in &self.table_iv {
                out.push_str(&format!("{:<24} {:>10} {:>7}", r.group, r.bin, r.trials));
                for m in &modes {
                    let ok = r.successes.get(m).copied().unwrap_or(0);
                    let pct = 100.0 * ok as f64 / r.trials as f64;
                    out.push_str(&format!(" {:>13}", format!("{ok} ({pct:.0}%)")));
                }
                out.push('\n');
            }
            out.push_str(
                "the peak force and mass as the dump's trial annotations give them; success as in Table II\n",
            );
        }
        out
    }
}

#[cfg(test)]
mod tests;
