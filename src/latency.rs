//! The latency harness (`handover bench latency`): the real runtime threads
//! (intake, classifier with the configured torque CNN, FSM, hand writer) on a
//! virtual sensor feed, and the real SDH driver on a pseudo-terminal whose
//! far end runs the simulated firmware. It measures, per release, the time
//! from the moment the torque sample that completed the evidence entered
//! the controller to the moment the release's first bytes (`p=`, the open
//! targets) arrived at the firmware's end of the tty; and the jitter of the
//! torque cycle at its real rate.
//!
//! The feed plays the simulator's receivers (pull, pull-up and hold trials,
//! so that every trial ends in a release) with the camera's ground-truth
//! grasp. Time inside the controller is a [`VirtualClock`] that the feed
//! moves: phase 1 runs `speedup` times faster than real time (many releases
//! in little wall time; each sample is still processed alone, the pipeline
//! idles between samples as it does live); phase 2 runs at the real 40 Hz to
//! measure the cycle's jitter. Latencies are wall-clock ([`Instant`]).

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use serialport::SerialPort;

use crate::config::{Config, HandTransport, LoadedConfig};
use crate::domain::{ActionClass, HandCommand};
use crate::hand::firmware::{self, ReleaseWatch, SimulatedSdh};
use crate::hand::{Hand, HandError, SdhHand, SerialTransport};
use crate::runtime::decisions::Decision;
use crate::runtime::{Assembly, RunReport};
use crate::sources::pacer::Pacer;
use crate::sources::sim::{SimTorque, SimVision};
use crate::sources::{TorqueItem, TorqueSource, VisionItem, VisionSource};
use crate::time::{Clock, Timestamp, VirtualClock};

/// The budget of one release, torque sample to bytes on the wire (us).
pub const RELEASE_DEADLINE_US: f64 = 1_000.0;

/// What to run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LatencyOptions {
    /// Torque cycles of the accelerated phase (the release latencies).
    pub cycles: u64,
    /// How much faster than real time the accelerated phase runs.
    pub speedup: f64,
    /// Torque cycles of the real-time phase (the cycle's jitter); 0 skips it.
    pub realtime_cycles: u64,
}

impl Default for LatencyOptions {
    fn default() -> Self {
        LatencyOptions { cycles: 10_000, speedup: 20.0, realtime_cycles: 400 }
    }
}

/// Order statistics of a set of durations, in microseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Stats {
    pub count: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

impl Stats {
    pub fn of(us: Vec<f64>) -> Stats {
        let us = crate::stats::sorted(us);
        let q = |p: f64| crate::stats::percentile(&us, p);
        let (Some(p50_us), Some(p99_us), Some(p999_us), Some(max_us)) = (q(0.5), q(0.99), q(0.999), q(1.0))
        else {
            return Stats::default();
        };
        Stats { count: us.len(), p50_us, p99_us, p999_us, max_us }
    }
}

/// One phase's figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PhaseReport {
    pub cycles: u64,
    pub speedup: f64,
    pub wall_s: f64,
    /// Sample that completed the evidence -> release bytes at the tty's far end.
    pub release_latency: Stats,
    /// Releases completed by a camera frame rather than a torque sample
    /// (not in `release_latency`).
    pub releases_completed_by_vision: u64,
    /// How late each torque sample entered the controller against its
    /// schedule (the intake thread's wake-up).
    pub cycle_lateness: Stats,
    /// |interval between consecutive samples - the period|.
    pub cycle_jitter: Stats,
    /// Times the feed fell more than a period behind (the machine paused
    /// it) and shifted its schedule rather than burst.
    pub schedule_slips: u64,
    /// Releases slower than [`RELEASE_DEADLINE_US`].
    pub deadline_misses: u64,
    /// The same as a share of the releases measured (%): the target is the
    /// p99 target restated, at most 1% (benches/budgets.toml has CI's row).
    pub deadline_miss_percent: f64,
    /// Resident memory after warm-up (a tenth of the cycles) and at the end,
    /// and the growth between (KiB): a soak's leak check.
    pub rss_warm_kb: Option<u64>,
    pub rss_end_kb: Option<u64>,
    pub rss_growth_kb: Option<i64>,
    pub run: RunCounts,
}

/// The runtime's own counters at the end of a phase.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunCounts {
    pub torque_samples: u64,
    pub torque_verdicts: u64,
    pub releases: u64,
    pub faults: u64,
    pub dropped_events: u64,
    pub stalls: u64,
}

impl From<RunReport> for RunCounts {
    fn from(r: RunReport) -> Self {
        RunCounts {
            torque_samples: r.torque_samples,
            torque_verdicts: r.torque_verdicts,
            releases: r.releases,
            faults: r.faults,
            dropped_events: r.dropped_events,
            stalls: r.stalls,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LatencyReport {
    pub model: String,
    pub rate_hz: f64,
    pub accelerated: PhaseReport,
    pub realtime: Option<PhaseReport>,
}

#[derive(Debug, thiserror::Error)]
pub enum LatencyError {
    #[error("pseudo-terminal: {0}")]
    Pty(String),
    #[error("hand on the pseudo-terminal: {0}")]
    Hand(#[from] HandError),
    #[error(transparent)]
    Model(#[from] crate::torque::ModelError),
    #[error(transparent)]
    Arm(#[from] crate::arm::ArmError),
    #[error(transparent)]
    Runtime(#[from] crate::runtime::RuntimeError),
    #[error("{releases} releases decided but {taps} seen on the tty")]
    Unmatched { releases: usize, taps: usize },
    #[error("{0}")]
    Options(String),
    /// The phase ran far past its expected wall time and was stopped.
    #[error(
        "the {speedup}x phase was stopped after {waited_s:.0} s (expected {expected_s:.0} s): {samples} of \
         {cycles} samples fed, controller clock at {clock}"
    )]
    Overran { speedup: f64, waited_s: f64, expected_s: f64, samples: usize, cycles: u64, clock: Timestamp },
}

/// Runs both phases on `loaded`'s torque model, FSM and hand settings.
pub fn run(loaded: &LoadedConfig, opts: &LatencyOptions) -> Result<LatencyReport, LatencyError> {
    if !(1.0..=100.0).contains(&opts.speedup) {
        return Err(LatencyError::Options(format!("--speedup {} must be in 1..=100", opts.speedup)));
    }
    if opts.cycles == 0 {
        return Err(LatencyError::Options("--cycles must be at least 1".into()));
    }
    let config = &loaded.config;
    let model = loaded.resolve(&config.torque.model);
    let accelerated = phase(loaded, opts.cycles, opts.speedup)?;
    let realtime =
        if opts.realtime_cycles > 0 { Some(phase(loaded, opts.realtime_cycles, 1.0)?) } else { None };
    Ok(LatencyReport {
        model: model.display().to_string(),
        rate_hz: config.torque.rate_hz,
        accelerated,
        realtime,
    })
}

/// Emission instants of the samples, by index (sample i at origin + i periods).
type Emitted = Arc<Mutex<Vec<Instant>>>;

/// The simulator's torques, each sample handed over at its wall-clock slot
/// (`period / speedup` apart), moving the controller's clock to its stamp.
struct FeedTorque {
    inner: SimTorque,
    clock: VirtualClock,
    start: Instant,
    wall_period: Duration,
    samples: u64,
    limit: u64,
    emitted: Emitted,
    /// Times the schedule was shifted (see `next`).
    slips: u64,
    /// Each sample's emission against its unshifted slot (us).
    lateness_us: Vec<f64>,
    /// Resident memory a tenth of the way in (after warm-up) and at the
    /// last sample (the threads still running).
    rss_warm_kb: Option<u64>,
    rss_end_kb: Option<u64>,
    report: Arc<Mutex<FeedReport>>,
}

#[derive(Clone, Debug, Default)]
struct FeedReport {
    slips: u64,
    lateness_us: Vec<f64>,
    rss_warm_kb: Option<u64>,
    rss_end_kb: Option<u64>,
}

impl Drop for FeedTorque {
    fn drop(&mut self) {
        if let Ok(mut r) = self.report.lock() {
            *r = FeedReport {
                slips: self.slips,
                lateness_us: std::mem::take(&mut self.lateness_us),
                rss_warm_kb: self.rss_warm_kb,
                rss_end_kb: self.rss_end_kb,
            };
        }
    }
}

/// An empty vector with room for `n`, every page of it written once.
fn prefaulted<T: Clone>(n: usize, fill: T) -> Vec<T> {
    let mut v = Vec::with_capacity(n);
    v.resize(n, fill);
    v.clear();
    v
}

/// This process's resident memory (KiB), from /proc/self/statm.
pub fn resident_kb() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    // SAFETY: sysconf has no memory effects.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    Some(pages * u64::try_from(page).ok()? / 1024)
}

impl TorqueSource for FeedTorque {
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem> {
        let item = self.inner.next(stop)?;
        let TorqueItem::Sample(s) = item else { return Some(item) };
        if self.samples >= self.limit {
            return None;
        }
        let due = self.start + self.wall_period.mul_f64(self.samples as f64);
        // A feed that fell behind (the machine paused it) must not catch up
        // in a burst: on the virtual clock a burst is a jump in time, which
        // the controller rightly sees as stalled threads. Shift the
        // schedule instead; the lateness still counts, once.
        let behind = Instant::now().saturating_duration_since(due);
        if behind > self.wall_period {
            self.start += behind;
            self.slips += 1;
        }
        sleep_until(due.max(self.start + self.wall_period.mul_f64(self.samples as f64)), stop)?;
        self.clock.advance_to(s.time);
        let now = Instant::now();
        self.lateness_us.push(now.saturating_duration_since(due).as_secs_f64() * 1e6);
        if self.samples == self.limit / 10 {
            self.rss_warm_kb = resident_kb();
        }
        if self.samples + 1 == self.limit {
            self.rss_end_kb = resident_kb();
        }
        if let Ok(mut e) = self.emitted.lock() {
            e.push(now);
        }
        self.samples += 1;
        Some(TorqueItem::Sample(s))
    }
}

/// The ground-truth camera, each verdict handed over once the controller's
/// clock has reached its frame time.
struct FeedVision {
    inner: SimVision,
    clock: VirtualClock,
}

impl VisionSource for FeedVision {
    fn next(&mut self, stop: &AtomicBool) -> Option<VisionItem> {
        let VisionItem::Verdict(v) = self.inner.next(stop)? else { return Some(VisionItem::Idle) };
        while self.clock.now() < v.frame_time {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return None;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Some(VisionItem::Verdict(v))
    }
}

/// Sleeps until `due` (the last stretch spinning: a sleep overshoots by tens
/// of microseconds); `None` on stop.
fn sleep_until(due: Instant, stop: &AtomicBool) -> Option<()> {
    loop {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            return None;
        }
        let now = Instant::now();
        if now >= due {
            return Some(());
        }
        let left = due - now;
        if left > Duration::from_micros(300) {
            std::thread::sleep((left - Duration::from_micros(200)).min(Duration::from_millis(20)));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// What the decisions thread saw: the input before each release.
#[derive(Default)]
struct Evidence {
    last_torque_end: Option<Timestamp>,
    last_was_vision: bool,
    /// Per release: the completing torque window's end, or `None` when a
    /// camera frame completed it.
    releases: Vec<Option<Timestamp>>,
}

fn phase(loaded: &LoadedConfig, cycles: u64, speedup: f64) -> Result<PhaseReport, LatencyError> {
    let config: &Config = &loaded.config;
    let classifier = crate::torque::classifier::TorqueClassifier::load_configured(loaded)?;
    let mut session = crate::sources::sim::session(config)?;
    let receiving = [ActionClass::Pull, ActionClass::PullUp, ActionClass::Hold];
    // Fresh, so not shared yet.
    if let Some(s) = Arc::get_mut(&mut session) {
        s.retain_actions(&receiving);
    }
    let period_ns = config.torque.period_ns();
    let origin = Timestamp::from_millis(1_000);
    let clock = VirtualClock::new(origin);

    // The hand: the real driver on a pty, the simulated firmware at its far end.
    let (master, slave) = serialport::TTYPort::pair().map_err(|e| LatencyError::Pty(e.to_string()))?;
    let device = slave.name().ok_or_else(|| LatencyError::Pty("the slave has no name".into()))?;
    let seen = Arc::new(Mutex::new(Vec::with_capacity(4096)));
    let sim = firmware::spawn(SimulatedSdh::new(), ReleaseWatch::new(master).recording(seen.clone()));
    let mut hand_cfg = config.hand.clone();
    hand_cfg.transport = HandTransport::Serial;
    let transport = SerialTransport::open(&device, hand_cfg.serial.baud)
        .map_err(|e| HandError::from_transport(e, "open serial", Duration::ZERO))?;
    let mut hand = SdhHand::new(transport, crate::hand::HandOptions::from_config(&hand_cfg))?;
    hand.connect()?;

    // The harness's own buffers are touched now, so their pages do not
    // show up as the controller's memory growth later.
    let emitted: Emitted = Arc::new(Mutex::new(prefaulted(cycles as usize, Instant::now())));
    let feed_report = Arc::new(Mutex::new(FeedReport::default()));
    let start = Instant::now() + Duration::from_millis(20);
    let wall_period = Duration::from_nanos((period_ns as f64 / speedup).round() as u64);
    let torque = FeedTorque {
        inner: SimTorque::new(session.clone(), Pacer::unpaced(origin, period_ns), origin),
        clock: clock.clone(),
        start,
        wall_period,
        samples: 0,
        limit: cycles,
        emitted: emitted.clone(),
        slips: 0,
        lateness_us: prefaulted(cycles as usize, 0.0),
        rss_warm_kb: None,
        rss_end_kb: None,
        report: feed_report.clone(),
    };
    let frame_ns = config.vision.period_ns();
    let vision = FeedVision {
        inner: SimVision::new(session.clone(), Pacer::unpaced(origin, frame_ns), origin),
        clock: clock.clone(),
    };
    let evidence = Arc::new(Mutex::new(Evidence::default()));
    let ev = evidence.clone();
    let on_decision = Box::new(move |d: &Decision| {
        let Ok(mut e) = ev.lock() else { return };
        match d {
            Decision::Verdict(v) => {
                e.last_torque_end = Some(v.window_end);
                e.last_was_vision = false;
            }
            Decision::Vision(_) => e.last_was_vision = true,
            Decision::Command { command: HandCommand::Release, .. } => {
                let r = if e.last_was_vision { None } else { e.last_torque_end };
                e.releases.push(r);
            }
            _ => {}
        }
    });
    let parts = Assembly {
        clock: Arc::new(clock.clone()) as Arc<dyn Clock>,
        torque: Box::new(torque),
        vision: Box::new(vision),
        classifier,
        hand: Box::new(hand),
        on_decision,
        notify: None,
    };
    let mut run_config = config.clone();
    run_config.hand = hand_cfg;
    let t0 = Instant::now();
    // A phase that hangs must fail with what it was doing, not stall CI:
    // stopped after three times its expected wall time and half a minute.
    let expected = wall_period.mul_f64(cycles as f64);
    let limit = expected * 3 + Duration::from_secs(30);
    let stop = Arc::new(AtomicBool::new(false));
    let done = Arc::new(AtomicBool::new(false));
    let overran = Arc::new(AtomicBool::new(false));
    let watchdog = {
        let (stop, done, overran) = (stop.clone(), done.clone(), overran.clone());
        std::thread::spawn(move || {
            while !done.load(std::sync::atomic::Ordering::Relaxed) {
                if t0.elapsed() > limit {
                    overran.store(true, std::sync::atomic::Ordering::Relaxed);
                    stop.store(true, std::sync::atomic::Ordering::Relaxed);
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    };
    let report = crate::runtime::run(&run_config, parts, stop);
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = watchdog.join();
    if overran.load(std::sync::atomic::Ordering::Relaxed) {
        return Err(LatencyError::Overran {
            speedup,
            waited_s: t0.elapsed().as_secs_f64(),
            expected_s: expected.as_secs_f64(),
            samples: emitted.lock().map(|e| e.len()).unwrap_or(0),
            cycles,
            clock: clock.now(),
        });
    }
    let report = report?;
    let wall_s = t0.elapsed().as_secs_f64();
    // The last release's bytes may still be on their way.
    std::thread::sleep(Duration::from_millis(50));
    let _ = sim.stop();
    drop(slave);

    let emitted = emitted.lock().map(|e| e.clone()).unwrap_or_default();
    let seen = seen.lock().map(|s| s.clone()).unwrap_or_default();
    let releases = evidence.lock().map(|e| e.releases.clone()).unwrap_or_default();
    if releases.len() != seen.len() {
        return Err(LatencyError::Unmatched { releases: releases.len(), taps: seen.len() });
    }
    let mut latencies = Vec::with_capacity(releases.len());
    let mut by_vision = 0;
    for (evidence, tap) in releases.iter().zip(&seen) {
        let Some(end) = evidence else {
            by_vision += 1;
            continue;
        };
        let index = (end.as_nanos().saturating_sub(origin.as_nanos()) / period_ns) as usize;
        if let Some(sent) = emitted.get(index) {
            latencies.push(tap.saturating_duration_since(*sent).as_secs_f64() * 1e6);
        }
    }
    let feed = feed_report.lock().map(|s| s.clone()).unwrap_or_default();
    let rss_end_kb = feed.rss_end_kb;
    let (schedule_slips, lateness) = (feed.slips, feed.lateness_us);
    let rss_growth_kb = match (feed.rss_warm_kb, rss_end_kb) {
        (Some(a), Some(b)) => Some(b as i64 - a as i64),
        _ => None,
    };
    let deadline_misses = latencies.iter().filter(|&&us| us > RELEASE_DEADLINE_US).count() as u64;
    let deadline_miss_percent = 100.0 * deadline_misses as f64 / latencies.len().max(1) as f64;
    let jitter: Vec<f64> = emitted
        .windows(2)
        .map(|w| ((w[1] - w[0]).as_secs_f64() - wall_period.as_secs_f64()).abs() * 1e6)
        .collect();
    Ok(PhaseReport {
        cycles,
        speedup,
        wall_s,
        release_latency: Stats::of(latencies),
        releases_completed_by_vision: by_vision,
        cycle_lateness: Stats::of(lateness),
        schedule_slips,
        deadline_misses,
        deadline_miss_percent,
        rss_warm_kb: feed.rss_warm_kb,
        rss_end_kb,
        rss_growth_kb,
        cycle_jitter: Stats::of(jitter),
        run: report.into(),
    })
}

/// The report as a table for people.
pub fn table(r: &LatencyReport) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "latency harness: model {}, torque at {} Hz, hand: SDH driver on a pty",
        r.model, r.rate_hz
    );
    let _ = writeln!(
        t,
        "{:<44} {:>7} {:>9} {:>9} {:>9} {:>9}",
        "measure (us)", "count", "p50", "p99", "p99.9", "max"
    );
    let row = |t: &mut String, name: &str, s: &Stats| {
        let _ = writeln!(
            t,
            "{name:<44} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            s.count, s.p50_us, s.p99_us, s.p999_us, s.max_us
        );
    };
    for (label, p) in [("accelerated", Some(&r.accelerated)), ("real time", r.realtime.as_ref())] {
        let Some(p) = p else { continue };
        let _ = writeln!(
            t,
            "-- {label}: {} cycles at {}x in {:.1} s ({} schedule slips); {} releases ({} completed by a camera \
             frame), {} faults, {} stalls, {} dropped events",
            p.cycles,
            p.speedup,
            p.wall_s,
            p.schedule_slips,
            p.run.releases,
            p.releases_completed_by_vision,
            p.run.faults,
            p.run.stalls,
            p.run.dropped_events
        );
        let _ = writeln!(
            t,
            "   {} releases ({:.2}%) past the {:.0} us deadline; resident memory {} KiB after warm-up, {} KiB at the end \
             ({} KiB growth)",
            p.deadline_misses,
            p.deadline_miss_percent,
            RELEASE_DEADLINE_US,
            p.rss_warm_kb.map_or("?".into(), |v| v.to_string()),
            p.rss_end_kb.map_or("?".into(), |v| v.to_string()),
            p.rss_growth_kb.map_or("?".into(), |v| format!("{v:+}"))
        );
        row(&mut t, "torque sample -> release bytes on the tty", &p.release_latency);
        row(&mut t, "torque sample lateness vs its schedule", &p.cycle_lateness);
        row(&mut t, "torque cycle jitter |interval - period|", &p.cycle_jitter);
    }
    t
}
