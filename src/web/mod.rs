//! The web view: a read-only page served by the program itself, live over
//! server-sent events ([`feed`]) or replaying a finished run directory
//! ([`replay`]).
//!
//! The server runs on a thread of its own with its own single-threaded
//! runtime, so neither a page's requests nor a late reader's history ever
//! share a thread with the bridge's control tick. Every asset is embedded
//! in the binary (uPlot 1.6.32, MIT, vendored under `assets/vendor/`): the
//! page needs no network. Routes (GET only):
//!
//! | path | what |
//! | --- | --- |
//! | `/` | the page |
//! | `/assets/*` | its script, style, uPlot |
//! | `/api/info` | [`WebInfo`]: live or replay, title, true / identified xi |
//! | `/api/stream` | live: SSE `update` events, each a [`feed::LiveDelta`] |
//! | `/api/replay` | replay: the whole run as one [`feed::LiveDelta`] |

pub mod feed;
pub mod replay;

pub use feed::{FeedDisplay, LiveDelta, LiveEvent, LiveFeed, LiveSample, RowPublisher};

use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use serde::Serialize;
use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::Arc;

/// Why the web view cannot start.
#[derive(Debug, thiserror::Error)]
pub enum WebError {
    #[error(
        "web view on {0}: not a loopback address; the page is read-only but open to anyone who reaches it, so binding there needs --web-allow-remote"
    )]
    NotLoopback(SocketAddr),
    #[error("cannot bind the web view on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot start the web view: {0}")]
    Start(#[source] std::io::Error),
    #[error(transparent)]
    Replay(#[from] replay::ReplayError),
}

/// Where the page listens, and whether a non-loopback address is allowed.
#[derive(Debug, Clone, Copy)]
pub struct WebOptions {
    pub bind: SocketAddr,
    pub allow_remote: bool,
}

impl WebOptions {
    /// Refuse a non-loopback bind unless it was allowed explicitly.
    pub fn check(&self) -> Result<(), WebError> {
        if self.bind.ip().is_loopback() || self.allow_remote {
            Ok(())
        } else {
            Err(WebError::NotLoopback(self.bind))
        }
    }
}

/// What the page says about its source; fixed for the server's life.
#[derive(Debug, Clone, Serialize, Default)]
pub struct WebInfo {
    /// `live` or `replay`.
    pub mode: &'static str,
    pub title: String,
    /// What produces the samples: `bridge`, `sitl truth`, `run directory`.
    pub source: String,
    /// The plant's true xi, when known (SITL); samples may carry newer values.
    pub xi_true: Option<[f64; 8]>,
    /// An identified xi to compare with (identify's output, a profile's).
    pub xi_identified: Option<[f64; 8]>,
    /// Mission length (s), when known.
    pub duration_s: Option<f64>,
}

/// What the page shows.
#[derive(Clone)]
pub enum WebSource {
    Live(LiveFeed),
    /// The run as one delta, serialized once.
    Replay(Arc<String>),
}

struct App {
    info: String,
    source: WebSource,
}

/// A running web view; stopped on drop.
pub struct WebServer {
    addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl WebServer {
    /// Bind (after [`WebOptions::check`]) and serve on a thread of its own.
    pub fn start(opts: &WebOptions, info: WebInfo, source: WebSource) -> Result<WebServer, WebError> {
        opts.check()?;
        let listener = std::net::TcpListener::bind(opts.bind).map_err(|source| WebError::Bind { addr: opts.bind, source })?;
        let addr = listener.local_addr().map_err(WebError::Start)?;
        listener.set_nonblocking(true).map_err(WebError::Start)?;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(WebError::Start)?;
        let app = Arc::new(App {
            info: serde_json::to_string(&info).unwrap_or_else(|_| "{}".into()),
            source,
        });
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("web-view".into())
            .spawn(move || {
                rt.block_on(async move {
                    let listener = match tokio::net::TcpListener::from_std(listener) {
                        Ok(l) => l,
                        Err(e) => {
                            tracing::error!(error = %e, "web view: listener");
                            return;
                        }
                    };
                    let serve = axum::serve(listener, router(app));
                    // Not a graceful shutdown: an SSE stream never ends by
                    // itself, and dropping the runtime ends every connection.
                    tokio::select! {
                        r = serve => if let Err(e) = r { tracing::error!(error = %e, "web view stopped") },
                        _ = stop_rx => {}
                    }
                });
            })
            .map_err(WebError::Start)?;
        Ok(WebServer {
            addr,
            stop: Some(stop_tx),
            thread: Some(thread),
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's address.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }
}

impl Drop for WebServer {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

const INDEX_HTML: &str = include_str!("assets/index.html");
const APP_JS: &str = include_str!("assets/app.js");
const STYLE_CSS: &str = include_str!("assets/style.css");
const UPLOT_JS: &str = include_str!("assets/vendor/uplot/uPlot.iife.min.js");
const UPLOT_CSS: &str = include_str!("assets/vendor/uplot/uPlot.min.css");

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

fn json(body: String) -> Response {
    (
        [(header::CONTENT_TYPE, "application/json"), (header::CACHE_CONTROL, "no-store")],
        body,
    )
        .into_response()
}

fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(|| async { asset("text/html; charset=utf-8", INDEX_HTML) }))
        .route("/assets/app.js", get(|| async { asset("text/javascript; charset=utf-8", APP_JS) }))
        .route("/assets/style.css", get(|| async { asset("text/css; charset=utf-8", STYLE_CSS) }))
        .route(
            "/assets/uPlot.iife.min.js",
            get(|| async { asset("text/javascript; charset=utf-8", UPLOT_JS) }),
        )
        .route(
            "/assets/uPlot.min.css",
            get(|| async { asset("text/css; charset=utf-8", UPLOT_CSS) }),
        )
        // No icon: an empty answer, so a browser's request is no console error.
        .route("/favicon.ico", get(|| async { StatusCode::NO_CONTENT }))
        .route("/api/info", get(|s: State<Arc<App>>| async move { json(s.info.clone()) }))
        .route("/api/stream", get(stream))
        .route("/api/replay", get(replay_json))
        .with_state(app)
}

async fn replay_json(State(app): State<Arc<App>>) -> Response {
    match &app.source {
        WebSource::Replay(body) => json(body.as_str().to_owned()),
        WebSource::Live(_) => (StatusCode::NOT_FOUND, "a live view has no replay; see /api/stream").into_response(),
    }
}

struct Reader {
    feed: LiveFeed,
    rx: tokio::sync::watch::Receiver<u64>,
    next_sample: u64,
    next_event: u64,
    first: bool,
}

async fn stream(State(app): State<Arc<App>>) -> Response {
    let WebSource::Live(feed) = &app.source else {
        return (StatusCode::NOT_FOUND, "a replay has no live stream; see /api/replay").into_response();
    };
    let reader = Reader {
        rx: feed.subscribe(),
        feed: feed.clone(),
        next_sample: 0,
        next_event: 0,
        first: true,
    };
    let events = futures_util::stream::unfold(Some(reader), |state| async move {
        let mut r = state?;
        if r.first {
            r.first = false;
            r.rx.borrow_and_update();
        } else {
            // A closed feed says so in its last delta; a dropped one ends here.
            r.rx.changed().await.ok()?;
            r.rx.borrow_and_update();
        }
        let delta = r.feed.read_since(r.next_sample, r.next_event);
        r.next_sample = delta.next_sample;
        r.next_event = delta.next_event;
        let data = serde_json::to_string(&delta).unwrap_or_else(|_| "{}".into());
        let next = if delta.closed { None } else { Some(r) };
        Some((Ok::<Event, Infallible>(Event::default().event("update").data(data)), next))
    });
    Sse::new(events).keep_alive(KeepAlive::default()).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_loopback_bind_needs_the_explicit_option() {
        let any: SocketAddr = "0.0.0.0:0".parse().unwrap();
        let e = WebOptions {
            bind: any,
            allow_remote: false,
        }
        .check()
        .unwrap_err();
        assert!(e.to_string().contains("--web-allow-remote"), "{e}");
        assert!(WebOptions {
            bind: any,
            allow_remote: true
        }
        .check()
        .is_ok());
        for a in ["127.0.0.1:0", "[::1]:0", "127.0.0.2:8080"] {
            assert!(WebOptions {
                bind: a.parse().unwrap(),
                allow_remote: false
            }
            .check()
            .is_ok());
        }
    }
}
