//! Labelled torque windows for training the torque CNN. Two kinds:
//!
//! * `paper`: one 1-s window per trial, placed where the receiver acts, as
//!   the paper's data set (one-second windows per action).
//! * `context`: windows every `CONTEXT_STRIDE` samples through the whole
//!   trial (before, during and after the action), each labelled by the force
//!   it contains, because live the classifier sees every window, not only
//!   the tidy ones. A window holding no receiver force is `no-action`; one
//!   holding at least `MIN_ACTIVE_SAMPLES` samples of a sustained action
//!   (pull, pull-up, push, hold) is that action; any sample of a bump's
//!   impulse makes it `bump`; in between (a few samples of onset) is
//!   ambiguous and left out.
//!
//! Each window holds what the controller's model reads: the feature rows of
//! `torque::features` (the receiver's wrench at the object), computed by the
//! same code from the trial's samples with a baseline taken at the trial's
//! start, as live; or, without a feature configuration, the raw torques.
//! Trials whose still arm fails the calibration check give no windows (the
//! controller would hold): they are counted.
//!
//! Written as `windows.npy` (float32, shape [N, 7, window], joint-major like
//! the model's input) and `labels.csv`.

use std::io::Write;
use std::path::Path;

use crate::domain::{ActionClass, TorqueSample, JOINTS};
use crate::rng::SplitMix64;
use crate::sim::session::{Session, Trial};
use crate::sim::SimError;
use crate::time::Timestamp;
use crate::torque::features::{FeatureConfig, FeatureStage};

/// Samples of a sustained action a window needs to carry its label (0.15 s
/// at 40 Hz): early enough to release promptly, late enough to see a trend.
pub const MIN_ACTIVE_SAMPLES: usize = 6;
/// Context windows are cut every this many samples.
pub const CONTEXT_STRIDE: usize = 4;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Paper,
    Context,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Paper => "paper",
            Kind::Context => "context",
        }
    }
}

/// One labelled window.
#[derive(Clone, Debug, PartialEq)]
pub struct Window {
    pub kind: Kind,
    pub trial: u32,
    pub subject: String,
    /// What the receiver does in the trial.
    pub action: ActionClass,
    /// What the window shows (the training label).
    pub label: ActionClass,
    /// Time of the window's last sample (s from the session start).
    pub end_s: f64,
    /// Joint-major: `torques[j * len + k]`.
    pub torques: Vec<f32>,
}

/// The sample indices (on the session's grid) during which the trial's
/// receiver applies the action's force.
fn active_samples(tr: &Trial, period: f64) -> std::ops::RangeInclusive<u64> {
    let start = tr.start_s + tr.timeline.action_start_s();
    let end = (start + tr.profile.duration_s).min(tr.start_s + tr.timeline.len_s());
    (start / period).ceil() as u64..=((end / period).floor() as u64)
}

/// The label of the window ending at sample `end` within trial `tr`, or
/// `None` when it is ambiguous.
fn label(tr: &Trial, end: u64, len: usize, period: f64) -> Option<ActionClass> {
    if tr.action == ActionClass::NoAction {
        return Some(ActionClass::NoAction);
    }
    let first = end + 1 - len as u64;
    let active = active_samples(tr, period);
    let overlap = (end.min(*active.end()) + 1).saturating_sub(first.max(*active.start()));
    match (tr.action, overlap) {
        (_, 0) => Some(ActionClass::NoAction),
        (ActionClass::Bump, _) => Some(ActionClass::Bump),
        (a, n) if n as usize >= MIN_ACTIVE_SAMPLES => Some(a),
        _ => None,
    }
}

/// Cuts the windows of `session`: per trial, one `paper` window ending at a
/// seeded time 0.5 to 1.5 s into the action (0.2 to 0.9 s for a bump, so the
/// impulse is inside), then `context` windows every `CONTEXT_STRIDE` samples
/// whose samples all lie in that trial. All on the session's sample grid,
/// so windows hold exactly the samples a live stream would have delivered.
pub fn cut(
    session: &Session,
    rate_hz: f64,
    len: usize,
    seed: u64,
    features: Option<&FeatureConfig>,
) -> Result<Cut, SimError> {
    let period = 1.0 / rate_hz;
    let mut r = SplitMix64::new(seed);
    let mut out = Vec::new();
    let mut refused = 0;
    let mut stream: Vec<[f64; JOINTS]> = Vec::new();
    let mut stage = features.map(|f| FeatureStage::new(*f));
    for tr in &session.trials {
        let first_sample = (tr.start_s / period).ceil() as u64;
        let last_sample = ((tr.start_s + tr.timeline.len_s()) / period).ceil() as u64 - 1;
        // The trial's samples (or feature rows), made once and sliced by
        // every window.
        stream.clear();
        if let Some(stage) = &mut stage {
            stage.rearm();
        }
        let mut trusted = stage.is_none();
        for index in first_sample..=last_sample {
            let t = index as f64 * period;
            let torques_nm = session.measured_torques(t, index)?;
            stream.push(match &mut stage {
                None => torques_nm,
                Some(stage) => {
                    let positions_rad = Some(session.measured_positions(t, index));
                    let time = Timestamp::from_nanos((t * 1e9).round() as u64);
                    let step =
                        stage.push(&TorqueSample { time, torques_nm, positions_rad, tool_wrench: None });
                    trusted |= stage.evidence().trusted_since().is_some();
                    step.features
                }
            });
        }
        if !trusted || stage.as_ref().is_some_and(|s| s.evidence().trusted_since().is_none()) {
            refused += 1;
            continue;
        }
        let window = |kind: Kind, end: u64, label: ActionClass| {
            let mut torques = vec![0.0f32; JOINTS * len];
            let base = (end + 1 - len as u64 - first_sample) as usize;
            for k in 0..len {
                for j in 0..JOINTS {
                    torques[j * len + k] = stream[base + k][j] as f32;
                }
            }
            Window {
                kind,
                trial: tr.index,
                subject: crate::sim::receiver::subject_name(&tr.subject),
                action: tr.action,
                label,
                end_s: end as f64 * period,
                torques,
            }
        };
        let start = tr.start_s + tr.timeline.action_start_s();
        let (lo, hi) =
            if tr.action == ActionClass::Bump { (0.2, 0.9) } else { (0.5, 1.5f64.min(tr.timeline.action_s)) };
        let paper_end = ((start + r.range(lo, hi)) / period).round() as u64;
        out.push(window(Kind::Paper, paper_end, tr.action));
        let mut end = first_sample + len as u64 - 1;
        while end <= last_sample {
            if let Some(l) = label(tr, end, len, period) {
                out.push(window(Kind::Context, end, l));
            }
            end += CONTEXT_STRIDE as u64;
        }
    }
    Ok(Cut { windows: out, refused_trials: refused })
}

/// The windows of a session, and the trials left out.
#[derive(Clone, Debug, PartialEq)]
pub struct Cut {
    pub windows: Vec<Window>,
    /// Trials whose still arm failed the calibration check (features only).
    pub refused_trials: usize,
}

/// Writes `windows.npy` and `labels.csv` into `dir`.
pub fn write(dir: &Path, windows: &[Window], len: usize) -> Result<(), std::io::Error> {
    std::fs::create_dir_all(dir)?;
    let mut npy = std::io::BufWriter::new(std::fs::File::create(dir.join("windows.npy"))?);
    // NPY v1.0: magic, version, little-endian u16 header length, a Python
    // dict literal padded with spaces to a multiple of 64 bytes with "\n".
    let dict = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, {JOINTS}, {len}), }}",
        windows.len()
    );
    let unpadded = 10 + dict.len() + 1;
    let header = format!("{dict}{}\n", " ".repeat((64 - unpadded % 64) % 64));
    npy.write_all(b"\x93NUMPY\x01\x00")?;
    npy.write_all(&(header.len() as u16).to_le_bytes())?;
    npy.write_all(header.as_bytes())?;
    for w in windows {
        for v in &w.torques {
            npy.write_all(&v.to_le_bytes())?;
        }
    }
    npy.flush()?;
    let mut csv = std::io::BufWriter::new(std::fs::File::create(dir.join("labels.csv"))?);
    writeln!(csv, "index,kind,subject,trial,action,label,label_index,window_end_s")?;
    for (i, w) in windows.iter().enumerate() {
        writeln!(
            csv,
            "{i},{},{},{},{},{},{},{:.3}",
            w.kind.name(),
            w.subject,
            w.trial,
            w.action,
            w.label,
            w.label.index(),
            w.end_s
        )?;
    }
    csv.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::receiver::{Group, Subject};

    fn paper(w: &[Window]) -> Vec<&Window> {
        w.iter().filter(|x| x.kind == Kind::Paper).collect()
    }

    #[test]
    fn one_paper_window_per_trial_inside_the_action() {
        let session = Session::new(&Subject::group(Group::Collection)[..2], 2, 0.35, 3).unwrap();
        let all = cut(&session, 40.0, 40, 1, None).unwrap().windows;
        let w = paper(&all);
        assert_eq!(w.len(), 24);
        for (win, tr) in w.iter().zip(&session.trials) {
            let into = win.end_s - tr.start_s - tr.timeline.action_start_s();
            assert!((0.17..=1.53).contains(&into), "{into}");
            assert_eq!(win.torques.len(), 7 * 40);
            assert_eq!((win.action, win.label), (tr.action, tr.action));
        }
        assert_eq!(all, cut(&session, 40.0, 40, 1, None).unwrap().windows, "seeded");
        let pull = w.iter().find(|x| x.action == ActionClass::Pull).unwrap();
        let none = w.iter().find(|x| x.action == ActionClass::NoAction).unwrap();
        let spread = |x: &Window| {
            (0..7).map(|j| (x.torques[j * 40 + 39] - none.torques[j * 40 + 39]).abs()).fold(0.0, f32::max)
        };
        assert!(spread(pull) > 0.5, "a pull window differs from a quiet one");
    }

    #[test]
    fn windows_hold_the_live_stream_samples() {
        let session = Session::new(&Subject::group(Group::Collection)[..1], 1, 0.35, 3).unwrap();
        let w = cut(&session, 40.0, 40, 1, None).unwrap().windows;
        for win in w.iter().step_by(7) {
            let end = (win.end_s * 40.0).round() as u64;
            for k in [0usize, 17, 39] {
                let index = end + 1 - 40 + k as u64;
                let live = session.measured_torques(index as f64 / 40.0, index).unwrap();
                assert_eq!(win.torques[3 * 40 + k], live[3] as f32);
            }
        }
    }

    #[test]
    fn context_windows_are_labelled_by_the_force_they_hold() {
        let session = Session::new(&Subject::group(Group::Collection)[..2], 1, 0.35, 4).unwrap();
        let w = cut(&session, 40.0, 40, 1, None).unwrap().windows;
        let context: Vec<&Window> = w.iter().filter(|x| x.kind == Kind::Context).collect();
        assert!(context.len() > 10 * session.trials.len(), "{}", context.len());
        for win in &context {
            let tr = &session.trials[win.trial as usize];
            let first = win.end_s - 39.0 / 40.0;
            let action_start = tr.start_s + tr.timeline.action_start_s();
            assert!(first >= tr.start_s - 1e-9, "inside its trial");
            if win.end_s < action_start {
                assert_eq!(win.label, ActionClass::NoAction, "nothing before the action");
            } else if win.label != ActionClass::NoAction {
                assert_eq!(win.label, tr.action);
            }
        }
        // Every action appears as a label, and sustained actions carry their
        // label once enough of the force is inside the window.
        for a in ActionClass::ALL {
            assert!(context.iter().any(|x| x.label == a), "{a}");
        }
        let pull = session.trials.iter().find(|t| t.action == ActionClass::Pull).unwrap();
        let late = context.iter().filter(|x| {
            x.trial == pull.index && x.end_s > pull.start_s + pull.timeline.action_start_s() + 0.3
        });
        assert!(late.clone().count() > 3 && late.into_iter().all(|x| x.label == ActionClass::Pull));
    }

    #[test]
    fn feature_windows_read_a_pull_alike_at_every_pose_and_object() {
        let config = crate::config::parse(crate::config::DEFAULT_CONFIG_TOML, "default").unwrap();
        let features = config.torque.features();
        let world = crate::sim::world::World::Training { only: None };
        let session = Session::in_world(&Subject::group(Group::Collection)[..4], 1, world, 6).unwrap();
        let cut = cut(&session, 40.0, 40, 1, Some(&features)).unwrap();
        assert_eq!(cut.refused_trials, 0, "every set-up calibrates");
        let pulls: Vec<&Window> =
            paper(&cut.windows).into_iter().filter(|w| w.action == ActionClass::Pull).collect();
        assert_eq!(pulls.len(), 4);
        for w in pulls {
            // Force away (channel 0) at the window's end: the pull, whatever
            // the pose and the object.
            let away = w.torques[39];
            let up = w.torques[40 + 39];
            assert!(away > 1.5 && away > up.abs(), "{}: away {away} N, up {up} N", w.subject);
        }
        for w in paper(&cut.windows).into_iter().filter(|w| w.action == ActionClass::NoAction) {
            // Sensor noise, heavy tails and the resonance read as a little force.
            let mean = w.torques[..3 * 40].iter().map(|v| v.abs()).sum::<f32>() / 120.0;
            assert!(mean < 0.8, "{}: a still arm reads no force ({mean} N on average)", w.subject);
        }
    }

    #[test]
    fn npy_header_is_valid() {
        let session = Session::new(&Subject::group(Group::Collection)[..1], 1, 0.35, 3).unwrap();
        let w = cut(&session, 40.0, 40, 1, None).unwrap().windows;
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), &w, 40).unwrap();
        let bytes = std::fs::read(dir.path().join("windows.npy")).unwrap();
        assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let header = std::str::from_utf8(&bytes[10..10 + hlen]).unwrap();
        let n = w.len();
        assert!(header.contains(&format!("'shape': ({n}, 7, 40)")) && header.ends_with('\n'));
        assert_eq!(bytes.len(), 10 + hlen + n * 7 * 40 * 4);
        let csv = std::fs::read_to_string(dir.path().join("labels.csv")).unwrap();
        assert_eq!(csv.lines().count(), n + 1);
        assert_eq!(csv.lines().filter(|l| l.contains(",paper,")).count(), 6);
    }
}
