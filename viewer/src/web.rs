//! Serving rerun's web viewer and the live stream to browsers (`--serve-web`).
//!
//! Two servers, both from the rerun crate (the same version as the SDK): an HTTP server with
//! the viewer's page and Wasm (built into the binary), and rerun's gRPC server that holds the
//! stream. The gRPC server keeps the history within `--memory-limit` (oldest data dropped
//! first, static data — the arms' geometry, the blueprint — never), so a browser that opens
//! the page late still receives the run from its first state. The page's address carries the
//! stream's address (`?url=rerun+http://HOST:PORT/proxy`); the viewer logs it and reports it
//! in its info as `web_viewer_url`.
//!
//! Browsers load the stream cross-origin (page on the web port, stream on the gRPC port), so
//! the page's origin `http://HOST:WEB_PORT` is added to the stream's CORS origins; rerun
//! itself allows only localhost, 127.0.0.1 and rerun.io. Neither server authenticates: both
//! are read-only views of the cell, bound where `--serve-web` says (see docs/viewer.md).

use std::net::{IpAddr, SocketAddr, TcpListener};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::time::{Duration, Instant};

use re_web_viewer_server::WebViewerServer;
use rerun::grpc_server::GrpcServerSink;
use rerun::log::{ChunkBatcherConfig, LogMsg};
use rerun::sink::{LogSink, SinkFlushError};
use rerun::web_viewer::WebViewerConfig;

/// Address of `--serve-web` when given without a value: every interface, rerun's web port.
pub const DEFAULT_WEB_ADDR: &str = "0.0.0.0:9090";
/// Port of the stream the page reads: rerun's default gRPC port.
pub const DEFAULT_GRPC_PORT: u16 = 9876;
/// History kept for late browsers by default.
pub const DEFAULT_MEMORY_LIMIT: &str = "1GB";
/// Messages (chunks of up to 250 rows) queued for the stream before data is dropped from it.
const STREAM_QUEUE: usize = 20_000;

/// Command-line options of the served web viewer.
#[derive(clap::Args, Debug, Clone)]
pub struct WebArgs {
    /// Serve rerun's web viewer and the live stream at this address (ADDR:PORT; alone:
    /// 0.0.0.0:9090). Can be combined with --save.
    #[arg(long = "serve-web", value_name = "ADDR:PORT", num_args = 0..=1,
          default_missing_value = DEFAULT_WEB_ADDR)]
    pub serve_web: Option<SocketAddr>,
    /// Port of the stream the served page reads (same interface as --serve-web).
    #[arg(long, default_value_t = DEFAULT_GRPC_PORT)]
    pub grpc_port: u16,
    /// History kept for browsers that open the page late, in rerun's syntax ("512MB", "10%");
    /// the oldest data goes first, the static scene never.
    #[arg(long, default_value = DEFAULT_MEMORY_LIMIT)]
    pub memory_limit: String,
    /// Host name the browsers use to reach this host, in the page's address and the stream's
    /// allowed origins (default: the address of --serve-web, or this host's name for 0.0.0.0).
    #[arg(long)]
    pub web_host: Option<String>,
    /// More origins allowed to read the stream, e.g. `http://*.cell.factory:*` (glob).
    #[arg(long = "allow-origin")]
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
        let memory_limit = rerun::MemoryLimit::parse(&self.memory_limit)
            .map_err(|e| anyhow::anyhow!("--memory-limit: {e}"))?;
        let host = self.web_host.clone().unwrap_or_else(|| host_name(web.ip()));
        let origin = format!("http://{host}:{}", web.port());
        let stream = SocketAddr::new(web.ip(), self.grpc_port);
        // rerun's gRPC server binds on its own thread and only logs a failure: check first.
        TcpListener::bind(stream).map_err(|e| anyhow::anyhow!("stream port {stream}: {e}"))?;
        let options = rerun::ServerOptions {
            memory_limit,
            cors_allowed_origins: [origin.clone()]
                .into_iter()
                .chain(self.allow_origins.iter().cloned())
                .collect(),
            ..Default::default()
        };
        let sink = GrpcServerSink::new(&web.ip().to_string(), self.grpc_port, options)?;
        let page = rerun::serve_web_viewer(WebViewerConfig {
            bind_ip: web.ip().to_string(),
            web_port: web.port().into(),
            open_browser: false,
            ..Default::default()
        })
        .map_err(|e| anyhow::anyhow!("web viewer at {web}: {e}"))?;
        let stream_url = format!("rerun+http://{host}:{}/proxy", self.grpc_port);
        let url = format!("{origin}/?url={}", percent_encode(&stream_url));
        Ok(Some((
            WebViewer { url, _page: page },
            QueuedSink::new(sink),
        )))
    }
}

/// The stream's sink behind a queue of its own. Rerun's gRPC server waits for its slowest
/// client (back-pressure: a browser that draws slowly, e.g. without a GPU, holds up the
/// sender), and that must not hold up the bridge, a file saved beside it or the Zenoh queue.
/// When the queue is full, data chunks are dropped from the stream and counted (the file
/// keeps them); other messages (store info, blueprint activation) always go through.
pub struct QueuedSink {
    tx: Option<SyncSender<LogMsg>>,
    /// Messages queued or being sent.
    in_flight: Arc<AtomicU64>,
    /// Data chunks dropped from the stream.
    pub dropped: Arc<AtomicU64>,
    sender: Option<std::thread::JoinHandle<()>>,
    inner: Arc<GrpcServerSink>,
}

impl QueuedSink {
    fn new(inner: GrpcServerSink) -> Self {
        let (tx, rx) = mpsc::sync_channel::<LogMsg>(STREAM_QUEUE);
        let inner = Arc::new(inner);
        let in_flight = Arc::new(AtomicU64::new(0));
        let sender = {
            let (inner, in_flight) = (inner.clone(), in_flight.clone());
            std::thread::Builder::new()
                .name("web-stream".into())
                .spawn(move || {
                    for msg in rx {
                        inner.send(msg);
                        in_flight.fetch_sub(1, Ordering::Relaxed);
                    }
                })
                .ok()
        };
        QueuedSink {
            tx: Some(tx),
            in_flight,
            dropped: Arc::default(),
            sender,
            inner,
        }
    }
}

impl LogSink for QueuedSink {
    fn send(&self, msg: LogMsg) {
        let Some(tx) = &self.tx else { return };
        self.in_flight.fetch_add(1, Ordering::Relaxed);
        let sent = if matches!(msg, LogMsg::ArrowMsg(..)) {
            tx.try_send(msg)
                .map_err(|e| matches!(e, TrySendError::Full(_)))
        } else {
            tx.send(msg).map_err(|_| false)
        };
        if let Err(full) = sent {
            self.in_flight.fetch_sub(1, Ordering::Relaxed);
            if full {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        let deadline = Instant::now() + timeout;
        while self.in_flight.load(Ordering::Relaxed) > 0 {
            if Instant::now() >= deadline {
                return Err(SinkFlushError::Timeout);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        self.inner
            .flush_blocking(deadline.saturating_duration_since(Instant::now()))
    }

    fn default_batcher_config(&self) -> ChunkBatcherConfig {
        self.inner.default_batcher_config()
    }
}

impl Drop for QueuedSink {
    fn drop(&mut self) {
        drop(self.tx.take()); // the sender thread sends what is queued, then ends
        if let Some(sender) = self.sender.take() {
            let _ = sender.join();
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
    fn a_specific_address_is_its_own_host_name() {
        assert_eq!(host_name("10.0.0.9".parse().unwrap()), "10.0.0.9");
        assert!(!host_name("0.0.0.0".parse().unwrap()).is_empty());
    }
}
