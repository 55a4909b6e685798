//! Labelled torque windows for training the torque CNN: one 1-s window
//! (7 joints x `window` samples at the configured rate) per trial, placed
//! where the receiver acts, as the paper's data set (one-second windows per
//! action). Written as `windows.npy` (float32, shape [N, 7, window], N·m,
//! joint-major like the model's input) and `labels.csv`.

use std::io::Write;
use std::path::Path;

use crate::domain::{ActionClass, JOINTS};
use crate::rng::SplitMix64;
use crate::sim::session::Session;
use crate::sim::SimError;

/// One labelled window.
#[derive(Clone, Debug, PartialEq)]
pub struct Window {
    pub trial: u32,
    pub subject: String,
    pub action: ActionClass,
    /// Time of the window's last sample (s from the session start).
    pub end_s: f64,
    /// Joint-major: `torques[j * len + k]`.
    pub torques: Vec<f32>,
}

/// Cuts one window per trial from `session`. The window ends at a seeded
/// time within the action: 0.5 to 1.5 s after it starts (0.2 to 0.9 s for a
/// bump, so the impulse is inside), sampled on the session's sample grid.
pub fn cut(session: &Session, rate_hz: f64, len: usize, seed: u64) -> Result<Vec<Window>, SimError> {
    let period = 1.0 / rate_hz;
    let mut r = SplitMix64::new(seed);
    let mut out = Vec::with_capacity(session.trials.len());
    for tr in &session.trials {
        let start = tr.start_s + tr.timeline.action_start_s();
        let (lo, hi) =
            if tr.action == ActionClass::Bump { (0.2, 0.9) } else { (0.5, 1.5f64.min(tr.timeline.action_s)) };
        // Snap to the sample grid so windows hold exactly the samples a live
        // stream would have delivered.
        let end_index = ((start + r.range(lo, hi)) / period).round() as u64;
        let first = end_index + 1 - len as u64;
        let mut torques = vec![0.0f32; JOINTS * len];
        for k in 0..len {
            let index = first + k as u64;
            let t = session.measured_torques(index as f64 * period, index)?;
            for j in 0..JOINTS {
                torques[j * len + k] = t[j] as f32;
            }
        }
        out.push(Window {
            trial: tr.index,
            subject: crate::sim::subject_name(&tr.subject),
            action: tr.action,
            end_s: end_index as f64 * period,
            torques,
        });
    }
    Ok(out)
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
    writeln!(csv, "index,subject,trial,action,label,window_end_s")?;
    for (i, w) in windows.iter().enumerate() {
        writeln!(csv, "{i},{},{},{},{},{:.3}", w.subject, w.trial, w.action, w.action.index(), w.end_s)?;
    }
    csv.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::receiver::{Group, Subject};

    #[test]
    fn one_window_per_trial_inside_the_action() {
        let session = Session::new(&Subject::group(Group::Collection)[..2], 2, 0.35, 3).unwrap();
        let w = cut(&session, 40.0, 40, 1).unwrap();
        assert_eq!(w.len(), 24);
        for (win, tr) in w.iter().zip(&session.trials) {
            let into = win.end_s - tr.start_s - tr.timeline.action_start_s();
            assert!((0.17..=1.53).contains(&into), "{into}");
            assert_eq!(win.torques.len(), 7 * 40);
            assert_eq!(win.action, tr.action);
        }
        assert_eq!(w, cut(&session, 40.0, 40, 1).unwrap(), "seeded");
        let pull = w.iter().find(|x| x.action == ActionClass::Pull).unwrap();
        let none = w.iter().find(|x| x.action == ActionClass::NoAction).unwrap();
        let spread = |x: &Window| {
            (0..7).map(|j| (x.torques[j * 40 + 39] - none.torques[j * 40 + 39]).abs()).fold(0.0, f32::max)
        };
        assert!(spread(pull) > 0.5, "a pull window differs from a quiet one");
    }

    #[test]
    fn npy_header_is_valid() {
        let session = Session::new(&Subject::group(Group::Collection)[..1], 1, 0.35, 3).unwrap();
        let w = cut(&session, 40.0, 40, 1).unwrap();
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), &w, 40).unwrap();
        let bytes = std::fs::read(dir.path().join("windows.npy")).unwrap();
        assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let header = std::str::from_utf8(&bytes[10..10 + hlen]).unwrap();
        assert!(header.contains("'shape': (6, 7, 40)") && header.ends_with('\n'));
        assert_eq!(bytes.len(), 10 + hlen + 6 * 7 * 40 * 4);
        let csv = std::fs::read_to_string(dir.path().join("labels.csv")).unwrap();
        assert_eq!(csv.lines().count(), 7);
    }
}
