//! Trial annotations (`/handover/trial`, std_msgs/msg/String holding JSON)
//! and the scripted camera's verdicts (`/handover/vision`, the same way).

use serde::{Deserialize, Serialize};

use crate::domain::TrialMarker;
use crate::domain::{ActionClass, VisionVerdict};
use crate::time::Timestamp;

/// One trial, as annotated in a dump. Times are log-time nanoseconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialAnnotation {
    pub trial: u32,
    pub subject: String,
    pub action: ActionClass,
    pub start_ns: u64,
    pub action_start_ns: u64,
    pub end_ns: u64,
    /// When the receiver's hand first touched the object, where known (the
    /// simulator knows it; a prompted recording leaves it out). Optional so
    /// that older dumps still load.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact_ns: Option<u64>,
    /// When the receiver's force on the object began, where known (the
    /// simulator knows it; a force sensor at the object would): release
    /// latency is also reported from it (`handover eval`). Optional, as
    /// `contact_ns`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force_onset_ns: Option<u64>,
    /// The receiver's peak force on the object during the action (N), and
    /// the object's mass (kg), where known (the simulator writes both):
    /// `handover eval` bins its results by them (weak holds, hard bumps).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_force_n: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_mass_kg: Option<f64>,
    /// Table I of the paper: `release` for hold, pull, pull-up; `hold` otherwise.
    pub expected: Expected,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Expected {
    Release,
    Hold,
}

impl TrialAnnotation {
    /// Parses an annotation's JSON (unknown fields are refused).
    pub fn from_json(text: &str) -> Result<Self, String> {
        let a: TrialAnnotation = serde_json::from_str(text).map_err(|e| format!("trial JSON: {e}"))?;
        // The measured quantities, where present, are physical ones.
        for (name, v) in [("peak_force_n", a.peak_force_n), ("object_mass_kg", a.object_mass_kg)] {
            if let Some(v) = v.filter(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(format!("trial {}: {name} {v} is not a finite, non-negative number", a.trial));
            }
        }
        Ok(a)
    }

    /// Decodes a trial topic's message: a std_msgs/String (CDR) holding the JSON.
    pub fn from_cdr(bytes: &[u8]) -> Result<Self, String> {
        use crate::msgs::ros2::{RosMessage, StringMsg};
        let s = StringMsg::decode(bytes).map_err(|e| format!("undecodable String: {e}"))?;
        Self::from_json(&s.data)
    }

    pub fn from_marker(m: &TrialMarker, subject: &str, to_log_ns: impl Fn(Timestamp) -> u64) -> Self {
        TrialAnnotation {
            trial: m.trial,
            subject: subject.to_string(),
            action: m.action,
            start_ns: to_log_ns(m.start),
            action_start_ns: to_log_ns(m.action_start),
            end_ns: to_log_ns(m.end),
            contact_ns: m.contact.map(&to_log_ns),
            force_onset_ns: None,
            peak_force_n: None,
            object_mass_kg: None,
            expected: if m.action.is_receiving() { Expected::Release } else { Expected::Hold },
        }
    }

    /// Checks the annotation is coherent (ordered times, contact inside the
    /// trial, expectation matching the action) and turns it into a marker on
    /// the log-time line.
    pub fn to_marker(&self) -> Result<TrialMarker, String> {
        if !(self.start_ns <= self.action_start_ns && self.action_start_ns <= self.end_ns) {
            return Err(format!(
                "trial {}: times must satisfy start_ns <= action_start_ns <= end_ns ({} {} {})",
                self.trial, self.start_ns, self.action_start_ns, self.end_ns
            ));
        }
        for (name, at) in [("contact_ns", self.contact_ns), ("force_onset_ns", self.force_onset_ns)] {
            if let Some(t) = at.filter(|t| !(self.start_ns..=self.end_ns).contains(t)) {
                return Err(format!(
                    "trial {}: {name} {t} lies outside the trial ({} to {})",
                    self.trial, self.start_ns, self.end_ns
                ));
            }
        }
        let expected = if self.action.is_receiving() { Expected::Release } else { Expected::Hold };
        if self.expected != expected {
            return Err(format!(
                "trial {}: expected {:?} contradicts Table I for {}",
                self.trial, self.expected, self.action
            ));
        }
        Ok(TrialMarker {
            trial: self.trial,
            action: self.action,
            start: Timestamp::from_nanos(self.start_ns),
            action_start: Timestamp::from_nanos(self.action_start_ns),
            end: Timestamp::from_nanos(self.end_ns),
            contact: self.contact_ns.map(Timestamp::from_nanos),
        })
    }
}

/// A recorded grasp verdict of a camera without pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionRecord {
    pub frame_ns: u64,
    pub grasped: bool,
    pub object_seen: bool,
}

impl VisionRecord {
    pub fn from_verdict(v: &VisionVerdict, to_log_ns: impl Fn(Timestamp) -> u64) -> Self {
        VisionRecord { frame_ns: to_log_ns(v.frame_time), grasped: v.grasped, object_seen: v.object_seen }
    }

    pub fn to_verdict(&self) -> VisionVerdict {
        VisionVerdict::new(Timestamp::from_nanos(self.frame_ns), self.grasped, self.object_seen)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn annotations_round_trip_and_are_checked() {
        let m = TrialMarker {
            trial: 3,
            action: ActionClass::Push,
            start: Timestamp::from_millis(10),
            action_start: Timestamp::from_millis(20),
            end: Timestamp::from_millis(30),
            contact: Some(Timestamp::from_millis(18)),
        };
        let a = TrialAnnotation::from_marker(&m, "s01", |t| t.as_nanos() + 5);
        let text = serde_json::to_string(&a).unwrap();
        assert!(text.contains(r#""action":"push""#) && text.contains(r#""expected":"hold""#), "{text}");
        let back: TrialAnnotation = serde_json::from_str(&text).unwrap();
        assert_eq!(back.to_marker().unwrap().action_start, Timestamp::from_nanos(20_000_005));
        assert_eq!(back.to_marker().unwrap().contact, Some(Timestamp::from_nanos(18_000_005)));
        let mut outside = back.clone();
        outside.contact_ns = Some(40_000_000);
        assert!(outside.to_marker().unwrap_err().contains("contact_ns"));
        let mut onset = back.clone();
        onset.force_onset_ns = Some(25_000_000);
        assert!(onset.to_marker().is_ok());
        onset.force_onset_ns = Some(5_000_000);
        assert!(onset.to_marker().unwrap_err().contains("force_onset_ns 5000000 lies outside the trial"));
        let mut bad = back.clone();
        bad.expected = Expected::Release;
        assert!(bad.to_marker().unwrap_err().contains("Table I"));
        let mut bad = back;
        bad.end_ns = 0;
        assert!(bad.to_marker().is_err());
    }

    #[test]
    fn a_negative_mass_or_force_is_refused_by_name() {
        let base = r#"{"trial":4,"subject":"s","action":"hold","start_ns":0,"action_start_ns":5,"end_ns":9,"expected":"release""#;
        let a = TrialAnnotation::from_json(&format!(r#"{base},"peak_force_n":1.5,"object_mass_kg":0.2}}"#))
            .unwrap();
        assert_eq!((a.peak_force_n, a.object_mass_kg), (Some(1.5), Some(0.2)));
        let e = TrialAnnotation::from_json(&format!(r#"{base},"object_mass_kg":-0.2}}"#)).unwrap_err();
        assert!(e.contains("trial 4: object_mass_kg -0.2"), "{e}");
        let e = TrialAnnotation::from_json(&format!(r#"{base},"peak_force_n":-1}}"#)).unwrap_err();
        assert!(e.contains("peak_force_n"), "{e}");
    }

    #[test]
    fn annotations_without_contact_still_load_and_unknown_fields_do_not() {
        let old = r#"{"trial":1,"subject":"s","action":"pull","start_ns":0,"action_start_ns":5,"end_ns":9,"expected":"release"}"#;
        let a: TrialAnnotation = serde_json::from_str(old).unwrap();
        assert_eq!(a.contact_ns, None);
        assert_eq!(a.to_marker().unwrap().contact, None);
        assert!(!serde_json::to_string(&a).unwrap().contains("contact_ns"), "absent stays absent");
        assert_eq!(a.force_onset_ns, None);
        assert!(!serde_json::to_string(&a).unwrap().contains("force_onset_ns"));
        let unknown = old.replace(r#""end_ns":9"#, r#""end_ns":9,"contact":3"#);
        assert!(serde_json::from_str::<TrialAnnotation>(&unknown)
            .unwrap_err()
            .to_string()
            .contains("unknown field"));
    }
}
