//! Progress of a counted job on stderr. On a terminal, an indicatif bar
//! redrawn in place at most 4 times a second, with the rate and the ETA;
//! otherwise (stderr is a log file) one plain line every 30 s and one at
//! the end. A job resumed at `start_count` units counts its rate and ETA
//! from the units done since it started, over the whole time since then.
//! A job whose size is an estimate updates it with [`Progress::set_total`];
//! one that knows its remaining time better than its units do gives it with
//! [`Progress::set_eta`].

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use std::fmt::Write as _;
use std::io::IsTerminal;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Seconds between two lines in a log file.
const LOG_INTERVAL_S: f64 = 30.0;

/// Redraws per second on a terminal.
const TERMINAL_HZ: u8 = 4;

/// Progress of a counted job.
pub struct Progress {
    label: String,
    total: u64,
    start_count: u64,
    start: Instant,
    out: Output,
    /// Remaining seconds given by the job, shown instead of the rate's ETA
    /// (shared with the terminal bar's style).
    eta: Arc<Mutex<Option<f64>>>,
}

enum Output {
    /// The bar, drawn by indicatif on stderr.
    Terminal(ProgressBar),
    /// Plain lines; the time of the last one.
    Log { last: Option<Instant> },
}

/// Units per second since the start: `done - start_count` over `elapsed_s`.
fn rate(done: u64, start_count: u64, elapsed_s: f64) -> f64 {
    done.saturating_sub(start_count) as f64 / elapsed_s.max(1e-9)
}

/// Seconds before which a rate is not shown: a job's first report comes
/// within microseconds of its start, over which any rate is meaningless.
pub(crate) const MIN_RATE_WINDOW_S: f64 = 1.0;

/// The rate and the remaining time at that rate, as shown: `12.3/s` and
/// `h:mm:ss` (`--/s` and `--:--` within the first second).
fn rate_and_eta(total: u64, done: u64, start_count: u64, elapsed_s: f64) -> (String, String) {
    if elapsed_s < MIN_RATE_WINDOW_S {
        return ("--/s".into(), hms(f64::NAN));
    }
    let r = rate(done, start_count, elapsed_s);
    let eta = if r > 0.0 {
        total.saturating_sub(done) as f64 / r
    } else {
        f64::NAN
    };
    (format!("{r:.1}/s"), hms(eta))
}

impl Progress {
    /// A job of `total` units, `start_count` of them done before (resume).
    pub fn new(label: &str, total: u64, start_count: u64) -> Self {
        Self::with_output(label, total, start_count, std::io::stderr().is_terminal())
    }

    fn with_output(label: &str, total: u64, start_count: u64, terminal: bool) -> Self {
        let total = total.max(1);
        let eta = Arc::new(Mutex::new(None));
        let out = if terminal {
            let bar = ProgressBar::with_draw_target(
                Some(total),
                ProgressDrawTarget::stderr_with_hz(TERMINAL_HZ),
            );
            bar.set_style(terminal_style(start_count, Arc::clone(&eta)));
            bar.set_prefix(label.to_string());
            bar.set_position(start_count);
            Output::Terminal(bar)
        } else {
            Output::Log { last: None }
        };
        Self {
            label: label.to_string(),
            total,
            start_count,
            start: Instant::now(),
            out,
            eta,
        }
    }

    /// The job's own estimate of its remaining time, in seconds (`None`:
    /// back to the rate's); shown from the next update on.
    pub fn set_eta(&mut self, seconds: Option<f64>) {
        if let Ok(mut eta) = self.eta.lock() {
            *eta = seconds;
        }
    }

    /// The job's size changes to `total` units (an estimate that firms up
    /// as the job runs).
    pub fn set_total(&mut self, total: u64) {
        self.total = total.max(1);
        if let Output::Terminal(bar) = &self.out {
            bar.set_length(self.total);
        }
    }

    /// The job is at `done` units; `note` follows the figures.
    pub fn update(&mut self, done: u64, note: &str) {
        if let Some(line) = self.log_line(done, note, Instant::now(), false) {
            eprintln!("{line}");
        }
        if let Output::Terminal(bar) = &self.out {
            bar.set_position(done);
            bar.set_message(note.to_string());
        }
    }

    /// The line a log file gets at `now`, if one is due: the first, one 30 s
    /// after the last, and (`force`) the one [`Progress::finish`] writes.
    fn log_line(&mut self, done: u64, note: &str, now: Instant, force: bool) -> Option<String> {
        let Output::Log { last } = &mut self.out else {
            return None;
        };
        let due =
            force || last.is_none_or(|t| now.duration_since(t).as_secs_f64() >= LOG_INTERVAL_S);
        if !due {
            return None;
        }
        *last = Some(now);
        let elapsed = now.duration_since(self.start).as_secs_f64();
        let (rate, eta) = rate_and_eta(self.total, done, self.start_count, elapsed);
        let eta = given_eta(&self.eta).unwrap_or(eta);
        let percent = 100.0 * (done as f64 / self.total as f64).min(1.0);
        let mut line = format!(
            "{} {done}/{} {percent:5.1}% {rate} ETA {eta}",
            self.label, self.total
        );
        if !note.is_empty() {
            let _ = write!(line, " {note}");
        }
        Some(line)
    }

    /// Prints `line` on stderr above the bar (in a log file: as it is).
    pub fn println(&self, line: &str) {
        match &self.out {
            Output::Terminal(bar) => bar.println(line),
            Output::Log { .. } => eprintln!("{line}"),
        }
    }

    /// Ends the job at `done` units: the last line, which stays.
    pub fn finish(&mut self, done: u64, note: &str) {
        if let Some(line) = self.log_line(done, note, Instant::now(), true) {
            eprintln!("{line}");
        }
        if let Output::Terminal(bar) = &self.out {
            bar.set_position(done);
            bar.finish_with_message(note.to_string());
        }
    }

    /// Seconds since the job started.
    pub fn elapsed_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

/// The bar: label, bar, percentage, count, and the rate and ETA since the
/// start (the units after `start_count`, over the whole time: a burst of
/// units does not swing them as a short window would).
fn terminal_style(start_count: u64, given: Arc<Mutex<Option<f64>>>) -> ProgressStyle {
    let figures = Arc::new(move |state: &ProgressState| {
        let (rate, eta) = rate_and_eta(
            state.len().unwrap_or(1),
            state.pos(),
            start_count,
            state.elapsed().as_secs_f64(),
        );
        (rate, given_eta(&given).unwrap_or(eta))
    });
    let eta_figures = Arc::clone(&figures);
    ProgressStyle::with_template(
        "{prefix} [{bar:30}] {percent_1}% {pos}/{len} {avg_rate} ETA {avg_eta} {msg}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("#> ")
    .with_key(
        "percent_1",
        |state: &ProgressState, w: &mut dyn std::fmt::Write| {
            let _ = write!(w, "{:5.1}", 100.0 * state.fraction());
        },
    )
    .with_key(
        "avg_rate",
        move |state: &ProgressState, w: &mut dyn std::fmt::Write| {
            let _ = w.write_str(&figures(state).0);
        },
    )
    .with_key(
        "avg_eta",
        move |state: &ProgressState, w: &mut dyn std::fmt::Write| {
            let _ = w.write_str(&eta_figures(state).1);
        },
    )
}

/// The ETA the job gave, as shown, if it gave one.
fn given_eta(given: &Mutex<Option<f64>>) -> Option<String> {
    given.lock().ok().and_then(|g| *g).map(hms)
}

/// `h:mm:ss` (or `--:--` when unknown).
pub fn hms(s: f64) -> String {
    if !s.is_finite() {
        return "--:--".into();
    }
    let s = s.max(0.0).round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_log_gets_a_line_every_30_s_with_rate_and_eta_since_the_resume() {
        // resumed at 50 of 150 units
        let mut p = Progress::with_output("train", 150, 50, false);
        let t0 = p.start;
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        let first = p.log_line(50, "loss 1", at(0.0), false);
        assert_eq!(
            first.as_deref(),
            Some("train 50/150  33.3% --/s ETA --:-- loss 1")
        );
        assert_eq!(p.log_line(60, "", at(10.0), false), None);
        assert_eq!(p.log_line(70, "", at(29.9), false), None);
        // 50 units in 40 s since the start: 1.25/s, 50 left: 40 s
        let line = p.log_line(100, "", at(40.0), false);
        assert_eq!(
            line.as_deref(),
            Some("train 100/150  66.7% 1.2/s ETA 0:00:40")
        );
        assert_eq!(p.log_line(110, "", at(50.0), false), None);
        // the last unit waits for the finish, which always writes
        assert_eq!(p.log_line(150, "", at(51.0), false), None);
        let last = p.log_line(150, "done", at(51.5), true);
        assert_eq!(
            last.as_deref(),
            Some("train 150/150 100.0% 1.9/s ETA 0:00:00 done")
        );
    }

    #[test]
    fn the_rate_counts_only_units_done_since_the_start() {
        assert_eq!(
            rate_and_eta(1000, 600, 500, 10.0),
            ("10.0/s".into(), "0:00:40".into())
        );
        assert_eq!(
            rate_and_eta(1000, 500, 500, 10.0),
            ("0.0/s".into(), "--:--".into())
        );
        assert_eq!(
            rate_and_eta(1000, 600, 0, 0.001),
            ("--/s".into(), "--:--".into()),
            "no rate within the first second"
        );
        assert_eq!(hms(3723.4), "1:02:03");
        assert_eq!(hms(f64::INFINITY), "--:--");
    }

    #[test]
    fn an_estimated_total_moves_the_percentage_and_the_eta() {
        let mut p = Progress::with_output("run", 1000, 0, false);
        let t0 = p.start;
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        assert!(p.log_line(0, "", at(0.0), false).is_some());
        // 400 of an estimated 1000 units in 40 s: 10/s, 60 s left
        let line = p.log_line(400, "trials 3/10", at(40.0), false);
        assert_eq!(
            line.as_deref(),
            Some("run 400/1000  40.0% 10.0/s ETA 0:01:00 trials 3/10")
        );
        // the estimate falls to 800: 40 s left at the same rate
        p.set_total(800);
        let line = p.log_line(400, "", at(70.0), false);
        assert_eq!(
            line.as_deref(),
            Some("run 400/800  50.0% 5.7/s ETA 0:01:10")
        );
        p.set_total(0);
        assert_eq!(p.total, 1, "a total of 0 would divide by zero");
        // The job's own ETA replaces the rate's, until it is taken back.
        p.set_total(800);
        p.set_eta(Some(185.0));
        let line = p.log_line(400, "", at(100.0), false);
        assert_eq!(
            line.as_deref(),
            Some("run 400/800  50.0% 4.0/s ETA 0:03:05")
        );
        p.set_eta(None);
        let line = p.log_line(400, "", at(130.0), false);
        assert_eq!(
            line.as_deref(),
            Some("run 400/800  50.0% 3.1/s ETA 0:02:10")
        );
    }

    #[test]
    fn a_terminal_bar_takes_updates_and_finishes() {
        let mut p = Progress::with_output("gif", 3, 0, true);
        p.update(1, "frames");
        p.finish(3, "frames");
        let Output::Terminal(bar) = &p.out else {
            panic!("not a terminal bar");
        };
        assert!(bar.is_finished());
        assert_eq!(bar.position(), 3);
    }
}
