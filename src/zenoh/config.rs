//! The `[zenoh]` section: whether the daemon joins a Zenoh network, as which rig,
//! how (peer or client, endpoints, multicast scouting), the camera frame rate it
//! publishes, and who may command it (`token`, or `trusted`).
//!
//! It owns the section's schema, defaults and checks; it must not open anything.
//! It compiles without the `zenoh` cargo feature, so a config with the section
//! still loads (and `enabled = true` is then refused by the daemon, not the parser).

use serde::{Deserialize, Serialize};

/// Environment variable that supplies (and overrides) `[zenoh] token`.
pub const ZENOH_TOKEN_ENV: &str = "BRITTLESTAR_ZENOH_TOKEN";

/// How the session joins the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// A peer: talks to the `connect` endpoints and accepts on `listen` (and finds
    /// others by scouting when it is on).
    #[default]
    Peer,
    /// A client of a Zenoh router (`zenohd`) at the `connect` endpoints.
    Client,
}

impl ZenohMode {
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

/// The `[zenoh]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    /// Join the network (publish, answer queries, accept goals, show `/fleet`).
    pub enabled: bool,
    /// This rig's name, the `<rig>` of every key expression (default: the host
    /// name, reduced to `[A-Za-z0-9_.-]`).
    pub rig: Option<String>,
    pub mode: ZenohMode,
    /// Endpoints to connect to, e.g. `"tcp/192.168.1.20:7447"`.
    pub connect: Vec<String>,
    /// Endpoints to listen on (peer mode), e.g. `"tcp/0.0.0.0:7447"`.
    pub listen: Vec<String>,
    /// Find peers and routers by UDP multicast (off: only the endpoints above).
    pub multicast_scouting: bool,
    /// Annotated camera frames published per second on `brittlestar/<rig>/frame`
    /// (JPEG); 0 publishes none.
    pub frame_rate_hz: f64,
    /// The shared secret a goal or stop must carry (`"token"` in its payload);
    /// `BRITTLESTAR_ZENOH_TOKEN` overrides it. Also what `fleet` and `/fleet` send.
    pub token: Option<String>,
    /// The network is trusted: goals and stops without a (right) token are obeyed.
    /// Off by default: without a token configured, every command is refused.
    pub trusted: bool,
    /// A rig not heard from (no pose, no status, no liveliness) for this long is
    /// shown gone, milliseconds.
    pub gone_after_ms: u64,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            rig: None,
            mode: ZenohMode::Peer,
            connect: Vec::new(),
            listen: Vec::new(),
            multicast_scouting: true,
            frame_rate_hz: 2.0,
            token: None,
            trusted: false,
            gone_after_ms: 3000,
        }
    }
}

pub use crate::fleet::check_rig_name;

/// The host name as a rig name: every other character becomes `-`.
pub fn rig_from_hostname(host: &str) -> String {
    let s: String = host
        .trim()
        .chars()
        .take(64)
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-') {
                c
            } else {
                '-'
            }
        })
        .collect();
    if s.is_empty() {
        "rig".into()
    } else {
        s
    }
}

impl ZenohConfig {
    /// The rig name in force: the config's, else the host name's.
    pub fn rig_name(&self) -> String {
        match &self.rig {
            Some(r) => r.clone(),
            None => rig_from_hostname(
                &std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default(),
            ),
        }
    }

    /// The token in force: the environment's, else the config's, trimmed (empty
    /// means none).
    pub fn effective_token(&self) -> Option<String> {
        std::env::var(ZENOH_TOKEN_ENV)
            .ok()
            .or_else(|| self.token.clone())
            .map(|t| t.trim().to_string())
            .filter(|t| !t.is_empty())
    }

    /// What `brittlestar fleet` joins with: this section's mode, endpoints and
    /// token, plus the command line's endpoints; scouting off with `no_scouting`.
    pub fn for_observer(
        &self,
        connect: &[String],
        listen: &[String],
        no_scouting: bool,
    ) -> Result<Self, String> {
        let mut c = self.clone();
        c.connect.extend(connect.iter().cloned());
        c.listen.extend(listen.iter().cloned());
        if no_scouting {
            c.multicast_scouting = false;
        }
        c.check().map_err(|(key, m)| format!("{key}: {m}"))?;
        Ok(c)
    }

    /// Validation: the key within `[zenoh]` and what is wrong with it.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if let Some(r) = &self.rig {
            check_rig_name(r).map_err(|m| ("rig", m))?;
        }
        for (key, eps) in [("connect", &self.connect), ("listen", &self.listen)] {
            for ep in eps {
                check_endpoint(ep).map_err(|m| (key, m))?;
            }
        }
        if self.mode == ZenohMode::Client && self.connect.is_empty() {
            return Err((
                "connect",
                "client mode needs the router's endpoint, e.g. [\"tcp/127.0.0.1:7447\"]".into(),
            ));
        }
        if self.mode == ZenohMode::Client && !self.listen.is_empty() {
            return Err((
                "listen",
                "a client does not listen; use mode = \"peer\"".into(),
            ));
        }
        if !(self.frame_rate_hz.is_finite() && (0.0..=30.0).contains(&self.frame_rate_hz)) {
            return Err((
                "frame_rate_hz",
                format!("must be in [0, 30], got {}", self.frame_rate_hz),
            ));
        }
        if !(500..=600_000).contains(&self.gone_after_ms) {
            return Err((
                "gone_after_ms",
                format!("must be in [500, 600000], got {}", self.gone_after_ms),
            ));
        }
        if let Some(t) = &self.token {
            if t.chars().any(char::is_control) {
                return Err(("token", "the token contains a control character".into()));
            }
        }
        Ok(())
    }
}

/// An endpoint this build can use: `tcp/<host>:<port>` (only the TCP transport is
/// compiled in).
pub fn check_endpoint(ep: &str) -> Result<(), String> {
    let Some(addr) = ep.strip_prefix("tcp/") else {
        return Err(format!(
            "endpoint {ep:?}: only TCP endpoints (\"tcp/<host>:<port>\") are supported"
        ));
    };
    // Zenoh's endpoint metadata and config (`?` and `#`) are not used here.
    let ok = match addr.rsplit_once(':') {
        Some((host, port)) => {
            !host.is_empty() && !addr.contains(['?', '#']) && port.parse::<u16>().is_ok()
        }
        None => false,
    };
    if ok {
        Ok(())
    } else {
        Err(format!(
            "endpoint {ep:?}: expected \"tcp/<host>:<port>\", e.g. \"tcp/127.0.0.1:7447\""
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_off_untrusted_and_valid() {
        let c = ZenohConfig::default();
        assert!(!c.enabled && !c.trusted && c.token.is_none());
        assert_eq!(c.check(), Ok(()));
    }

    #[test]
    fn bad_values_name_their_key() {
        let cases: [(ZenohConfig, &str); 6] = [
            (
                ZenohConfig {
                    rig: Some("a/b".into()),
                    ..Default::default()
                },
                "rig",
            ),
            (
                ZenohConfig {
                    connect: vec!["quic/1.2.3.4:7447".into()],
                    ..Default::default()
                },
                "connect",
            ),
            (
                ZenohConfig {
                    listen: vec!["tcp/127.0.0.1".into()],
                    ..Default::default()
                },
                "listen",
            ),
            (
                ZenohConfig {
                    mode: ZenohMode::Client,
                    ..Default::default()
                },
                "connect",
            ),
            (
                ZenohConfig {
                    frame_rate_hz: 100.0,
                    ..Default::default()
                },
                "frame_rate_hz",
            ),
            (
                ZenohConfig {
                    gone_after_ms: 10,
                    ..Default::default()
                },
                "gone_after_ms",
            ),
        ];
        for (c, key) in cases {
            assert_eq!(c.check().unwrap_err().0, key, "{c:?}");
        }
        assert!(check_endpoint("tcp/[::1]:7447").is_ok());
        assert!(check_endpoint("tcp/lab-pc.local:7447").is_ok());
    }

    #[test]
    fn host_names_become_rig_names() {
        assert_eq!(rig_from_hostname("tank-2\n"), "tank-2");
        assert_eq!(rig_from_hostname("my rig/é"), "my-rig--");
        assert_eq!(rig_from_hostname(""), "rig");
        assert!(check_rig_name(&rig_from_hostname("a*b$c")).is_ok());
        assert!(check_rig_name("").is_err());
        assert!(check_rig_name("x*").is_err());
    }
}
