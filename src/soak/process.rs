//! The soak's plumbing: its child processes (stopped or killed at the end, even
//! on an early return), the daemon's config for the run, one-shot HTTP requests
//! and the RSS and fd readings from `/proc`.
//!
//! It owns no soak logic; it must not decide what the soak does or checks.

use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use serde_json::Value;

use super::SoakArgs;

/// A child process that is killed if the soak stops early.
pub(super) struct Proc {
    pub(super) child: Child,
    pub(super) name: &'static str,
}

impl Proc {
    pub(super) fn pid(&self) -> u32 {
        self.child.id()
    }
    pub(super) fn signal(&self, sig: &str) -> anyhow::Result<()> {
        let ok = Command::new("kill")
            .args([sig, &self.pid().to_string()])
            .status()
            .with_context(|| format!("kill {sig} {}", self.name))?
            .success();
        if !ok {
            bail!("kill {sig} {} ({}) failed", self.name, self.pid());
        }
        Ok(())
    }
    /// SIGTERM, then up to `within` for the exit code (SIGKILL after).
    pub(super) fn stop(&mut self, within: Duration) -> Option<i32> {
        let _ = self.signal("-CONT");
        let _ = self.signal("-TERM");
        let end = Instant::now() + within;
        while Instant::now() < end {
            if let Ok(Some(st)) = self.child.try_wait() {
                return st.code();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.signal("-CONT");
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// One HTTP/1.1 request on its own connection (the project's one client,
/// [`crate::api_client`], from this thread): status and body.
pub fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<&str>,
    timeout: Duration,
) -> Result<(u16, Vec<u8>), crate::api_client::ClientError> {
    let client = crate::api_client::Client::from_addr(addr).with_timeout(timeout);
    let body = body.unwrap_or("").as_bytes().to_vec();
    let r = crate::api_client::blocking(&client, method, path, body)?;
    Ok((r.status, r.body.to_vec()))
}

pub(super) fn json_of(body: &[u8]) -> Value {
    serde_json::from_slice(body).unwrap_or(Value::Null)
}

/// The daemon's config: the given file, with the robot at the simulator's pty
/// symlink, the camera through the proxy, and files in `dir`.
pub(super) fn daemon_config(
    args: &SoakArgs,
    dir: &Path,
    link: &Path,
    camera: &Path,
) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("{}", args.config.display()))?;
    let base = args
        .config
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let base = std::fs::canonicalize(&base).unwrap_or(base);
    // The primitive library is copied so that SIGHUP reloads can swap it.
    let cfg = crate::config::Config::load(&args.config)?;
    let prims = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("include = \""))
        .and_then(|r| r.split('"').next())
        .context("the config has no [primitives] include")?
        .to_string();
    std::fs::copy(base.join(&prims), dir.join("primitives.toml"))
        .with_context(|| format!("copying {}", base.join(&prims).display()))?;
    let fx = cfg.camera.fx_px * f64::from(args.width) / f64::from(cfg.camera.width_px);
    let fy = cfg.camera.fy_px * f64::from(args.height) / f64::from(cfg.camera.height_px);
    let mut out = String::new();
    let mut section = String::new();
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            section = t.to_string();
        }
        let key = t.split('=').next().unwrap_or("").trim();
        let repl = match (section.as_str(), key) {
            ("[link]", "port") => Some(format!("port = {:?}", link.display().to_string())),
            ("[vision.capture]", "source") => Some(format!(
                "source = {{ kind = \"frame_stream\", path = {:?} }}",
                camera.display().to_string()
            )),
            ("[primitives]", "include") => Some(format!(
                "include = {:?}",
                dir.join("primitives.toml").display().to_string()
            )),
            ("[recorder]", "dir") => Some(format!(
                "dir = {:?}",
                dir.join("recordings").display().to_string()
            )),
            ("[recorder]", "max_total_mib") => Some("max_total_mib = 256".into()),
            ("[planner]", "learned_state_file") => Some(format!(
                "learned_state_file = {:?}",
                dir.join("learned-primitives.json").display().to_string()
            )),
            ("[camera]", "width_px") => Some(format!("width_px = {}", args.width)),
            ("[camera]", "height_px") => Some(format!("height_px = {}", args.height)),
            ("[camera]", "fx_px") => Some(format!("fx_px = {fx:?}")),
            ("[camera]", "fy_px") => Some(format!("fy_px = {fy:?}")),
            _ => None,
        };
        out.push_str(repl.as_deref().unwrap_or(line));
        out.push('\n');
    }
    Ok(out)
}

pub(super) fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

pub(super) fn fd_count(pid: u32) -> Option<usize> {
    Some(std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count())
}
