//! Who may ask the HTTP API what: HTTP/1.1 only, each of `Host`, `Authorization`,
//! `Content-Length` and `Origin` at most once (two copies that disagree would let
//! a proxy and the daemon read different requests), the `Host` check on every
//! request (DNS rebinding), the cross-site check on mutating requests (`Origin`,
//! `Sec-Fetch-Site`), the early 413 on a declared body above the cap, and the
//! bearer token (scheme case-insensitive, on mutations and, with
//! `read_requires_token`, on reads).
//!
//! It owns only these yes/no decisions and their 4xx JSON answers, as plain
//! functions of the request's headers; it must not route, read bodies or decide
//! anything about the robot. Routing happens before authentication (a wrong method
//! is a 405, not a 401): the token layers sit on the matched method handlers.

use std::net::SocketAddr;

use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode, Version};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::{ApiError, AppState};

/// One host a request may name in `Host` (and a mutating request in `Origin`).
#[derive(Debug, Clone, PartialEq, Eq)]
struct HostPort {
    /// Lower-case name or address (IPv6 in brackets: `[::1]`).
    host: String,
    port: u16,
}

/// Splits `name`, `name:port`, `[v6]` or `[v6]:port` into a lower-case host and an
/// optional port. `None` when it is not of that shape.
fn split_authority(s: &str) -> Option<(String, Option<u16>)> {
    let s = s.trim();
    if s.is_empty()
        || s.chars()
            .any(|c| c.is_whitespace() || c.is_control() || matches!(c, '/' | '@' | '?' | '#'))
    {
        return None;
    }
    let (host, port) = if let Some(rest) = s.strip_prefix('[') {
        let (v6, after) = rest.split_once(']')?;
        if v6.is_empty()
            || !v6
                .chars()
                .all(|c| c.is_ascii_hexdigit() || c == ':' || c == '.')
        {
            return None;
        }
        let port = match after {
            "" => None,
            p => Some(p.strip_prefix(':')?),
        };
        (format!("[{v6}]"), port)
    } else {
        match s.split_once(':') {
            Some((h, p)) => (h.to_string(), Some(p)),
            None => (s.to_string(), None),
        }
    };
    if host.is_empty() || (!host.starts_with('[') && host.contains(':')) {
        return None;
    }
    let port = match port {
        None => None,
        Some(p) => Some(p.parse::<u16>().ok().filter(|&p| p != 0)?),
    };
    Some((host.to_ascii_lowercase(), port))
}

/// Checks one `[http] allowed_hosts` entry (`name` or `name:port`).
pub fn check_allowed_host(entry: &str) -> Result<(), String> {
    split_authority(entry).map(|_| ()).ok_or_else(|| {
        format!(
            "`{entry}` is not a host: write a name or address, optionally with a port \
             (\"robotlab.local\", \"192.168.1.20:8080\", \"[fe80::1]:8080\"), without a scheme \
             or path"
        )
    })
}

/// The hosts a request may name: the listen address, `localhost`, `127.0.0.1`
/// and `[::1]` on the listening port, and the configured extras (an entry without
/// a port means the listening port).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AllowedHosts {
    hosts: Vec<HostPort>,
}

impl AllowedHosts {
    /// The defaults for `listen` plus `extra` (entries that do not parse are
    /// skipped; config validation refuses them first).
    pub fn new(listen: SocketAddr, extra: &[String]) -> Self {
        let port = listen.port();
        let mut hosts = Vec::new();
        let mut add = |host: String, port: u16| {
            let hp = HostPort { host, port };
            if !hosts.contains(&hp) {
                hosts.push(hp);
            }
        };
        let listen_host = match listen {
            SocketAddr::V4(a) => a.ip().to_string(),
            SocketAddr::V6(a) => format!("[{}]", a.ip()),
        };
        add(listen_host, port);
        for h in ["localhost", "127.0.0.1", "[::1]"] {
            add(h.to_string(), port);
        }
        for e in extra {
            if let Some((host, p)) = split_authority(e) {
                add(host, p.unwrap_or(port));
            }
        }
        Self { hosts }
    }

    /// Whether `authority` (`host[:port]`, port `default_port` when absent) is one
    /// of the allowed hosts.
    fn allows(&self, authority: &str, default_port: u16) -> bool {
        let Some((host, port)) = split_authority(authority) else {
            return false;
        };
        let port = port.unwrap_or(default_port);
        self.hosts.iter().any(|h| h.host == host && h.port == port)
    }

    /// The allowed hosts as `host:port`, for error messages.
    fn list(&self) -> String {
        self.hosts
            .iter()
            .map(|h| format!("{}:{}", h.host, h.port))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Headers whose second copy is refused: which one counts would be a guess.
const SINGLE_HEADERS: [header::HeaderName; 4] = [
    header::HOST,
    header::AUTHORIZATION,
    header::CONTENT_LENGTH,
    header::ORIGIN,
];

/// Only HTTP/1.1 is served (505 otherwise): HTTP/1.0 has no `Host` requirement and
/// other connection rules, and the docs promise 1.1.
pub fn check_version(version: Version) -> Result<(), ApiError> {
    if version == Version::HTTP_11 {
        return Ok(());
    }
    Err(ApiError::new(
        StatusCode::HTTP_VERSION_NOT_SUPPORTED,
        format!("this server speaks HTTP/1.1 only; the request was {version:?}"),
    ))
}

/// Each of [`SINGLE_HEADERS`] at most once (400 otherwise).
pub fn check_single_headers(headers: &HeaderMap) -> Result<(), ApiError> {
    for name in &SINGLE_HEADERS {
        let n = headers.get_all(name).iter().count();
        if n > 1 {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("the request has {n} `{name}` headers; send it once"),
            ));
        }
    }
    Ok(())
}

/// The request head within [`MAX_HEAD_BYTES`](super::serve::MAX_HEAD_BYTES), as
/// its request line and header lines count (431 otherwise). hyper's read buffer
/// has the same bound but may take a head that arrived in one read past it.
pub fn check_head_size(uri: &axum::http::Uri, headers: &HeaderMap) -> Result<(), ApiError> {
    let limit = super::serve::MAX_HEAD_BYTES;
    let size = uri.to_string().len()
        + headers
            .iter()
            .map(|(k, v)| k.as_str().len() + v.len() + 4)
            .sum::<usize>();
    if size <= limit {
        return Ok(());
    }
    Err(ApiError::new(
        StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
        format!("the request head is {size} bytes; at most {limit} are accepted"),
    ))
}

/// The `Host` check (every request): a request for another name (DNS rebinding)
/// gets 421, one without `Host` gets 400.
pub fn check_host(headers: &HeaderMap, allowed: &AllowedHosts) -> Result<(), ApiError> {
    let Some(host) = headers.get(header::HOST) else {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "the request has no Host header; send `Host: <address>:<port>` as HTTP/1.1 requires",
        ));
    };
    let host = host.to_str().unwrap_or("");
    if allowed.allows(host, 80) {
        return Ok(());
    }
    Err(ApiError::new(
        StatusCode::MISDIRECTED_REQUEST,
        format!(
            "this server does not answer for Host `{host}`; it answers for {} (add the name \
             to [http] allowed_hosts to serve it under another name)",
            allowed.list()
        ),
    ))
}

/// The cross-site check on mutating requests (anything but GET, HEAD and OPTIONS):
/// a browser's `Sec-Fetch-Site` must say `same-origin` or `none`, and an `Origin`
/// must be one of the allowed hosts. Requests without either (scripts, curl) pass.
pub fn check_cross_site(
    method: &Method,
    headers: &HeaderMap,
    allowed: &AllowedHosts,
) -> Result<(), ApiError> {
    if matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS) {
        return Ok(());
    }
    let refuse = |why: String| {
        Err(ApiError::new(
            StatusCode::FORBIDDEN,
            format!(
                "cross-site request refused ({why}): {method} requests are accepted only from \
                 the daemon's own page or from clients that send no Origin"
            ),
        ))
    };
    if let Some(site) = headers.get("sec-fetch-site") {
        let site = site.to_str().unwrap_or("?");
        if !site.eq_ignore_ascii_case("same-origin") && !site.eq_ignore_ascii_case("none") {
            return refuse(format!("Sec-Fetch-Site: {site}"));
        }
    }
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("?");
        let authority = origin
            .strip_prefix("http://")
            .map(|a| (a, 80))
            .or_else(|| origin.strip_prefix("https://").map(|a| (a, 443)));
        let ok = authority.is_some_and(|(a, port)| allowed.allows(a, port));
        if !ok {
            return refuse(format!("Origin: {origin}"));
        }
    }
    Ok(())
}

/// A request whose `Content-Length` is above `limit` gets 413 at once, before
/// anything waits for the body.
pub fn check_declared_length(headers: &HeaderMap, limit: usize) -> Result<(), ApiError> {
    let Some(v) = headers.get(header::CONTENT_LENGTH) else {
        return Ok(());
    };
    match v.to_str().ok().and_then(|s| s.trim().parse::<u64>().ok()) {
        Some(n) if n <= limit as u64 => Ok(()),
        Some(n) => Err(ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!("the request body is too large: {n} bytes declared, at most {limit} accepted"),
        )),
        None => Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "the Content-Length header is not a number",
        )),
    }
}

/// The credentials of `Authorization: Bearer <token>` ([`crate::auth`]).
fn bearer(headers: &HeaderMap) -> Option<&str> {
    crate::auth::bearer_credentials(headers.get(header::AUTHORIZATION)?.to_str().ok()?)
}

/// Whether the request carries `token` ([`crate::auth::same_secret`]).
pub fn token_matches(headers: &HeaderMap, token: &str) -> bool {
    bearer(headers).is_some_and(|got| crate::auth::same_secret(token, got))
}

fn unauthorized(headers: &HeaderMap) -> Response {
    let msg = if headers.contains_key(header::AUTHORIZATION) {
        "wrong bearer token"
    } else {
        "this endpoint needs `Authorization: Bearer <token>` (the token from [http] \
         token or BRITTLESTAR_TOKEN)"
    };
    let mut res = ApiError::new(StatusCode::UNAUTHORIZED, msg).into_response();
    res.headers_mut()
        .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    res
}

/// Middleware on the mutating handlers: the token, when one is configured.
pub async fn require_token(State(s): State<AppState>, req: Request, next: Next) -> Response {
    if let Some(token) = &s.token {
        if !token_matches(req.headers(), token) {
            return unauthorized(req.headers());
        }
    }
    next.run(req).await
}

/// Middleware on the read endpoints: the token, when one is configured and
/// `read_requires_token` is on. Only GET and HEAD are checked, so a wrong method
/// still gets its 405.
pub async fn require_read_token(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let read = matches!(*req.method(), Method::GET | Method::HEAD);
    if let (true, true, Some(token)) = (read, s.read_requires_token, &s.token) {
        if !token_matches(req.headers(), token) {
            return unauthorized(req.headers());
        }
    }
    next.run(req).await
}

/// Middleware before routing: Host, cross-site and declared body length.
pub async fn guard(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let checked = check_version(req.version())
        .and_then(|()| check_head_size(req.uri(), req.headers()))
        .and_then(|()| check_single_headers(req.headers()))
        .and_then(|()| check_host(req.headers(), &s.allowed_hosts))
        .and_then(|()| check_cross_site(req.method(), req.headers(), &s.allowed_hosts))
        .and_then(|()| check_declared_length(req.headers(), s.body_limit_bytes));
    match checked {
        Ok(()) => next.run(req).await,
        Err(e) => {
            let close = matches!(
                e.status,
                StatusCode::PAYLOAD_TOO_LARGE
                    | StatusCode::HTTP_VERSION_NOT_SUPPORTED
                    | StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE
            );
            let mut res = e.into_response();
            if close {
                // The body is never read: the connection cannot carry another request.
                res.headers_mut()
                    .insert(header::CONNECTION, HeaderValue::from_static("close"));
            }
            res
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn allowed() -> AllowedHosts {
        AllowedHosts::new(
            "127.0.0.1:8080".parse().unwrap(),
            &["robotlab.local".into(), "10.0.0.5:9000".into()],
        )
    }

    fn headers(pairs: &[(&'static str, &'static str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(*k, HeaderValue::from_static(v));
        }
        h
    }

    #[test]
    fn host_must_be_one_of_the_allowed() {
        let a = allowed();
        for ok in [
            "127.0.0.1:8080",
            "localhost:8080",
            "LOCALHOST:8080",
            "[::1]:8080",
            "robotlab.local:8080",
            "10.0.0.5:9000",
        ] {
            let h = headers(&[("host", ok)]);
            assert_eq!(check_host(&h, &a), Ok(()), "{ok}");
        }
        for bad in [
            "evil.example",
            "evil.example:8080",
            "127.0.0.1:8081",
            "localhost",
            "robotlab.local:9000",
            "127.0.0.1:8080@evil",
            "",
        ] {
            let e = check_host(&headers(&[("host", bad)]), &a).unwrap_err();
            assert_eq!(e.status, StatusCode::MISDIRECTED_REQUEST, "{bad}");
            assert!(e.message.contains("allowed_hosts"), "{}", e.message);
        }
        let e = check_host(&HeaderMap::new(), &a).unwrap_err();
        assert_eq!(e.status, StatusCode::BAD_REQUEST);
        // Port 80: a browser sends no port.
        let a80 = AllowedHosts::new("0.0.0.0:80".parse().unwrap(), &[]);
        assert_eq!(check_host(&headers(&[("host", "localhost")]), &a80), Ok(()));
    }

    #[test]
    fn cross_site_mutations_are_refused_whatever_the_content_type() {
        let a = allowed();
        let post = Method::POST;
        for bad in [
            headers(&[("origin", "http://evil.example")]),
            headers(&[("origin", "null")]),
            headers(&[("origin", "http://127.0.0.1:8081")]),
            headers(&[
                ("origin", "http://evil.example"),
                ("content-type", "text/plain"),
            ]),
            headers(&[("sec-fetch-site", "cross-site")]),
            headers(&[("sec-fetch-site", "same-site")]),
            headers(&[
                ("origin", "http://127.0.0.1:8080"),
                ("sec-fetch-site", "cross-site"),
            ]),
        ] {
            let e = check_cross_site(&post, &bad, &a).unwrap_err();
            assert_eq!(e.status, StatusCode::FORBIDDEN, "{bad:?}");
        }
        for ok in [
            HeaderMap::new(),
            headers(&[
                ("origin", "http://127.0.0.1:8080"),
                ("sec-fetch-site", "same-origin"),
            ]),
            headers(&[("origin", "http://localhost:8080")]),
            headers(&[("sec-fetch-site", "none")]),
        ] {
            assert_eq!(check_cross_site(&post, &ok, &a), Ok(()), "{ok:?}");
        }
        // Reads are not mutations (the Host check covers them).
        let evil = headers(&[("origin", "http://evil.example")]);
        assert_eq!(check_cross_site(&Method::GET, &evil, &a), Ok(()));
        assert!(check_cross_site(&Method::PUT, &evil, &a).is_err());
        assert!(check_cross_site(&Method::DELETE, &evil, &a).is_err());
    }

    #[test]
    fn declared_length_above_the_cap_is_413() {
        assert_eq!(check_declared_length(&HeaderMap::new(), 16), Ok(()));
        assert_eq!(
            check_declared_length(&headers(&[("content-length", "16")]), 16),
            Ok(())
        );
        let e = check_declared_length(&headers(&[("content-length", "99999999999999")]), 16)
            .unwrap_err();
        assert_eq!(e.status, StatusCode::PAYLOAD_TOO_LARGE);
        let e = check_declared_length(&headers(&[("content-length", "x")]), 16).unwrap_err();
        assert_eq!(e.status, StatusCode::BAD_REQUEST);
    }

    #[test]
    fn allowed_host_entries_are_checked() {
        for ok in ["robotlab.local", "10.0.0.5:9000", "[fe80::1]:8080", "[::1]"] {
            assert_eq!(check_allowed_host(ok), Ok(()), "{ok}");
        }
        for bad in [
            "", "http://x", "x/y", "a b", "x:0", "x:99999", "[zz]", "::1", "x:",
        ] {
            assert!(check_allowed_host(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn bearer_token_comparison() {
        let mut h = HeaderMap::new();
        assert!(!token_matches(&h, "s3cret"));
        for ok in [
            "Bearer s3cret",
            "bearer s3cret",
            "BEARER  s3cret ",
            "Bearer\ts3cret",
        ] {
            h.insert(header::AUTHORIZATION, HeaderValue::from_static(ok));
            assert!(token_matches(&h, "s3cret"), "{ok}");
        }
        h.insert(
            header::AUTHORIZATION,
            HeaderValue::from_static("Bearer s3cret"),
        );
        assert!(!token_matches(&h, "s3cre"));
        assert!(!token_matches(&h, "s3cret!"));
        for bad in ["Basic s3cret", "Bearers3cret", "s3cret", "Bearer "] {
            h.insert(header::AUTHORIZATION, HeaderValue::from_static(bad));
            assert!(!token_matches(&h, "s3cret"), "{bad}");
        }
    }
}
