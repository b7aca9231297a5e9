//! The HTTP server's defences against the real daemon on the simulator (port 0,
//! real TCP): a flood of idle connections past the connection limit still lets
//! `POST /stop` through; event streams cannot take the reserved slots; a half-sent
//! request is closed after the header timeout; a huge `Content-Length` gets 413 at
//! once; cross-site mutations and foreign `Host`s are refused; a shutdown is not
//! held back by idle or half-sent clients; and the token quirks (case-insensitive
//! scheme, trimmed token, read protection, 405 before 401).

use std::net::SocketAddr;
use std::time::Duration;

use crate::daemon_common::{http, temp_dir, test_config, wait_for, Reply};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// A bound on waits that must end on their own (a hang guard, not a figure).
const HANG: Duration = Duration::from_secs(15);

/// Sends `raw` as is and reads the reply until the server closes.
async fn raw(addr: SocketAddr, raw: &str) -> Reply {
    let mut s = TcpStream::connect(addr).await.expect("connect");
    s.write_all(raw.as_bytes()).await.unwrap();
    let mut buf = Vec::new();
    tokio::time::timeout(HANG, s.read_to_end(&mut buf))
        .await
        .unwrap_or_else(|_| panic!("no complete reply to {raw:?}"))
        .unwrap();
    crate::daemon_common::parse_reply(&buf)
}

fn error_of(r: &Reply) -> String {
    r.json()["error"]
        .as_str()
        .unwrap_or_else(|| panic!("no JSON error: {:?}", String::from_utf8_lossy(&r.body)))
        .to_string()
}

/// Whether the server has closed `s` (EOF or reset) within the hang guard.
async fn closed_by_server(s: &mut TcpStream) -> bool {
    let mut b = [0u8; 512];
    loop {
        match tokio::time::timeout(HANG, s.read(&mut b)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            Ok(Ok(_)) => continue, // a 408 or similar before the close
            Err(_) => return false,
        }
    }
}

/// Opens an event stream and reads until its first event, so the request is in
/// flight.
async fn open_events(addr: SocketAddr) -> TcpStream {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET /events HTTP/1.1\r\nHost: {addr}\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut got = Vec::new();
    let mut b = [0u8; 4096];
    while !got.windows(5).any(|w| w == b"data:") {
        let n = tokio::time::timeout(HANG, s.read(&mut b))
            .await
            .expect("an event")
            .unwrap();
        assert!(
            n > 0,
            "event stream closed: {:?}",
            String::from_utf8_lossy(&got)
        );
        got.extend_from_slice(&b[..n]);
    }
    assert!(
        got.starts_with(b"HTTP/1.1 200"),
        "{:?}",
        String::from_utf8_lossy(&got)
    );
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connection_limits_timeouts_cross_site_and_shutdown() {
    let rec = temp_dir("limits");
    let mut cfg = test_config(&rec);
    cfg.http.max_connections = 8;
    cfg.http.reserved_connections = 2;
    cfg.http.header_read_timeout_ms = 1000;
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    wait_for(addr, HANG, "link up", |s| s["link"]["state"] == "up").await;

    // A half-sent request is closed after the header timeout.
    let mut half = TcpStream::connect(addr).await.unwrap();
    half.write_all(b"GET /status HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
        .await
        .unwrap();
    assert!(
        closed_by_server(&mut half).await,
        "a half-sent request was never closed"
    );

    // 20 idle connections, more than the limit of 8: the server closes the
    // longest-idle ones to make room, and the e-stop and the status still answer.
    let mut idle = Vec::new();
    for _ in 0..20 {
        idle.push(TcpStream::connect(addr).await.unwrap());
    }
    let r = http(addr, "POST", "/stop", None, "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let r = http(addr, "GET", "/status", None, "").await;
    assert_eq!(r.status, 200);
    assert_eq!(r.json()["state"], "estop");
    // Every one of them is closed by the server: the longest-idle ones to make
    // room, the rest after the header timeout.
    for s in &mut idle {
        assert!(closed_by_server(s).await, "an idle connection stayed open");
    }
    drop(idle);
    assert_eq!(http(addr, "POST", "/resume", None, "").await.status, 200);

    // Event streams fill the general slots (8 - 2 reserved = 6): a seventh request
    // of another kind gets 503 at once, but the e-stop and the status still run.
    let mut streams = Vec::new();
    for _ in 0..6 {
        streams.push(open_events(addr).await);
    }
    let r = http(addr, "GET", "/primitives", None, "").await;
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    assert!(error_of(&r).contains("POST /stop"), "{}", error_of(&r));
    let r = http(addr, "POST", "/stop", None, "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(http(addr, "GET", "/status", None, "").await.status, 200);
    // Streams never starve a command: releasing the e-stop still works.
    let r = http(addr, "POST", "/resume", None, "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    drop(streams);
    // The slots free up once the streams are gone.
    let mut freed = false;
    for _ in 0..600 {
        if http(addr, "GET", "/primitives", None, "").await.status == 200 {
            freed = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(freed, "the event streams' slots were never freed");

    // A Content-Length above the 16 KiB cap gets 413 at once, body never sent.
    for (method, path) in [("PUT", "/goal"), ("POST", "/stop"), ("GET", "/status")] {
        let r = raw(
            addr,
            &format!(
                "{method} {path} HTTP/1.1\r\nHost: {addr}\r\ncontent-type: application/json\r\n\
                 content-length: 99999999999999\r\n\r\n"
            ),
        )
        .await;
        assert_eq!(r.status, 413, "{method} {path}: {}", r.headers);
        assert!(error_of(&r).contains("too large"), "{}", error_of(&r));
    }

    // Cross-site: a no-cors form-like POST from another site is refused and
    // switches nothing on, whatever the content type.
    let prims = http(addr, "GET", "/primitives", None, "").await.json();
    let first = prims[0]["name"].as_str().unwrap().to_string();
    for extra in [
        "Origin: http://evil.example\r\ncontent-type: text/plain\r\n",
        "Origin: null\r\n",
        "Sec-Fetch-Site: cross-site\r\n",
    ] {
        for (method, path) in [
            ("POST", format!("/primitives/{first}/run")),
            ("POST", "/stop".to_string()),
            ("POST", "/calibrate".to_string()),
            ("PUT", "/goal".to_string()),
        ] {
            let body = r#"{"x_m":0.1,"y_m":0.05}"#;
            let r = raw(
                addr,
                &format!(
                    "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{extra}\
                     content-length: {}\r\n\r\n{body}",
                    body.len()
                ),
            )
            .await;
            assert_eq!(
                r.status, 403,
                "{method} {path} with {extra:?}: {}",
                r.headers
            );
            assert!(error_of(&r).contains("cross-site"), "{}", error_of(&r));
        }
    }
    let s = http(addr, "GET", "/status", None, "").await.json();
    assert_eq!(s["safety"]["on_mask"], 0, "{s}");
    assert_eq!(s["state"], "idle", "{s}");
    // The page's own same-origin requests pass.
    let r = http(
        addr,
        "POST",
        "/stop",
        None,
        &format!("Origin: http://{addr}\r\nSec-Fetch-Site: same-origin\r\n"),
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(http(addr, "POST", "/resume", None, "").await.status, 200);

    // DNS rebinding: reads under another Host get 421; localhost is fine.
    for path in ["/status", "/frame.jpg", "/events", "/"] {
        let r = raw(
            addr,
            &format!(
                "GET {path} HTTP/1.1\r\nHost: evil.example:{}\r\nConnection: close\r\n\r\n",
                addr.port()
            ),
        )
        .await;
        assert_eq!(r.status, 421, "{path}: {}", r.headers);
        assert!(error_of(&r).contains("allowed_hosts"), "{}", error_of(&r));
    }
    let r = raw(
        addr,
        &format!(
            "GET /status HTTP/1.1\r\nHost: localhost:{}\r\nConnection: close\r\n\r\n",
            addr.port()
        ),
    )
    .await;
    assert_eq!(r.status, 200);

    // A second Host (or Authorization, Content-Length, Origin) is refused, not
    // guessed at; HTTP/1.0 gets 505; none of them switches anything on.
    for twice in [
        format!("Host: {addr}\r\nHost: evil.example\r\n"),
        format!("Host: {addr}\r\nAuthorization: Bearer a\r\nAuthorization: Bearer b\r\n"),
    ] {
        let r = raw(
            addr,
            &format!(
                "POST /stop HTTP/1.1\r\n{twice}Connection: close\r\ncontent-length: 0\r\n\r\n"
            ),
        )
        .await;
        assert_eq!(r.status, 400, "{twice:?}: {}", r.headers);
        assert!(error_of(&r).contains("send it once"), "{}", error_of(&r));
    }
    let r = raw(
        addr,
        &format!("POST /stop HTTP/1.0\r\nHost: {addr}\r\ncontent-length: 0\r\n\r\n"),
    )
    .await;
    assert_eq!(r.status, 505, "{}", r.headers);
    assert!(error_of(&r).contains("HTTP/1.1 only"), "{}", error_of(&r));
    // The head limits docs/web.md gives: a URI above 65,534 bytes gets 414, a head
    // above 64 KiB or more than 100 headers 431.
    let long = "a".repeat(70 * 1024);
    let r = raw(
        addr,
        &format!("GET /status?{long} HTTP/1.1\r\nHost: {addr}\r\n\r\n"),
    )
    .await;
    assert_eq!(r.status, 414, "{}", r.headers);
    let big = "b".repeat(40 * 1024);
    let r = raw(
        addr,
        &format!("GET /status?{big} HTTP/1.1\r\nHost: {addr}\r\nX-Big: {big}\r\n\r\n"),
    )
    .await;
    assert_eq!(r.status, 431, "{}", r.headers);
    let many: String = (0..101).map(|i| format!("X-H{i}: v\r\n")).collect();
    let r = raw(
        addr,
        &format!("GET /status HTTP/1.1\r\nHost: {addr}\r\n{many}\r\n"),
    )
    .await;
    assert_eq!(r.status, 431, "{}", r.headers);
    let s = http(addr, "GET", "/status", None, "").await.json();
    assert_eq!(s["state"], "idle", "{s}");

    // Shutdown with an idle and a half-sent client: it ends, and both are closed
    // by the time it has.
    let mut idle = TcpStream::connect(addr).await.unwrap();
    let mut half = TcpStream::connect(addr).await.unwrap();
    half.write_all(format!("GET /status HTTP/1.1\r\nHost: {addr}\r\n").as_bytes())
        .await
        .unwrap();
    let out = tokio::time::timeout(HANG, daemon.wait(async {}))
        .await
        .expect("the shutdown did not end");
    assert_eq!(out, brittlestar::daemon::Outcome::Clean);
    for s in [&mut idle, &mut half] {
        let mut b = [0u8; 64];
        let r = tokio::time::timeout(HANG, s.read(&mut b)).await;
        assert!(
            matches!(r, Ok(Ok(0)) | Ok(Err(_))),
            "a client connection outlived the shutdown: {r:?}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn token_scheme_trimming_read_protection_and_405_before_401() {
    let rec = temp_dir("tokq");
    let mut cfg = test_config(&rec);
    cfg.http.token = Some("  s3cret ".into());
    cfg.http.read_requires_token = true;
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    let auth = "authorization: bearer s3cret\r\n";
    // Routing before authentication: a wrong method is 405 with or without a token.
    for (method, path) in [
        ("POST", "/goal"),
        ("GET", "/mission"),
        ("GET", "/stop"),
        ("POST", "/status"),
        ("POST", "/events"),
    ] {
        let r = http(addr, method, path, None, "").await;
        assert_eq!(
            r.status,
            405,
            "{method} {path}: {}",
            String::from_utf8_lossy(&r.body)
        );
    }
    // Reads need the token; health, readiness, the page and the document do not.
    for path in [
        "/status",
        "/frame.jpg",
        "/events",
        "/primitives",
        "/metrics",
        "/goal",
        "/goals",
    ] {
        let r = http(addr, "GET", path, None, "").await;
        assert_eq!(r.status, 401, "{path}");
        assert!(r
            .headers
            .to_ascii_lowercase()
            .contains("www-authenticate: bearer"));
    }
    for path in ["/healthz", "/", "/openapi.json"] {
        assert_eq!(
            http(addr, "GET", path, None, "").await.status,
            200,
            "{path}"
        );
    }
    // The scheme is case-insensitive and the configured token was trimmed.
    let r = http(addr, "GET", "/status", None, auth).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert!(r.json()["state"].is_string());
    for a in [
        auth,
        "Authorization: BEARER s3cret\r\n",
        "authorization: Bearer  s3cret \r\n",
    ] {
        let r = http(addr, "POST", "/stop", None, a).await;
        assert_eq!(r.status, 200, "{a:?}: {}", String::from_utf8_lossy(&r.body));
    }
    let r = http(
        addr,
        "POST",
        "/stop",
        None,
        "authorization: Basic s3cret\r\n",
    )
    .await;
    assert_eq!(r.status, 401);
    daemon.wait(async {}).await;
}
