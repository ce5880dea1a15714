//! `octotwin bench --web-load`: a lockstep cell whose viewer serves the web viewer, its loop
//! period without and with browsers' worth of stream clients, what the viewer dropped and
//! what each client received.
//!
//! The clients are `octotwin-stream-load`: each makes the stream call a browser's viewer
//! makes and counts the bytes, without decoding or rendering, so the load measured is the
//! serving host's (a browser on the same 2 cores would also take CPU to draw).

use std::io::{BufRead as _, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use octotwin_core::Component;
use octotwin_core::bench::{StreamCounts, StreamLoadLine};
use octotwin_core::msg::{TwinInfo, ViewerInfo};
use octotwin_core::process::{ChildLog, free_loopback_port, sibling_binary, spawn_local};
use octotwin_core::tasks::TaskKind;

use super::measure::{Table, info_of, open, run_task};

/// Rounds per setup, alternated (without, with, without, …) so that a drift of the host's
/// speed falls on both.
const ROUNDS: usize = 5;

/// One B-shape run on a fresh cell with a served viewer.
struct Round {
    /// The twin's median loop period, µs.
    period_us: f64,
    /// Wall time and simulated time of the run, s.
    wall: f64,
    simulated: f64,
    /// States the viewer logged, messages its queue dropped, chunks the stream dropped.
    states: u64,
    dropped: u64,
    stream_dropped: u64,
    /// Per client: bytes and messages received during the run.
    clients: Vec<(f64, f64)>,
}

/// Measures `clients` stream clients against none and adds the rows to `t`.
pub(super) fn measure(dir: &Path, t: &mut Table, clients: usize) -> anyhow::Result<()> {
    let (mut alone, mut loaded) = (Vec::new(), Vec::new());
    for r in 0..ROUNDS {
        alone.push(round(dir, r, 0)?);
        loaded.push(round(dir, r, clients)?);
    }
    let median = |rounds: &[Round], v: &dyn Fn(&Round) -> f64| {
        let mut x: Vec<f64> = rounds.iter().map(v).collect();
        x.sort_by(f64::total_cmp);
        x[x.len() / 2]
    };
    let p0 = median(&alone, &|r| r.period_us);
    let p1 = median(&loaded, &|r| r.period_us);
    t.row(
        "lockstep period, viewer serving the web, no client",
        format!("{p0:.0} µs"),
        &format!("B-shape, median of {ROUNDS} fresh cells"),
    );
    t.row(
        &format!("lockstep period, viewer serving {clients} stream clients"),
        format!("{p1:.0} µs ({:+.1} %)", (p1 / p0 - 1.0) * 100.0),
        "goal at most 5 % slower than with no client; rounds alternated with the row above",
    );
    let lost = |r: &Round| r.dropped + r.stream_dropped;
    t.row(
        &format!("viewer messages dropped with {clients} stream clients"),
        format!(
            "{} queue + {} stream (of {} states)",
            loaded.iter().map(|r| r.dropped).sum::<u64>(),
            loaded.iter().map(|r| r.stream_dropped).sum::<u64>(),
            loaded.iter().map(|r| r.states).sum::<u64>()
        ),
        &format!(
            "goal 0; without clients {}; every client received the same messages: {}",
            alone.iter().map(lost).sum::<u64>(),
            loaded
                .iter()
                .all(|r| r.clients.windows(2).all(|w| w[0].1 == w[1].1))
        ),
    );
    let per_client = |r: &Round| r.clients.iter().map(|c| c.0).sum::<f64>() / clients as f64;
    t.row(
        "stream bandwidth per client, lockstep B-shape",
        format!(
            "{:.2} MB/s ({:.2} MB per simulated s)",
            median(&loaded, &|r| per_client(r) / r.wall) / 1e6,
            median(&loaded, &|r| per_client(r) / r.simulated) / 1e6
        ),
        "encoded messages received during the run; in real time the second figure is the \
         rate",
    );
    Ok(())
}

/// Starts a cell with a served viewer and `clients` stream clients, runs the B-shape.
fn round(dir: &Path, index: usize, clients: usize) -> anyhow::Result<Round> {
    let cell = format!("benchweb{}x{index}x{clients}", std::process::id());
    let grpc = free_loopback_port()?.to_string();
    let viewer = vec![
        "--serve-web".into(),
        format!("127.0.0.1:{}", free_loopback_port()?),
        "--grpc-port".into(),
        grpc.clone(),
    ];
    let local = spawn_local(
        &cell,
        &[
            ("octotwin-twin", vec![]),
            ("octotwin-controller", vec![]),
            ("octotwin-viewer", viewer),
        ],
        dir,
        ChildLog::Silent,
    )?;
    let (session, keys) = open(&cell, &local)?;
    let client = octotwin_core::client::CellClient {
        session: &session,
        keys: &keys,
    };
    client.wait_for(Component::Viewer, Duration::from_secs(60))?;
    let mut load = (clients > 0)
        .then(|| StreamLoad::start(&grpc, clients))
        .transpose()?;
    let started = Instant::now();
    let simulated = run_task(&session, &keys, TaskKind::BShape, 1)?.achieved_p_tot;
    let wall = started.elapsed().as_secs_f64();
    let twin: TwinInfo = info_of(&session, &keys, Component::Twin)?;
    // Answered after every message queued before it: the viewer has logged the run.
    let viewer: ViewerInfo = info_of(&session, &keys, Component::Viewer)?;
    let received = match load.as_mut() {
        Some(l) => l.finish()?,
        None => Vec::new(),
    };
    Ok(Round {
        period_us: twin.stats.period_p50_us,
        wall,
        simulated,
        states: viewer.stats.states,
        dropped: viewer.stats.dropped,
        stream_dropped: viewer
            .web_stream_dropped
            .ok_or(anyhow::anyhow!("the viewer serves no stream"))?,
        clients: received,
    })
}

/// The output lines of `octotwin-stream-load`.
type Lines = std::io::Lines<BufReader<std::process::ChildStdout>>;

/// A running `octotwin-stream-load`.
struct StreamLoad {
    child: octotwin_core::process::ChildGuard,
    lines: Lines,
    ready: Vec<StreamCounts>,
}

impl StreamLoad {
    /// Starts `clients` clients of the stream on port `grpc` and waits until each has data.
    fn start(grpc: &str, clients: usize) -> anyhow::Result<StreamLoad> {
        let mut child = octotwin_core::process::ChildGuard(
            Command::new(sibling_binary("octotwin-stream-load")?)
                .args(["--origin", &format!("http://127.0.0.1:{grpc}")])
                .args(["--clients", &clients.to_string()])
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .spawn()?,
        );
        let stdout = child.0.stdout.take().ok_or(anyhow::anyhow!("no stdout"))?;
        let mut lines = BufReader::new(stdout).lines();
        let StreamLoadLine::Ready(ready) = Self::line(&mut lines)? else {
            anyhow::bail!("the stream clients stopped before all had data");
        };
        Ok(StreamLoad {
            child,
            lines,
            ready,
        })
    }

    /// Lets the stream drain, stops the clients; per client (bytes, messages) since ready.
    fn finish(&mut self) -> anyhow::Result<Vec<(f64, f64)>> {
        std::thread::sleep(Duration::from_millis(500));
        drop(self.child.0.stdin.take());
        let StreamLoadLine::Done(done) = Self::line(&mut self.lines)? else {
            anyhow::bail!("the stream clients printed a second ready line");
        };
        let _ = self.child.0.wait();
        let since = |d: u64, r: u64| d.saturating_sub(r) as f64;
        Ok(done
            .iter()
            .zip(&self.ready)
            .map(|(d, r)| (since(d.bytes, r.bytes), since(d.messages, r.messages)))
            .collect())
    }

    /// The next output line.
    fn line(lines: &mut Lines) -> anyhow::Result<StreamLoadLine> {
        let line = lines
            .next()
            .ok_or(anyhow::anyhow!("the stream clients stopped"))??;
        serde_json::from_str(&line)
            .map_err(|e| anyhow::anyhow!("stream clients printed {line}: {e}"))
    }
}
