//! The `ros2` source: the arm's and camera's ROS 2 topics (Kinova's
//! ros2_kortex and its vision driver) read over DDS inside the process,
//! with no ROS installation, through RustDDS (the `ros2-client` crate's
//! participant). Samples arrive as raw CDR and are decoded by the same
//! message definitions the dumps use (`msgs::ros2`), so live data and a
//! recording of it can never disagree on a field.
//!
//! Every subscription is best-effort: it matches reliable and best-effort
//! writers alike (a reliable reader would silently receive nothing from a
//! best-effort writer). Header stamps (ROS time) are mapped onto the
//! controller's clock; JointState is reduced to the model's rate by stamp.
//! A silent topic makes the source return `Idle`, so the FSM sees the
//! silence as staleness; stamps that stall, go back or lag their arrival
//! become the same faults as from any other source.

use std::sync::Arc;
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::{
    self, mio1,
    no_key::{Decode, DefaultDecoder, DeserializerAdapter, SimpleDataReader},
    DomainParticipantBuilder, QosPolicies, RepresentationIdentifier,
};
use ros2_client::qos::{Durability, History, Reliability};
use ros2_client::{Context, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile};

use crate::config::{Config, Discovery};
use crate::domain::{TorqueSample, JOINTS};
use crate::msgs::ros2::{CameraInfo, Image, JointState, RosMessage};
use crate::msgs::trial::TrialAnnotation;
use crate::sources::ingest::{CameraIngest, JointIngest};
use crate::sources::pairing::Half;
use crate::sources::stamps::EpochMap;
use crate::sources::{TorqueItem, TorqueSource, TrialMarker, VisionItem, VisionSource};
use crate::time::{Clock, Timestamp};
use crate::vision::VisionPipeline;

/// A source that has heard nothing this long returns `Idle` (its thread
/// beats; the FSM's stale limits decide what the silence means).
const IDLE_AFTER: Duration = Duration::from_millis(50);

#[derive(Debug, thiserror::Error)]
#[error("ROS 2 source (DDS domain {domain}): {what}: {message}")]
pub struct Ros2Error {
    pub domain: u16,
    pub what: String,
    pub message: String,
}

/// One sample as it came off the wire: the 4-byte encapsulation header
/// (rebuilt from the representation RustDDS reports) and the CDR body.
#[derive(Clone, Debug)]
pub struct RawSample {
    pub bytes: Vec<u8>,
}

/// RustDDS hands the body without the encapsulation header; the dump
/// decoders want a whole serialized message, header first.
pub struct RawCdrAdapter;

#[derive(Clone)]
pub struct RawDecoder;

impl DeserializerAdapter<RawSample> for RawCdrAdapter {
    type Error = std::convert::Infallible;
    type Decoded = RawSample;
    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &[RepresentationIdentifier::CDR_LE, RepresentationIdentifier::CDR_BE]
    }
    fn transform_decoded(d: RawSample) -> RawSample {
        d
    }
}

impl<'de> Decode<'de, RawSample> for RawDecoder {
    type Error = std::convert::Infallible;
    fn decode_bytes(
        self,
        input: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<RawSample, Self::Error> {
        let rep = encoding.to_bytes();
        let mut bytes = Vec::with_capacity(input.len() + 4);
        bytes.extend_from_slice(&[rep[0], rep[1], 0, 0]);
        bytes.extend_from_slice(input);
        Ok(RawSample { bytes })
    }
}

impl DefaultDecoder<RawSample> for RawCdrAdapter {
    type Decoder = RawDecoder;
    const DECODER: Self::Decoder = RawDecoder;
}

/// The DDS participant and the ROS node the subscriptions belong to.
pub struct Ros2Link {
    context: Context,
    node: Node,
    domain: u16,
    clock: Arc<dyn Clock>,
}

impl Ros2Link {
    pub fn open(config: &Config, clock: Arc<dyn Clock>) -> Result<Arc<Self>, Ros2Error> {
        let r = &config.sources.ros2;
        let err = |what: &str, e: &dyn std::fmt::Display| Ros2Error {
            domain: r.domain_id,
            what: what.to_string(),
            message: e.to_string(),
        };
        let mut builder = DomainParticipantBuilder::new(r.domain_id);
        if r.discovery == Discovery::Localhost {
            // Advertise and listen on loopback only; discovery goes to the
            // well-known unicast ports of 127.0.0.1 (no multicast on lo).
            builder = builder.with_only_networks([std::net::Ipv4Addr::LOCALHOST]);
        }
        let participant = builder.build().map_err(|e| err("creating the DDS participant", &e))?;
        let context = Context::from_domain_participant(participant).map_err(|e| err("ROS context", &e))?;
        let name = NodeName::new("/", "handover").map_err(|e| err("node name", &e))?;
        let options = NodeOptions::new().enable_rosout(false).start_parameter_services(false);
        let node = context.new_node(name, options).map_err(|e| err("ROS node", &e))?;
        tracing::info!(
            "ROS 2: DDS domain {}, discovery {:?}, distro {:?}: subscribing best-effort",
            r.domain_id,
            r.discovery,
            r.distro
        );
        Ok(Arc::new(Ros2Link { context, node, domain: r.domain_id, clock }))
    }

    fn err(&self, what: String, e: &dyn std::fmt::Display) -> Ros2Error {
        Ros2Error { domain: self.domain, what, message: e.to_string() }
    }

    /// A best-effort, volatile subscription keeping the newest `depth` samples.
    fn reader(&self, topic: &str, ros_type: (&str, &str), depth: usize) -> Result<Reader, Ros2Error> {
        let what = || format!("subscribing to {topic} ({}/msg/{})", ros_type.0, ros_type.1);
        let qos = QosProfile::subscription_default()
            .reliability(Reliability::BestEffort)
            .durability(Durability::Volatile)
            .history(History::KeepLast { depth });
        let name = Name::parse(topic).map_err(|e| self.err(what(), &e))?;
        let t = self
            .node
            .create_topic(&name, MessageTypeName::new(ros_type.0, ros_type.1), &qos)
            .map_err(|e| self.err(what(), &e))?;
        let dds_qos = QosPolicies::from(&qos);
        let subscriber = self
            .context
            .domain_participant()
            .create_subscriber(&dds_qos)
            .map_err(|e| self.err(what(), &e))?;
        let reader = subscriber
            .create_simple_datareader_no_key::<RawSample, RawCdrAdapter>(&t, Some(dds_qos))
            .map_err(|e| self.err(what(), &e))?;
        Ok(Reader {
            topic: topic.to_string(),
            reader,
            stats: TopicStats::default(),
            clock: self.clock.clone(),
        })
    }
}

/// Events counted between the first and the last one: a rate.
#[derive(Clone, Copy, Debug, Default)]
pub struct RateCounter {
    pub count: u64,
    /// First and last event.
    pub times: Option<(Timestamp, Timestamp)>,
}

impl RateCounter {
    pub fn observe(&mut self, at: Timestamp) {
        self.count += 1;
        self.times = Some((self.times.map_or(at, |s| s.0), at));
    }

    /// Events a second between the first and the last.
    pub fn rate_hz(&self) -> f64 {
        match self.times {
            Some((a, b)) if b > a => (self.count - 1) as f64 / b.saturating_since(a).as_secs_f64(),
            _ => 0.0,
        }
    }
}

/// What one topic delivered, for the closing log line.
#[derive(Clone, Debug, Default)]
pub struct TopicStats {
    /// Arrivals (the rate the topic came in at).
    pub received: RateCounter,
    /// Gaps in a writer's sequence numbers after its first sample.
    pub lost: u64,
    writers: Vec<(rustdds::GUID, i64)>,
}

impl TopicStats {
    pub fn writers(&self) -> usize {
        self.writers.len()
    }

    fn observe(&mut self, writer: rustdds::GUID, seq: i64, arrival: Timestamp) {
        self.received.observe(arrival);
        match self.writers.iter_mut().find(|(w, _)| *w == writer) {
            Some((_, last)) => {
                self.lost += (seq - *last - 1).max(0) as u64;
                *last = (*last).max(seq);
            }
            None => self.writers.push((writer, seq)),
        }
    }
}

struct Reader {
    topic: String,
    reader: SimpleDataReader<RawSample, RawCdrAdapter>,
    stats: TopicStats,
    clock: Arc<dyn Clock>,
}

impl Reader {
    fn take(&mut self) -> Option<RawSample> {
        self.reader.drain_read_notifications();
        match self.reader.try_take_one() {
            Ok(Some(dcc)) => {
                self.stats.observe(dcc.writer_guid, i64::from(dcc.sequence_number), self.clock.now());
                Some(dcc.into_value())
            }
            Ok(None) => None,
            Err(e) => {
                tracing::warn!("ROS 2 {}: {e}", self.topic);
                None
            }
        }
    }
}

/// Readers waited on together.
struct Waiter {
    poll: mio1::Poll,
    events: mio1::Events,
}

impl Waiter {
    fn new(readers: &mut [&mut Reader], link: &Ros2Link) -> Result<Self, Ros2Error> {
        let poll = mio1::Poll::new().map_err(|e| link.err("creating a poller".into(), &e))?;
        for (i, r) in readers.iter_mut().enumerate() {
            poll.registry()
                .register(&mut r.reader, mio1::Token(i), mio1::Interest::READABLE)
                .map_err(|e| link.err(format!("waiting on {}", r.topic), &e))?;
        }
        Ok(Waiter { poll, events: mio1::Events::with_capacity(8) })
    }

    fn wait(&mut self, timeout: Duration) {
        // A failed poll only costs the wait: the readers are tried anyway.
        if self.poll.poll(&mut self.events, Some(timeout)).is_err() {
            std::thread::sleep(timeout.min(Duration::from_millis(1)));
        }
    }

    /// Waits for a reader until `idle_at` at the latest; false once that
    /// has passed (the source then reports `Idle`).
    fn wait_until(&mut self, idle_at: Instant) -> bool {
        let left = idle_at.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return false;
        }
        self.wait(left);
        true
    }
}

/// The configured torque and camera sources on one participant.
pub fn sources(
    config: &Config,
    clock: Arc<dyn Clock>,
    epoch: EpochMap,
    pipeline: VisionPipeline,
) -> Result<(Ros2Torque, Ros2Vision), Ros2Error> {
    let link = Ros2Link::open(config, clock.clone())?;
    let t = &config.topics;
    // Depth: a 1 kHz stream read at 40 Hz polls often; 64 covers a pause.
    let mut joints = link.reader(&t.joint_states, ("sensor_msgs", "JointState"), 64)?;
    let mut color = link.reader(&t.color, ("sensor_msgs", "Image"), 2)?;
    let mut depth = link.reader(&t.depth, ("sensor_msgs", "Image"), 2)?;
    let mut info = link.reader(&t.camera_info, ("sensor_msgs", "CameraInfo"), 1)?;
    // Trial annotations, as a data-collection interface publishes them: the
    // next object presented rearms the FSM, and runs are scored.
    let mut trials = link.reader(&t.trial, ("std_msgs", "String"), 8)?;
    let joint_wait = Waiter::new(&mut [&mut joints, &mut trials], &link)?;
    let camera_wait = Waiter::new(&mut [&mut color, &mut depth, &mut info], &link)?;
    let torque = Ros2Torque {
        joints,
        trials,
        wait: joint_wait,
        live: LiveJoints::new(config, epoch),
        clock: clock.clone(),
        _link: link.clone(),
    };
    let vision = Ros2Vision {
        color,
        depth,
        info,
        wait: camera_wait,
        live: LiveCamera::new(config, epoch, pipeline),
        clock,
        _link: link,
    };
    Ok((torque, vision))
}

/// Which configured topic a raw message came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RawTopic {
    JointStates,
    Color,
    Depth,
    CameraInfo,
    Trial,
}

impl RawTopic {
    pub const ALL: [RawTopic; 5] =
        [RawTopic::JointStates, RawTopic::Color, RawTopic::Depth, RawTopic::CameraInfo, RawTopic::Trial];

    pub fn index(self) -> usize {
        self as usize
    }
}

/// The configured topics exactly as they come off the wire, for
/// `handover record`: nothing decimated, paired or decoded here.
pub struct Ros2Taps {
    readers: Vec<(RawTopic, Reader)>,
    wait: Waiter,
    /// The reader tried first next time, so a busy topic cannot starve the rest.
    turn: usize,
    _link: Arc<Ros2Link>,
}

impl Ros2Taps {
    pub fn open(config: &Config, clock: Arc<dyn Clock>) -> Result<Self, Ros2Error> {
        let link = Ros2Link::open(config, clock)?;
        let t = &config.topics;
        // Deep enough for a second of 1 kHz joint states while the disk stalls.
        let mut readers = vec![
            (RawTopic::JointStates, link.reader(&t.joint_states, ("sensor_msgs", "JointState"), 1024)?),
            (RawTopic::Color, link.reader(&t.color, ("sensor_msgs", "Image"), 8)?),
            (RawTopic::Depth, link.reader(&t.depth, ("sensor_msgs", "Image"), 8)?),
            (RawTopic::CameraInfo, link.reader(&t.camera_info, ("sensor_msgs", "CameraInfo"), 8)?),
            (RawTopic::Trial, link.reader(&t.trial, ("std_msgs", "String"), 16)?),
        ];
        let wait = Waiter::new(&mut readers.iter_mut().map(|(_, r)| r).collect::<Vec<_>>(), &link)?;
        Ok(Ros2Taps { readers, wait, turn: 0, _link: link })
    }

    /// The next message of any topic, waiting at most `timeout` for one.
    pub fn next(&mut self, timeout: Duration) -> Option<(RawTopic, RawSample)> {
        if let Some(m) = self.take_any() {
            return Some(m);
        }
        self.wait.wait(timeout);
        self.take_any()
    }

    fn take_any(&mut self) -> Option<(RawTopic, RawSample)> {
        let n = self.readers.len();
        for k in 0..n {
            let i = (self.turn + k) % n;
            let (topic, reader) = &mut self.readers[i];
            if let Some(raw) = reader.take() {
                self.turn = (i + 1) % n;
                return Some((*topic, raw));
            }
        }
        None
    }

    /// Each topic's name and what it delivered so far.
    pub fn stats(&self) -> impl Iterator<Item = (RawTopic, &str, &TopicStats)> {
        self.readers.iter().map(|(t, r)| (*t, r.topic.as_str(), &r.stats))
    }
}

/// Latencies kept for the closing figures (about an hour at 40 Hz).
const LATENCY_SAMPLES: usize = 1 << 17;

/// Logs a problem once when it starts and once when it clears.
fn note_trouble(state: &mut Option<String>, now: Option<String>, topic: &str) {
    match (&*state, &now) {
        (None, Some(m)) => tracing::error!("ROS 2 {topic}: {m}; holding"),
        (Some(_), None) => tracing::info!("ROS 2 {topic}: messages usable again"),
        _ => {}
    }
    *state = now;
}

/// `/joint_states` as torque samples at the model's rate.
pub struct Ros2Torque {
    joints: Reader,
    trials: Reader,
    wait: Waiter,
    live: LiveJoints,
    clock: Arc<dyn Clock>,
    _link: Arc<Ros2Link>,
}

/// The live joint-state and trial path, one raw message at a time and
/// without DDS: [`Ros2Torque`]'s readers feed it (and a test feeds it a
/// dump's messages, to compare with replay).
pub struct LiveJoints {
    topic: String,
    epoch: EpochMap,
    ingest: JointIngest,
    trouble: Option<String>,
    latency_us: Vec<f32>,
}

impl LiveJoints {
    /// `epoch`: ROS time onto the controller's clock.
    pub fn new(config: &Config, epoch: EpochMap) -> Self {
        LiveJoints {
            topic: config.topics.joint_states.clone(),
            epoch,
            ingest: JointIngest::new(config.torque.joint_names.clone(), config.torque.period_ns()),
            trouble: None,
            latency_us: Vec::with_capacity(LATENCY_SAMPLES),
        }
    }

    /// A trial annotation (JSON in a std_msgs/String, times in ROS time).
    pub fn trial(&self, bytes: &[u8]) -> Result<TrialMarker, String> {
        let a = TrialAnnotation::from_cdr(bytes)?;
        let local = |ns: u64| {
            i64::try_from(ns)
                .ok()
                .and_then(|ns| self.epoch.local(ns))
                .ok_or_else(|| format!("trial {}: time {ns} ns", a.trial))
        };
        let m = a.to_marker()?;
        Ok(TrialMarker {
            start: local(a.start_ns)?,
            action_start: local(a.action_start_ns)?,
            end: local(a.end_ns)?,
            contact: a.contact_ns.map(local).transpose()?,
            ..m
        })
    }

    /// The sample to send for one JointState (CDR), arrived at `arrival`, if any.
    pub fn sample(&mut self, bytes: &[u8], arrival: Timestamp) -> Option<TorqueSample> {
        let js = match JointState::decode(bytes) {
            Ok(js) => js,
            Err(e) => {
                note_trouble(&mut self.trouble, Some(format!("undecodable JointState: {e}")), &self.topic);
                // Bad data is a fault, never a gap to wait out.
                return Some(TorqueSample {
                    time: self.ingest.last_sent().unwrap_or(arrival),
                    torques_nm: [f64::NAN; JOINTS],
                    positions_rad: None,
                    tool_wrench: None,
                });
            }
        };
        let Some(stamp) = self.epoch.local(js.header.stamp.as_nanos()) else {
            let m = format!(
                "stamp {} s lies before the controller started",
                js.header.stamp.as_nanos() as f64 * 1e-9
            );
            note_trouble(&mut self.trouble, Some(m), &self.topic);
            return None;
        };
        let kept = self.ingest.offer(&js, stamp.as_nanos(), stamp)?;
        note_trouble(&mut self.trouble, kept.reading.as_ref().err().cloned(), &self.topic);
        if self.latency_us.len() < LATENCY_SAMPLES {
            let ns = arrival.as_nanos() as i128 - stamp.as_nanos() as i128;
            self.latency_us.push(ns as f32 / 1e3);
        }
        Some(kept.sample())
    }
}

impl TorqueSource for Ros2Torque {
    fn next(&mut self, stop: &std::sync::atomic::AtomicBool) -> Option<TorqueItem> {
        let idle_at = Instant::now() + IDLE_AFTER;
        loop {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return None;
            }
            if let Some(raw) = self.trials.take() {
                match self.live.trial(&raw.bytes) {
                    Ok(m) => return Some(TorqueItem::Trial(m)),
                    Err(e) => tracing::warn!("ROS 2 {}: {e}; ignored", self.trials.topic),
                }
                continue;
            }
            if let Some(raw) = self.joints.take() {
                let arrival = self.clock.now();
                if let Some(s) = self.live.sample(&raw.bytes, arrival) {
                    return Some(TorqueItem::Sample(s));
                }
                continue;
            }
            if !self.wait.wait_until(idle_at) {
                return Some(TorqueItem::Idle);
            }
        }
    }
}

impl Drop for Ros2Torque {
    fn drop(&mut self) {
        let s = &self.joints.stats;
        let l = crate::stats::sorted(self.live.latency_us.iter().map(|&us| f64::from(us)).collect());
        let q = |p: f64| crate::stats::percentile(&l, p).unwrap_or(f64::NAN);
        tracing::info!(
            "ROS 2 {}: {} messages from {} writer(s), {} lost; {} samples to the ring; stamp-to-intake latency \
             p50 {:.0} us, p99 {:.0} us",
            self.joints.topic,
            s.received.count,
            s.writers(),
            s.lost,
            l.len(),
            q(0.5),
            q(0.99)
        );
    }
}

/// Colour and depth images, paired by stamp, through the vision pipeline.
pub struct Ros2Vision {
    color: Reader,
    depth: Reader,
    info: Reader,
    wait: Waiter,
    live: LiveCamera,
    clock: Arc<dyn Clock>,
    _link: Arc<Ros2Link>,
}

/// The live camera path, one raw message at a time and without DDS:
/// [`Ros2Vision`]'s readers feed it (and a test feeds it a dump's
/// messages, to compare with replay).
pub struct LiveCamera {
    topics: [String; 3],
    epoch: EpochMap,
    ingest: CameraIngest,
    pipeline: VisionPipeline,
    /// Frames through the detector, by frame time.
    processed: RateCounter,
    trouble: Option<String>,
}

impl LiveCamera {
    pub fn new(config: &Config, epoch: EpochMap, pipeline: VisionPipeline) -> Self {
        let t = &config.topics;
        LiveCamera {
            topics: [t.color.clone(), t.depth.clone(), t.camera_info.clone()],
            epoch,
            ingest: CameraIngest::new(config.sources.ros2.pair_tolerance_ms * 1_000_000),
            pipeline,
            processed: RateCounter::default(),
            trouble: None,
        }
    }

    /// A CameraInfo (CDR): its intrinsics replace the configured ones.
    pub fn camera_info(&mut self, bytes: &[u8]) {
        match CameraInfo::decode(bytes) {
            Ok(ci) => {
                if let Some(k) = self.ingest.camera_info(&ci, &mut self.pipeline) {
                    tracing::info!("ROS 2 {}: camera intrinsics {k:?}", self.topics[2]);
                }
            }
            Err(e) => tracing::warn!("ROS 2 {}: undecodable CameraInfo: {e}", self.topics[2]),
        }
    }

    /// Holds a colour or depth Image (CDR), arrived at `arrival`, as its
    /// stream's newest; [`verdict`](Self::verdict) pairs what is held.
    pub fn image(&mut self, half: Half, bytes: &[u8], arrival: Timestamp) {
        let held = Image::decode(bytes).map_err(|e| format!("undecodable Image: {e}")).and_then(|img| {
            // A stamp before the controller started is no capture of this run.
            match self.epoch.local(img.header.stamp.as_nanos()) {
                Some(stamp) => self.ingest.hold(half, &img, stamp, arrival),
                None => Ok(()),
            }
        });
        if let Err(e) = held {
            let topic = if half == Half::Color { &self.topics[0] } else { &self.topics[1] };
            note_trouble(&mut self.trouble, Some(e), topic);
        }
    }

    /// The verdict of the held pair, if they are one capture
    /// (`sources::ingest`, as replay makes it).
    pub fn verdict(&mut self) -> Option<crate::domain::VisionVerdict> {
        match self.ingest.resolve(&mut self.pipeline)? {
            Ok(v) => {
                note_trouble(&mut self.trouble, None, &self.topics[0]);
                self.processed.observe(v.frame_time);
                Some(v)
            }
            Err(m) => {
                // No verdict: vision goes stale and the FSM holds.
                note_trouble(&mut self.trouble, Some(m), &self.topics[0]);
                None
            }
        }
    }
}

impl Ros2Vision {
    /// Takes everything waiting: the camera's intrinsics, and the newest
    /// image of each stream held for pairing.
    fn drain(&mut self) {
        while let Some(raw) = self.info.take() {
            self.live.camera_info(&raw.bytes);
        }
        for half in [Half::Color, Half::Depth] {
            loop {
                let reader = if half == Half::Color { &mut self.color } else { &mut self.depth };
                let Some(raw) = reader.take() else { break };
                self.live.image(half, &raw.bytes, self.clock.now());
            }
        }
    }
}

impl VisionSource for Ros2Vision {
    fn next(&mut self, stop: &std::sync::atomic::AtomicBool) -> Option<VisionItem> {
        let idle_at = Instant::now() + IDLE_AFTER;
        loop {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return None;
            }
            self.drain();
            if let Some(v) = self.live.verdict() {
                return Some(VisionItem::Verdict(v));
            }
            if !self.wait.wait_until(idle_at) {
                return Some(VisionItem::Idle);
            }
        }
    }
}

impl Drop for Ros2Vision {
    fn drop(&mut self) {
        let (c, d) = (&self.color.stats, &self.depth.stats);
        tracing::info!(
            "ROS 2 {}: {} images at {:.1} frames/s, {} lost; {}: {} images at {:.1} frames/s, {} lost; {} pairs \
             through the detector ({:.1} frames/s)",
            self.color.topic,
            c.received.count,
            c.received.rate_hz(),
            c.lost,
            self.depth.topic,
            d.received.count,
            d.received.rate_hz(),
            d.lost,
            self.live.processed.count,
            self.live.processed.rate_hz()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_gaps_per_writer_count_as_lost() {
        let mut s = TopicStats::default();
        let a = rustdds::GUID::from_bytes([7; 16]);
        for (i, seq) in [5, 6, 7, 9, 10, 14].into_iter().enumerate() {
            s.observe(a, seq, Timestamp::from_millis(100 * i as u64));
        }
        assert_eq!((s.received.count, s.lost), (6, 1 + 3));
        assert!((s.received.rate_hz() - 10.0).abs() < 1e-9);
        // A late (reordered) sample is not a loss twice.
        s.observe(a, 8, Timestamp::from_millis(500));
        assert_eq!(s.lost, 4);
    }

    #[test]
    fn the_adapter_puts_the_encapsulation_header_back() {
        let raw = RawDecoder.decode_bytes(&[1, 2, 3], RepresentationIdentifier::CDR_LE).unwrap();
        assert_eq!(raw.bytes, [0, 1, 0, 0, 1, 2, 3]);
        let js = JointState { name: vec!["joint_1".into()], effort: vec![1.5], ..JointState::default() };
        let bytes = js.encode().unwrap();
        let raw = RawDecoder.decode_bytes(&bytes[4..], RepresentationIdentifier::CDR_LE).unwrap();
        assert_eq!(JointState::decode(&raw.bytes).unwrap(), js);
    }
}
