//! What the `brittlestar` binary writes around its work (issue 31, finding 9):
//! every subcommand's `--help` free of rustdoc link syntax and of stale text,
//! the environment (`RUST_LOG`, `NO_COLOR`) documented in `--help`, a long tool
//! off a terminal printing progress lines with a count and an ETA, and logs
//! coloured only on a terminal (a real pty) and never with `NO_COLOR`.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_brittlestar")
}

fn help(args: &[&str]) -> String {
    let out = Command::new(bin())
        .args(args)
        .arg("--help")
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert!(out.status.success(), "{args:?} --help: {out:?}");
    String::from_utf8(out.stdout).unwrap()
}

/// The subcommands `brittlestar --help` lists.
fn subcommands(top: &str) -> Vec<String> {
    top.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .filter(|c| c != "help")
        .collect()
}

#[test]
fn every_help_is_free_of_rustdoc_links_and_names_the_environment() {
    let top = help(&[]);
    assert!(
        top.contains("RUST_LOG") && top.contains("NO_COLOR"),
        "--help documents the environment: {top}"
    );
    let cmds = subcommands(&top);
    assert!(cmds.len() >= 13, "subcommands found: {cmds:?}");
    for c in &cmds {
        let h = help(&[c]);
        assert!(
            !h.contains("[`"),
            "`brittlestar {c} --help` shows rustdoc links:\n{h}"
        );
    }
    // The default mode is sustained: the command's description must not say
    // every run starts from rest.
    let ch = help(&["characterize"]);
    let about = ch.split("\n\n").next().unwrap();
    assert!(!about.contains("from rest"), "{about}");
    assert!(about.contains("sustained"), "{about}");
}

#[test]
fn sim_bench_off_a_terminal_prints_counted_lines_with_an_eta() {
    let out = Command::new(bin())
        .args([
            "sim-bench",
            "--episodes",
            "2",
            "--planner",
            "greedy",
            "--json",
        ])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    let progress: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("sim-bench: "))
        .collect();
    assert!(
        progress
            .iter()
            .any(|l| l.starts_with("sim-bench: 1/2 (50 %) greedy") && l.contains(", eta ")),
        "{err}"
    );
    assert!(
        progress
            .last()
            .is_some_and(|l| l.starts_with("sim-bench: 2/2 (100 %)") && l.ends_with("done")),
        "{err}"
    );
    // stdout stays the one JSON object.
    let _: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
}

/// The daemon's stderr, on `stderr` (a pipe or a pty's slave), until its first
/// log line reaches `read` (or 30 s pass); the daemon is then killed.
fn first_log(no_color: bool, on_pty: bool) -> String {
    let mut cmd = crate::daemon_common::sim_daemon_command();
    cmd.env("RUST_LOG", "info")
        .env_remove("JOURNAL_STREAM")
        .stdin(Stdio::null())
        .stdout(Stdio::null());
    if no_color {
        cmd.env("NO_COLOR", "1");
    } else {
        cmd.env_remove("NO_COLOR");
    }
    let (mut child, reader): (std::process::Child, Box<dyn Read + Send>) = if on_pty {
        let pty = nix::pty::openpty(None, None).unwrap();
        cmd.stderr(Stdio::from(pty.slave));
        let child = cmd.spawn().unwrap();
        // `cmd` holds the slave's only other copy: drop it so the master sees EOF.
        drop(cmd);
        (child, Box::new(std::fs::File::from(pty.master)))
    } else {
        cmd.stderr(Stdio::piped());
        let mut child = cmd.spawn().unwrap();
        let err = child.stderr.take().unwrap();
        (child, Box::new(err))
    };
    let (tx, rx) = std::sync::mpsc::channel::<Vec<u8>>();
    let mut reader = reader;
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = reader.read(&mut buf) {
            if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                break;
            }
        }
    });
    let t0 = Instant::now();
    let mut text = Vec::new();
    while t0.elapsed() < Duration::from_secs(30) {
        if let Ok(chunk) = rx.recv_timeout(Duration::from_millis(200)) {
            text.extend_from_slice(&chunk);
        }
        let s = String::from_utf8_lossy(&text);
        if s.contains("INFO") && s.contains('\n') {
            break;
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    String::from_utf8_lossy(&text).into_owned()
}

#[test]
fn logs_are_coloured_only_on_a_terminal_and_never_with_no_color() {
    let piped = first_log(false, false);
    assert!(piped.contains("INFO"), "{piped}");
    assert!(!piped.contains('\x1b'), "coloured into a pipe: {piped:?}");
    let tty = first_log(false, true);
    assert!(tty.contains("INFO"), "{tty}");
    assert!(tty.contains("\x1b["), "a terminal gets colour: {tty:?}");
    let plain = first_log(true, true);
    assert!(plain.contains("INFO"), "{plain}");
    assert!(!plain.contains('\x1b'), "NO_COLOR on a terminal: {plain:?}");
}
