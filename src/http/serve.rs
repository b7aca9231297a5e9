//! The HTTP server loop: accepts TCP connections and serves the router over
//! HTTP/1.1 with a header-read timeout, an idle timeout, a connection limit that
//! always leaves a path to the commands (`POST /stop`, `POST /resume`, ...) and
//! `GET /status`, and a shutdown that no idle or half-sent client can hold back.
//!
//! The admission rules live in [`ConnTable`], a synchronous state machine that
//! takes `now` as an argument: at most `max_connections` connections are open; at
//! most `max_connections - reserved_connections` reads other than `GET /status`
//! are in flight at once (the others get 503 at once); when
//! every slot is taken, the connection idle the longest (no request in flight,
//! half-sent headers included) is closed to make room. This file must not look
//! inside requests beyond their method and path (the guard and the router do).

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::body::{Body, Bytes};
use axum::http::{header, HeaderValue, Method, Request, Response, StatusCode};
use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tower::ServiceExt as _;
use tracing::{debug, warn};

/// A request's head (request line and headers, the URI included) at most this
/// long: hyper answers a longer one 431 and closes (docs/web.md).
pub const MAX_HEAD_BYTES: usize = 64 * 1024;

/// Headers in one request at most (hyper answers more with 431 and closes).
pub const MAX_HEADERS: usize = 100;

/// How long open connections get to finish after the shutdown signal before they
/// are dropped.
pub const SHUTDOWN_GRACE: Duration = Duration::from_millis(300);

/// The server's connection limits and timeouts (from `[http]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServeLimits {
    /// Open connections at most (keep it well under the process's file limit).
    pub max_connections: usize,
    /// Slots that only `POST /stop` and `GET /status` may use.
    pub reserved_connections: usize,
    /// A request's headers must arrive within this, counted from the connection's
    /// start or the end of the previous response.
    pub header_read_timeout: Duration,
    /// A connection with no byte read or written for this long is closed.
    pub idle_timeout: Duration,
}

/// Whether a request may use the reserved slots: every command (any method but
/// GET, HEAD and OPTIONS: `POST /stop`, `POST /resume`, goals...) and `GET
/// /status`. Reads, the long-lived `/events` streams among them, share the
/// others, so no number of open streams can leave a command answering 503.
pub fn is_priority(method: &Method, path: &str) -> bool {
    !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
        || (method == Method::GET && path == "/status")
}

/// What [`ConnTable::admit`] decided about a new connection.
#[derive(Debug, PartialEq)]
pub enum Admit<T> {
    /// Serve it under this id.
    Accepted(u64),
    /// Serve it under this id, and close the connection that held `T` (idle the
    /// longest) to make room.
    Evicting(u64, T),
    /// Every slot is busy with a request in flight: answer 503 and close.
    Refused,
}

#[derive(Debug)]
struct Slot<T> {
    /// Requests in flight (response bodies still streaming included).
    busy: usize,
    /// When it last became idle (or was accepted).
    idle_since: Instant,
    payload: T,
}

/// The open connections and the requests in flight on them (sans-IO).
#[derive(Debug)]
pub struct ConnTable<T> {
    max: usize,
    general_max: usize,
    next_id: u64,
    conns: BTreeMap<u64, Slot<T>>,
    /// Requests in flight that are not priority requests.
    general_busy: usize,
}

impl<T> ConnTable<T> {
    pub fn new(limits: &ServeLimits) -> Self {
        let max = limits.max_connections.max(1);
        Self {
            max,
            general_max: max.saturating_sub(limits.reserved_connections),
            next_id: 0,
            conns: BTreeMap::new(),
            general_busy: 0,
        }
    }

    /// Open connections.
    pub fn len(&self) -> usize {
        self.conns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.conns.is_empty()
    }

    /// A new connection arrives at `now`; `payload` is what closes it.
    pub fn admit(&mut self, now: Instant, payload: T) -> Admit<T> {
        let mut evicted = None;
        if self.conns.len() >= self.max {
            let victim = self
                .conns
                .iter()
                .filter(|(_, s)| s.busy == 0)
                .min_by_key(|(id, s)| (s.idle_since, **id))
                .map(|(id, _)| *id);
            let Some(victim) = victim else {
                return Admit::Refused;
            };
            evicted = self.conns.remove(&victim).map(|s| s.payload);
        }
        let id = self.next_id;
        self.next_id += 1;
        self.conns.insert(
            id,
            Slot {
                busy: 0,
                idle_since: now,
                payload,
            },
        );
        match evicted {
            Some(p) => Admit::Evicting(id, p),
            None => Admit::Accepted(id),
        }
    }

    /// A request starts on connection `id`. `false`: refuse it (503), because the
    /// connection was closed to make room or only priority requests fit now.
    pub fn begin(&mut self, id: u64, priority: bool) -> bool {
        let full = !priority && self.general_busy >= self.general_max;
        match self.conns.get_mut(&id) {
            Some(slot) if !full => {
                slot.busy += 1;
                if !priority {
                    self.general_busy += 1;
                }
                true
            }
            _ => false,
        }
    }

    /// A request that [`begin`](Self::begin) admitted has ended (its response
    /// body sent or dropped).
    pub fn end(&mut self, id: u64, priority: bool, now: Instant) {
        if !priority {
            self.general_busy = self.general_busy.saturating_sub(1);
        }
        if let Some(slot) = self.conns.get_mut(&id) {
            slot.busy = slot.busy.saturating_sub(1);
            if slot.busy == 0 {
                slot.idle_since = now;
            }
        }
    }

    /// Connection `id` is gone.
    pub fn close(&mut self, id: u64) {
        self.conns.remove(&id);
    }
}

type Table = Arc<Mutex<ConnTable<CancellationToken>>>;

fn lock(t: &Table) -> MutexGuard<'_, ConnTable<CancellationToken>> {
    // A panic while holding the lock leaves consistent counters (every method is
    // a few field updates), so a poisoned lock is still usable.
    t.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Ends a request's slot when its response body is done or dropped.
struct RequestSlot {
    table: Table,
    id: u64,
    priority: bool,
}

impl Drop for RequestSlot {
    fn drop(&mut self) {
        lock(&self.table).end(self.id, self.priority, Instant::now());
    }
}

/// A response body that holds its request's slot until it is finished.
struct SlotBody {
    inner: Body,
    _slot: RequestSlot,
}

impl http_body::Body for SlotBody {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Bytes>, axum::Error>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

/// The JSON 503 for a request that finds no slot.
fn busy_body() -> String {
    serde_json::json!({
        "error": "the server is at its connection limit for reads; commands (POST /stop, \
                  POST /resume, ...) and GET /status are still served; retry shortly"
    })
    .to_string()
}

fn busy_response() -> Response<Body> {
    let mut res = Response::new(Body::from(busy_body()));
    *res.status_mut() = StatusCode::SERVICE_UNAVAILABLE;
    let h = res.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    h.insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
    h.insert(header::CONNECTION, HeaderValue::from_static("close"));
    res
}

/// A socket that records when it last moved a byte (milliseconds since `epoch`).
struct Tracked {
    inner: TcpStream,
    epoch: Instant,
    last: Arc<AtomicU64>,
}

impl Tracked {
    fn touch(&self) {
        let ms = u64::try_from(self.epoch.elapsed().as_millis()).unwrap_or(u64::MAX);
        self.last.store(ms, Ordering::Relaxed);
    }
}

impl AsyncRead for Tracked {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let r = Pin::new(&mut self.inner).poll_read(cx, buf);
        if matches!(r, Poll::Ready(Ok(()))) && buf.filled().len() > before {
            self.touch();
        }
        r
    }
}

impl AsyncWrite for Tracked {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        let r = Pin::new(&mut self.inner).poll_write(cx, buf);
        if matches!(r, Poll::Ready(Ok(n)) if n > 0) {
            self.touch();
        }
        r
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// Serves `router` on `listener` until `shutdown` resolves; then open connections
/// get [`SHUTDOWN_GRACE`] to finish (idle ones are closed at once) and the rest
/// are dropped.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    limits: ServeLimits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let table: Table = Arc::new(Mutex::new(ConnTable::new(&limits)));
    let graceful = CancellationToken::new();
    let hard = CancellationToken::new();
    let tracker = TaskTracker::new();
    let epoch = Instant::now();
    tokio::pin!(shutdown);
    loop {
        let (stream, peer) = tokio::select! {
            () = &mut shutdown => break,
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of file descriptors or a connection reset while queued:
                    // keep serving the connections we have.
                    warn!("http accept: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let kill = hard.child_token();
        let admitted = lock(&table).admit(Instant::now(), kill.clone());
        let id = match admitted {
            Admit::Accepted(id) => id,
            Admit::Evicting(id, victim) => {
                debug!("http: at the connection limit, closing the longest-idle connection");
                victim.cancel();
                id
            }
            Admit::Refused => {
                debug!(%peer, "http: every connection is busy; 503");
                tracker.spawn(refuse(stream));
                continue;
            }
        };
        let _ = stream.set_nodelay(true);
        tracker.spawn(connection(
            stream,
            id,
            router.clone(),
            table.clone(),
            limits,
            epoch,
            graceful.clone(),
            kill,
        ));
    }
    drop(listener);
    graceful.cancel();
    tracker.close();
    if tokio::time::timeout(SHUTDOWN_GRACE, tracker.wait())
        .await
        .is_err()
    {
        debug!("http: dropping the connections still open after the shutdown grace");
        hard.cancel();
        tracker.wait().await;
    }
    Ok(())
}

/// Answers a connection that found every slot busy, briefly, and closes it.
async fn refuse(mut stream: TcpStream) {
    let body = busy_body();
    let head = format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\n\
         content-length: {}\r\nretry-after: 1\r\nconnection: close\r\n\r\n",
        body.len()
    );
    let _ = tokio::time::timeout(Duration::from_secs(1), async {
        stream.write_all(head.as_bytes()).await?;
        stream.write_all(body.as_bytes()).await?;
        stream.shutdown().await
    })
    .await;
}

#[allow(clippy::too_many_arguments)]
async fn connection(
    stream: TcpStream,
    id: u64,
    router: Router,
    table: Table,
    limits: ServeLimits,
    epoch: Instant,
    graceful: CancellationToken,
    kill: CancellationToken,
) {
    let last = Arc::new(AtomicU64::new(
        u64::try_from(epoch.elapsed().as_millis()).unwrap_or(u64::MAX),
    ));
    let io = TokioIo::new(Tracked {
        inner: stream,
        epoch,
        last: last.clone(),
    });
    let svc_table = table.clone();
    let svc = hyper::service::service_fn(move |req: Request<Incoming>| {
        let router = router.clone();
        let table = svc_table.clone();
        async move {
            let priority = is_priority(req.method(), req.uri().path());
            if !lock(&table).begin(id, priority) {
                return Ok::<_, Infallible>(busy_response());
            }
            let slot = RequestSlot {
                table,
                id,
                priority,
            };
            let res = match router.oneshot(req).await {
                Ok(res) => res,
                Err(never) => match never {},
            };
            Ok(res.map(|inner| Body::new(SlotBody { inner, _slot: slot })))
        }
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(TokioTimer::new())
        .max_buf_size(MAX_HEAD_BYTES)
        .max_headers(MAX_HEADERS)
        .header_read_timeout(limits.header_read_timeout)
        .keep_alive(true)
        .serve_connection(io, svc);
    tokio::pin!(conn);
    let mut draining = false;
    loop {
        let idle_ms = epoch
            .elapsed()
            .as_millis()
            .saturating_sub(u128::from(last.load(Ordering::Relaxed)));
        let idle = Duration::from_millis(u64::try_from(idle_ms).unwrap_or(u64::MAX));
        if idle >= limits.idle_timeout {
            debug!(id, "http: closing an idle connection");
            break;
        }
        tokio::select! {
            r = conn.as_mut() => {
                if let Err(e) = r {
                    debug!(id, "http connection: {e}");
                }
                break;
            }
            // Closed to make room for a new connection, or the shutdown grace ran out.
            () = kill.cancelled() => break,
            () = graceful.cancelled(), if !draining => {
                draining = true;
                conn.as_mut().graceful_shutdown();
            }
            () = tokio::time::sleep(limits.idle_timeout - idle) => {}
        }
    }
    lock(&table).close(id);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(max: usize, reserved: usize) -> ServeLimits {
        ServeLimits {
            max_connections: max,
            reserved_connections: reserved,
            header_read_timeout: Duration::from_secs(1),
            idle_timeout: Duration::from_secs(1),
        }
    }

    #[test]
    fn priority_routes_are_stop_and_status() {
        assert!(is_priority(&Method::POST, "/stop"));
        assert!(is_priority(&Method::GET, "/status"));
        assert!(!is_priority(&Method::GET, "/stop"));
        assert!(is_priority(&Method::PUT, "/goal"));
        assert!(is_priority(&Method::POST, "/resume"));
        assert!(!is_priority(&Method::HEAD, "/status"));
        assert!(!is_priority(&Method::OPTIONS, "/stop"));
        assert!(!is_priority(&Method::GET, "/events"));
    }

    #[test]
    fn a_full_table_closes_the_longest_idle_connection() {
        let t0 = Instant::now();
        let mut t = ConnTable::new(&limits(3, 1));
        let at = |ms| t0 + Duration::from_millis(ms);
        assert_eq!(t.admit(at(0), "a"), Admit::Accepted(0));
        assert_eq!(t.admit(at(1), "b"), Admit::Accepted(1));
        assert_eq!(t.admit(at(2), "c"), Admit::Accepted(2));
        // "a" is busy (a request in flight): "b" is idle the longest.
        assert!(t.begin(0, false));
        assert_eq!(t.admit(at(3), "d"), Admit::Evicting(3, "b"));
        assert_eq!(t.len(), 3);
        // The evicted connection's late request is refused.
        assert!(!t.begin(1, true));
        // "c" finishes a request at 10 ms: now "d" (idle since 3 ms) goes first.
        assert!(t.begin(2, true));
        t.end(2, true, at(10));
        assert_eq!(t.admit(at(11), "e"), Admit::Evicting(4, "d"));
    }

    #[test]
    fn when_every_slot_is_busy_new_connections_are_refused() {
        let t0 = Instant::now();
        let mut t = ConnTable::new(&limits(2, 1));
        assert_eq!(t.admit(t0, ()), Admit::Accepted(0));
        assert_eq!(t.admit(t0, ()), Admit::Accepted(1));
        assert!(t.begin(0, false));
        assert!(t.begin(1, true));
        assert_eq!(t.admit(t0, ()), Admit::Refused);
        t.end(1, true, t0);
        assert_eq!(t.admit(t0, ()), Admit::Evicting(2, ()));
        t.close(0);
        assert_eq!(t.len(), 1);
    }

    #[test]
    fn the_reserve_is_kept_for_stop_and_status() {
        let t0 = Instant::now();
        let mut t = ConnTable::new(&limits(4, 2));
        for i in 0..4 {
            assert_eq!(t.admit(t0, ()), Admit::Accepted(i));
        }
        // Two long requests (event streams) fill the general slots...
        assert!(t.begin(0, false));
        assert!(t.begin(1, false));
        // ...so a third is refused, but the e-stop and the status still run.
        assert!(!t.begin(2, false));
        assert!(t.begin(2, true));
        assert!(t.begin(3, true));
        t.end(2, true, t0);
        t.end(3, true, t0);
        // One general request ends: another may start.
        t.end(0, false, t0);
        assert!(t.begin(3, false));
        assert!(!t.begin(2, false));
    }
}
