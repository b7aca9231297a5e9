//! Progress bars for the long headless tools (`characterize`, `sim-bench`): an
//! `indicatif` bar on stderr when stderr is a terminal, and nothing at all
//! otherwise (a pipe, a file, CI), so logs and `--json` output stay clean.
//!
//! It owns only the bar's look; it must not print to stdout (stdout carries the
//! tools' one JSON object) and it never decides what a tool measures.

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A bar of `len` steps labelled `what`: drawn on stderr when it is a terminal,
/// hidden otherwise (every call on a hidden bar is a no-op).
pub fn bar(len: u64, what: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    if let Ok(style) =
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})")
    {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_prefix(what.to_string());
    pb
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_bar_off_a_terminal_is_hidden() {
        // Under `cargo test` stderr is captured or piped in CI; when it is not a
        // terminal the bar must not draw.
        if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            let pb = super::bar(10, "test");
            assert!(pb.is_hidden());
            pb.inc(3);
            assert_eq!(pb.position(), 3);
        }
    }
}
