//! The threads of one controller process and how they are joined.
//!
//! ```text
//!  torque source ──► torque-intake ──ring──► classifier ──┐
//!                        │ (faults, trial markers)        │ verdicts
//!  camera source ──► camera ──────────────────────────────┤
//!                                                         ▼
//!                        supervisor ──(stalls)──────────► fsm ──► hand-writer ──► hand
//!                                                         │  ◄──(acks)──┘
//!                                                         ▼
//!                                                     decisions (printing)
//! ```
//!
//! Channels are bounded and producers use `try_send`: a slow consumer never
//! blocks a producer (a dropped verdict turns into staleness, which the FSM
//! treats as a fault). The torque window is a lock-free ring; the
//! classifier runs on the intake thread once a window is complete
//! (`runtime.classify_on_intake`, one hand-off fewer) or on a thread of its
//! own woken by a one-slot channel, as drawn; camera verdicts reach the
//! FSM through a newest-wins slot ([`latest`]). Logging goes
//! through a non-blocking writer set up at the edge; printing decisions
//! happens on its own thread. Shutdown (stop flag, e.g. from SIGINT or
//! SIGTERM, or the run's duration) joins every thread and never commands the
//! hand: it is left holding.

pub mod counters;
pub mod decision_log;
pub mod decisions;
pub mod heartbeat;
pub mod latest;
pub mod lockstep;
pub mod realtime;
pub mod replay;
pub mod service;
pub mod stages;

pub use counters::{Counters, RunReport};

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender, TrySendError};

use crate::config::Config;
use crate::domain::{HandCommand, VisionVerdict};
use crate::fusion::{Event, FaultReason, Fsm, FsmConfig};
use crate::hand::Hand;
use crate::sources::{TorqueItem, TorqueSource, VisionItem, VisionSource};
use crate::time::{duration_nanos, Clock};
use crate::torque::{TorqueClassifier, TorqueRing};
use decisions::Decision;
use heartbeat::{Heartbeats, Worker};
use latest::{latest, LatestSender};
use stages::{command_hand, step_fsm, Classify, Intake};

/// Everything a run needs, built by the caller (main.rs, tests, benches).
pub struct Assembly {
    pub clock: Arc<dyn Clock>,
    pub torque: Box<dyn TorqueSource>,
    pub vision: Box<dyn VisionSource>,
    pub classifier: TorqueClassifier,
    pub hand: Box<dyn Hand>,
    /// Called on the decisions thread for every record, in order.
    pub on_decision: Box<dyn FnMut(&Decision) + Send>,
    /// systemd's notify socket, when run as a `Type=notify` service.
    pub notify: Option<service::Notifier>,
}

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("hand: {0}")]
    Hand(#[from] crate::hand::HandError),
    #[error("cannot start thread {name}: {source}")]
    Spawn {
        name: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("thread {0} panicked")]
    Panicked(&'static str),
}

/// What a stage sends the FSM thread.
#[allow(clippy::large_enum_variant)] // see `Event`: no boxing in the hot path
#[derive(Clone, Copy, Debug)]
enum Input {
    Event(Event),
    Trial(crate::domain::TrialMarker),
}

/// A sender to the FSM that never blocks for data and waits briefly for the
/// events that must not be lost (faults, hand acknowledgements).
#[derive(Clone)]
struct ToFsm {
    tx: Sender<Input>,
    counters: Arc<Counters>,
}

impl ToFsm {
    fn data(&self, input: Input) {
        if let Err(TrySendError::Full(_)) = self.tx.try_send(input) {
            self.counters.dropped_events.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn critical(&self, input: Input) {
        if self.tx.send_timeout(input, Duration::from_millis(50)).is_err() {
            self.counters.dropped_events.fetch_add(1, Ordering::Relaxed);
            tracing::error!("FSM input queue full: a critical event was dropped ({input:?})");
        }
    }
}

/// How long blocking waits last, so that loops beat and see the stop flag.
const POLL: Duration = Duration::from_millis(20);

/// Shared by every worker thread.
#[derive(Clone)]
struct Ctx {
    clock: Arc<dyn Clock>,
    beats: Heartbeats,
    stop: Arc<AtomicBool>,
    to_fsm: ToFsm,
    counters: Arc<Counters>,
}

impl Ctx {
    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
    fn beat(&self, w: Worker) {
        self.beats.beat(w, self.clock.now());
    }
}

/// Runs the controller until `stop` is set or the torque source ends. The
/// hand must already be connected; it is left holding when the run ends.
pub fn run(config: &Config, parts: Assembly, stop: Arc<AtomicBool>) -> Result<RunReport, RuntimeError> {
    let Assembly { clock, torque, vision, classifier, hand, on_decision, notify } = parts;
    let (vision_tx, vision_rx, vision_replaced) = latest::<VisionVerdict>();
    let counters = Arc::new(Counters { vision_replaced, ..Counters::default() });
    let (fsm_tx, fsm_rx) = bounded::<Input>(256);
    let (wake_tx, wake_rx) = bounded::<()>(1);
    let (hand_tx, hand_rx) = bounded::<Order>(4);
    let (dec_tx, dec_rx) = bounded::<Decision>(4096);
    let ctx = Ctx {
        clock: clock.clone(),
        beats: Heartbeats::new(clock.now()),
        stop: stop.clone(),
        to_fsm: ToFsm { tx: fsm_tx, counters: counters.clone() },
        counters: counters.clone(),
    };
    let t = &config.torque;
    let max_gap_ns = (t.max_gap_periods * t.period_ns() as f64) as u64;
    let (writer, reader) = TorqueRing::pair(t.window_len(), max_gap_ns);
    let features = classifier.wants_features();
    let fsm = Fsm::new(FsmConfig::for_model(config.runtime.mode, config, features), clock.now());
    let tick = Duration::from_millis(config.runtime.tick_ms);
    let intake_config = t.clone();
    let stride = u64::from(t.stride);
    // A release decided on evidence that has since gone stale is refused.
    let max_order_age = Duration::from_millis(config.fusion.torque_stale_ms);
    let timeouts = StallTimeouts::new(config);
    let classify_on_intake = config.runtime.classify_on_intake;

    let rt = &config.realtime;
    // One warning for the whole run when real-time settings are refused.
    let rt_warned = Arc::new(AtomicBool::new(false));
    if rt.lock_memory {
        match realtime::lock_memory() {
            Ok(()) => tracing::info!("memory locked (mlockall)"),
            Err(e) => {
                rt_warned.store(true, Ordering::Relaxed);
                tracing::warn!("real-time: {e}; going on with pageable memory");
            }
        }
    }
    // Held until the run returns: the kernel drops the request with its file.
    let _cpu_latency = rt.cpu_wakeup_latency_us.and_then(|us| match realtime::hold_cpu_latency(us) {
        Ok(request) => {
            tracing::info!("CPU wake-up latency held at {us} us (PM QoS) for the run");
            Some(request)
        }
        Err(e) => {
            tracing::warn!("real-time: {e}; going on with the CPUs' idle states as they are");
            None
        }
    });
    let mut threads: Vec<(&'static str, JoinHandle<()>)> = Vec::new();
    let mut spawn = |w: Worker, f: Box<dyn FnOnce() + Send>| -> Result<(), RuntimeError> {
        let sched = rt.threads()[w as usize].1.clone();
        let (prefault_kib, warned) = (rt.prefault_stack_kib, rt_warned.clone());
        let body = move || {
            for e in realtime::enter(&sched, prefault_kib) {
                if !warned.swap(true, Ordering::Relaxed) {
                    tracing::warn!(thread = w.name(), "real-time: {e}; going on with normal scheduling");
                } else {
                    tracing::debug!(thread = w.name(), "real-time: {e}");
                }
            }
            f()
        };
        let h = std::thread::Builder::new()
            .name(w.name().to_string())
            .spawn(body)
            .map_err(|source| RuntimeError::Spawn { name: w.name(), source })?;
        threads.push((w.name(), h));
        Ok(())
    };
    let started: Result<(), RuntimeError> = (|| {
        let c = ctx.clone();
        spawn(Worker::Decisions, Box::new(move || decisions_loop(c, dec_rx, on_decision)))?;
        let c = ctx.clone();
        let d = dec_tx.clone();
        spawn(Worker::HandWriter, Box::new(move || hand_loop(c, hand, hand_rx, d, max_order_age)))?;
        let c = ctx.clone();
        let d = dec_tx.clone();
        let inputs = FsmInputs { events: fsm_rx, vision: vision_rx };
        spawn(Worker::Fsm, Box::new(move || fsm_loop(c, fsm, inputs, hand_tx, d, tick)))?;
        let c = ctx.clone();
        spawn(Worker::Camera, Box::new(move || camera_loop(c, vision, vision_tx)))?;
        let stage = Classify::new(classifier, reader, stride);
        let wake = if classify_on_intake {
            // One hand-off fewer on the release path: the window is
            // classified on the thread that has just stored its last sample.
            drop(wake_rx);
            Wake::Inline(Box::new(stage))
        } else {
            let c = ctx.clone();
            spawn(Worker::Classifier, Box::new(move || classifier_loop(c, stage, wake_rx)))?;
            Wake::Thread(wake_tx)
        };
        let c = ctx.clone();
        let intake = Intake::new(writer, &intake_config, features);
        spawn(Worker::TorqueIntake, Box::new(move || intake_loop(c, torque, intake, wake)))?;
        Ok(())
    })();
    if started.is_err() {
        stop.store(true, Ordering::Relaxed);
    }

    let service = notify.as_ref().map(|n| (n, config.runtime.mode.uses_vision()));
    supervise(&ctx, &dec_tx, &timeouts, &threads, service);
    if let Some(n) = &notify {
        n.stopping();
    }
    drop(dec_tx);
    // Producers first, the decisions printer last; a printer stuck on a
    // blocked stdout is left behind after a grace period rather than
    // hanging shutdown.
    let mut panicked = None;
    for (name, h) in threads.into_iter().rev() {
        if name == Worker::Decisions.name() {
            let deadline = std::time::Instant::now() + Duration::from_secs(2);
            while !h.is_finished() && std::time::Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(5));
            }
            if !h.is_finished() {
                tracing::warn!("decisions output blocked at shutdown; records still queued are lost");
                continue;
            }
        }
        if h.join().is_err() {
            panicked.get_or_insert(name);
        }
    }
    started?;
    if let Some(name) = panicked {
        return Err(RuntimeError::Panicked(name));
    }
    Ok(counters.report())
}

/// How late each worker may beat before it counts as stalled.
struct StallTimeouts {
    default_ns: u64,
    /// The hand writer blocks inside a release for up to the FSM's ack
    /// timeout; the FSM itself faults if the hand does not answer by then.
    hand_writer_ns: u64,
}

impl StallTimeouts {
    fn new(config: &Config) -> Self {
        let ms = |v: u64| duration_nanos(Duration::from_millis(v));
        let default_ns = ms(config.runtime.heartbeat_timeout_ms);
        StallTimeouts { default_ns, hand_writer_ns: default_ns.max(ms(config.fusion.release_ack_timeout_ms)) }
    }

    fn for_worker(&self, w: Worker) -> u64 {
        if w == Worker::HandWriter {
            self.hand_writer_ns
        } else {
            self.default_ns
        }
    }
}

/// Watches heartbeats until the stop flag is set, the torque stream ends or
/// a worker dies; tells systemd (`service`: the notifier and whether the
/// mode needs the camera) when the controller is running and, while every
/// thread beats, that it is alive.
fn supervise(
    ctx: &Ctx,
    dec: &Sender<Decision>,
    timeouts: &StallTimeouts,
    threads: &[(&'static str, JoinHandle<()>)],
    service: Option<(&service::Notifier, bool)>,
) {
    let mut reported = [false; Worker::ALL.len()];
    let mut state = service::ServiceState::default();
    while !ctx.stopping() {
        std::thread::sleep(POLL);
        // The intake ends with its stream: the run is over (the classifier,
        // woken by the closed ring, may have ended just before it). Any
        // other worker only ends on stop, so its end means it panicked:
        // stop holding.
        let finished = |w: Worker| threads.iter().any(|(n, h)| *n == w.name() && h.is_finished());
        if let Some((name, _)) = threads.iter().find(|(n, h)| h.is_finished() && *n != Worker::Camera.name())
        {
            // The intake's thread may still be returning: give it a moment.
            let grace = std::time::Instant::now() + Duration::from_millis(100);
            while !finished(Worker::TorqueIntake) && std::time::Instant::now() < grace {
                std::thread::sleep(Duration::from_millis(2));
            }
            if !finished(Worker::TorqueIntake) {
                tracing::error!(thread = name, "thread ended unexpectedly; stopping with the hand holding");
            }
            ctx.stop.store(true, Ordering::Relaxed);
            break;
        }
        let now = ctx.clock.now();
        for w in Worker::ALL {
            let timeout_ns = timeouts.for_worker(w);
            let late = ctx.beats.is_late(w, now, timeout_ns);
            let was = std::mem::replace(&mut reported[w as usize], late);
            if !late {
                if was {
                    tracing::info!(thread = w.name(), "thread beats again");
                }
                continue;
            }
            if !was {
                ctx.counters.stalls.fetch_add(1, Ordering::Relaxed);
                let waited = Duration::from_nanos(timeout_ns);
                let _ = dec.try_send(Decision::Stalled { at: now, worker: w.name() });
                if w == Worker::Decisions {
                    // Output is not on the decision path (e.g. a slow journal):
                    // records are dropped and counted, the controller goes on.
                    tracing::warn!(
                        thread = w.name(),
                        "decision output stalled for {waited:?}; records are dropped"
                    );
                } else {
                    tracing::error!(
                        thread = w.name(),
                        "thread stalled: no heartbeat for {waited:?}; holding"
                    );
                }
            }
            // Repeated every poll while the stall lasts, so the FSM cannot
            // recover on fresh sensor data while a stage is dead.
            if w != Worker::Decisions {
                ctx.to_fsm.critical(Input::Event(Event::Fault(FaultReason::ThreadStalled)));
            }
        }
        if let Some((notifier, needs_vision)) = service {
            let c = &ctx.counters;
            let live = c.torque_verdicts.load(Ordering::Relaxed) > 0
                && (!needs_vision || c.vision_verdicts.load(Ordering::Relaxed) > 0);
            // The decision printer is not on the decision path (see above).
            let all_beating = Worker::ALL.iter().all(|&w| w == Worker::Decisions || !reported[w as usize]);
            let interval = notifier.ping_interval().map(duration_nanos);
            let n = state.poll(now.as_nanos(), live, all_beating, interval);
            if n.ready {
                tracing::info!("running: models loaded, hand connected, sensors live (READY=1)");
                notifier.ready("running: sensors live");
            }
            if n.watchdog {
                notifier.watchdog();
            }
        }
    }
}

/// How the torque intake hands a stored sample's window to the classifier.
enum Wake {
    /// Wake the classifier thread (`runtime.classify_on_intake = false`).
    Thread(Sender<()>),
    /// Classify on the intake thread itself, which then also beats for the
    /// classifier (`runtime.classify_on_intake = true`).
    Inline(Box<Classify>),
}

/// Torque intake: validates each sample, pushes it into the ring, has its
/// window classified (waking the classifier, or inline) and reports bad
/// data to the FSM.
fn intake_loop(ctx: Ctx, mut source: Box<dyn TorqueSource>, mut intake: Intake, mut wake: Wake) {
    while !ctx.stopping() {
        ctx.beat(Worker::TorqueIntake);
        if matches!(wake, Wake::Inline(_)) {
            ctx.beat(Worker::Classifier);
        }
        let Some(item) = source.next(&ctx.stop) else { break };
        let sample = match item {
            TorqueItem::Trial(m) => {
                ctx.to_fsm.critical(Input::Trial(m));
                // After the marker in the FSM's queue: the new object's
                // evidence follows its rearm.
                intake.rearm();
                continue;
            }
            TorqueItem::Sample(s) => s,
            TorqueItem::Idle => continue,
            TorqueItem::ArmFault(_) => {
                // Each one renews the fault, so recovery waits for the arm.
                ctx.to_fsm.critical(Input::Event(Event::Fault(FaultReason::ArmFault)));
                continue;
            }
        };
        let accepted = intake.accept(&sample, &ctx.counters);
        if let Some(e) = accepted.evidence {
            ctx.to_fsm.critical(Input::Event(e));
        }
        if let Some(reason) = accepted.fault {
            ctx.to_fsm.critical(Input::Event(Event::Fault(reason)));
        }
        if accepted.stored {
            match &mut wake {
                // Newest wins: if a wake-up is already pending, the
                // classifier will read this sample's window anyway.
                Wake::Thread(tx) => {
                    let _ = tx.try_send(());
                }
                Wake::Inline(stage) => forward_verdict(&ctx, stage),
            }
        }
    }
    tracing::debug!("torque intake ends");
}

/// Classifier: on each wake-up, classifies the newest window (every
/// `stride`-th sample) and sends the verdict to the FSM.
fn classifier_loop(ctx: Ctx, mut stage: Classify, wake: Receiver<()>) {
    while !ctx.stopping() {
        ctx.beat(Worker::Classifier);
        match wake.recv_timeout(POLL) {
            Ok(()) => {}
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        }
        forward_verdict(&ctx, &mut stage);
    }
}

/// Classifies the newest window if one is due and sends the verdict (or the
/// model's fault) to the FSM.
fn forward_verdict(ctx: &Ctx, stage: &mut Classify) {
    match stage.poll(&ctx.counters) {
        Some(e @ Event::Torque(_)) => ctx.to_fsm.data(Input::Event(e)),
        Some(e) => ctx.to_fsm.critical(Input::Event(e)),
        None => {}
    }
}

/// Camera: forwards each vision verdict (the source runs the vision stage
/// on its newest frame), newest wins.
fn camera_loop(ctx: Ctx, mut source: Box<dyn VisionSource>, out: LatestSender<VisionVerdict>) {
    let mut scene = stages::SceneWatch::default();
    while !ctx.stopping() {
        ctx.beat(Worker::Camera);
        let Some(item) = source.next(&ctx.stop) else { break };
        let VisionItem::Verdict(v) = item else { continue };
        ctx.counters.vision_verdicts.fetch_add(1, Ordering::Relaxed);
        scene.observe(&v);
        out.send(v);
    }
    // A camera that ends leaves the FSM without vision: it goes stale.
    tracing::debug!("camera ends");
}

/// What the FSM thread listens to.
struct FsmInputs {
    events: Receiver<Input>,
    /// Newest-wins vision verdicts.
    vision: Receiver<VisionVerdict>,
}

/// FSM: the only thread that decides. Steps on every input and on ticks.
fn fsm_loop(
    ctx: Ctx,
    mut fsm: Fsm,
    inputs: FsmInputs,
    hand: Sender<Order>,
    dec: Sender<Decision>,
    tick: Duration,
) {
    let mut record = |d: Decision| {
        if dec.try_send(d).is_err() {
            ctx.counters.dropped_decisions.fetch_add(1, Ordering::Relaxed);
        }
    };
    // A camera that ended leaves its channel disconnected; listen to
    // nothing in its place rather than spin on the error.
    let no_vision = crossbeam_channel::never();
    let mut vision_open = true;
    while !ctx.stopping() {
        ctx.beat(Worker::Fsm);
        let vision = if vision_open { &inputs.vision } else { &no_vision };
        let input = crossbeam_channel::select! {
            recv(inputs.events) -> m => match m {
                Ok(i) => i,
                Err(_) => break,
            },
            recv(vision) -> m => match m {
                Ok(v) => Input::Event(Event::Vision(v)),
                Err(_) => {
                    vision_open = false;
                    continue;
                }
            },
            default(tick) => Input::Event(Event::Tick),
        };
        let now = ctx.clock.now();
        let event = match input {
            Input::Event(e) => e,
            Input::Trial(m) => {
                record(Decision::Trial(m));
                // A rearm never commands the hand; the trial's end follows it.
                let _ = step_fsm(&mut fsm, Event::Rearm, now, &ctx.counters, &mut record);
                Event::TrialEnds(m.end)
            }
        };
        let command = step_fsm(&mut fsm, event, now, &ctx.counters, &mut record);
        if let Some(c) = command {
            if hand.try_send(Order { command: c, decided_at: now }).is_err() {
                // The hand writer is stuck: the FSM's ack timeout faults.
                tracing::error!("hand command queue full; {c:?} not sent");
            }
        }
    }
}

/// A hand command and when the FSM decided it.
#[derive(Clone, Copy, Debug)]
struct Order {
    command: HandCommand,
    decided_at: crate::time::Timestamp,
}

/// Hand writer: the only thread that talks to the hand. A hold queued
/// behind a release pre-empts it; a release is refused when the run is
/// stopping or when it waited longer than `max_age` (its evidence is stale).
fn hand_loop(
    ctx: Ctx,
    mut hand: Box<dyn Hand>,
    rx: Receiver<Order>,
    dec: Sender<Decision>,
    max_age: Duration,
) {
    while !ctx.stopping() {
        ctx.beat(Worker::HandWriter);
        let mut order = match rx.recv_timeout(POLL) {
            Ok(o) => o,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        while let Ok(next) = rx.try_recv() {
            if order.command == HandCommand::Release && next.command == HandCommand::Hold {
                tracing::warn!("release superseded by a hold before it reached the hand");
            }
            if next.command == HandCommand::Hold || order.command != HandCommand::Hold {
                order = next;
            }
        }
        let command = order.command;
        if command == HandCommand::Release {
            if ctx.stopping() {
                refuse_at_shutdown(&ctx, &dec, command);
                break;
            }
            let age = ctx.clock.now().saturating_since(order.decided_at);
            if age > max_age {
                tracing::error!("release refused: decided {age:?} ago, its evidence is stale; holding");
                let _ = dec.try_send(Decision::HandResult { at: ctx.clock.now(), command, ok: false });
                ctx.to_fsm.critical(Input::Event(Event::ReleaseDone { ok: false }));
                continue;
            }
        }
        let (ok, ack) = command_hand(hand.as_mut(), command);
        let _ = dec.try_send(Decision::HandResult { at: ctx.clock.now(), command, ok });
        if let Some(event) = ack {
            ctx.to_fsm.critical(Input::Event(event));
        }
    }
    // Every release the FSM decided gets an outcome in the decision log,
    // also one still queued when the run stopped.
    for order in rx.try_iter() {
        if order.command == HandCommand::Release {
            refuse_at_shutdown(&ctx, &dec, order.command);
        }
    }
}

/// A release that reaches the hand writer after the stop flag is not sent:
/// the hand keeps holding, and the decision log says the command failed.
fn refuse_at_shutdown(ctx: &Ctx, dec: &Sender<Decision>, command: HandCommand) {
    tracing::info!("release not sent: shutting down, the hand keeps holding");
    let _ = dec.try_send(Decision::HandResult { at: ctx.clock.now(), command, ok: false });
}

/// Decisions: hands each record to the caller's sink, off the RT threads.
fn decisions_loop(ctx: Ctx, rx: Receiver<Decision>, mut sink: Box<dyn FnMut(&Decision) + Send>) {
    loop {
        ctx.beat(Worker::Decisions);
        match rx.recv_timeout(POLL) {
            Ok(d) => sink(&d),
            Err(RecvTimeoutError::Timeout) => {}
            // Every sender is gone: the run is over and the queue drained.
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
}
