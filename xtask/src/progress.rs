//! A progress bar with rate and ETA on stderr.

use std::io::{IsTerminal, Write};
use std::time::Instant;

/// Progress of a counted job.
pub struct Progress {
    label: String,
    total: u64,
    start: Instant,
    last_draw: Option<Instant>,
    start_count: u64,
    /// On a terminal the bar redraws in place 4 times a second; in a log
    /// file it writes one line every 30 s.
    interactive: bool,
}

impl Progress {
    /// A bar for `total` units; `start_count` units were done before (resume).
    pub fn new(label: &str, total: u64, start_count: u64) -> Self {
        Self {
            label: label.to_string(),
            total: total.max(1),
            start: Instant::now(),
            last_draw: None,
            start_count,
            interactive: std::io::stderr().is_terminal(),
        }
    }

    /// Draws the bar at `done` units (at most 4 times a second), with a note.
    pub fn update(&mut self, done: u64, note: &str) {
        let now = Instant::now();
        if self
            .last_draw
            .is_some_and(|t| now.duration_since(t).as_secs_f64() < self.min_interval_s())
            && done < self.total
        {
            return;
        }
        self.last_draw = Some(now);
        let frac = (done as f64 / self.total as f64).min(1.0);
        let width = 30;
        let filled = (frac * width as f64) as usize;
        let elapsed = self.start.elapsed().as_secs_f64();
        let rate = (done.saturating_sub(self.start_count)) as f64 / elapsed.max(1e-9);
        let eta = if rate > 0.0 {
            (self.total.saturating_sub(done)) as f64 / rate
        } else {
            f64::NAN
        };
        let mut err = std::io::stderr().lock();
        let (start, end) = if self.interactive {
            ("\r", "   ")
        } else {
            ("", "\n")
        };
        let _ = write!(
            err,
            "{start}{} [{}{}] {:5.1}% {}/{} {:.1}/s ETA {} {}{end}",
            self.label,
            "#".repeat(filled),
            " ".repeat(width - filled),
            100.0 * frac,
            done,
            self.total,
            rate,
            hms(eta),
            note
        );
        let _ = err.flush();
    }

    fn min_interval_s(&self) -> f64 {
        if self.interactive {
            0.25
        } else {
            30.0
        }
    }

    /// Ends the bar's line.
    pub fn finish(&mut self, done: u64, note: &str) {
        self.last_draw = None;
        self.update(done, note);
        if self.interactive {
            eprintln!();
        }
    }

    /// Seconds since the bar started.
    pub fn elapsed_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

/// `h:mm:ss` (or `--:--` when unknown).
pub fn hms(s: f64) -> String {
    if !s.is_finite() {
        return "--:--".into();
    }
    let s = s.round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}
