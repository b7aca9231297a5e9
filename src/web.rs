//! The live page: its HTML, JS and CSS (hand-written files under `web/`, compiled into
//! the binary) served at `GET /` and `GET /assets/{file}`, and the server-sent-events
//! stream (`GET /events`) that pushes each new status JSON to the page.
//!
//! This module owns only presentation plumbing: it must not compute status, touch the
//! actors or change state. The daemon mounts [`routes`] and one of the `events_*`
//! routers next to its JSON API; everything the page does goes through that API.

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::Path;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use futures_util::Stream;
use serde_json::Value;
use tokio::sync::watch;

/// One file of the page, compiled in.
struct Asset {
    name: &'static str,
    content_type: &'static str,
    body: &'static [u8],
}

/// An asset of `web/` by its file name, embedded at build time.
macro_rules! asset {
    ($name:literal, $content_type:literal) => {
        Asset {
            name: $name,
            content_type: $content_type,
            body: include_bytes!(concat!("../web/", $name)),
        }
    };
}

/// The page (`GET /`).
const INDEX: Asset = asset!("index.html", "text/html; charset=utf-8");

/// The fleet page (`GET /fleet`): the rigs heard over Zenoh.
const FLEET: Asset = asset!("fleet.html", "text/html; charset=utf-8");

const ASSETS: &[Asset] = &[
    asset!("app.js", "text/javascript; charset=utf-8"),
    asset!("fleet.js", "text/javascript; charset=utf-8"),
    asset!("tuning.js", "text/javascript; charset=utf-8"),
    asset!("style.css", "text/css; charset=utf-8"),
    asset!("favicon.svg", "image/svg+xml"),
];

/// The page may load only its own scripts, styles and frames (`blob:` is the object
/// URL each fetched JPEG is shown through) and talk only to its own origin.
const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; style-src 'self'; \
     img-src 'self' blob: data:; connect-src 'self'; base-uri 'none'; form-action 'none'; \
     frame-ancestors 'none'";

/// Shortest gap between two status events: status changes with every camera frame,
/// and a page needs no more than this (the watch channel keeps the latest, so nothing
/// queues up while we wait).
pub const MIN_EVENT_INTERVAL: Duration = Duration::from_millis(50);

/// `GET /` (the page) and `GET /assets/{file}` (its script, style sheet and icon).
///
/// Assets are unversioned, so they are sent with `Cache-Control: no-cache` and a
/// strong `ETag`: browsers revalidate and get `304 Not Modified` until the binary
/// (and so the page) changes.
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route("/", get(index))
        .route("/index.html", get(index))
        .route("/assets/{file}", get(asset))
}

/// `GET /events`: the status stream, one `message` event per new value of `status`
/// (the current value first), each event's data the status JSON.
///
/// ```ignore
/// let (status_tx, status_rx) = tokio::sync::watch::channel(serde_json::Value::Null);
/// let app = api_router.merge(web::routes()).merge(web::events_route(status_rx));
/// ```
pub fn events_route<S: Clone + Send + Sync + 'static>(status: watch::Receiver<Value>) -> Router<S> {
    Router::new().route(
        "/events",
        get(move || {
            let rx = status.clone();
            async move { events(rx) }
        }),
    )
}

/// `GET /events` from a watch channel of any status type: `to_json` turns the latest
/// value into the status JSON (e.g. filling in ages at send time).
///
/// ```ignore
/// .merge(web::events_route_map(state.status.clone(), |s: &StatusSnapshot| {
///     serde_json::to_value(s.at(std::time::Instant::now())).unwrap_or_default()
/// }))
/// ```
pub fn events_route_map<S, T, F>(status: watch::Receiver<T>, to_json: F) -> Router<S>
where
    S: Clone + Send + Sync + 'static,
    T: Send + Sync + 'static,
    F: Fn(&T) -> Value + Clone + Send + Sync + 'static,
{
    Router::new().route(
        "/events",
        get(move || {
            let rx = status.clone();
            let to_json = to_json.clone();
            async move {
                Sse::new(mapped_stream(rx, to_json, MIN_EVENT_INTERVAL))
                    .keep_alive(KeepAlive::default())
            }
        }),
    )
}

/// `GET /events` for a daemon that has no status channel: `status` is called every
/// `period` and an event goes out whenever its value changed.
pub fn events_route_polling<S, F, Fut>(period: Duration, status: F) -> Router<S>
where
    S: Clone + Send + Sync + 'static,
    F: Fn() -> Fut + Clone + Send + Sync + 'static,
    Fut: std::future::Future<Output = Value> + Send + 'static,
{
    Router::new().route(
        "/events",
        get(move || {
            let status = status.clone();
            async move {
                let (tx, rx) = watch::channel(status().await);
                tokio::spawn(async move {
                    let mut tick = tokio::time::interval(period);
                    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                    loop {
                        tokio::select! {
                            _ = tx.closed() => break,
                            _ = tick.tick() => {
                                let v = status().await;
                                tx.send_if_modified(|cur| {
                                    if *cur == v { false } else { *cur = v; true }
                                });
                            }
                        }
                    }
                });
                events(rx)
            }
        }),
    )
}

/// `GET /events` for the OpenAPI document only (the route is built by
/// [`events_route_map`] and friends, which take the status channel).
#[utoipa::path(get, path = "/events", responses((status = 200, description = "Server-sent events: each `data:` line is one status document (as `GET /status`), first the current one, then each change, at most one per 50 ms; a keep-alive comment when nothing changes", content_type = "text/event-stream")))]
#[allow(dead_code)]
pub(crate) fn events_doc() {}

/// The SSE response for one client: the current status, then every change, at most
/// one event per [`MIN_EVENT_INTERVAL`]. The stream ends when the sender is dropped
/// (the daemon shutting down); a keep-alive comment goes out when nothing changes.
pub fn events(
    status: watch::Receiver<Value>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    Sse::new(status_stream(status, MIN_EVENT_INTERVAL)).keep_alive(KeepAlive::default())
}

fn status_stream(
    rx: watch::Receiver<Value>,
    min_interval: Duration,
) -> impl Stream<Item = Result<Event, Infallible>> {
    mapped_stream(rx, |v: &Value| v.clone(), min_interval)
}

fn mapped_stream<T, F>(
    mut rx: watch::Receiver<T>,
    to_json: F,
    min_interval: Duration,
) -> impl Stream<Item = Result<Event, Infallible>>
where
    F: Fn(&T) -> Value,
{
    rx.mark_changed();
    futures_util::stream::unfold(
        (rx, to_json, true),
        move |(mut rx, to_json, first)| async move {
            if !first {
                tokio::time::sleep(min_interval).await;
            }
            // An error means the sender is gone: the stream ends.
            rx.changed().await.ok()?;
            let data = to_json(&rx.borrow_and_update()).to_string();
            tracing::trace!(bytes = data.len(), "status event");
            Some((Ok(Event::default().data(data)), (rx, to_json, false)))
        },
    )
}

/// The live page.
#[utoipa::path(get, path = "/", responses((status = 200, description = "The live page", content_type = "text/html"), (status = 304, description = "Unchanged since the `If-None-Match` tag")))]
pub(crate) async fn index(headers: HeaderMap) -> Response {
    serve(&INDEX, &headers)
}

/// The fleet page: the rigs this daemon hears over Zenoh, and a goal for one.
#[utoipa::path(get, path = "/fleet", responses((status = 200, description = "The fleet page", content_type = "text/html"), (status = 304, description = "Unchanged since the `If-None-Match` tag")))]
pub(crate) async fn fleet(headers: HeaderMap) -> Response {
    serve(&FLEET, &headers)
}

/// One of the page's scripts or stylesheets.
#[utoipa::path(get, path = "/assets/{file}", params(("file" = String, Path, description = "An asset's file name, e.g. `app.js`")),
    responses((status = 200, description = "The asset (JavaScript or CSS)", content_type = "text/javascript"), (status = 304, description = "Unchanged since the `If-None-Match` tag"),
              (status = 404, description = "No such asset (the error lists them)", content_type = "application/json")))]
pub(crate) async fn asset(Path(file): Path<String>, headers: HeaderMap) -> Response {
    match ASSETS.iter().find(|a| a.name == file) {
        Some(a) => serve(a, &headers),
        None => {
            let names: Vec<&str> = ASSETS.iter().map(|a| a.name).collect();
            (
                StatusCode::NOT_FOUND,
                // The API's one error shape: `{"error": "..."}`.
                Json(serde_json::json!({
                    "error": format!("no asset `{file}`; the page's assets are {}", names.join(", ")),
                })),
            )
                .into_response()
        }
    }
}

fn serve(asset: &Asset, req: &HeaderMap) -> Response {
    let etag = etag(asset.body);
    let fresh = req
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == etag || t.trim() == "*"));
    let mut headers = HeaderMap::new();
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    if let Ok(v) = HeaderValue::from_str(&etag) {
        headers.insert(header::ETAG, v);
    }
    if fresh {
        return (StatusCode::NOT_MODIFIED, headers).into_response();
    }
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(asset.content_type),
    );
    if asset.name == INDEX.name || asset.name == FLEET.name {
        headers.insert(
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(CONTENT_SECURITY_POLICY),
        );
        headers.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    }
    (StatusCode::OK, headers, asset.body).into_response()
}

/// A strong entity tag: 64-bit FNV-1a of the body and its length.
fn etag(body: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in body {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("\"{h:016x}-{:x}\"", body.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::http::Request;
    use futures_util::StreamExt;
    use tower::ServiceExt;

    async fn get(app: Router, uri: &str, etag: Option<&str>) -> Response {
        let mut req = Request::get(uri);
        if let Some(t) = etag {
            req = req.header(header::IF_NONE_MATCH, t);
        }
        app.oneshot(req.body(Body::empty()).expect("request"))
            .await
            .expect("infallible")
    }

    #[tokio::test]
    async fn index_and_assets_have_their_content_types() {
        for (uri, ct) in [
            ("/", "text/html; charset=utf-8"),
            ("/assets/app.js", "text/javascript; charset=utf-8"),
            ("/assets/style.css", "text/css; charset=utf-8"),
            ("/assets/favicon.svg", "image/svg+xml"),
        ] {
            let res = get(routes(), uri, None).await;
            assert_eq!(res.status(), StatusCode::OK, "{uri}");
            assert_eq!(res.headers()[header::CONTENT_TYPE], ct, "{uri}");
            assert_eq!(res.headers()[header::CACHE_CONTROL], "no-cache", "{uri}");
            assert!(res.headers().contains_key(header::ETAG), "{uri}");
        }
        let res = get(routes(), "/", None).await;
        let body = axum::body::to_bytes(res.into_body(), 1 << 20)
            .await
            .expect("body");
        let html = String::from_utf8(body.to_vec()).expect("utf-8");
        assert!(html.contains("/assets/app.js") && html.contains("id=\"floor\""));
    }

    #[tokio::test]
    async fn the_page_references_only_served_assets() {
        let html = std::str::from_utf8(INDEX.body).expect("utf-8");
        for part in html.split("/assets/").skip(1) {
            let name: String = part
                .chars()
                .take_while(|c| !matches!(c, '"' | '\'' | '?'))
                .collect();
            assert!(
                ASSETS.iter().any(|a| a.name == name),
                "index.html references missing asset {name}"
            );
        }
        assert!(
            !html.contains("http://") && !html.contains("https://"),
            "the page must fetch nothing from elsewhere"
        );
    }

    #[tokio::test]
    async fn revalidation_with_the_etag_gives_304() {
        let res = get(routes(), "/assets/app.js", None).await;
        let tag = res.headers()[header::ETAG]
            .to_str()
            .expect("ascii")
            .to_string();
        let res = get(routes(), "/assets/app.js", Some(&tag)).await;
        assert_eq!(res.status(), StatusCode::NOT_MODIFIED);
        let res = get(routes(), "/assets/app.js", Some("\"other\"")).await;
        assert_eq!(res.status(), StatusCode::OK);
    }

    #[tokio::test]
    async fn unknown_asset_is_a_json_404_that_lists_the_assets() {
        let res = get(routes(), "/assets/nope.js", None).await;
        assert_eq!(res.status(), StatusCode::NOT_FOUND);
        let body = axum::body::to_bytes(res.into_body(), 1 << 20)
            .await
            .expect("body");
        let v: Value = serde_json::from_slice(&body).expect("json");
        let msg = v["error"].as_str().expect("error");
        assert!(msg.contains("nope.js") && msg.contains("app.js"), "{msg}");
        assert_eq!(v.as_object().map(|o| o.len()), Some(1), "one key: {v}");
    }

    #[tokio::test]
    async fn events_send_the_current_status_then_each_change() {
        let (tx, rx) = watch::channel(serde_json::json!({"state": "idle"}));
        let res = get(events_route(rx), "/events", None).await;
        assert_eq!(res.status(), StatusCode::OK);
        assert_eq!(res.headers()[header::CONTENT_TYPE], "text/event-stream");
        let mut body = res.into_body().into_data_stream();
        let first = body.next().await.expect("an event").expect("bytes");
        assert_eq!(
            std::str::from_utf8(&first).expect("utf-8"),
            "data: {\"state\":\"idle\"}\n\n"
        );
        tx.send(serde_json::json!({"state": "seeking"}))
            .expect("receiver alive");
        let second = body.next().await.expect("an event").expect("bytes");
        assert_eq!(
            std::str::from_utf8(&second).expect("utf-8"),
            "data: {\"state\":\"seeking\"}\n\n"
        );
        drop(tx);
        assert!(
            body.next().await.is_none(),
            "the stream ends with the sender"
        );
    }

    #[tokio::test]
    async fn mapped_events_convert_each_value() {
        let (tx, rx) = watch::channel(3u32);
        let app: Router = events_route_map(rx, |n: &u32| serde_json::json!({ "n": n * 2 }));
        let res = get(app, "/events", None).await;
        let mut body = res.into_body().into_data_stream();
        let a = body.next().await.expect("event").expect("bytes");
        assert_eq!(
            std::str::from_utf8(&a).expect("utf-8"),
            "data: {\"n\":6}\n\n"
        );
        tx.send(5).expect("receiver alive");
        let b = body.next().await.expect("event").expect("bytes");
        assert_eq!(
            std::str::from_utf8(&b).expect("utf-8"),
            "data: {\"n\":10}\n\n"
        );
    }

    #[tokio::test(start_paused = true)]
    async fn events_coalesce_bursts_to_the_latest_value() {
        let (tx, rx) = watch::channel(serde_json::json!(0));
        let mut stream = Box::pin(status_stream(rx, Duration::from_millis(50)));
        assert!(stream.next().await.is_some());
        for i in 1..=10 {
            tx.send(serde_json::json!(i)).expect("receiver alive");
        }
        // The ten updates inside one interval arrive as one event: the latest.
        let ev = stream.next().await.expect("event").expect("infallible");
        assert!(format!("{ev:?}").contains("10"), "{ev:?}");
        drop(tx);
        assert!(stream.next().await.is_none());
    }

    #[tokio::test(start_paused = true)]
    async fn polling_events_fire_on_change_only() {
        let counter = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(0));
        let c = counter.clone();
        let app = events_route_polling(Duration::from_millis(100), move || {
            let c = c.clone();
            async move {
                // The value changes every fourth call.
                let n = c.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                serde_json::json!({ "n": n / 4 })
            }
        });
        let res = get(app, "/events", None).await;
        let mut body = res.into_body().into_data_stream();
        let a = body.next().await.expect("event").expect("bytes");
        let b = body.next().await.expect("event").expect("bytes");
        assert_eq!(
            std::str::from_utf8(&a).expect("utf-8"),
            "data: {\"n\":0}\n\n"
        );
        assert_eq!(
            std::str::from_utf8(&b).expect("utf-8"),
            "data: {\"n\":1}\n\n"
        );
    }
}
