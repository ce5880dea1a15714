//! Serving rerun's web viewer and the live stream to browsers (`--serve-web`).
//!
//! Two servers, both from the rerun crate (the same version as the SDK): an HTTP server with
//! the viewer's page and Wasm (built into the binary), and rerun's gRPC server that holds the
//! stream. The gRPC server keeps the history within `--memory-limit` (oldest data dropped
//! first; store info and the blueprint are kept for good, the static scene until no temporal
//! data is left), so a browser that opens the page late still receives the run from its
//! first state. The page's address carries the stream's address
//! (`?url=rerun+http://HOST:PORT/proxy`); the viewer logs it and reports it in its info as
//! `web_viewer_url` (rerun's own log line names the page without the stream).
//!
//! Browsers load the stream cross-origin (page on the web port, stream on the gRPC port), so
//! the page's origin `http://HOST:WEB_PORT` is added to the stream's CORS origins; rerun
//! itself allows only localhost, 127.0.0.1 and rerun.io. Neither server authenticates: both
//! are read-only views of the cell, bound where `--serve-web` says (see docs/viewer.md).

use std::net::{IpAddr, SocketAddr, TcpListener};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Sender};
use std::time::{Duration, Instant};

use anyhow::Context;
use octotwin_core::process::await_listening;
use re_web_viewer_server::WebViewerServer;
use rerun::grpc_server::GrpcServerSink;
use rerun::log::{ChunkBatcherConfig, LogMsg};
use rerun::sink::{LogSink, SinkFlushError};
use rerun::web_viewer::WebViewerConfig;

/// Address of `--serve-web` when given without a value: every interface, rerun's web port
/// (`re_web_viewer_server::DEFAULT_WEB_VIEWER_SERVER_PORT`, checked by a test).
pub const DEFAULT_WEB_ADDR: &str = "0.0.0.0:9090";
/// History kept for late browsers by default.
pub const DEFAULT_MEMORY_LIMIT: &str = "1GB";
/// Temporal data chunks queued for the stream before they are dropped from it.
const STREAM_QUEUE: u64 = 20_000;
/// Longest wait for the stream's queue at a flush or at the end: a browser that stopped
/// reading must not keep the viewer from finishing its file and exiting.
const STREAM_FLUSH: Duration = Duration::from_secs(2);

/// Command-line options of the served web viewer.
#[derive(clap::Args, Debug, Clone)]
pub struct WebArgs {
    /// Serve rerun's web viewer and the live stream at this address (IPv4 ADDR:PORT; alone:
    /// 0.0.0.0:9090). Can be combined with --save.
    #[arg(long = "serve-web", value_name = "ADDR:PORT", num_args = 0..=1,
          default_missing_value = DEFAULT_WEB_ADDR)]
    pub serve_web: Option<SocketAddr>,
    /// Port of the stream the served page reads (same interface as --serve-web).
    #[arg(long, default_value_t = rerun::DEFAULT_SERVER_PORT, requires = "serve_web")]
    pub grpc_port: u16,
    /// History kept for browsers that open the page late, in rerun's syntax ("512MB", "10%");
    /// the oldest data goes first.
    #[arg(long, default_value = DEFAULT_MEMORY_LIMIT, requires = "serve_web")]
    pub memory_limit: String,
    /// Host name the browsers use to reach this host, in the page's address and the stream's
    /// allowed origins (default: the address of --serve-web, or this host's name for 0.0.0.0).
    #[arg(long, requires = "serve_web")]
    pub web_host: Option<String>,
    /// More origins allowed to read the stream, e.g. `http://*.cell.factory:*` (glob).
    #[arg(long = "allow-origin", requires = "serve_web")]
    pub allow_origins: Vec<String>,
}

/// The served page (it stops when dropped).
pub struct WebViewer {
    /// Address to open in a browser: the page with the stream's address.
    pub url: String,
    _page: WebViewerServer,
}

impl WebArgs {
    /// Starts both servers, or returns `None` without `--serve-web`: the page, and the
    /// stream's sink for the recording (dropping the recording stops the stream's server).
    pub fn start(&self) -> anyhow::Result<Option<(WebViewer, QueuedSink)>> {
        let Some(web) = self.serve_web else {
            return Ok(None);
        };
        if web.is_ipv6() {
            anyhow::bail!("--serve-web {web}: rerun's servers take an IPv4 address");
        }
        if web.port() == self.grpc_port {
            anyhow::bail!("--serve-web and --grpc-port both name port {}", web.port());
        }
        let memory_limit = rerun::MemoryLimit::parse(&self.memory_limit)
            .map_err(|e| anyhow::anyhow!("--memory-limit: {e}"))?;
        let host = self.web_host.clone().unwrap_or_else(|| host_name(web.ip()));
        let origin = format!("http://{host}:{}", web.port());
        let stream = SocketAddr::new(web.ip(), self.grpc_port);
        // rerun's gRPC server binds on its own thread and only logs a failure: check first,
        // and after starting it, that it answers.
        TcpListener::bind(stream).map_err(|e| anyhow::anyhow!("stream port {stream}: {e}"))?;
        let page = rerun::serve_web_viewer(WebViewerConfig {
            bind_ip: web.ip().to_string(),
            web_port: web.port().into(),
            open_browser: false,
            ..Default::default()
        })
        .map_err(|e| anyhow::anyhow!("web viewer at {web}: {e}"))?;
        let options = rerun::ServerOptions {
            memory_limit,
            cors_allowed_origins: [origin.clone()]
                .into_iter()
                .chain(self.allow_origins.iter().cloned())
                .collect(),
            ..Default::default()
        };
        let sink = GrpcServerSink::new(&web.ip().to_string(), self.grpc_port, options)?;
        await_listening(stream, Duration::from_secs(2))
            .context("the stream's server does not answer")?;
        let stream_url = format!("rerun+http://{host}:{}/proxy", self.grpc_port);
        let url = format!("{origin}/?url={}", percent_encode(&stream_url));
        Ok(Some((
            WebViewer { url, _page: page },
            QueuedSink::new(sink)?,
        )))
    }
}

/// The stream's sink behind a queue of its own. Rerun's gRPC server waits for its slowest
/// client (back-pressure: a browser that draws slowly, e.g. without a GPU, holds up the
/// sender), and that must not hold up the bridge, a file saved beside it or the Zenoh queue.
/// Temporal recording data beyond [`STREAM_QUEUE`] queued chunks is dropped from the stream
/// and counted (the file keeps it); everything else (store info, static data, the blueprint
/// and its activation) is always queued, never waited for.
pub struct QueuedSink {
    tx: Option<Sender<Queued>>,
    counts: Arc<Counts>,
    /// Temporal data chunks dropped from the stream.
    pub dropped: Arc<AtomicU64>,
    sender: Option<std::thread::JoinHandle<()>>,
    inner: Arc<GrpcServerSink>,
}

/// A message in the queue, and whether it may be dropped.
type Queued = (LogMsg, bool);

/// What the queue holds, shared with its sender thread.
#[derive(Default)]
struct Counts {
    /// Messages queued or being sent.
    in_flight: AtomicU64,
    /// Of those, temporal data chunks.
    temporal: AtomicU64,
    /// Set at the end: the sender discards what is still queued.
    closing: AtomicBool,
}

impl QueuedSink {
    fn new(inner: GrpcServerSink) -> anyhow::Result<Self> {
        let (tx, rx) = mpsc::channel::<Queued>();
        let inner = Arc::new(inner);
        let counts = Arc::new(Counts::default());
        let sender = {
            let (inner, counts) = (inner.clone(), counts.clone());
            std::thread::Builder::new()
                .name("web-stream".into())
                .spawn(move || {
                    for (msg, temporal) in rx {
                        if !counts.closing.load(Ordering::Relaxed) {
                            inner.send(msg);
                        }
                        if temporal {
                            counts.temporal.fetch_sub(1, Ordering::Relaxed);
                        }
                        counts.in_flight.fetch_sub(1, Ordering::Relaxed);
                    }
                })?
        };
        Ok(QueuedSink {
            tx: Some(tx),
            counts,
            dropped: Arc::default(),
            sender: Some(sender),
            inner,
        })
    }
}

/// A chunk of the recording's temporal data (one that a browser can do without), as
/// opposed to store info, static data and the blueprint.
fn is_temporal(msg: &LogMsg) -> bool {
    match msg {
        LogMsg::ArrowMsg(store, arrow) => {
            store.kind() == rerun::StoreKind::Recording
                && re_sorbet::is_static_chunk(&arrow.batch) == Some(false)
        }
        _ => false,
    }
}

impl LogSink for QueuedSink {
    fn send(&self, msg: LogMsg) {
        let Some(tx) = &self.tx else { return };
        let temporal = is_temporal(&msg);
        if temporal && self.counts.temporal.load(Ordering::Relaxed) >= STREAM_QUEUE {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        self.counts.in_flight.fetch_add(1, Ordering::Relaxed);
        if temporal {
            self.counts.temporal.fetch_add(1, Ordering::Relaxed);
        }
        if tx.send((msg, temporal)).is_err() {
            // The sender thread is gone: nothing reaches the stream any more.
            self.counts.in_flight.fetch_sub(1, Ordering::Relaxed);
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Waits for the queue and rerun's sink, at most [`STREAM_FLUSH`] whatever `timeout` says
    /// (rerun passes `Duration::MAX` at the end). A browser that stops reading is not the
    /// recording's failure: what it has not taken is left to it, with a warning.
    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        if !self.drain(timeout.min(STREAM_FLUSH)) {
            tracing::warn!(
                queued = self.counts.in_flight.load(Ordering::Relaxed),
                "web stream not flushed: a browser reads slowly or not at all"
            );
        }
        Ok(())
    }

    fn default_batcher_config(&self) -> ChunkBatcherConfig {
        self.inner.default_batcher_config()
    }
}

impl QueuedSink {
    /// Waits up to `timeout` for the queue and rerun's sink to be empty; whether they were.
    fn drain(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let sender_alive = || self.sender.as_ref().is_some_and(|t| !t.is_finished());
        while self.counts.in_flight.load(Ordering::Relaxed) > 0 && sender_alive() {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let rest = deadline.saturating_duration_since(Instant::now());
        self.inner.flush_blocking(rest).is_ok()
    }
}

impl Drop for QueuedSink {
    /// Gives the queue [`STREAM_FLUSH`] to drain, then discards the rest; the sender thread
    /// is left to end on its own if a stalled browser holds it in rerun's sink.
    fn drop(&mut self) {
        let drained = self.drain(STREAM_FLUSH);
        self.counts.closing.store(true, Ordering::Relaxed);
        drop(self.tx.take());
        if let Some(sender) = self.sender.take() {
            let deadline = Instant::now() + STREAM_FLUSH;
            while !sender.is_finished() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(5));
            }
            if sender.is_finished() {
                let _ = sender.join();
            }
        }
        if !drained {
            // Rerun's sink flushes without a limit when dropped, and a stalled browser would
            // hold that forever: leave it to the end of the process.
            std::mem::forget(Arc::clone(&self.inner));
        }
    }
}

/// The name browsers reach `ip` by: itself, or for the unspecified address this host's name.
fn host_name(ip: IpAddr) -> String {
    if !ip.is_unspecified() {
        return ip.to_string();
    }
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into())
}

/// Percent-encodes every byte but ASCII letters and digits (what rerun's own links do).
fn percent_encode(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' => char::from(b).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stream_address_is_encoded_as_rerun_encodes_it() {
        assert_eq!(
            percent_encode("rerun+http://cell-3:9876/proxy"),
            "rerun%2Bhttp%3A%2F%2Fcell%2D3%3A9876%2Fproxy"
        );
    }

    #[test]
    fn the_default_ports_are_rerun_s() {
        let web: SocketAddr = DEFAULT_WEB_ADDR.parse().unwrap();
        assert_eq!(
            web.port(),
            re_web_viewer_server::DEFAULT_WEB_VIEWER_SERVER_PORT
        );
    }

    #[test]
    fn a_specific_address_is_its_own_host_name() {
        assert_eq!(host_name("10.0.0.9".parse().unwrap()), "10.0.0.9");
        assert!(!host_name("0.0.0.0".parse().unwrap()).is_empty());
    }
}
