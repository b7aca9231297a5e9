//! `deploy/brittlestar.service` is accepted by `systemd-analyze verify`, with its
//! binary paths pointed at this build (the installed path does not exist here).

use std::process::Command;

#[test]
fn the_systemd_unit_verifies() {
    let unit = std::fs::read_to_string("deploy/brittlestar.service").unwrap();
    assert!(unit.contains("/usr/local/bin/brittlestar"));
    for key in [
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "StateDirectory=",
        "ExecReload=",
        "LimitNOFILE=",
    ] {
        assert!(unit.contains(key), "the unit lacks {key}");
    }
    // The connection limit must leave room for everything else the daemon opens.
    let nofile: usize = unit
        .lines()
        .find_map(|l| l.trim().strip_prefix("LimitNOFILE="))
        .and_then(|v| v.trim().parse().ok())
        .expect("LimitNOFILE= is a number");
    let max_conn = brittlestar::http::HttpConfig::default().max_connections;
    assert!(
        max_conn * 4 <= nofile,
        "[http] max_connections {max_conn} is not well under LimitNOFILE={nofile}"
    );
    let dir = std::env::temp_dir().join(format!("bs-unit-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("brittlestar.service");
    std::fs::write(
        &path,
        unit.replace(
            "/usr/local/bin/brittlestar",
            env!("CARGO_BIN_EXE_brittlestar"),
        ),
    )
    .unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .expect("systemd-analyze (Debian package systemd; `make test` installs it)");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "systemd-analyze verify failed:\n{err}"
    );
    assert!(
        !err.lines().any(|l| l.contains("brittlestar.service")),
        "systemd-analyze has remarks on the unit:\n{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
