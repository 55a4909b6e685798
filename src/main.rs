//! `handover`: the command line. Everything else lives in the library.
//!
//! It parses (clap, `handover::commands::cli`), sets up logging, calls one
//! library function per command and maps errors to exit codes.

use std::process::ExitCode;

use clap::Parser;

use handover::app::exit;
use handover::commands::cli::{dispatch, Cli};

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Logs go to stderr through a non-blocking writer: a real-time thread
    // that logs never waits on the terminal. Decisions go to stdout.
    let (writer, _guard) = tracing_appender::non_blocking(std::io::stderr());
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(cli.command.default_log_level())),
        )
        .with_writer(writer)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .init();

    match dispatch(cli.command) {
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
