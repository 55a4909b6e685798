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
//!
//! The machine's own timer floor is measured beside it: a bare 1 kHz
//! sleep loop in the same thread at the same priority, in 500 ms blocks
//! taking turns with the poll's, so both see the same spell of the
//! machine. A shared VM's pauses put hundreds of microseconds into any
//! 1 kHz loop's p99 (measured here: 104 us one day, 953 us another, same
//! code); `jitter_p99_excess_us`, the poll's p99 less the bare loop's, is
//! what the poll itself adds, and what CI's budget judges.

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
    let (mut intervals_us, mut latency_us, mut bare_us) = (Vec::new(), Vec::new(), Vec::new());
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let block = Duration::from_millis(500);
    let start = Instant::now();
    let end = start + Duration::from_secs_f64(seconds);
    // Seconds spent polling (the slots' count), the bare blocks left out.
    let mut elapsed = 0.0;
    let mut bare_turn = true;
    while Instant::now() < end {
        let block_end = (Instant::now() + block).min(end);
        if bare_turn {
            bare_loop(period, block_end, &mut bare_us);
        } else {
            let t0 = Instant::now();
            // The first arrival of a block has no interval: the bare block
            // came between.
            let mut last = None;
            while Instant::now() < block_end {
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
            elapsed += t0.elapsed().as_secs_f64();
        }
        bare_turn = !bare_turn;
    }
    let slots = (elapsed * rate_hz).floor();
    let counts = source.counts();
    let received = counts.received as f64;
    let (jitter, latency, bare) = (sorted(intervals_us), sorted(latency_us), sorted(bare_us));
    let p = |v: &[f64], q: f64| percentile(v, q).unwrap_or(f64::NAN);
    let excess = (p(&jitter, 0.99) - p(&bare, 0.99)).max(0.0);
    // Answered: polls that got their feedback. Slots: the 1 ms schedule's
    // (a poll that comes late skips the slots it missed).
    let answered = 100.0 * received / (counts.polls as f64).max(1.0);
    let covered = 100.0 * received / slots.max(1.0);
    println!(
        "{{\"seconds_polled\":{elapsed:.1},\"rate_hz\":{rate_hz},\"scheduling\":{scheduling:?},\"slots\":{slots},\
         \"polls\":{},\"received\":{received},\"frames_skipped\":{},\"answered_percent\":{answered:.3},\
         \"unanswered_percent\":{:.3},\"slots_covered_percent\":{covered:.3},\"slots_missed_percent\":{:.3},\
         \"jitter_p50_us\":{:.1},\"jitter_p99_us\":{:.1},\"bare_jitter_p50_us\":{:.1},\"bare_jitter_p99_us\":{:.1},\
         \"jitter_p99_excess_us\":{excess:.1},\"intake_samples\":{},\
         \"intake_latency_p50_us\":{:.1},\"intake_latency_p99_us\":{:.1}}}",
        counts.polls,
        counts.frames_skipped,
        (100.0 - answered).max(0.0),
        (100.0 - covered).max(0.0),
        p(&jitter, 0.5),
        p(&jitter, 0.99),
        p(&bare, 0.5),
        p(&bare, 0.99),
        latency.len(),
        p(&latency, 0.5),
        p(&latency, 0.99),
    );
}

/// A bare 1 kHz loop paced as the poll is (sleep to the next slot): each
/// wake-up's interval minus the period, absolute, microseconds.
fn bare_loop(period: Duration, until: Instant, out: &mut Vec<f64>) {
    let mut next = Instant::now() + period;
    let mut last: Option<Instant> = None;
    while next < until {
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
        let woke = Instant::now();
        if let Some(prev) = last {
            out.push((woke.duration_since(prev).as_secs_f64() - period.as_secs_f64()).abs() * 1e6);
        }
        last = Some(woke);
        next += period;
        if next + period < Instant::now() {
            next = Instant::now() + period;
        }
    }
}
