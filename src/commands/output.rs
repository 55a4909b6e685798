//! What a run or replay shows of its decisions: each worth a line on
//! stdout (transitions, commands, trial outcomes; verdicts too with
//! `print_verdicts`), a fault renewed with the same cause printed once, every
//! decision into the decision log, and the trials scored at the end. In the
//! human form each is a line of text; in the JSON form a JSON object per
//! line (`Decision::json`, `TrialOutcome::json`, and a closing `summary`),
//! which tools read instead of the text (`handover hil`).

use std::io::Write;

use crate::app::AppError;
use crate::runtime::decision_log::DecisionLog;
use crate::runtime::decisions::{Decision, TrialTracker};

/// How decisions are shown on stdout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OutputForm {
    /// One line of text each (`Decision::line`).
    #[default]
    Human,
    /// One JSON object per line; stdout carries nothing else.
    Json,
}

/// Prints decisions and trial outcomes, and writes the decision log.
pub struct DecisionOutput {
    form: OutputForm,
    print_verdicts: bool,
    tracker: TrialTracker,
    log: Option<DecisionLog>,
    log_error: Option<String>,
    /// The cause of the last fault line printed: a fault renewed with the
    /// same cause (bad data streaming in at 40 Hz) is logged, not printed.
    printed_fault: Option<crate::fusion::Cause>,
}

impl DecisionOutput {
    pub fn new(form: OutputForm, print_verdicts: bool, log: DecisionLog) -> Self {
        DecisionOutput {
            form,
            print_verdicts,
            tracker: TrialTracker::default(),
            log: Some(log),
            log_error: None,
            printed_fault: None,
        }
    }

    fn worth_printing(&mut self, d: &Decision) -> bool {
        use crate::fusion::State;
        match d {
            _ if self.print_verdicts => true,
            Decision::Transition(t) if t.to == State::Fault => {
                let repeat = t.from == State::Fault && self.printed_fault == Some(t.cause);
                self.printed_fault = Some(t.cause);
                !repeat
            }
            Decision::Transition(_) => {
                self.printed_fault = None;
                true
            }
            d => !d.is_verdict(),
        }
    }

    pub fn decision(&mut self, d: &Decision) {
        if let Some(log) = &mut self.log {
            if let Err(e) = log.record(d) {
                // Keep deciding; the log is lost from here on, and says so.
                tracing::error!("decision log: {e}; no further records are written");
                self.log_error = Some(e.to_string());
                self.log = None;
            }
        }
        // Verdicts too: they tell the tracker how far the data reached.
        let closed = self.tracker.observe(d);
        // A closed or failing stdout must not take the controller down:
        // write errors are ignored (println! would panic on a broken pipe).
        let mut out = std::io::stdout().lock();
        if self.worth_printing(d) {
            let _ = match self.form {
                OutputForm::Human => writeln!(out, "{}", d.line()),
                OutputForm::Json => writeln!(out, "{}", d.json()),
            };
        }
        if let Some(outcome) = closed {
            self.outcome(&mut out, &outcome);
        }
    }

    fn outcome(&self, out: &mut impl Write, outcome: &crate::runtime::decisions::TrialOutcome) {
        let _ = match self.form {
            OutputForm::Human => writeln!(out, "  => {}", outcome.line()),
            OutputForm::Json => writeln!(out, "{}", outcome.json()),
        };
    }

    /// Closes the last trial and the log; prints the summary line.
    pub fn finish(
        &mut self,
        counts: &str,
        end_of_data: Option<crate::time::Timestamp>,
    ) -> Result<(), AppError> {
        let last = match end_of_data {
            Some(t) => self.tracker.finish_at(t),
            None => self.tracker.finish(),
        };
        let mut out = std::io::stdout().lock();
        if let Some(outcome) = last {
            self.outcome(&mut out, &outcome);
        }
        let scored = self.tracker.scored().count();
        let ok = self.tracker.scored().filter(|o| o.success()).count();
        let early = self.tracker.scored().filter(|o| o.early).count();
        let _ = match self.form {
            OutputForm::Human => writeln!(
                out,
                "handover: {scored} trials scored, {ok} as expected, {early} early releases; {counts}"
            ),
            OutputForm::Json => writeln!(
                out,
                "{}",
                serde_json::json!({
                    "event": "summary", "scored": scored, "as_expected": ok, "early": early, "counts": counts,
                })
            ),
        };
        drop(out);
        if let Some(e) = &self.log_error {
            eprintln!("warning: the decision log stopped early: {e}");
        }
        if let Some(log) = self.log.take() {
            log.finish()?;
        }
        Ok(())
    }
}
