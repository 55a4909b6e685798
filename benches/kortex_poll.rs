//! The arm over the Kortex API at 1 kHz (issue 22's targets): the Kortex
//! base emulator on loopback serving the simulator's session, the
//! `KortexTorque` source polling it with every feedback kept, and the
//! runtime's torque intake on the samples a 40 Hz run keeps, in one thread
//! as the controller's intake thread runs them. Prints one JSON line:
//! the share of polls answered and of the 1 ms slots that got a feedback
//! (a late poll skips the slots it missed), the poll jitter (each
//! feedback's arrival interval minus the 1 ms period, absolute, µs) and
//! the sample -> intake latency (arrival stamp to the intake done, µs),
//! p50 and p99. KORTEX_POLL_SECONDS (default 60); KORTEX_POLL_PRIORITY
//! (default 80; 0 = the normal scheduler): SCHED_FIFO as `[realtime]`
//! gives the torque intake, said in the output when it cannot be had.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use handover::config::{parse, DEFAULT_CONFIG_TOML};
use handover::runtime::stages::Intake;
use handover::runtime::Counters;
use handover::sources::kortex::client::Login;
use handover::sources::kortex::emulator::{Emulator, Faults};
use handover::sources::kortex::{KortexOptions, KortexTorque};
use handover::sources::stamps::{StampDecimator, StampDecision};
use handover::sources::{TorqueItem, TorqueSource};
use handover::stats::{percentile, sorted};
use handover::time::{Clock, SystemClock};
use handover::torque::TorqueRing;

fn env(name: &str, default: f64) -> f64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() {
    let seconds = env("KORTEX_POLL_SECONDS", 60.0);
    let priority = env("KORTEX_POLL_PRIORITY", 80.0) as u8;
    let config = parse(DEFAULT_CONFIG_TOML, "default").expect("the embedded configuration");
    let session = handover::sources::sim::session(&config).expect("the simulated session");
    let model_hz = 1e9 / config.torque.period_ns() as f64;
    let joints = handover::sources::sim::kortex_joints(session, model_hz);
    let emu = Emulator::spawn("admin", "bench", Faults::default(), joints).expect("the emulator binds");
    let scheduling = if priority == 0 {
        "normal scheduler".to_string()
    } else {
        match handover::runtime::realtime::set_priority(priority) {
            Ok(()) => format!("SCHED_FIFO {priority}"),
            Err(e) => format!("normal scheduler ({e})"),
        }
    };
    let rate_hz = 1000.0;
    let k = &config.sources.kortex;
    let options = KortexOptions {
        login: Login {
            tcp: emu.tcp,
            udp: emu.udp,
            username: "admin".into(),
            password: "bench".into(),
            session_timeout: Duration::from_millis(k.session_timeout_ms),
            connect_timeout: Duration::from_millis(k.connect_timeout_ms),
            reply_timeout: Duration::from_millis(k.reply_timeout_ms),
        },
        rate_hz,
        // Every feedback a sample: the bench sees each poll's arrival.
        model_period_ns: 1,
        fault_states: k.fault_states.clone(),
    };
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let mut source = KortexTorque::connect(options, clock.clone()).expect("the emulator's session");
    let (writer, _reader) = TorqueRing::pair(config.torque.window_len(), config.torque.period_ns() * 3 / 2);
    let mut intake = Intake::new(writer, &config.torque, true);
    let counters = Counters::default();
    let mut model_rate = StampDecimator::new(config.torque.period_ns());
    let stop = AtomicBool::new(false);
    let (mut intervals_us, mut latency_us) = (Vec::new(), Vec::new());
    let mut last = None;
    let start = Instant::now();
    let end = start + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        let Some(TorqueItem::Sample(s)) = source.next(&stop) else { continue };
        if let Some(prev) = last {
            let dt = s.time.saturating_since(prev).as_secs_f64() * 1e6;
            intervals_us.push((dt - 1e6 / rate_hz).abs());
        }
        last = Some(s.time);
        if model_rate.offer(s.time.as_nanos()) == StampDecision::Take {
            intake.accept(&s, &counters);
            latency_us.push(clock.now().saturating_since(s.time).as_secs_f64() * 1e6);
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    let slots = (elapsed * rate_hz).floor();
    let received = source.received as f64;
    let (jitter, latency) = (sorted(intervals_us), sorted(latency_us));
    let p = |v: &[f64], q: f64| percentile(v, q).unwrap_or(f64::NAN);
    // Answered: polls that got their feedback. Slots: the 1 ms schedule's
    // (a poll that comes late skips the slots it missed).
    let answered = 100.0 * received / (source.polls as f64).max(1.0);
    let covered = 100.0 * received / slots.max(1.0);
    println!(
        "{{\"seconds\":{elapsed:.1},\"rate_hz\":{rate_hz},\"scheduling\":{scheduling:?},\"slots\":{slots},\
         \"polls\":{},\"received\":{received},\"frames_skipped\":{},\"answered_percent\":{answered:.3},\
         \"unanswered_percent\":{:.3},\"slots_covered_percent\":{covered:.3},\"slots_missed_percent\":{:.3},\
         \"jitter_p50_us\":{:.1},\"jitter_p99_us\":{:.1},\"intake_samples\":{},\
         \"intake_latency_p50_us\":{:.1},\"intake_latency_p99_us\":{:.1}}}",
        source.polls,
        source.frames_skipped,
        (100.0 - answered).max(0.0),
        (100.0 - covered).max(0.0),
        p(&jitter, 0.5),
        p(&jitter, 0.99),
        latency.len(),
        p(&latency, 0.5),
        p(&latency, 0.99),
    );
}
