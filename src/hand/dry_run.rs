//! [`DryRunHand`]: the dry-run hand (`transport = "dry-run"`). It encodes exactly
//! the lines an [`SdhHand`](super::SdhHand) would send, logs them with
//! `tracing::info!`, keeps the last ones for inspection, and reports
//! success without any hardware.

use tracing::info;

use super::protocol::{Command, COMMAND_BUF, EOL};
use super::{Hand, HandError, HandOptions, ReleaseReport};
use std::time::Duration;

/// A hand that only logs.
#[derive(Debug)]
pub struct DryRunHand {
    options: HandOptions,
    lines: Vec<String>,
    limit: usize,
    connected: bool,
}

impl DryRunHand {
    /// Lines kept by default; older ones are dropped first.
    pub const DEFAULT_LINE_LIMIT: usize = 1024;

    pub fn new(options: HandOptions) -> Result<Self, HandError> {
        Self::with_line_limit(options, Self::DEFAULT_LINE_LIMIT)
    }

    pub fn with_line_limit(options: HandOptions, limit: usize) -> Result<Self, HandError> {
        options.validate()?;
        Ok(DryRunHand { options, lines: Vec::new(), limit: limit.max(1), connected: false })
    }

    /// The lines "sent" so far, oldest first, each without its `\r\n`
    /// (on the wire every line is followed by `\r\n`).
    pub fn sent_lines(&self) -> &[String] {
        &self.lines
    }

    pub fn clear(&mut self) {
        self.lines.clear();
    }

    pub fn options(&self) -> &HandOptions {
        &self.options
    }

    fn record(&mut self, cmd: Command) -> Result<(), HandError> {
        let mut buf = [0u8; COMMAND_BUF];
        let n = cmd.encode(&mut buf)?;
        let bytes = buf.get(..n).unwrap_or_default();
        let line = bytes.strip_suffix(EOL).unwrap_or(bytes);
        let line = String::from_utf8_lossy(line).into_owned();
        info!(line = %line.escape_debug(), "dry-run hand <-");
        if self.lines.len() >= self.limit {
            let excess = self.lines.len() + 1 - self.limit;
            self.lines.drain(..excess);
        }
        self.lines.push(line);
        Ok(())
    }
}

impl Hand for DryRunHand {
    fn connect(&mut self) -> Result<(), HandError> {
        self.record(Command::Flush)?;
        self.record(Command::Version)?;
        self.record(Command::Controller)?;
        if let Some(v) = self.options.velocity_deg_s {
            self.record(Command::SetVelocities(v))?;
        }
        self.connected = true;
        Ok(())
    }

    fn release(&mut self) -> Result<ReleaseReport, HandError> {
        // Same ordering rule as the real hand, so a dry run catches it.
        if !self.connected {
            return Err(HandError::NotConnected);
        }
        let open = self.options.open_angles_deg;
        self.record(Command::SetTargets(open))?;
        self.record(Command::Move)?;
        self.record(Command::ActualAngles)?;
        Ok(ReleaseReport {
            move_time_s: 0.0,
            settled_after: Duration::ZERO,
            final_angles_deg: open,
            polls: 1,
        })
    }

    fn hold(&mut self) -> Result<(), HandError> {
        self.record(Command::Stop)
    }

    fn name(&self) -> &'static str {
        "dry-run"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::HandCommand;

    #[test]
    fn records_the_exact_protocol_lines() {
        let mut o = HandOptions::new([0.0, 10.5, -20.0, 0.0, 0.0, 0.0, 90.0]);
        o.velocity_deg_s = Some([40.0; 7]);
        let mut h = DryRunHand::new(o).unwrap();
        assert!(matches!(h.release(), Err(HandError::NotConnected)));
        h.connect().unwrap();
        let r = h.execute(HandCommand::Release).unwrap().unwrap();
        assert_eq!(r.final_angles_deg, o.open_angles_deg);
        assert_eq!(h.execute(HandCommand::Hold).unwrap(), None);
        assert_eq!(
            h.sent_lines(),
            [" ", "ver", "con", "v=40,40,40,40,40,40,40", "p=0,10.5,-20,0,0,0,90", "m", "pos", "stop"]
        );
        assert_eq!(h.name(), "dry-run");
    }

    #[test]
    fn keeps_only_the_newest_lines() {
        let mut h = DryRunHand::with_line_limit(HandOptions::new([0.0; 7]), 3).unwrap();
        for _ in 0..5 {
            h.hold().unwrap();
        }
        h.connect().unwrap();
        assert_eq!(h.sent_lines(), [" ", "ver", "con"]);
    }

    #[test]
    fn refuses_invalid_options() {
        let mut o = HandOptions::new([0.0; 7]);
        o.open_angles_deg[0] = 120.0;
        assert!(matches!(DryRunHand::new(o), Err(HandError::Options(_))));
    }
}
