use std::sync::atomic::AtomicBool;

use super::emulator::{Emulator, Faults, Joints};
use super::wire::{ActuatorFeedback, BaseFeedback};
use super::*;
use crate::time::SystemClock;

/// Torques that ramp with time, angles that cross 180 degrees.
fn joints() -> Joints {
    Arc::new(|t: f64| {
        let torques = std::array::from_fn(|j| j as f64 + t);
        let degrees = std::array::from_fn(|j| 170.0 + 5.0 * j as f64);
        (torques, degrees)
    })
}

fn options(emu: &Emulator, password: &str) -> KortexOptions {
    KortexOptions {
        login: Login {
            tcp: emu.tcp,
            udp: emu.udp,
            username: "admin".into(),
            password: password.into(),
            session_timeout: Duration::from_secs(2),
            connect_timeout: Duration::from_millis(500),
            reply_timeout: Duration::from_millis(20),
        },
        rate_hz: 1000.0,
        model_period_ns: 25_000_000,
        fault_states: vec![emulator::FAULT_STATE],
    }
}

/// Up to `n` samples (`Err`: the arm in fault at that time).
fn items(src: &mut KortexTorque, n: usize, limit: Duration) -> Vec<Result<TorqueSample, Timestamp>> {
    let stop = AtomicBool::new(false);
    let end = Instant::now() + limit;
    let mut out = Vec::new();
    while out.len() < n && Instant::now() < end {
        match src.next(&stop) {
            Some(TorqueItem::Sample(s)) => out.push(Ok(s)),
            Some(TorqueItem::ArmFault(t)) => out.push(Err(t)),
            _ => {}
        }
    }
    out
}

/// Up to `n` samples; the arm is never in fault.
fn samples(src: &mut KortexTorque, n: usize, limit: Duration) -> Vec<TorqueSample> {
    items(src, n, limit).into_iter().map(|i| i.expect("no arm fault")).collect()
}

#[test]
fn options_come_from_the_configuration_and_the_password_is_never_shown() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("pw"), "hunter2\n").unwrap();
    let d = crate::config::DEFAULT_CONFIG_TOML;
    assert_eq!(d.matches("rate_hz = 1000.0").count(), 1);
    let text = d
        .replace("address = \"192.168.1.10\"", "address = \"127.0.0.1\"")
        .replace("password_file = \"\"", "password_file = \"pw\"")
        .replace("rate_hz = 1000.0", "rate_hz = 500.0");
    let c = crate::config::parse(&text, "k.toml").unwrap();
    let o = KortexOptions::from_config(&c, dir.path()).unwrap();
    assert_eq!((o.login.tcp.port(), o.login.udp.port(), o.rate_hz), (10000, 10001, 500.0));
    assert_eq!(o.login.password, "hunter2");
    assert!(!format!("{o:?}").contains("hunter2"), "Debug leaves the password out");
    let no_file = d.replace(
        "password_env = \"HANDOVER_KORTEX_PASSWORD\"",
        "password_env = \"HANDOVER_TEST_NO_SUCH_VAR\"",
    );
    let missing = crate::config::parse(&no_file, "k.toml").unwrap();
    let e = KortexOptions::from_config(&missing, dir.path()).unwrap_err();
    assert!(e.contains("HANDOVER_TEST_NO_SUCH_VAR"), "{e}");
    let fast = text.replace("rate_hz = 500.0", "rate_hz = 2000.0");
    assert!(crate::config::parse(&fast, "k.toml")
        .unwrap_err()
        .to_string()
        .contains("sources.kortex.rate_hz"));
}

#[test]
fn a_feedback_becomes_a_sample_with_wrapped_angles_and_faults_are_refused() {
    let fb = Feedback {
        frame_id: 3,
        base: Some(BaseFeedback {
            active_state: emulator::SERVOING_STATE,
            tool_external_wrench_force_z: -4.5,
            tool_external_wrench_torque_x: 0.25,
            ..Default::default()
        }),
        actuators: (0..JOINTS)
            .map(|j| ActuatorFeedback { position: 350.0, torque: j as f32 * 0.5, ..Default::default() })
            .collect(),
    };
    let s = feedback_sample(&fb, Timestamp::from_nanos(9), &[4]).unwrap();
    assert_eq!(s.torques_nm[6], 3.0);
    // The arm's own wrench at the tool rides along (force, then torque).
    assert_eq!(s.tool_wrench, Some([0.0, 0.0, -4.5, 0.25, 0.0, 0.0]));
    let q = s.positions_rad.unwrap()[0];
    assert!((q - (-10f64).to_radians()).abs() < 1e-6, "350 deg is -10 deg: {q}");
    let faulted =
        Feedback { base: Some(BaseFeedback { active_state: 4, ..Default::default() }), ..fb.clone() };
    let err = feedback_sample(&faulted, Timestamp::ZERO, &[4]).unwrap_err();
    assert!(matches!(&err, Refused::ArmFault(w) if w.contains("in fault")), "{err:?}");
    let mut bank = fb.clone();
    bank.actuators[2].fault_bank_b = 0x8;
    let err = feedback_sample(&bank, Timestamp::ZERO, &[4]).unwrap_err();
    assert!(matches!(&err, Refused::ArmFault(w) if w.contains("actuator 3")), "{err:?}");
    let short = Feedback { actuators: fb.actuators[..6].to_vec(), ..fb };
    assert!(matches!(feedback_sample(&short, Timestamp::ZERO, &[4]), Err(Refused::Malformed(_))));
    for a in [-7.0, -3.2, 0.0, 3.2, 7.0, std::f64::consts::PI, -std::f64::consts::PI] {
        let w = wrap_pi(a);
        assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI, "{a} -> {w}");
        assert!(
            (w.cos() - a.cos()).abs() < 1e-9 && (w.sin() - a.sin()).abs() < 1e-9,
            "{a} -> {w}: the same angle"
        );
    }
}

#[test]
fn the_emulator_serves_feedback_reduced_to_the_models_rate() {
    let emu = Emulator::spawn("admin", "admin", Faults::default(), joints()).unwrap();
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let mut src = KortexTorque::connect(options(&emu, "admin"), clock).unwrap();
    let got = samples(&mut src, 20, Duration::from_secs(5));
    assert_eq!(got.len(), 20);
    // About 25 ms apart: 1 kHz polls kept one in 25 by arrival.
    let gaps: Vec<u64> = got.windows(2).map(|w| w[1].time.as_nanos() - w[0].time.as_nanos()).collect();
    let mean = gaps.iter().sum::<u64>() as f64 / gaps.len() as f64;
    assert!((15e6..40e6).contains(&mean), "mean gap {mean} ns");
    for s in &got {
        // Torque j = j + t: joint 7 minus joint 1 is 6 whatever the time.
        assert!((s.torques_nm[6] - s.torques_nm[0] - 6.0).abs() < 1e-3);
        assert!(s.positions_rad.unwrap()[3] < 0.0, "over 180 deg wraps to negative");
    }
    assert!(src.received as f64 >= 0.9 * src.polls as f64, "{} of {} polls", src.received, src.polls);
}

#[test]
fn spawn_with_runs_its_set_up_on_the_feedback_thread_before_serving() {
    let (tx, rx) = std::sync::mpsc::channel();
    let emu = Emulator::spawn_with("admin", "admin", Faults::default(), joints(), move || {
        tx.send(std::thread::current().name().map(str::to_string)).unwrap();
    })
    .unwrap();
    let ran_on = rx.recv_timeout(Duration::from_secs(5)).expect("the set-up ran");
    assert_eq!(ran_on.as_deref(), Some("kortex-emu-udp"));
    // And the emulator still serves after it.
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let mut src = KortexTorque::connect(options(&emu, "admin"), clock).unwrap();
    assert_eq!(samples(&mut src, 3, Duration::from_secs(5)).len(), 3);
}

#[test]
fn a_wrong_password_is_refused_at_start_up_and_not_repeated() {
    let emu = Emulator::spawn("admin", "secret-1", Faults::default(), joints()).unwrap();
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let err = KortexTorque::connect(options(&emu, "wrong-2"), clock).err().expect("refused");
    let text = err.to_string();
    assert!(matches!(err, KortexError::Refused { .. }) && text.contains("password"), "{text}");
    assert!(!text.contains("wrong-2") && !text.contains("secret-1"), "no password in the message: {text}");
    assert_eq!(emu.served.sessions_refused.load(std::sync::atomic::Ordering::Relaxed), 1);
}

#[test]
fn fault_banks_give_arm_faults_while_they_last() {
    let faults = Faults { fault_bank: Some((0.2, 0.5)), ..Faults::default() };
    let emu = Emulator::spawn("admin", "admin", faults, joints()).unwrap();
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let mut src = KortexTorque::connect(options(&emu, "admin"), clock).unwrap();
    let got = items(&mut src, 40, Duration::from_secs(5));
    let bad: Vec<bool> = got.iter().map(|s| s.is_err()).collect();
    let first_bad = bad.iter().position(|&b| b).expect("some samples in fault");
    let last_bad = bad.iter().rposition(|&b| b).unwrap();
    assert!(first_bad > 0 && last_bad < bad.len() - 1, "good, then bad, then good again: {bad:?}");
    assert!(bad[first_bad..=last_bad].iter().all(|&b| b), "one stretch: {bad:?}");
}

#[test]
fn a_spoilt_reply_ends_the_polls_wait_at_once() {
    for faults in
        [Faults { garbage: 1.0, ..Faults::default() }, Faults { truncate: 1.0, ..Faults::default() }]
    {
        let emu = Emulator::spawn("admin", "admin", faults, joints()).unwrap();
        let mut o = options(&emu, "admin");
        // A wait no poll here should ever sit out.
        o.login.reply_timeout = Duration::from_secs(3);
        let mut session = Session::open(&o.login).unwrap();
        let asked = Instant::now();
        assert!(session.refresh_feedback(o.login.reply_timeout).unwrap().is_none(), "no feedback from it");
        let waited = asked.elapsed();
        assert!(waited < Duration::from_secs(1), "the spoilt reply ended the wait: {waited:?}");
    }
}

#[test]
fn hostile_datagrams_and_expiring_sessions_never_give_a_wrong_sample() {
    let faults = Faults {
        drop: 0.1,
        duplicate: 0.1,
        reorder: 0.1,
        truncate: 0.05,
        garbage: 0.05,
        session_expiry: Some(Duration::from_millis(300)),
        ..Faults::default()
    };
    let emu = Emulator::spawn("admin", "admin", faults, joints()).unwrap();
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let mut src = KortexTorque::connect(options(&emu, "admin"), clock).unwrap();
    let got: Vec<TorqueSample> =
        items(&mut src, 40, Duration::from_secs(10)).into_iter().filter_map(Result::ok).collect();
    assert!(got.len() >= 30, "{} samples", got.len());
    // Dropped replies show as skipped frame ids (the emulator numbers each reply).
    assert!(src.frames_skipped > 0, "{} skipped", src.frames_skipped);
    for s in got.iter().filter(|s| !s.torques_nm[0].is_nan()) {
        assert!((s.torques_nm[6] - s.torques_nm[0] - 6.0).abs() < 1e-3, "{:?}", s.torques_nm);
    }
    assert!(got.windows(2).all(|w| w[1].time >= w[0].time), "time never goes back");
    let opened = emu.served.sessions_opened.load(std::sync::atomic::Ordering::Relaxed);
    assert!(opened >= 2, "expired sessions are reopened: {opened}");
}
