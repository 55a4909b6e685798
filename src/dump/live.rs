//! `handover record` on the `ros2` source: the arm's and camera's topics
//! recorded as received — the CDR bytes of every message, nothing reduced
//! or paired (a 1 kHz JointState stays 1 kHz; replay reduces it by stamp
//! as the live source does) — with the receiver's prompts and the trial
//! annotations they give. Log time is the arrival time on the Unix clock,
//! as rosbag2 records it. A message that does not decode as its topic's
//! type is not written (a replay would stop at it); it is counted and
//! logged once per topic.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crossbeam_channel::Receiver;

use crate::config::Config;
use crate::dump::file::{DumpError, DumpWriter, Encoding};
use crate::dump::prompts::{Event, Key, PromptSession};
use crate::msgs::ros2::{CameraInfo, Image, JointState, RosMessage, StringMsg};
use crate::msgs::trial::TrialAnnotation;
use crate::sources::ros2::{RawTopic, Ros2Taps};
use crate::time::{Clock, Timestamp};

/// Recorded after the last trial, so its end is in the file whole.
const TAIL: Duration = Duration::from_millis(500);

/// One topic's recording.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TopicRecord {
    pub topic: String,
    pub received: u64,
    pub written: u64,
    /// Undecodable as the topic's type (not written).
    pub rejected: u64,
    /// Sequence-number gaps of the topic's writers.
    pub lost: u64,
    pub writers: usize,
    pub rate_hz: f64,
}

/// What a live recording wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LiveSummary {
    pub topics: Vec<TopicRecord>,
    /// Trial annotations from the prompts.
    pub prompted_trials: u64,
    /// Annotations published by another node while prompting (not written:
    /// one session, one source of trials).
    pub foreign_trials_ignored: u64,
}

/// The prompts of a session and the operator's keys.
pub struct Prompting<'a> {
    pub session: PromptSession,
    pub keys: Receiver<Key>,
    /// Shown to the operator and the receiver.
    pub show: &'a mut dyn FnMut(&Event),
}

/// Records until `stop` is set or the prompted session is over.
/// `to_log_ns` maps the clock to log time (Unix nanoseconds). The file is
/// closed properly whatever ends the recording.
pub fn record_live(
    config: &Config,
    out: &Path,
    taps: &mut Ros2Taps,
    clock: &dyn Clock,
    to_log_ns: &dyn Fn(Timestamp) -> u64,
    mut prompting: Option<Prompting<'_>>,
    stop: &AtomicBool,
) -> Result<LiveSummary, DumpError> {
    let mut w = DumpWriter::create(out, Duration::from_secs(1))?;
    let t = &config.topics;
    let mut channel = [0u16; RawTopic::ALL.len()];
    for topic in RawTopic::ALL {
        channel[topic.index()] = match topic {
            RawTopic::JointStates => {
                w.channel(&t.joint_states, JointState::NAME, JointState::SCHEMA, Encoding::Ros2)?
            }
            RawTopic::Color => w.channel(&t.color, Image::NAME, Image::SCHEMA, Encoding::Ros2)?,
            RawTopic::Depth => w.channel(&t.depth, Image::NAME, Image::SCHEMA, Encoding::Ros2)?,
            RawTopic::CameraInfo => {
                w.channel(&t.camera_info, CameraInfo::NAME, CameraInfo::SCHEMA, Encoding::Ros2)?
            }
            RawTopic::Trial => w.channel(&t.trial, StringMsg::NAME, StringMsg::SCHEMA, Encoding::Ros2)?,
        };
    }
    // (written, rejected) per topic.
    let mut counts = [(0u64, 0u64); RawTopic::ALL.len()];
    let mut summary = LiveSummary::default();
    let mut finished_at: Option<u64> = None;
    let mut buf = Vec::with_capacity(256);
    let result = (|| -> Result<(), DumpError> {
        while !stop.load(Ordering::Relaxed) {
            let now = to_log_ns(clock.now());
            if let Some(p) = prompting.as_mut() {
                let mut events = Vec::new();
                while let Ok(key) = p.keys.try_recv() {
                    events.extend(p.session.key(key, now));
                }
                events.extend(p.session.tick(now));
                for e in &events {
                    if let Event::Annotation(a) = e {
                        buf.clear();
                        StringMsg { data: serde_json::to_string(a).unwrap_or_default() }
                            .encode_into(&mut buf)
                            .map_err(|e| DumpError::Format {
                                file: out.to_path_buf(),
                                message: format!("cannot encode a trial annotation: {e}"),
                            })?;
                        w.write(channel[RawTopic::Trial.index()], now, &buf)?;
                        summary.prompted_trials += 1;
                    }
                    (p.show)(e);
                }
                if p.session.is_finished() {
                    let at = *finished_at.get_or_insert(now);
                    if now >= at.saturating_add(TAIL.as_nanos() as u64) {
                        break;
                    }
                }
            }
            // Short waits: the prompts' timing rides on this loop.
            let Some((topic, raw)) = taps.next(Duration::from_millis(10)) else { continue };
            let arrival = to_log_ns(clock.now());
            let i = topic.index();
            if topic == RawTopic::Trial && prompting.is_some() {
                summary.foreign_trials_ignored += 1;
                if summary.foreign_trials_ignored == 1 {
                    tracing::warn!(
                        "{}: a trial annotation from another node while prompting; not recorded (the prompts \
                         annotate this session)",
                        config.topics.trial
                    );
                }
                continue;
            }
            match check(topic, &raw.bytes) {
                Ok(()) => {
                    w.write(channel[i], arrival, &raw.bytes)?;
                    counts[i].0 += 1;
                }
                Err(why) => {
                    counts[i].1 += 1;
                    if counts[i].1 == 1 {
                        let name = taps.stats().find(|s| s.0 == topic).map_or("?", |s| s.1).to_string();
                        tracing::error!("{name}: {why}; not recorded (further ones are counted)");
                    }
                }
            }
        }
        Ok(())
    })();
    // Whatever happened, close the file properly: what was written stays readable.
    let finished = w.finish();
    for (topic, name, stats) in taps.stats() {
        let (written, rejected) = counts[topic.index()];
        summary.topics.push(TopicRecord {
            topic: name.to_string(),
            received: stats.received.count,
            written,
            rejected,
            lost: stats.lost,
            writers: stats.writers(),
            rate_hz: stats.received.rate_hz(),
        });
    }
    result?;
    finished?;
    Ok(summary)
}

/// Whether a message decodes as its topic's type (and, for trials, holds a
/// coherent annotation), so that the dump replays.
fn check(topic: RawTopic, bytes: &[u8]) -> Result<(), String> {
    match topic {
        RawTopic::JointStates => {
            JointState::decode(bytes).map(drop).map_err(|e| format!("undecodable JointState: {e}"))
        }
        RawTopic::Color | RawTopic::Depth => {
            let img = Image::decode(bytes).map_err(|e| format!("undecodable Image: {e}"))?;
            img.validate().map_err(|e| format!("malformed Image: {e}"))
        }
        RawTopic::CameraInfo => {
            CameraInfo::decode(bytes).map(drop).map_err(|e| format!("undecodable CameraInfo: {e}"))
        }
        RawTopic::Trial => TrialAnnotation::from_cdr(bytes)?.to_marker().map(drop),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_messages_that_replay_are_recorded() {
        let js = JointState { name: vec!["joint_1".into()], effort: vec![1.0], ..JointState::default() };
        assert!(check(RawTopic::JointStates, &js.encode().unwrap()).is_ok());
        assert!(check(RawTopic::JointStates, &[0, 1, 0, 0, 9]).unwrap_err().contains("JointState"));
        // A JointState on an image topic is not an image.
        assert!(check(RawTopic::Color, &js.encode().unwrap()).is_err());
        let bad_trial = StringMsg { data: "{\"trial\": 1}".into() }.encode().unwrap();
        assert!(check(RawTopic::Trial, &bad_trial).unwrap_err().contains("trial JSON"));
    }
}
