//! `handover`: command line and glue. Everything else lives in the library.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};

use handover::app::{self, exit, AppError};
use handover::config;
use handover::runtime::decisions::{Decision, TrialTracker};

/// Real-time robot-to-human object handover controller (Kinova Gen3 + Schunk SDH).
///
/// Exit codes: 0 ok; 1 runtime failure; 2 bad command line; 3 invalid
/// configuration; 4 model missing, malformed or mismatched; 5 hand error.
#[derive(Parser)]
#[command(name = "handover", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the controller: sources -> torque CNN + vision -> fusion FSM -> hand.
    ///
    /// Without --config it runs the embedded default: the scripted arm and
    /// camera and the dry-run `log` hand (no hardware, no network). Prints
    /// every decision and each trial's outcome; stops on Ctrl-C / SIGTERM
    /// (the hand is left holding) or after --duration.
    Run {
        /// Configuration file (default: the embedded config.toml).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Stop after this many seconds.
        #[arg(long, short, value_parser = parse_seconds)]
        duration: Option<Duration>,
    },
    /// Validate a configuration file and print the effective configuration.
    ///
    /// Exits 3 with `file:line:column: key: problem` when the file is invalid.
    CheckConfig {
        /// File to check (default: the embedded config.toml).
        path: Option<PathBuf>,
    },
}

fn parse_seconds(s: &str) -> Result<Duration, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?} is not a number of seconds: {e}"))?;
    if !(v > 0.0 && v <= 7.0 * 86_400.0) {
        return Err(format!("{v} s is outside (0, 604800]"));
    }
    Ok(Duration::from_secs_f64(v))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Logs go to stderr through a non-blocking writer: a real-time thread
    // that logs never waits on the terminal. Decisions go to stdout.
    let (writer, _guard) = tracing_appender::non_blocking(std::io::stderr());
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(writer)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .init();

    let result = match cli.command {
        Command::CheckConfig { path } => check_config(path),
        Command::Run { config, duration } => run(config, duration),
    };
    match result {
        Ok(()) => ExitCode::from(exit::OK as u8),
        Err(e) => {
            eprintln!("error: {e}");
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                eprintln!("  caused by: {s}");
                source = s.source();
            }
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

fn check_config(path: Option<PathBuf>) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    println!("# {}: valid", loaded.source_name);
    print!("{}", config::to_toml(&loaded.config));
    Ok(())
}

fn run(path: Option<PathBuf>, duration: Option<Duration>) -> Result<(), AppError> {
    let loaded = config::load(path.as_deref())?;
    let c = &loaded.config;
    println!(
        "handover: config {}, mode {:?}, source {:?}, hand {:?}, model {}",
        loaded.source_name,
        c.runtime.mode,
        c.sources.kind,
        c.hand.transport,
        loaded.resolve(&c.torque.model).display()
    );

    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // A second signal while stopping ends the process at once.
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

    let hand = app::connect_hand(&loaded)?;
    let tracker = Arc::new(Mutex::new(TrialTracker::default()));
    let sink_tracker = tracker.clone();
    let sink = Box::new(move |d: &Decision| {
        // A closed or failing stdout must not take the controller down:
        // write errors are ignored (println! would panic on a broken pipe).
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{}", d.line());
        if let Ok(mut t) = sink_tracker.lock() {
            if let Some(outcome) = t.observe(d) {
                let _ = writeln!(out, "  => {}", outcome.line());
            }
        }
    });
    let parts = app::live_parts(&loaded, hand, sink)?;
    let report = handover::runtime::run(c, parts, stop)?;

    let mut t = tracker.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(outcome) = t.finish() {
        println!("  => {} (trial cut short by the end of the run)", outcome.line());
    }
    let ok = t.outcomes.iter().filter(|o| o.success()).count();
    println!(
        "handover: {} trials, {ok} as expected; {} releases, {} faults; {} torque samples ({} rejected), \
         {} torque verdicts, {} vision verdicts, {} events dropped",
        t.outcomes.len(),
        report.releases,
        report.faults,
        report.torque_samples,
        report.torque_rejected,
        report.torque_verdicts,
        report.vision_verdicts,
        report.dropped_events
    );
    Ok(())
}
