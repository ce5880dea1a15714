//! `octotwin-stream-load`: `--clients` readers of a served viewer's stream, the load that as
//! many browsers put on it, for `octotwin bench --web-load`.
//!
//! Each client makes the call a browser's viewer makes (rerun's message proxy,
//! `ReadMessages`) and counts the messages and their encoded bytes; unlike a browser it does
//! not decode or render them, so the measured cost is the serving host's alone. When every
//! client has received its first message it prints a `ready` line; when its standard input
//! closes, a `done` line (`octotwin_core::bench::StreamLoadLine`), and exits.

use std::io::Read as _;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use octotwin_core::bench::{StreamCounts, StreamLoadLine};
use prost::Message as _;
use re_protos::sdk_comms::v1alpha1::ReadMessagesRequest;
use re_protos::sdk_comms::v1alpha1::message_proxy_service_client::MessageProxyServiceClient;

/// Readers of a served viewer's stream that count what they receive.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    /// The stream's origin, e.g. `http://127.0.0.1:9876` (the viewer's `--grpc-port`).
    #[arg(long)]
    origin: String,
    /// Concurrent clients.
    #[arg(long, default_value_t = 5)]
    clients: usize,
    /// Give up if a client has no first message within this many seconds.
    #[arg(long, default_value_t = 30.0)]
    connect_timeout: f64,
}

/// What one client received so far.
#[derive(Default)]
struct Counts {
    messages: AtomicU64,
    bytes: AtomicU64,
}

impl Counts {
    fn now(&self) -> StreamCounts {
        StreamCounts {
            messages: self.messages.load(Ordering::Relaxed),
            bytes: self.bytes.load(Ordering::Relaxed),
        }
    }
}

/// Reads the stream at `origin` into `counts` until it ends.
async fn read(origin: String, counts: Arc<Counts>) -> anyhow::Result<()> {
    let channel = tonic::transport::Endpoint::new(origin)?.connect().await?;
    let mut client = MessageProxyServiceClient::new(channel).max_decoding_message_size(usize::MAX);
    let mut stream = client
        .read_messages(ReadMessagesRequest {})
        .await?
        .into_inner();
    while let Some(response) = stream.message().await? {
        counts
            .bytes
            .fetch_add(response.encoded_len() as u64, Ordering::Relaxed);
        counts.messages.fetch_add(1, Ordering::Relaxed);
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    anyhow::ensure!(cli.clients > 0, "--clients must be at least 1");
    // One worker: the clients' own CPU stays small beside the host they load.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let counts: Vec<Arc<Counts>> = (0..cli.clients).map(|_| Arc::default()).collect();
    for c in &counts {
        let (origin, c) = (cli.origin.clone(), c.clone());
        runtime.spawn(async move {
            if let Err(e) = read(origin, c).await {
                eprintln!("stream client: {e:#}");
            }
        });
    }
    let deadline = Instant::now() + Duration::from_secs_f64(cli.connect_timeout);
    while counts
        .iter()
        .any(|c| c.messages.load(Ordering::Relaxed) == 0)
    {
        anyhow::ensure!(Instant::now() < deadline, "a client received nothing");
        std::thread::sleep(Duration::from_millis(20));
    }
    let all = |counts: &[Arc<Counts>]| counts.iter().map(|c| c.now()).collect::<Vec<_>>();
    println!(
        "{}",
        serde_json::to_string(&StreamLoadLine::Ready(all(&counts)))?
    );
    let _ = std::io::stdin().read_to_end(&mut Vec::new());
    println!(
        "{}",
        serde_json::to_string(&StreamLoadLine::Done(all(&counts)))?
    );
    Ok(())
}
