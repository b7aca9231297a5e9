//! Whether a rig obeys a goal or a stop that arrived over Zenoh: the payload's
//! shape, its token (unless the network is `trusted`), then the goal's validation
//! — the very function HTTP's `PUT /goal` uses ([`parse_goal_body`]) — and the
//! reply each refusal gets, with the status code HTTP would have answered.
//!
//! Pure decisions on bytes; it must not talk to the mission (the shell does, and
//! the [`Mission`](crate::pilot::Mission) still checks reachability).

use crate::control::{parse_goal_body, ControlError, GoalId, GoalSpec, MissionState};
use crate::fleet::CommandReply;
use crate::geometry::Rect;

/// A command's payload larger than this is refused (HTTP's default body cap).
pub const MAX_COMMAND_BYTES: usize = 16 * 1024;

/// Who may command this rig, and where goals must lie.
#[derive(Debug, Clone)]
pub struct CommandPolicy {
    /// The token a command must carry; `None` with `trusted` false refuses all.
    pub token: Option<String>,
    /// Obey commands without a (right) token.
    pub trusted: bool,
    /// Goals must lie inside this floor rectangle.
    pub tank: Rect,
}

/// What an accepted payload asks.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    Goal(GoalSpec),
    Stop,
}

/// An accepted command and the id to answer it under.
#[derive(Debug, Clone, PartialEq)]
pub struct Accepted {
    pub request_id: Option<String>,
    pub command: Command,
}

/// The reply to a refused command.
pub fn refusal(request_id: Option<String>, status: u16, error: impl Into<String>) -> CommandReply {
    CommandReply {
        request_id,
        ok: false,
        status,
        goal_id: None,
        state: None,
        error: Some(error.into()),
    }
}

/// The reply once the mission answered.
pub fn answered(
    request_id: Option<String>,
    result: Result<Option<GoalId>, ControlError>,
    state: MissionState,
) -> CommandReply {
    match result {
        Ok(goal_id) => CommandReply {
            request_id,
            ok: true,
            status: 200,
            goal_id,
            state: Some(state.as_str().to_string()),
            error: None,
        },
        Err(e) => CommandReply {
            state: Some(state.as_str().to_string()),
            ..refusal(request_id, e.http_status(), e.to_string())
        },
    }
}

/// Decides a payload that arrived on `brittlestar/<rig>/goal` (`stop` false) or
/// `.../stop` (`stop` true).
pub fn decide(
    policy: &CommandPolicy,
    payload: &[u8],
    stop: bool,
) -> Result<Accepted, CommandReply> {
    if payload.len() > MAX_COMMAND_BYTES {
        return Err(refusal(
            None,
            413,
            format!("the payload is larger than {MAX_COMMAND_BYTES} bytes"),
        ));
    }
    let shape = if stop {
        r#"send {"token": <string>, "request_id": <string, optional>}"#
    } else {
        r#"send {"token": <string>, "request_id": <string, optional>, "x_m": <number>, "y_m": <number>} or {"token": ..., "follow": "goal_marker"}"#
    };
    let value: serde_json::Value = serde_json::from_slice(payload).map_err(|e| {
        refusal(
            None,
            400,
            format!(
                "malformed JSON at line {} column {}: {e}; {shape}",
                e.line(),
                e.column()
            ),
        )
    })?;
    let serde_json::Value::Object(mut obj) = value else {
        return Err(refusal(
            None,
            400,
            format!("the payload must be a JSON object: {shape}"),
        ));
    };
    let request_id = match obj.remove("request_id") {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::String(s)) if !s.is_empty() && s.len() <= 64 => Some(s),
        Some(_) => {
            return Err(refusal(
                None,
                400,
                "`request_id` must be a string of 1 to 64 bytes",
            ));
        }
    };
    let token = match obj.remove("token") {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::String(s)) => Some(s),
        Some(_) => return Err(refusal(request_id, 400, "`token` must be a string")),
    };
    if !policy.trusted {
        let ok = match (&policy.token, &token) {
            (Some(want), Some(got)) => crate::auth::same_secret(want, got),
            _ => false,
        };
        if !ok {
            let why = match (&policy.token, &token) {
                (None, _) => "this rig obeys no command over Zenoh: it has no [zenoh] token and is not trusted",
                (Some(_), None) => "the command carries no `token`",
                (Some(_), Some(_)) => "wrong `token`",
            };
            return Err(refusal(request_id, 401, why));
        }
    }
    if stop {
        if let Some(extra) = obj.keys().next() {
            return Err(refusal(
                request_id,
                400,
                format!("unexpected key `{extra}`: {shape}"),
            ));
        }
        return Ok(Accepted {
            request_id,
            command: Command::Stop,
        });
    }
    let rest = serde_json::to_vec(&obj).unwrap_or_default();
    match parse_goal_body(&rest, &policy.tank) {
        Ok(goal) => Ok(Accepted {
            request_id,
            command: Command::Goal(goal),
        }),
        Err(e) => Err(refusal(request_id, e.status, e.message)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vec2;

    fn policy(token: Option<&str>, trusted: bool) -> CommandPolicy {
        CommandPolicy {
            token: token.map(String::from),
            trusted,
            tank: Rect {
                min: Vec2::new(-0.5, -0.3),
                max: Vec2::new(0.5, 0.3),
            },
        }
    }

    #[test]
    fn a_goal_with_the_token_is_accepted_and_validated_like_http() {
        let p = policy(Some("s3cret"), false);
        let a = decide(
            &p,
            br#"{"token":"s3cret","request_id":"r1","x_m":0.1,"y_m":0.05}"#,
            false,
        )
        .unwrap();
        assert_eq!(a.request_id.as_deref(), Some("r1"));
        assert_eq!(
            a.command,
            Command::Goal(GoalSpec::Point {
                x_m: 0.1,
                y_m: 0.05
            })
        );
        // The same refusals as PUT /goal, under the request's id.
        let cases: [(&[u8], u16, &str); 4] = [
            (
                br#"{"token":"s3cret","request_id":"r2","x_m":2.0,"y_m":0}"#,
                422,
                "outside the tank",
            ),
            (
                br#"{"token":"s3cret","request_id":"r2","x_m":0.1}"#,
                400,
                "missing `y_m`",
            ),
            (
                br#"{"token":"s3cret","request_id":"r2","x_m":0.1,"y_m":0,"z":1}"#,
                400,
                "unexpected key `z`",
            ),
            (
                br#"{"token":"s3cret","request_id":"r2","follow":"duck"}"#,
                422,
                "goal_marker",
            ),
        ];
        for (body, code, needle) in cases {
            let r = decide(&p, body, false).unwrap_err();
            assert_eq!((r.status, r.ok), (code, false), "{r:?}");
            assert_eq!(r.request_id.as_deref(), Some("r2"));
            assert!(r.error.as_deref().unwrap().contains(needle), "{r:?}");
        }
    }

    #[test]
    fn without_the_right_token_nothing_is_obeyed_unless_trusted() {
        let goal = br#"{"x_m":0.1,"y_m":0.0}"#;
        let wrong = br#"{"token":"guess","x_m":0.1,"y_m":0.0}"#;
        let p = policy(Some("s3cret"), false);
        for body in [&goal[..], &wrong[..]] {
            assert_eq!(decide(&p, body, false).unwrap_err().status, 401);
        }
        assert_eq!(
            decide(&p, br#"{"token":"s3cre"}"#, true)
                .unwrap_err()
                .status,
            401
        );
        // No token configured and not trusted: every command is refused.
        let closed = policy(None, false);
        let r = decide(&closed, br#"{"token":"","x_m":0.1,"y_m":0.0}"#, false).unwrap_err();
        assert_eq!(r.status, 401);
        assert!(r.error.unwrap().contains("trusted"));
        // Trusted: no token needed.
        let open = policy(None, true);
        assert!(decide(&open, goal, false).is_ok());
        assert_eq!(decide(&open, b"{}", true).unwrap().command, Command::Stop);
    }

    #[test]
    fn malformed_payloads_get_400_or_413() {
        let p = policy(Some("t"), false);
        let bad: [&[u8]; 4] = [
            b"{",
            b"[1]",
            br#"{"token":1}"#,
            br#"{"token":"t","request_id":5}"#,
        ];
        for body in bad {
            assert_eq!(decide(&p, body, false).unwrap_err().status, 400, "{body:?}");
        }
        assert_eq!(
            decide(&p, br#"{"token":"t","x":1}"#, true)
                .unwrap_err()
                .status,
            400
        );
        let big = vec![b' '; MAX_COMMAND_BYTES + 1];
        assert_eq!(decide(&p, &big, false).unwrap_err().status, 413);
    }

    #[test]
    fn the_mission_answer_becomes_the_reply() {
        let ok = answered(Some("r".into()), Ok(Some(4)), MissionState::Seeking);
        assert_eq!((ok.ok, ok.status, ok.goal_id), (true, 200, Some(4)));
        assert_eq!(ok.state.as_deref(), Some("seeking"));
        let no = answered(None, Err(ControlError::EstopLatched), MissionState::Estop);
        assert_eq!((no.ok, no.status), (false, 409));
        assert!(no.error.unwrap().contains("e-stop"));
    }
}
