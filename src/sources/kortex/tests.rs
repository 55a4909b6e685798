use std::sync::atomic::AtomicBool;
use std::time::Instant;

use super::emulator::{Emulator, Faults, Joints};
use super::wire::{ActuatorFeedback, BaseFeedback};
use super::*;
use crate::time::SystemClock;

/// Torques and angles that carry the time they were served at: torque j
/// is `j + t` and angle j `170 + 5 j + t` degrees (crossing 180 degrees),
/// `t` in seconds since the first login. A sample's values say which
/// feedback it came from: a repeated or reordered one does not advance.
fn joints() -> Joints {
    Arc::new(|t: f64| {
        let torques = std::array::from_fn(|j| j as f64 + t);
        let degrees = std::array::from_fn(|j| 170.0 + 5.0 * j as f64 + t);
        (torques, degrees)
    })
}

/// The time a sample's feedback was served at, read from its torques; and
/// whether its seven torques and angles all tell that one time.
fn served_at(s: &TorqueSample) -> (f64, bool) {
    let t = s.torques_nm[0];
    let q = s.positions_rad.expect("angles");
    let agree = (0..JOINTS).all(|j| {
        let torque = s.torques_nm[j] - j as f64;
        let angle = crate::arm::wrap_pi((170.0 + 5.0 * j as f64 + t).to_radians() - q[j]);
        (torque - t).abs() < 1e-4 && angle.abs() < 1e-5
    });
    (t, agree)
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
    assert!(matches!(&e, KortexConfigError::NoPassword { env } if env == "HANDOVER_TEST_NO_SUCH_VAR"), "{e}");
    assert_eq!(
        e.to_string(),
        "sources.kortex: no password (set sources.kortex.password_file, or the environment variable \
         HANDOVER_TEST_NO_SUCH_VAR)"
    );
    let gone = text.replace("password_file = \"pw\"", "password_file = \"no-such-file\"");
    let e =
        KortexOptions::from_config(&crate::config::parse(&gone, "k.toml").unwrap(), dir.path()).unwrap_err();
    assert!(matches!(e, KortexConfigError::PasswordFile { .. }), "{e}");
    assert!(
        e.to_string().starts_with("sources.kortex.password_file: ") && e.to_string().contains("no-such-file")
    );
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
    let short = Feedback { actuators: fb.actuators[..6].to_vec(), ..fb.clone() };
    assert!(matches!(feedback_sample(&short, Timestamp::ZERO, &[4]), Err(Refused::Malformed(_))));
    // 180 degrees is -pi: the shared wrap's range is [-pi, pi).
    let mut half = fb.clone();
    half.actuators[1].position = 180.0;
    let q = feedback_sample(&half, Timestamp::ZERO, &[4]).unwrap().positions_rad.unwrap()[1];
    assert_eq!(q, -std::f64::consts::PI);
}

/// Issue 34, item 2: a feedback without its BaseFeedback says nothing of
/// the arm's state or fault banks; it was read as a healthy arm's (state
/// 0, banks 0, a wrench of zeros).
#[test]
fn a_feedback_without_its_base_feedback_is_malformed_not_a_healthy_arm() {
    let fb = Feedback {
        frame_id: 8,
        base: None,
        actuators: (0..JOINTS).map(|j| ActuatorFeedback { torque: j as f32, ..Default::default() }).collect(),
    };
    let err = feedback_sample(&fb, Timestamp::ZERO, &[4]).unwrap_err();
    assert!(matches!(&err, Refused::Malformed(w) if w.contains("no base feedback")), "{err:?}");
    // An actuator's own fault bank is still the arm's fault.
    let mut bank = fb;
    bank.actuators[4].fault_bank_a = 1;
    assert!(matches!(feedback_sample(&bank, Timestamp::ZERO, &[4]), Err(Refused::ArmFault(_))));
}

/// Issue 34, item 2, downstream: a run of base-less feedbacks from the arm
/// is counted and ends in the intake's fault (`torque-invalid`) at the
/// model's rate, and samples are good again after it.
#[test]
fn base_less_feedbacks_are_counted_and_fault_the_intake() {
    use crate::runtime::stages::Intake;
    use crate::runtime::Counters;
    let faults = Faults { no_base: Some((0.2, 0.5)), ..Faults::default() };
    let emu = Emulator::spawn("admin", "admin", faults, joints()).unwrap();
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let mut src = KortexTorque::connect(options(&emu, "admin"), clock).unwrap();
    let c = crate::config::parse(crate::config::DEFAULT_CONFIG_TOML, "k.toml").unwrap();
    // The range check passes what the test's torques are (up to 6 + t).
    let mut torque = c.torque.clone();
    torque.range_nm = [100.0; JOINTS];
    let (writer, _reader) = crate::torque::TorqueRing::pair(torque.window_len(), torque.period_ns() * 3 / 2);
    let mut intake = Intake::new(writer, &torque, false);
    let counters = Counters::default();
    let faults: Vec<Option<crate::fusion::FaultReason>> = samples(&mut src, 32, Duration::from_secs(5))
        .iter()
        .map(|s| intake.accept(s, &counters).fault)
        .collect();
    let invalid = Some(crate::fusion::FaultReason::TorqueInvalid);
    let first = faults.iter().position(|f| *f == invalid).expect("a torque-invalid fault");
    let last = faults.iter().rposition(|f| *f == invalid).unwrap();
    assert!(first > 0 && last < faults.len() - 1, "good, then faults, then good: {faults:?}");
    // 0.3 s of base-less feedback at 40 Hz: about 12 bad samples in a row.
    assert!(faults[first..=last].iter().all(|f| *f == invalid) && last - first >= 8, "{faults:?}");
    // Every base-less feedback is counted, at a slot or not (1 kHz for 0.3 s).
    let malformed = src.counts().malformed;
    assert!(malformed >= 150, "{malformed} malformed feedbacks counted");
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
    let served: Vec<f64> = got.iter().map(|s| served_at(s).0).collect();
    for s in &got {
        assert!(served_at(s).1, "one feedback's values: {:?}", s.torques_nm);
        assert!(s.positions_rad.unwrap()[3] < 0.0, "over 180 deg wraps to negative");
    }
    assert!(served.windows(2).all(|t| t[1] > t[0]), "each sample a newer feedback: {served:?}");
    let n = src.counts();
    assert!(n.received as f64 >= 0.9 * n.polls as f64, "{} of {} polls", n.received, n.polls);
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
fn a_reversed_torque_sign_serves_every_torque_negated_and_the_angles_as_they_are() {
    let faults = Faults { reversed_torque: true, ..Faults::default() };
    let emu = Emulator::spawn("admin", "admin", faults, joints()).unwrap();
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let mut src = KortexTorque::connect(options(&emu, "admin"), clock).unwrap();
    for s in samples(&mut src, 5, Duration::from_secs(5)) {
        let flipped = TorqueSample { torques_nm: s.torques_nm.map(|t| -t), ..s };
        let (t, agree) = served_at(&flipped);
        assert!(agree && t > 0.0, "negated torques tell the angles' time: {:?}", s.torques_nm);
    }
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

/// Issue 34, item 6: every feedback the emulator serves tells the time it
/// was served at (`joints`), so a sample from a duplicated, reordered or
/// stale feedback shows: its time does not advance past the sample before.
/// Every feedback is a sample here (a 1 ns model period), so nothing the
/// source lets through hides between the model's slots. The duplicated and
/// reordered datagrams are the client's to refuse (replies to an earlier
/// request), the stale feedbacks (the frame served before, in reply to this
/// request) the link's (the frame id does not advance).
#[test]
fn hostile_datagrams_and_expiring_sessions_never_give_a_wrong_sample() {
    let faults = Faults {
        drop: 0.05,
        duplicate: 0.2,
        reorder: 0.1,
        stale: 0.2,
        truncate: 0.05,
        garbage: 0.05,
        session_expiry: Some(Duration::from_millis(300)),
        ..Faults::default()
    };
    let emu = Emulator::spawn("admin", "admin", faults, joints()).unwrap();
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let mut o = options(&emu, "admin");
    o.model_period_ns = 1;
    // Unanswered polls (dropped, held back) cost 5 ms each, not 20.
    o.login.reply_timeout = Duration::from_millis(5);
    let mut src = KortexTorque::connect(o, clock).unwrap();
    let got: Vec<TorqueSample> =
        items(&mut src, 300, Duration::from_secs(10)).into_iter().filter_map(Result::ok).collect();
    assert!(got.len() >= 200, "{} samples", got.len());
    let n = src.counts();
    // Dropped replies show as skipped frame ids (the emulator numbers each
    // reply), stale ones as repeats.
    assert!(n.frames_skipped > 0 && n.repeats > 10, "{n:?}");
    let good: Vec<&TorqueSample> = got.iter().filter(|s| !s.torques_nm[0].is_nan()).collect();
    assert_eq!(good.len(), got.len(), "no feedback here is malformed");
    let served: Vec<f64> = good
        .iter()
        .map(|s| {
            let (t, agree) = served_at(s);
            assert!(agree, "one feedback's values: {:?} {:?}", s.torques_nm, s.positions_rad);
            t
        })
        .collect();
    let back: Vec<(usize, f64, f64)> =
        served.windows(2).enumerate().filter(|(_, w)| w[1] <= w[0]).map(|(i, w)| (i, w[0], w[1])).collect();
    assert!(back.is_empty(), "samples that do not advance (index, served before, served): {back:?}");
    assert!(got.windows(2).all(|w| w[1].time > w[0].time), "time always advances");
    let opened = emu.served.sessions_opened.load(std::sync::atomic::Ordering::Relaxed);
    assert!(opened >= 2, "expired sessions are reopened: {opened}");
}

#[test]
fn fault_specs_are_parsed_and_a_bad_one_is_a_typed_error_quoting_it() {
    let mut f = Faults::default();
    for spec in ["stale=0.25", "no-base=1..2.5", "drop=0.1", "session-expiry=2", "torque-sign=reversed"] {
        f.add(spec).unwrap();
    }
    assert_eq!((f.stale, f.no_base, f.drop, f.reversed_torque), (0.25, Some((1.0, 2.5)), 0.1, true));
    f.add("torque-sign=normal").unwrap();
    assert!(!f.reversed_torque);
    assert_eq!(f.session_expiry, Some(Duration::from_secs(2)));
    use emulator::FaultSpecError as E;
    let err = |spec: &str| Faults::default().add(spec).unwrap_err();
    assert!(matches!(err("drop"), E::NotKeyValue { .. }));
    assert!(matches!(err("drop=x"), E::NotANumber { value, .. } if value == "x"));
    assert!(matches!(err("reorder=2"), E::NotAProbability { value, .. } if value == 2.0));
    assert!(matches!(err("silence=3"), E::NotAWindow { .. }));
    assert!(matches!(err("no-base=3..1"), E::EmptyWindow { .. }));
    assert!(matches!(err("torque-sign=-1"), E::NotASign { value, .. } if value == "-1"));
    let e = err("jam=1");
    assert!(matches!(&e, E::Unknown { key, .. } if key == "jam"));
    assert!(
        e.to_string().starts_with("\"jam=1\": unknown fault \"jam\" (drop,")
            && e.to_string().contains("no-base")
    );
    assert_eq!(err("drop=2").to_string(), "\"drop=2\": 2 is not in 0..=1");
}
