//! The commands' bodies: one library function per `handover` subcommand,
//! called by the thin `main.rs` (which parses the command line, sets up
//! logging and maps errors to exit codes). They print their results to
//! stdout; decisions go through [`output::DecisionOutput`].

pub mod cli;
pub mod output;

use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::app::{self, AppError};
use crate::config::{self, FusionMode};
use crate::runtime::decision_log::DecisionLog;
use crate::runtime::decisions::Decision;
use crate::runtime::lockstep::Lockstep;
use output::{DecisionOutput, OutputForm};

/// A run's or replay's own line: on stdout beside human decision lines, on
/// stderr when stdout carries JSON decisions only.
macro_rules! say {
    ($form:expr, $($arg:tt)*) => {
        match $form {
            OutputForm::Human => println!($($arg)*),
            OutputForm::Json => eprintln!($($arg)*),
        }
    };
}

/// `handover check-config`: validates a configuration and prints it in full.
pub fn check_config(path: Option<PathBuf>) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    println!("# {}: valid", loaded.source_name);
    print!("{}", config::to_toml(&loaded.config));
    Ok(())
}

/// SIGINT/SIGTERM set the returned flag; a second signal ends the process.
/// With a duration, the flag is also set when it has passed.
fn stop_flag(duration: Option<Duration>) -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register_conditional_shutdown(signal, 130, stop.clone());
        let _ = signal_hook::flag::register(signal, stop.clone());
    }
    if let Some(d) = duration {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let end = Instant::now() + d;
            while !stop.load(Ordering::Relaxed) && Instant::now() < end {
                std::thread::sleep(Duration::from_millis(20));
            }
            stop.store(true, Ordering::Relaxed);
        });
    }
    stop
}

fn counts(r: &crate::runtime::RunReport) -> String {
    format!(
        "{} releases, {} faults; {} torque samples ({} rejected), {} torque verdicts, {} vision verdicts, \
         {} events dropped",
        r.releases,
        r.faults,
        r.torque_samples,
        r.torque_rejected,
        r.torque_verdicts,
        r.vision_verdicts,
        r.dropped_events
    )
}

/// `handover eval`: every annotated trial of a dump replayed in each mode; the paper's tables, `summary.json` and `report.html`.
pub fn eval(
    path: Option<PathBuf>,
    dump: PathBuf,
    modes: &[FusionMode],
    out: PathBuf,
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let modes = modes.to_vec();
    let t0 = Instant::now();
    // Fail on a bad model before the first replay.
    drop(crate::torque::classifier::TorqueClassifier::load_configured(&loaded)?);
    let bar = progress_bar(modes.len() as u64, "evaluating", "modes");
    bar.tick();
    let parts = || {
        Ok::<_, AppError>((
            crate::torque::classifier::TorqueClassifier::load_configured(&loaded)?,
            app::load_vision(&loaded)?,
            app::replay_hand(&loaded)?,
        ))
    };
    let evaluation =
        crate::eval::evaluate(&loaded.config, &dump, &modes, parts, |n| bar.set_position(n as u64));
    bar.finish_and_clear();
    let evaluation = evaluation?;
    let summary = evaluation.summary();
    print!("{}", summary.tables());
    let written = app::write_eval(&out, &evaluation, &summary)?;
    println!(
        "handover: evaluated {} trials x {} modes in {:.1} s; wrote {}",
        summary.trials,
        modes.len(),
        t0.elapsed().as_secs_f64(),
        written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    );
    Ok(())
}

/// `handover replay`: a dump through the lock-step runtime, with its decision log.
pub fn replay(
    path: Option<PathBuf>,
    dump: PathBuf,
    realtime: bool,
    log: Option<PathBuf>,
    form: OutputForm,
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    let log_path = log.unwrap_or_else(|| dump.with_extension("decisions.mcap"));
    say!(
        form,
        "handover: replay {} ({}), mode {:?}, decision log {}",
        dump.display(),
        if realtime { "real time" } else { "as fast as possible" },
        c.runtime.mode,
        log_path.display()
    );
    let classifier = crate::torque::classifier::TorqueClassifier::load_configured(&loaded)?;
    let mut vision = app::load_vision(&loaded)?;
    let hand = app::replay_hand(&loaded)?;
    let printer = Arc::new(Mutex::new(DecisionOutput::new(
        form,
        c.runtime.print_verdicts,
        DecisionLog::create(&log_path)?,
    )));
    let sink_printer = printer.clone();
    let make = |start| {
        let sink = Box::new(move |d: &Decision| {
            if let Ok(mut p) = sink_printer.lock() {
                p.decision(d);
            }
        });
        Lockstep::new(c, classifier, hand, start, sink)
    };
    let result = crate::runtime::replay::replay(c, &dump, realtime, vision.as_mut(), make);
    let mut p = printer.lock().unwrap_or_else(|e| e.into_inner());
    match result {
        Ok(summary) => {
            let span = (summary.last_ns.saturating_sub(summary.first_ns)) as f64 * 1e-9;
            say!(
                form,
                "handover: replayed {} messages ({} joint states, {} to the ring, {} images, {} frame pairs \
                 through the detector, {} ignored) spanning {span:.1} s{}",
                summary.messages,
                summary.torque_messages,
                summary.torque_samples,
                summary.images,
                summary.frames_processed,
                summary.ignored,
                if summary.truncated.is_some() { "; the dump was truncated" } else { "" }
            );
            // The data covers up to the last message plus one sample period.
            let end = crate::time::Timestamp::from_nanos(summary.last_ns + c.torque.period_ns());
            p.finish(&counts(&summary.report), Some(end))
        }
        Err(e) => {
            // Keep what was decided so far: the log is closed properly.
            let _ = p.finish("replay stopped by the error below", None);
            Err(e.into())
        }
    }
}

/// `handover calibrate`: the torque fit of a still, loaded arm, from a dump or live.
pub fn calibrate(
    path: Option<PathBuf>,
    dump: Option<PathBuf>,
    live: bool,
    seconds: f64,
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    if dump.is_some() == live {
        return Err(AppError::Usage("calibrate needs a DUMP or --live (one of them)".to_string()));
    }
    let samples = app::calibration_samples(&loaded, dump.as_deref(), seconds)?;
    let cfg = loaded.config.torque.features();
    let min = ((seconds * 0.5).min(2.0) * loaded.config.torque.rate_hz).ceil() as usize;
    let report = crate::torque::calibration::report(&cfg, &samples, min, samples.len())?;
    print!("{}", report.text(cfg.sign));
    Ok(())
}

/// `handover sim windows`: labelled torque windows for training.
pub fn sim_windows(
    path: Option<PathBuf>,
    group: crate::sim::receiver::Group,
    repeats: u32,
    seed: u64,
    out: PathBuf,
    (world_name, only, raw): (config::SimWorld, Option<crate::sim::world::Factor>, bool),
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    let t0 = Instant::now();
    let subjects = crate::sim::receiver::Subject::group(group);
    let w = crate::sim::world::World::configured(world_name, only, c.object.mass_kg);
    let session = crate::sim::session::Session::in_world(&subjects, repeats, w, seed)
        .map_err(crate::sim::SimError::from)?;
    let features = (!raw).then(|| c.torque.features());
    let cut = crate::training_windows::cut(
        &session,
        c.torque.rate_hz,
        c.torque.window_len(),
        seed,
        features.as_ref(),
    )?;
    crate::training_windows::write(&out, &cut.windows, c.torque.window_len())
        .map_err(|source| AppError::Dump(crate::dump::file::DumpError::Io { file: out.clone(), source }))?;
    println!(
        "handover: {} labelled windows of {} ({} subjects x 6 actions x {repeats}, world {}{}; {} trials \
         refused by the calibration check) into {} in {:.2} s",
        cut.windows.len(),
        if raw { "raw torques" } else { crate::torque::features::FEATURES },
        subjects.len(),
        world_name.name(),
        only.map(|o| format!(" only {}", o.name())).unwrap_or_default(),
        cut.refused_trials,
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Threads that render simulator frames (the output does not depend on it).
const RENDER_THREADS: usize = 2;

/// A progress bar on stderr (drawn only on a terminal): `what` counting `unit`s.
fn progress_bar(len: u64, what: &str, unit: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::with_draw_target(Some(len), indicatif::ProgressDrawTarget::stderr());
    if let Ok(style) = indicatif::ProgressStyle::with_template(&format!(
        "{what} {{bar:40}} {{pos}}/{{len}} {unit}, {{per_sec}}, eta {{eta}}"
    )) {
        bar.set_style(style);
    }
    bar
}

/// `sim session`'s camera: none, the ray caster's frames, or a second
/// renderer's; and whether to write the scene description.
pub struct SessionCamera {
    pub frames: bool,
    pub hands: crate::sim::render::scene::HandLook,
    pub depth_sensor: crate::sim::render::scene::DepthSensor,
    pub scene: Option<PathBuf>,
    pub frames_from: Option<PathBuf>,
}

/// The name clap gives a value (the scene description's header uses it).
fn value_name(v: impl clap::ValueEnum) -> String {
    v.to_possible_value().map(|p| p.get_name().to_string()).unwrap_or_default()
}

/// `handover sim session`: a simulated session written as a dump.
#[allow(clippy::too_many_arguments)] // the subcommand's flags, one each
pub fn sim_session(
    path: Option<PathBuf>,
    group: crate::sim::receiver::Group,
    repeats: u32,
    seed: u64,
    out: PathBuf,
    trials: Option<u32>,
    (world_name, only, torque_sensor): (
        config::SimWorld,
        Option<crate::sim::world::Factor>,
        crate::sim::world::TorqueSensor,
    ),
    cam: SessionCamera,
) -> Result<(), AppError> {
    if only.is_some() && world_name != config::SimWorld::Training {
        return Err(AppError::Usage(format!(
            "sim session --only restricts the training world; this session's world is {}: add --world training",
            world_name.name()
        )));
    }
    let SessionCamera { hands, depth_sensor, .. } = cam;
    use crate::sim::receiver::Subject;
    use crate::sim::render::scene::{ObjectChoice, Renderer};
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    let t0 = Instant::now();
    let subjects = Subject::group(group);
    let mut session = crate::sim::session::Session::in_world(
        &subjects,
        repeats,
        crate::sim::world::World::configured(world_name, only, c.object.mass_kg),
        seed,
    )
    .map_err(crate::sim::SimError::from)?
    .with_torque_sensor(torque_sensor);
    if let Some(n) = trials {
        session.trials.truncate(n as usize);
    }
    let camera = crate::sim::render::Camera::from_config(&c.camera);
    let renderer = Renderer {
        hands,
        depth_sensor,
        ..Renderer::new(camera, seed, ObjectChoice::PerTrial, c.object.mass_kg)
    };
    let sim_err = |e: crate::sim::images::ImagesError| AppError::from(crate::sim::SimError::from(e));
    let period_ns = c.vision.period_ns();
    if let Some(dir) = &cam.scene {
        let n = crate::sim::images::camera_frame_count(&session, period_ns);
        crate::sim::images::write_descriptions(
            dir,
            &renderer,
            crate::sim::images::camera_frames(&session, period_ns),
            None,
            &value_name(hands),
            &value_name(depth_sensor),
        )
        .map_err(sim_err)?;
        println!(
            "handover: the scene description of {n} camera frames into {}",
            dir.join("scene.jsonl").display()
        );
    }
    let set = match &cam.frames_from {
        Some(dir) => {
            let set = crate::sim::images::RenderedSet::open(dir).map_err(sim_err)?;
            // Refused before a dump is written: a folder short of a frame or
            // drawn from another session's description.
            set.check_covers(crate::sim::images::camera_frames(&session, period_ns)).map_err(sim_err)?;
            Some(set)
        }
        None => None,
    };
    let dump_frames = match &set {
        Some(set) => Some(crate::dump::session::DumpFrames {
            source: crate::dump::session::FrameSource::Files(set, camera),
            threads: RENDER_THREADS,
        }),
        None => cam.frames.then(|| crate::dump::session::DumpFrames::rendered(&renderer, RENDER_THREADS)),
    };
    let frames = dump_frames.is_some();
    let bar = frames.then(|| {
        progress_bar((session.duration_s() * c.vision.rate_hz).ceil() as u64, "rendering", "frames")
    });
    // A fixed log-time origin keeps the dump byte-identical for a seed.
    let s = crate::dump::session::write_session_dump_with(
        c,
        &session,
        &out,
        1_700_000_000_000_000_000,
        dump_frames,
        |n| {
            if let Some(b) = &bar {
                b.set_position(n);
            }
        },
    )?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let secs = t0.elapsed().as_secs_f64();
    let rendered = if frames {
        format!(
            ", {} {}x{} frames {} ({:.1} frames/s)",
            s.frames,
            camera.color.width,
            camera.color.height,
            match &cam.frames_from {
                Some(dir) => format!("from {}", dir.display()),
                None => "ray-cast".to_string(),
            },
            s.frames as f64 / secs.max(1e-9)
        )
    } else {
        String::new()
    };
    let plan = format!("{} subjects x 6 actions x {repeats}", subjects.len());
    let plan = match trials {
        Some(n) => format!("the first {n} of {plan}"),
        None => plan,
    };
    println!(
        "handover: simulated {plan} = {} trials ({:.0} s of data, {} joint states{rendered}) into {} in {secs:.2} s",
        s.trials,
        session.duration_s(),
        s.joint_states,
        out.display(),
    );
    Ok(())
}

/// `sim images` options beyond the subject group.
pub struct ImageArgs {
    pub repeats: u32,
    pub every: u64,
    pub seed: u64,
    pub sample: bool,
    pub force: bool,
    pub hands: crate::sim::render::scene::HandLook,
    pub depth_sensor: crate::sim::render::scene::DepthSensor,
    /// Also write the frames' scene description (scene.jsonl).
    pub scene: bool,
    /// Leave the object out of every frame.
    pub without_object: bool,
    /// Standard or domain-randomised walls and clutter.
    pub looks: crate::sim::render::scene::Looks,
}

/// `handover sim images`: a rendered image training set.
pub fn sim_images(
    path: Option<PathBuf>,
    group: crate::sim::receiver::Group,
    a: ImageArgs,
    out: PathBuf,
) -> Result<(), AppError> {
    use crate::sim::images;
    use crate::sim::receiver::Subject;
    use crate::sim::render::scene::{ObjectChoice, Renderer};
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    let sim_err = |e: images::ImagesError| AppError::from(crate::sim::SimError::from(e));
    images::check_out_dir(&out, a.force).map_err(sim_err)?;
    let t0 = Instant::now();
    let subjects = Subject::group(group);
    let session = crate::sim::session::Session::new(&subjects, a.repeats, c.object.mass_kg, a.seed)
        .map_err(crate::sim::SimError::from)?;
    let camera = crate::sim::render::Camera::from_config(&c.camera);
    let renderer = Renderer {
        hands: a.hands,
        depth_sensor: a.depth_sensor,
        without_object: a.without_object,
        looks: a.looks,
        ..Renderer::new(camera, a.seed, ObjectChoice::PerTrial, c.object.mass_kg)
    };
    let (frames, kinds) = if a.sample {
        let (f, k) = images::sample_frames(&session, c.vision.rate_hz);
        (f, Some(k))
    } else {
        (images::session_frames(&session, c.vision.rate_hz, a.every), None)
    };
    let bar = progress_bar(frames.len() as u64, "rendering", "frames");
    let mut sheet = Vec::new();
    let summary = images::write_set(
        &out,
        &renderer,
        &frames,
        kinds.as_deref(),
        RENDER_THREADS,
        |n| bar.set_position(n as u64),
        |f, gt| {
            if a.sample {
                sheet.push((f.clone(), gt.clone()));
            }
        },
    )
    .map_err(sim_err)?;
    bar.finish_and_clear();
    if a.scene {
        let (hands, sensor) = (value_name(a.hands), value_name(a.depth_sensor));
        images::write_descriptions(
            &out,
            &renderer,
            frames.iter().copied(),
            kinds.as_deref(),
            &hands,
            &sensor,
        )
        .map_err(sim_err)?;
    }
    if let Some((w, h, rgb)) = images::contact_sheet(&sheet, 3) {
        let file = out.join("contact-sheet.png");
        let png = images::png_rgb(w, h, &rgb)
            .map_err(|message| sim_err(images::ImagesError::Png { path: file.clone(), message }))?;
        std::fs::write(&file, png)
            .map_err(|source| sim_err(images::ImagesError::Io { path: file.clone(), source }))?;
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "handover: {} frames ({} boxes, {:.1} MB) into {} in {secs:.2} s ({:.1} frames/s)",
        summary.frames,
        summary.boxes,
        summary.bytes as f64 / 1e6,
        out.display(),
        summary.frames as f64 / secs.max(1e-9)
    );
    Ok(())
}

/// `handover record`: the configured sources (or the ROS 2 topics as received) into a dump.
pub fn record(
    path: Option<PathBuf>,
    out: PathBuf,
    duration: Option<Duration>,
    protocol: Option<crate::dump::prompts::Protocol>,
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    if loaded.config.sources.kind == config::SourceKind::Ros2 {
        return record_ros2(&loaded, out, duration, protocol);
    }
    if protocol.is_some() {
        return Err(AppError::Usage(format!(
            "--prompt is for a live receiver: it needs sources.kind = \"ros2\" ({} has {:?})",
            loaded.source_name, loaded.config.sources.kind
        )));
    }
    println!("handover: recording {:?} sources into {}", loaded.config.sources.kind, out.display());
    let stop = stop_flag(duration);
    let (clock, torque, vision) = app::live_sources(&loaded, true)?;
    let to_log = crate::dump::record::unix_log_time(clock.as_ref());
    let s = crate::dump::record::record(&loaded.config, &out, torque, vision, to_log, stop)?;
    println!(
        "handover: recorded {} joint states, {} trial annotations, {} vision verdicts",
        s.joint_states, s.trials, s.vision
    );
    Ok(())
}

/// The arm's and camera's topics as received, with the receiver's prompts.
fn record_ros2(
    loaded: &config::LoadedConfig,
    out: PathBuf,
    duration: Option<Duration>,
    protocol: Option<crate::dump::prompts::Protocol>,
) -> Result<(), AppError> {
    use crate::dump::prompts::{Key, PromptSession};
    use crate::time::Clock;
    let c = &loaded.config;
    let clock: Arc<dyn Clock> = Arc::new(crate::time::SystemClock::new());
    let mut taps = crate::sources::ros2::Ros2Taps::open(c, clock.clone())?;
    let to_log = crate::dump::record::unix_log_time(clock.as_ref());
    let stop = stop_flag(duration);
    println!(
        "handover: recording ROS 2 topics (DDS domain {}) into {}",
        c.sources.ros2.domain_id,
        out.display()
    );
    let mut show = |e: &crate::dump::prompts::Event| {
        let mut o = std::io::stdout().lock();
        let _ = writeln!(o, "{e}");
        let _ = o.flush();
    };
    let prompting = protocol.map(|p| {
        let auto = p.auto_gap.is_some();
        let (session, first) = PromptSession::new(p, to_log(clock.now()));
        first.iter().for_each(&mut show);
        let (tx, keys) = crossbeam_channel::unbounded();
        // The operator's lines; the end of input stops a session run by
        // hand after its trial (not one that runs by itself).
        std::thread::spawn(move || {
            for line in std::io::stdin().lines() {
                let Ok(line) = line else { break };
                match Key::parse(&line) {
                    Some(k) if tx.send(k).is_err() => return,
                    Some(_) => {}
                    None => eprintln!("keys: Enter (start), s (skip), q (quit)"),
                }
            }
            if !auto {
                let _ = tx.send(Key::Quit);
            }
        });
        (session, keys)
    });
    let mut show_later = show;
    let prompting = prompting.map(|(session, keys)| crate::dump::live::Prompting {
        session,
        keys,
        show: &mut show_later,
    });
    let s = crate::dump::live::record_live(
        c,
        &out,
        &mut taps,
        clock.as_ref(),
        to_log.as_ref(),
        prompting,
        &stop,
    )?;
    for t in &s.topics {
        println!(
            "handover: {}: {} received from {} writer(s) at {:.1}/s, {} written, {} rejected, {} lost",
            t.topic, t.received, t.writers, t.rate_hz, t.written, t.rejected, t.lost
        );
    }
    println!(
        "handover: {} prompted trial annotations, {} foreign ones ignored",
        s.prompted_trials, s.foreign_trials_ignored
    );
    Ok(())
}

/// `handover sim kortex`: a stand-in Kinova base serving the simulator's joints over the Kortex API.
pub fn sim_kortex(
    path: Option<PathBuf>,
    (tcp, udp): (std::net::SocketAddr, std::net::SocketAddr),
    duration: Option<Duration>,
    fault_specs: &[String],
) -> Result<(), AppError> {
    use crate::sources::kortex::emulator;
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    let mut faults = emulator::Faults::default();
    for spec in fault_specs {
        faults.add(spec).map_err(|e| AppError::Usage(format!("--fault {e}")))?;
    }
    // The credentials the controller will log in with (the password from the
    // same file or environment variable).
    let options = app::kortex_options(&loaded)?;
    let session = crate::sources::sim::session(c).map_err(crate::sim::SimError::from)?;
    let trials = session.trials.len();
    let joints = crate::sources::sim::kortex_joints(session, 1e9 / c.torque.period_ns() as f64);
    // The stand-in arm that cannot bind its ports is an arm that cannot be reached (exit 5).
    let io = |source| {
        AppError::Arm(crate::sources::kortex::client::KortexError::Io {
            addr: tcp,
            what: "emulator bind",
            source,
        })
    };
    let emu = emulator::Emulator::spawn_on(
        tcp,
        udp,
        &options.login.username,
        &options.login.password,
        faults.clone(),
        joints,
    )
    .map_err(io)?;
    println!(
        "handover: Kortex base emulator on TCP {} and UDP {}: {trials} simulated trials from the first login (faults: {faults:?})",
        emu.tcp, emu.udp
    );
    let stop = stop_flag(duration);
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let s = &emu.served;
    println!(
        "handover: served {} feedbacks ({} dropped), {} sessions opened, {} refused",
        s.feedbacks.load(Ordering::Relaxed),
        s.dropped.load(Ordering::Relaxed),
        s.sessions_opened.load(Ordering::Relaxed),
        s.sessions_refused.load(Ordering::Relaxed)
    );
    Ok(())
}

/// `handover sim judge`: MediaPipe's hand-landmark model on the simulator's hands.
pub fn sim_judge(
    path: Option<PathBuf>,
    options: crate::hand_judge::JudgeOptions,
    json: Option<PathBuf>,
    sheet: Option<PathBuf>,
) -> Result<(), AppError> {
    use crate::hand_judge::{judge, JudgeError};
    let loaded = config::load(path.as_deref())?;
    let model_path = loaded.resolve(&loaded.config.vision.landmarks.model);
    let mut model = crate::vision::landmarks::LandmarkModel::load(&model_path)?;
    let t0 = Instant::now();
    let report = judge(&loaded.config, &mut model, &options).map_err(|e| match e {
        JudgeError::Sim(e) => AppError::Sim(e),
        JudgeError::Vision(e) => AppError::Vision(e),
    })?;
    print!("{}", report.text());
    println!("handover: judged {} frames in {:.1} s", report.in_view.frames, t0.elapsed().as_secs_f64());
    if let Some(out) = sheet {
        let dump_err = |message: String| {
            AppError::Dump(crate::dump::file::DumpError::Io {
                file: out.clone(),
                source: std::io::Error::other(message),
            })
        };
        let (w, h, rgb) = crate::hand_judge::contact_sheet(&report.sheet, 3)
            .ok_or_else(|| dump_err("no frame with four tips clear to draw".into()))?;
        let png = crate::sim::images::png_rgb(w, h, &rgb).map_err(|e| dump_err(e.to_string()))?;
        std::fs::write(&out, png).map_err(|source| {
            AppError::Dump(crate::dump::file::DumpError::Io { file: out.clone(), source })
        })?;
        println!("handover: contact sheet of {} frames in {}", report.sheet.len(), out.display());
    }
    if let Some(out) = json {
        let text = serde_json::to_string_pretty(&report).unwrap_or_default();
        std::fs::write(&out, text + "\n").map_err(|source| {
            AppError::Dump(crate::dump::file::DumpError::Io { file: out.clone(), source })
        })?;
    }
    Ok(())
}

/// `handover sim score`: the vision path on image sets, scored.
pub fn sim_score(path: Option<PathBuf>, sets: &[PathBuf], json: Option<PathBuf>) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let t0 = Instant::now();
    let mut scores = Vec::with_capacity(sets.len());
    for dir in sets {
        scores.push(crate::image_score::score_set(&loaded.config, &loaded.base_dir, dir)?);
    }
    let model = loaded.resolve(&loaded.config.vision.detector_model);
    print!("{}", crate::image_score::table(&model.display().to_string(), &scores));
    let frames: usize = scores.iter().map(|s| s.frames).sum();
    println!("handover: scored {frames} frames in {:.1} s", t0.elapsed().as_secs_f64());
    if let Some(out) = json {
        let text = serde_json::to_string_pretty(&scores).unwrap_or_default();
        std::fs::write(&out, text + "\n").map_err(|source| {
            AppError::Dump(crate::dump::file::DumpError::Io { file: out.clone(), source })
        })?;
    }
    Ok(())
}

/// `handover label`: pre-labels (VOC XML) for a folder of images, fingertips from the hand-landmark model.
pub fn label(
    path: Option<PathBuf>,
    dir: PathBuf,
    force: bool,
    whole: bool,
    rotation: Option<u32>,
) -> Result<(), AppError> {
    let mut loaded = config::load(path.as_deref())?;
    if let Some(deg) = rotation {
        loaded.config.vision.landmarks.rotation_deg = deg;
    }
    let total = crate::vision::label::images_in(&dir)?.len();
    let bar = progress_bar(total as u64, "labelling", "images");
    let opts = crate::vision::label::LabelOptions { force, whole };
    let t0 = Instant::now();
    let s = crate::vision::label::label_dir(&loaded.config, &loaded.base_dir, &dir, opts, |done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    println!(
        "handover: {} images in {}: {} XML written ({} without a hand), {} kept (--force replaces them) in {:.1} s",
        s.images,
        dir.display(),
        s.written,
        s.no_hand,
        s.kept,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `handover run`: the controller, on its configured sources and hand, until stopped.
pub fn run(
    path: Option<PathBuf>,
    duration: Option<Duration>,
    log: Option<PathBuf>,
    inject: &[crate::sources::inject::Injection],
    form: OutputForm,
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    say!(
        form,
        "handover: config {}, mode {:?}, source {:?}, hand {:?}, model {}",
        loaded.source_name,
        c.runtime.mode,
        c.sources.kind,
        c.hand.transport,
        loaded.resolve(&c.torque.model).display()
    );

    app::check_injections(c, inject)?;
    let stop = stop_flag(duration);
    let log_path = log.unwrap_or_else(|| loaded.resolve(&c.runtime.decision_log));
    let printer = Arc::new(Mutex::new(DecisionOutput::new(
        form,
        c.runtime.print_verdicts,
        DecisionLog::create(&log_path)?,
    )));
    let sink_printer = printer.clone();
    let sink = Box::new(move |d: &Decision| {
        if let Ok(mut p) = sink_printer.lock() {
            p.decision(d);
        }
    });
    let parts = app::live_parts(&loaded, inject, || app::connect_hand(&loaded), sink)?;
    let report = crate::runtime::run(c, parts, stop)?;
    let mut p = printer.lock().unwrap_or_else(|e| e.into_inner());
    p.finish(&counts(&report), None)?;
    Ok(())
}

/// `handover bench latency`: the release latency harness (p50/p99).
pub fn bench_latency(
    path: Option<PathBuf>,
    opts: &crate::latency::LatencyOptions,
    json: Option<PathBuf>,
) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let report = crate::latency::run(&loaded, opts)?;
    print!("{}", crate::latency::table(&report));
    if let Some(path) = json {
        let mut text = serde_json::to_string_pretty(&report).unwrap_or_default();
        text.push('\n');
        std::fs::write(&path, text).map_err(|source| {
            AppError::Dump(crate::dump::file::DumpError::Io { file: path.clone(), source })
        })?;
    }
    Ok(())
}

/// `handover hil`: the fault matrix through the deployed binary.
pub fn hil(normal_s: f64, fault_s: f64, jobs: usize) -> Result<(), AppError> {
    let binary = std::env::current_exe()
        .map_err(|source| AppError::Hil(crate::hil::HilError::Io { dir: PathBuf::from("."), source }))?;
    let base = std::env::current_dir()
        .map_err(|source| AppError::Hil(crate::hil::HilError::Io { dir: PathBuf::from("."), source }))?;
    let rows = crate::hil::matrix(&binary, &base, normal_s, fault_s, jobs)?;
    print!("{}", crate::hil::matrix_table(&rows));
    let failed = rows.iter().filter(|r| !r.pass && r.skipped.is_none()).count();
    if failed == 0 {
        Ok(())
    } else {
        Err(AppError::HilFailed(failed))
    }
}
