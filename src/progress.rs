//! Progress of the long headless tools (`characterize`, `sim-bench`,
//! `experiment`) on stderr: an `indicatif` bar when stderr is a terminal, and
//! off a terminal (a pipe, a file, CI) plain lines, one per N steps (about every
//! 5 % of the run, and at least once a minute), each with the count, the
//! elapsed time and an ETA, so a redirected run is never silent. It also says
//! whether stderr gets colour ([`colour_stderr`]: the logs' ANSI codes).
//!
//! It owns only how progress is shown; it must not print to stdout (stdout
//! carries the tools' one JSON object or table) and it never decides what a tool
//! measures.

use std::borrow::Cow;
use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Off a terminal, a line at least this often while steps complete.
const LINE_AT_LEAST_EVERY: Duration = Duration::from_secs(60);

/// Whether what the tools write to stderr may be coloured: only when stderr is a
/// terminal, and never while `NO_COLOR` is set to a non-empty value
/// (<https://no-color.org>).
pub fn colour_stderr() -> bool {
    colour(
        std::io::stderr().is_terminal(),
        std::env::var_os("NO_COLOR"),
    )
}

fn colour(terminal: bool, no_color: Option<std::ffi::OsString>) -> bool {
    terminal && no_color.is_none_or(|v| v.is_empty())
}

/// Progress of `len` steps labelled `what` (see the module doc).
pub struct Progress {
    draw: Draw,
}

enum Draw {
    Bar(ProgressBar),
    Lines(Mutex<Lines>),
}

/// A progress of `len` steps labelled `what`: a bar on a terminal, lines off one.
pub fn bar(len: u64, what: &str) -> Progress {
    if std::io::stderr().is_terminal() {
        let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
        if let Ok(style) = ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})",
        ) {
            pb.set_style(style.progress_chars("=> "));
        }
        pb.set_prefix(what.to_string());
        Progress {
            draw: Draw::Bar(pb),
        }
    } else {
        Progress::lines(len, what, Box::new(std::io::stderr()))
    }
}

impl Progress {
    /// Lines to `out` (what [`bar`] does off a terminal).
    pub fn lines(len: u64, what: &str, out: Box<dyn Write + Send>) -> Self {
        Progress {
            draw: Draw::Lines(Mutex::new(Lines::new(len, what, out, Instant::now()))),
        }
    }

    /// Whether this is the plain-line form (stderr not a terminal).
    pub fn is_lines(&self) -> bool {
        matches!(self.draw, Draw::Lines(_))
    }

    /// `n` more steps done.
    pub fn inc(&self, n: u64) {
        match &self.draw {
            Draw::Bar(pb) => pb.inc(n),
            Draw::Lines(l) => lock(l).advance(n, None, Instant::now()),
        }
    }

    /// `n` more steps done, with a line saying what (a trial's outcome): above
    /// the bar on a terminal, with the count and ETA off one.
    pub fn inc_with(&self, n: u64, note: &str) {
        match &self.draw {
            Draw::Bar(pb) => {
                pb.println(note);
                pb.inc(n);
            }
            Draw::Lines(l) => lock(l).advance(n, Some(note), Instant::now()),
        }
    }

    /// What is being done now (a planner's name), shown with the count.
    pub fn set_message(&self, msg: impl Into<Cow<'static, str>>) {
        match &self.draw {
            Draw::Bar(pb) => pb.set_message(msg),
            Draw::Lines(l) => lock(l).message = msg.into().into_owned(),
        }
    }

    /// Steps done so far.
    pub fn position(&self) -> u64 {
        match &self.draw {
            Draw::Bar(pb) => pb.position(),
            Draw::Lines(l) => lock(l).pos,
        }
    }

    /// Removes the bar (off a terminal the last step's line already said it all).
    pub fn finish_and_clear(&self) {
        if let Draw::Bar(pb) = &self.draw {
            pb.finish_and_clear();
        }
    }
}

fn lock(l: &Mutex<Lines>) -> std::sync::MutexGuard<'_, Lines> {
    l.lock().unwrap_or_else(|e| e.into_inner())
}

/// The plain-line form's state.
struct Lines {
    what: String,
    len: u64,
    pos: u64,
    /// A line every this many steps.
    every: u64,
    message: String,
    started: Instant,
    last_line: Instant,
    out: Box<dyn Write + Send>,
}

impl Lines {
    fn new(len: u64, what: &str, out: Box<dyn Write + Send>, now: Instant) -> Self {
        Self {
            what: what.to_string(),
            len,
            pos: 0,
            every: len.div_ceil(20).max(1),
            message: String::new(),
            started: now,
            last_line: now,
            out,
        }
    }

    fn advance(&mut self, n: u64, note: Option<&str>, now: Instant) {
        let before = self.pos;
        self.pos = self.pos.saturating_add(n);
        let crossed = self.pos / self.every > before / self.every;
        let due = crossed
            || self.pos >= self.len
            || note.is_some()
            || now.duration_since(self.last_line) >= LINE_AT_LEAST_EVERY;
        if !due {
            return;
        }
        self.last_line = now;
        let line = line(
            &self.what,
            self.pos,
            self.len,
            &self.message,
            note,
            now.duration_since(self.started),
        );
        // A closed stderr must not stop the tool.
        let _ = writeln!(self.out, "{line}");
        let _ = self.out.flush();
    }
}

/// One progress line: `what: pos/len (pct %) [message] [note], elapsed E, eta T`.
fn line(
    what: &str,
    pos: u64,
    len: u64,
    message: &str,
    note: Option<&str>,
    elapsed: Duration,
) -> String {
    let pct = (pos.min(len) * 100).checked_div(len).unwrap_or(100);
    let mut s = format!("{what}: {pos}/{len} ({pct} %)");
    for part in [Some(message), note].into_iter().flatten() {
        if !part.is_empty() {
            s.push(' ');
            s.push_str(part);
        }
    }
    s.push_str(&format!(", elapsed {}", human(elapsed)));
    if pos >= len {
        s.push_str(", done");
    } else if pos > 0 {
        let left = elapsed.as_secs_f64() * (len - pos) as f64 / pos as f64;
        s.push_str(&format!(", eta {}", human(Duration::from_secs_f64(left))));
    } else {
        s.push_str(", eta unknown");
    }
    s
}

/// `42 s`, `4 min 05 s`, `1 h 02 min`.
fn human(d: Duration) -> String {
    let s = d.as_secs();
    if s < 60 {
        format!("{s} s")
    } else if s < 3600 {
        format!("{} min {:02} s", s / 60, s % 60)
    } else {
        format!("{} h {:02} min", s / 3600, (s % 3600) / 60)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// A writer the test can read back.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    impl Shared {
        fn text(&self) -> String {
            String::from_utf8(self.0.lock().unwrap().clone()).unwrap()
        }
    }

    #[test]
    fn off_a_terminal_a_line_every_twentieth_with_count_and_eta() {
        let out = Shared::default();
        let t0 = Instant::now();
        let mut l = Lines::new(600, "sim-bench", Box::new(out.clone()), t0);
        l.message = "greedy".into();
        // One step per half second of the tool's time.
        for i in 1..=600u64 {
            l.advance(1, None, t0 + Duration::from_millis(500 * i));
        }
        let text = out.text();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 20, "{text}");
        assert_eq!(
            lines[0],
            "sim-bench: 30/600 (5 %) greedy, elapsed 15 s, eta 4 min 45 s"
        );
        assert_eq!(
            lines[19],
            "sim-bench: 600/600 (100 %) greedy, elapsed 5 min 00 s, done"
        );
    }

    #[test]
    fn a_slow_step_still_gets_a_line_each_minute_and_notes_always_print() {
        let out = Shared::default();
        let t0 = Instant::now();
        let mut l = Lines::new(100, "characterize", Box::new(out.clone()), t0);
        l.advance(1, None, t0 + Duration::from_secs(10));
        assert_eq!(out.text(), "");
        l.advance(1, None, t0 + Duration::from_secs(70));
        assert_eq!(
            out.text(),
            "characterize: 2/100 (2 %), elapsed 1 min 10 s, eta 57 min 10 s\n"
        );
        let out = Shared::default();
        let mut l = Lines::new(10, "experiment", Box::new(out.clone()), t0);
        l.advance(
            1,
            Some("fig5-t0-r0: reached in 48.0 s"),
            t0 + Duration::from_secs(50),
        );
        assert_eq!(
            out.text(),
            "experiment: 1/10 (10 %) fig5-t0-r0: reached in 48.0 s, elapsed 50 s, eta 7 min 30 s\n"
        );
    }

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(colour(true, None));
        assert!(
            colour(true, Some("".into())),
            "an empty NO_COLOR does not count"
        );
        assert!(!colour(true, Some("1".into())));
        assert!(!colour(false, None));
        assert!(!colour(false, Some("1".into())));
    }

    #[test]
    fn the_public_form_counts_off_a_terminal() {
        let out = Shared::default();
        let p = Progress::lines(2, "t", Box::new(out.clone()));
        assert!(p.is_lines());
        p.inc(1);
        p.inc_with(1, "last");
        p.finish_and_clear();
        assert_eq!(p.position(), 2);
        let text = out.text();
        assert_eq!(text.lines().count(), 2, "{text}");
        assert!(text
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("t: 2/2 (100 %) last, elapsed"));
    }
}
