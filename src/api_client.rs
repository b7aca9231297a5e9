//! The one HTTP client of the daemon's API, for everything in this project that
//! talks to a daemon from outside: the experiment runner, the rig learner, the
//! soak and the integration tests. hyper's HTTP/1.1 client connection over a TCP
//! socket, one request per connection (`Connection: close`), with the bearer
//! token when there is one; hyper reads the reply (chunked or not) and the JSON is
//! parsed here. [`blocking`] serves threads without a runtime (the soak).
//!
//! It owns the wire only; it must not know what an experiment, a trial or a goal
//! is, and it never retries: a caller decides what a failure means.

use std::net::SocketAddr;
use std::time::Duration;

use http_body_util::{BodyExt, Full};
use hyper::body::Bytes;
use hyper::header::{HeaderName, HeaderValue};
use hyper::{HeaderMap, Method, Request};
use hyper_util::rt::TokioIo;
use serde_json::Value;

/// How long a connection may take to open, and a whole exchange to finish,
/// unless [`Client::with_timeout`] says otherwise.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(10);

/// Why a request got no reply.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("the URL must be http://HOST:PORT (got {0})")]
    Url(String),
    #[error("resolving {host}: {source}")]
    Resolve {
        host: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{0} resolves to no address")]
    NoAddress(String),
    #[error("connecting to {addr}: {source}")]
    Connect {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("{method} {path}: no answer within {after:?}")]
    Timeout {
        method: String,
        path: String,
        after: Duration,
    },
    #[error("{method} {path}: {what}")]
    Request {
        method: String,
        path: String,
        what: String,
    },
    #[error("{method} {path}: {source}")]
    Http {
        method: String,
        path: String,
        #[source]
        source: hyper::Error,
    },
    /// A reply outside 2xx from [`Client::ok`], with the reply's `error` text.
    #[error("{method} {path}: {status} {error}")]
    Refused {
        method: String,
        path: String,
        status: u16,
        error: String,
    },
    #[error("no runtime for a blocking request: {0}")]
    Runtime(#[source] std::io::Error),
}

/// A reply: its status, headers and whole body.
#[derive(Debug, Clone)]
pub struct Reply {
    pub status: u16,
    pub headers: HeaderMap,
    pub body: Bytes,
}

impl Reply {
    /// The body as JSON (`null` when it is not JSON).
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }

    /// A header's value as text, when present and readable.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }
}

/// A client of one daemon. Cheap to clone.
#[derive(Debug, Clone)]
pub struct Client {
    addr: SocketAddr,
    token: Option<String>,
    timeout: Duration,
}

impl Client {
    /// A client of the daemon at `url` (`http://HOST:PORT`, a trailing `/` allowed).
    pub fn new(url: &str, token: Option<String>) -> Result<Self, ClientError> {
        let host = url
            .strip_prefix("http://")
            .map(|r| r.trim_end_matches('/'))
            .filter(|h| !h.is_empty() && !h.contains('/'))
            .ok_or_else(|| ClientError::Url(url.to_string()))?;
        let addr = std::net::ToSocketAddrs::to_socket_addrs(host)
            .map_err(|source| ClientError::Resolve {
                host: host.to_string(),
                source,
            })?
            .next()
            .ok_or_else(|| ClientError::NoAddress(host.to_string()))?;
        Ok(Self {
            addr,
            token,
            timeout: DEFAULT_TIMEOUT,
        })
    }

    /// A client of the daemon listening at `addr`, without a token.
    pub fn from_addr(addr: SocketAddr) -> Self {
        Self {
            addr,
            token: None,
            timeout: DEFAULT_TIMEOUT,
        }
    }

    /// The same client with another bound on each exchange.
    pub fn with_timeout(mut self, timeout: Duration) -> Self {
        self.timeout = timeout;
        self
    }

    /// The same client with this bearer token (or none).
    pub fn with_token(mut self, token: Option<String>) -> Self {
        self.token = token;
        self
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// One request: `headers` are sent as given after `Host`, `Connection`,
    /// `Content-Type: application/json` and the token's `Authorization` (a header
    /// given here of the same name is sent as well, not instead).
    pub async fn request(
        &self,
        method: &str,
        path: &str,
        headers: &[(&str, &str)],
        body: Vec<u8>,
    ) -> Result<Reply, ClientError> {
        let req = self.build(method, path, headers, body)?;
        let http = |source| ClientError::Http {
            method: method.to_string(),
            path: path.to_string(),
            source,
        };
        let exchange = async {
            let stream = tokio::net::TcpStream::connect(self.addr)
                .await
                .map_err(|source| ClientError::Connect {
                    addr: self.addr,
                    source,
                })?;
            let (mut sender, conn) = hyper::client::conn::http1::handshake(TokioIo::new(stream))
                .await
                .map_err(http)?;
            // The connection runs beside the request; it ends when the reply is
            // read (`Connection: close`), or is aborted with this future.
            let _conn = tokio_util::task::AbortOnDropHandle::new(tokio::spawn(conn));
            let reply = sender.send_request(req).await.map_err(http)?;
            let (parts, body) = reply.into_parts();
            let body = body.collect().await.map_err(http)?.to_bytes();
            Ok(Reply {
                status: parts.status.as_u16(),
                headers: parts.headers,
                body,
            })
        };
        tokio::time::timeout(self.timeout, exchange)
            .await
            .unwrap_or_else(|_| {
                Err(ClientError::Timeout {
                    method: method.to_string(),
                    path: path.to_string(),
                    after: self.timeout,
                })
            })
    }

    /// The request as hyper sends it: the client's headers, then `headers`.
    fn build(
        &self,
        method: &str,
        path: &str,
        headers: &[(&str, &str)],
        body: Vec<u8>,
    ) -> Result<Request<Full<Bytes>>, ClientError> {
        let bad = |what: String| ClientError::Request {
            method: method.to_string(),
            path: path.to_string(),
            what,
        };
        let m = Method::from_bytes(method.as_bytes()).map_err(|e| bad(e.to_string()))?;
        let mut req = Request::builder()
            .method(m)
            .uri(path)
            .header(hyper::header::HOST, self.addr.to_string())
            .header(hyper::header::CONNECTION, "close")
            .header(hyper::header::CONTENT_TYPE, "application/json")
            .body(Full::new(Bytes::from(body)))
            .map_err(|e| bad(e.to_string()))?;
        let h = req.headers_mut();
        if let Some(t) = &self.token {
            let v = HeaderValue::from_str(&format!("Bearer {t}"))
                .map_err(|_| bad("the token is not a valid header value".into()))?;
            h.append(hyper::header::AUTHORIZATION, v);
        }
        for (name, value) in headers {
            let n = HeaderName::from_bytes(name.as_bytes())
                .map_err(|_| bad(format!("{name:?} is not a header name")))?;
            let v = HeaderValue::from_str(value)
                .map_err(|_| bad(format!("{value:?} is not a header value")))?;
            h.append(n, v);
        }
        Ok(req)
    }

    /// A JSON request (`body` serialised, none when `None`): the status and the
    /// reply's JSON (`null` when it has none).
    pub async fn call(
        &self,
        method: &str,
        path: &str,
        body: Option<&Value>,
    ) -> Result<(u16, Value), ClientError> {
        let body = body.map(|b| b.to_string().into_bytes()).unwrap_or_default();
        let r = self.request(method, path, &[], body).await?;
        Ok((r.status, r.json()))
    }

    /// [`Client::call`] where only a 2xx answer will do: anything else is
    /// [`ClientError::Refused`] with the reply's `error` text.
    pub async fn ok(
        &self,
        method: &str,
        path: &str,
        body: Option<&Value>,
    ) -> Result<Value, ClientError> {
        let (status, v) = self.call(method, path, body).await?;
        if !(200..300).contains(&status) {
            return Err(ClientError::Refused {
                method: method.to_string(),
                path: path.to_string(),
                status,
                error: v["error"].as_str().unwrap_or("").to_string(),
            });
        }
        Ok(v)
    }
}

/// [`Client::request`] from a thread without a tokio runtime: on a
/// current-thread runtime of this thread's own, built on its first request and
/// kept for the next. Must not be called from inside a runtime.
pub fn blocking(
    client: &Client,
    method: &str,
    path: &str,
    body: Vec<u8>,
) -> Result<Reply, ClientError> {
    thread_local! {
        static RUNTIME: std::cell::OnceCell<tokio::runtime::Runtime> =
            const { std::cell::OnceCell::new() };
    }
    RUNTIME.with(|cell| {
        let rt = match cell.get() {
            Some(rt) => rt,
            None => {
                let rt = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .map_err(ClientError::Runtime)?;
                cell.get_or_init(|| rt)
            }
        };
        rt.block_on(client.request(method, path, &[], body))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// A one-shot server on a real socket: returns what it received and answers
    /// with `reply` as given (raw bytes, so chunked replies can be sent).
    async fn serve_once(reply: &'static [u8]) -> (SocketAddr, tokio::task::JoinHandle<Vec<u8>>) {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = l.local_addr().unwrap();
        let task = tokio::spawn(async move {
            let (mut s, _) = l.accept().await.unwrap();
            let mut got = Vec::new();
            let mut buf = [0u8; 4096];
            loop {
                let n = s.read(&mut buf).await.unwrap();
                got.extend_from_slice(&buf[..n]);
                if n == 0 || got.windows(4).any(|w| w == b"\r\n\r\n") {
                    break;
                }
            }
            s.write_all(reply).await.unwrap();
            s.shutdown().await.unwrap();
            got
        });
        (addr, task)
    }

    #[tokio::test]
    async fn a_chunked_json_reply_is_read_whole_and_the_token_is_sent() {
        let (addr, task) = serve_once(
            b"HTTP/1.1 201 Created\r\ncontent-type: application/json\r\ntransfer-encoding: chunked\r\n\r\n5\r\n{\"a\":\r\n3\r\n 1}\r\n0\r\n\r\n",
        )
        .await;
        let c = Client::from_addr(addr).with_token(Some("s3cret".into()));
        let (status, v) = c.call("GET", "/status", None).await.unwrap();
        assert_eq!(status, 201);
        assert_eq!(v, serde_json::json!({"a": 1}));
        let sent = String::from_utf8(task.await.unwrap())
            .unwrap()
            .to_ascii_lowercase();
        assert!(sent.starts_with("get /status http/1.1\r\n"), "{sent}");
        assert!(sent.contains("authorization: bearer s3cret\r\n"), "{sent}");
        assert!(sent.contains(&format!("host: {addr}\r\n")), "{sent}");
    }

    #[tokio::test]
    async fn extra_headers_go_out_and_reply_headers_come_back() {
        let (addr, task) =
            serve_once(b"HTTP/1.1 403 Forbidden\r\ncontent-length: 2\r\nx-why: origin\r\n\r\n{}")
                .await;
        let r = Client::from_addr(addr)
            .request(
                "POST",
                "/stop",
                &[("Origin", "http://evil.example")],
                b"{}".to_vec(),
            )
            .await
            .unwrap();
        assert_eq!(r.status, 403);
        assert_eq!(r.header("x-why"), Some("origin"));
        let sent = String::from_utf8(task.await.unwrap())
            .unwrap()
            .to_ascii_lowercase();
        assert!(sent.contains("origin: http://evil.example\r\n"), "{sent}");
    }

    #[test]
    fn urls_that_are_not_http_host_port_are_refused_with_the_url() {
        for bad in [
            "https://x:1",
            "localhost:8080",
            "http://",
            "http://h:1/path",
        ] {
            let e = Client::new(bad, None).unwrap_err();
            assert!(e.to_string().contains(bad), "{e}");
        }
        assert_eq!(
            Client::new("http://127.0.0.1:8080/", None).unwrap().addr(),
            "127.0.0.1:8080".parse().unwrap()
        );
    }

    #[tokio::test]
    async fn a_silent_server_is_a_timeout_naming_the_request() {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = l.local_addr().unwrap();
        let hold = tokio::spawn(async move {
            let (s, _) = l.accept().await.unwrap();
            tokio::time::sleep(Duration::from_secs(30)).await;
            drop(s);
        });
        let e = Client::from_addr(addr)
            .with_timeout(Duration::from_millis(200))
            .call("GET", "/goal", None)
            .await
            .unwrap_err();
        assert!(matches!(e, ClientError::Timeout { .. }), "{e}");
        assert!(e.to_string().contains("GET /goal"), "{e}");
        hold.abort();
    }

    #[test]
    fn blocking_works_without_a_runtime_and_a_refused_connection_names_the_address() {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        drop(l);
        let e = blocking(&Client::from_addr(addr), "GET", "/status", Vec::new()).unwrap_err();
        assert!(matches!(e, ClientError::Connect { .. }), "{e}");
        assert!(e.to_string().contains(&addr.to_string()), "{e}");
    }
}
