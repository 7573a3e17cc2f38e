//! Rate limits for log lines a peer causes (a controller's text messages, a client's recipes): a peer that floods
//! cannot flood the log. [`LogLimit`] lets `burst` lines through per window, counts the rest and has the caller log
//! one summary line per window that suppressed any; [`Clipped`] caps the length of a peer's text in a line. Used
//! by the RTDE client ([`crate::rtde::client::TextLog`]) and urcem-sim's servers. No allocation, no clock of its
//! own: the caller passes the time.

use core::fmt;
use std::time::{Duration, Instant};

/// At most `burst` lines per `window`, then one summary per window (see the module docs).
#[derive(Debug, Clone)]
pub struct LogLimit {
    burst: u32,
    window: Duration,
    window_start: Option<Instant>,
    logged: u32,
    suppressed: u64,
    suppressed_total: u64,
}

/// What a window that has ended suppressed: for its summary line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Suppressed {
    /// Lines suppressed in the window.
    pub count: u64,
    /// Lines suppressed since the start.
    pub total: u64,
    /// How long the window lasted (at least the configured window).
    pub over: Duration,
    /// Lines let through per window.
    pub burst: u32,
}

impl LogLimit {
    /// `burst` lines per `window`.
    pub const fn new(burst: u32, window: Duration) -> Self {
        Self {
            burst,
            window,
            window_start: None,
            logged: 0,
            suppressed: 0,
            suppressed_total: 0,
        }
    }

    /// Whether a line at `now` may be logged (else it is counted). A window that has ended is closed first:
    /// `summary` is called with what it suppressed, if anything, so the summary comes before the new line.
    pub fn admit(&mut self, now: Instant, summary: impl FnOnce(&Suppressed)) -> bool {
        self.roll(now, summary);
        if self.logged < self.burst {
            self.logged += 1;
            true
        } else {
            self.suppressed += 1;
            self.suppressed_total += 1;
            false
        }
    }

    /// Closes the window if it has ended at `now`, calling `summary` if it suppressed anything. Call it now and
    /// then (e.g. on every poll, when [`LogLimit::pending`]) so a flood that stopped still gets its summary.
    pub fn roll(&mut self, now: Instant, summary: impl FnOnce(&Suppressed)) {
        let start = *self.window_start.get_or_insert(now);
        let over = now.saturating_duration_since(start);
        if over < self.window {
            return;
        }
        if self.suppressed > 0 {
            summary(&Suppressed {
                count: self.suppressed,
                total: self.suppressed_total,
                over,
                burst: self.burst,
            });
        }
        self.window_start = Some(now);
        self.logged = 0;
        self.suppressed = 0;
    }

    /// Whether the current window has suppressed lines (its summary is still due).
    pub fn pending(&self) -> bool {
        self.suppressed > 0
    }

    /// Lines suppressed since the start.
    pub fn suppressed_total(&self) -> u64 {
        self.suppressed_total
    }
}

/// The longest prefix of `s` of at most `max` bytes that ends on a character boundary.
pub fn clip(s: &str, max: usize) -> &str {
    let mut n = s.len().min(max);
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    &s[..n]
}

/// A peer's text in a log line, at most `.1` bytes of it: longer text is cut (on a character boundary) and ends
/// with `… (N bytes)`, its whole length.
#[derive(Debug, Clone, Copy)]
pub struct Clipped<'a>(pub &'a str, pub usize);

impl fmt::Display for Clipped<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = clip(self.0, self.1);
        f.write_str(c)?;
        if c.len() < self.0.len() {
            write!(f, "… ({} bytes)", self.0.len())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_per_window_then_one_summary_of_what_was_suppressed() {
        let t0 = Instant::now();
        let ms = |v: u64| t0 + Duration::from_millis(v);
        let mut l = LogLimit::new(3, Duration::from_secs(1));
        let mut summaries = Vec::new();
        let mut logged = 0;
        // 100 lines in the first 0.5 s: 3 through, 97 counted.
        for k in 0..100 {
            logged += u32::from(l.admit(ms(k * 5), |s| summaries.push(*s)));
        }
        assert_eq!((logged, l.suppressed_total()), (3, 97));
        assert!(l.pending() && summaries.is_empty());
        // Nothing more until the window has ended; then the summary, once.
        l.roll(ms(900), |s| summaries.push(*s));
        assert!(summaries.is_empty());
        l.roll(ms(1200), |s| summaries.push(*s));
        l.roll(ms(1300), |s| summaries.push(*s));
        assert_eq!(
            summaries,
            vec![Suppressed {
                count: 97,
                total: 97,
                over: Duration::from_millis(1200),
                burst: 3
            }]
        );
        assert!(!l.pending());
        // A new window lets a new burst through; a quiet window has no summary.
        assert!(l.admit(ms(1400), |s| summaries.push(*s)));
        l.roll(ms(5000), |s| summaries.push(*s));
        assert_eq!(summaries.len(), 1);
        // The summary of a window comes before the line that ends it.
        for _ in 0..5 {
            l.admit(ms(5100), |s| summaries.push(*s));
        }
        let mut order = Vec::new();
        let ok = l.admit(ms(6200), |s| order.push(s.count));
        assert!(ok);
        assert_eq!((order, l.suppressed_total()), (vec![2], 99));
    }

    #[test]
    fn clipped_text_is_cut_on_a_character_boundary_and_says_its_length() {
        assert_eq!(Clipped("short", 10).to_string(), "short");
        assert_eq!(Clipped("abcdef", 3).to_string(), "abc… (6 bytes)");
        // "é" is two bytes: cut before it, not inside.
        assert_eq!(Clipped("abé", 3).to_string(), "ab… (4 bytes)");
        assert_eq!(clip("abé", 3), "ab");
        assert_eq!(clip("", 3), "");
    }
}
