//! `octotwin bench`: loop latency against Zenoh's own round trip, real-time jitter, physics
//! speed, end-to-end optimisation time and scaling, measured in one run on this host and
//! printed as one Markdown table. Every process is started here on private loopback ports.

use std::path::Path;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use octotwin_core::bench::{EmbeddedBench, PhysicsBench};
use octotwin_core::msg::{JointState, StateFlags, TwinInfo, TwinStats};
use octotwin_core::process::{ChildGuard, LocalCell, LocalLink, sibling_binary};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::TaskKind;
use octotwin_core::{Component, JOINTS, Message};
use serde_json::Value;

use super::measure::{Table, cell_of, info_of, open, quantiles, run_task};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

/// Options of the bench (`octotwin bench`).
#[derive(clap::Args, Debug)]
pub struct BenchOptions {
    /// Duration of the real-time run, s (also of the recording's real-time cell).
    #[arg(long, default_value_t = 60.0)]
    pub realtime_secs: f64,
    /// Round trips of the bare Zenoh ping-pong.
    #[arg(long, default_value_t = 5000)]
    pub pings: usize,
    /// Measure only real time (without and with the real-time measures), then stop.
    #[arg(long)]
    pub realtime_only: bool,
    /// Soak: real time for this many seconds per setup (default scheduler, real-time
    /// measures over TCP, over unix sockets, pinned) beside `--load` busy processes.
    #[arg(long, value_name = "SECONDS")]
    pub soak: Option<f64>,
    /// Busy processes beside the soak (each keeps a CPU and its memory bus busy).
    #[arg(long, default_value_t = 2, requires = "soak")]
    pub load: usize,
    /// Measure only the served web viewer under load (a lockstep cell without and with
    /// `--web-clients` stream clients), then stop.
    #[arg(long, conflicts_with_all = ["realtime_only", "soak"])]
    pub web_load: bool,
    /// Stream clients of the web-load measurement.
    #[arg(long, default_value_t = 5)]
    pub web_clients: usize,
    /// Measure only the embedded evaluation (`octotwin-optimizer bench`: one run, one and
    /// two cells, robust optimisations), then stop.
    #[arg(long, conflicts_with_all = ["realtime_only", "soak", "web_load"])]
    pub embedded: bool,
    /// Measure only the evaluation workers (one and two `octotwin-optimizer worker`s on
    /// this host, and the projection for several hosts), then stop.
    #[arg(long, conflicts_with_all = ["realtime_only", "soak", "web_load", "embedded"])]
    pub workers: bool,
    /// Measure only the router rows (1, 4 and 16 lockstep cells behind one `octotwin
    /// router` against peer to peer, and the router's CPU per cell), then stop.
    #[arg(long, conflicts_with_all = ["realtime_only", "soak", "web_load", "embedded", "workers"])]
    pub routers: bool,
    /// Measure only the lockstep rows (round trips and a lockstep run, default and
    /// low-latency transport), then stop.
    #[arg(long, conflicts_with_all = ["realtime_only", "soak", "web_load", "embedded"])]
    pub lockstep_only: bool,
    /// Measure only the identification (`octotwin-identify` from one to three recorded
    /// excitation runs), then stop.
    #[arg(long, conflicts_with_all = ["realtime_only", "soak", "web_load", "embedded", "lockstep_only"])]
    pub identification: bool,
    /// Measure only the MCAP recording (`octotwin-viewer --save-mcap`: the size of 60 s of a
    /// real-time cell beside its `.rrd`, and the lockstep period with and without it), then
    /// stop.
    #[arg(long, conflicts_with_all = ["realtime_only", "soak", "web_load", "embedded", "lockstep_only", "identification"])]
    pub recording: bool,
    /// Measure only the ROS 2 bridge's cost (the lockstep period without and with
    /// `octotwin-ros2`, its state → `/joint_states` time in real time), then stop.
    #[arg(long, conflicts_with_all = ["realtime_only", "soak", "web_load", "embedded", "lockstep_only", "identification"])]
    pub ros2: bool,
    /// Lockstep rounds of the ROS 2 bridge's cost, each a fresh cell without and one with
    /// the bridge (fewer for a quick look: `--ros2 --ros2-rounds 1`).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub ros2_rounds: u64,
}

fn twin_stats(session: &Session, keys: &octotwin_core::Keys) -> anyhow::Result<TwinStats> {
    Ok(info_of::<TwinInfo>(session, keys, Component::Twin)?.stats)
}

/// `octotwin echo`: answers every ping with the same bytes from the callback.
pub fn echo(cell: &str, listen: &str, low_latency: bool) -> anyhow::Result<()> {
    let mut args = ZenohArgs::endpoints(cell, &[listen.to_string()], &[]);
    args.low_latency = low_latency;
    let session = args.open(Component::Launcher)?;
    let keys = args.keys()?;
    let pong = session
        .declare_publisher(keys.bench("pong"))
        .express(true)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let _sub = session
        .declare_subscriber(keys.bench("ping"))
        .callback(move |s| {
            let _ = pong.put(s.payload().clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    loop {
        std::thread::park();
    }
}

/// Bare Zenoh round trip between two processes with the loop's payload, session settings
/// and API style (callback into a channel, blocking receive; express, RealTime, Block).
fn ping_pong(
    dir: &Path,
    pings: usize,
    low_latency: bool,
    link: LocalLink,
) -> anyhow::Result<(f64, f64)> {
    let cell = format!("benchping{}", std::process::id());
    let endpoint = link.endpoint(&cell, 0, dir)?;
    let _echo = ChildGuard(
        std::process::Command::new(sibling_binary("octotwin")?)
            .args(["echo", "--cell", &cell, "--listen", &endpoint])
            .args(low_latency.then_some("--low-latency"))
            .current_dir(dir)
            .stderr(std::process::Stdio::null())
            .spawn()?,
    );
    let mut args = ZenohArgs::endpoints(&cell, &[], &[endpoint]);
    args.low_latency = low_latency;
    let session = args.open(Component::Launcher)?;
    let keys = args.keys()?;
    let (tx, rx) = mpsc::channel();
    let _sub = session
        .declare_subscriber(keys.bench("pong"))
        .callback(move |s| {
            let _ = tx.send(s.payload().to_bytes().len());
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let ping = session
        .declare_publisher(keys.bench("ping"))
        .express(true)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let payload = JointState {
        schema: JointState::VERSION,
        step: 123_456,
        sim_time: 123.456,
        q: [0.1; JOINTS],
        qd: [0.2; JOINTS],
        current: [0.3; JOINTS],
        torque: [0.4; JOINTS],
        flags: StateFlags::ENABLED,
    }
    .encode();
    // Wait until the echo answers.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        ping.put(payload.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if rx.recv_timeout(Duration::from_millis(100)).is_ok() {
            break;
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "the echo process does not answer"
        );
    }
    while rx.try_recv().is_ok() {}
    let mut rtt = Vec::with_capacity(pings);
    for _ in 0..pings {
        let t = Instant::now();
        ping.put(payload.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        rx.recv_timeout(Duration::from_secs(1))?;
        rtt.push(t.elapsed().as_secs_f64() * 1e6);
    }
    Ok(quantiles(rtt))
}

/// Runs the whole bench and prints the table.
pub fn bench(options: &BenchOptions) -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("octotwin-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut t = Table::default();
    println!("| measurement | median / value | note |");
    println!("|---|---|---|");
    measure_all(&dir, &mut t, options)?;
    // Kept when a measurement failed, for its processes' files.
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// The measurements `options` ask for, in the table's order.
fn measure_all(dir: &Path, t: &mut Table, options: &BenchOptions) -> anyhow::Result<()> {
    if let Some(secs) = options.soak {
        return super::realtime_bench::soak(dir, t, secs, options.load);
    }
    if options.web_load {
        return super::web_load::measure(dir, t, options.web_clients);
    }
    if options.embedded {
        return embedded(t);
    }
    if options.workers {
        return super::workers_bench::measure(dir, t);
    }
    if options.routers {
        return super::router_bench::measure(dir, t);
    }
    if options.identification {
        return super::ident_bench::measure(dir, t);
    }
    if options.recording {
        return super::recording_bench::measure(dir, t, options.realtime_secs);
    }
    if options.ros2 {
        return super::ros2_bench::measure(dir, t, options.ros2_rounds);
    }
    if !options.realtime_only {
        for low_latency in [false, true] {
            lockstep(dir, t, options.pings, low_latency)?;
        }
        if options.lockstep_only {
            return Ok(());
        }
    }
    // Real time at 1 kHz across processes, without and with the real-time measures.
    for setup in super::realtime_bench::Setup::standard() {
        super::realtime_bench::measure(dir, t, options.realtime_secs, &setup, false)?;
    }
    if options.realtime_only {
        return Ok(());
    }
    physics(t)?;
    optimisation(dir, t)?;
    embedded(t)?;
    super::workers_bench::measure(dir, t)?;
    super::ident_bench::measure(dir, t)?;
    super::recording_bench::measure(dir, t, options.realtime_secs)?;
    scaling(dir, t)?;
    super::router_bench::measure(dir, t)?;
    super::web_load::measure(dir, t, options.web_clients)?;
    super::ros2_bench::measure(dir, t, options.ros2_rounds)
}

/// Rounds of the lockstep measurement: round trip and lockstep run alternate, so that the
/// ratio compares the two under the same conditions (this host's round trip moves by a
/// third between runs).
const LOCKSTEP_ROUNDS: usize = 3;

/// Zenoh's round trip over TCP and a unix socket, and lockstep B-shape runs against it: the
/// TCP round trip and a run on a fresh cell alternate [`LOCKSTEP_ROUNDS`] times; medians.
fn lockstep(dir: &Path, t: &mut Table, pings: usize, low_latency: bool) -> anyhow::Result<()> {
    let mode = if low_latency {
        " (low-latency transport)"
    } else {
        ""
    };
    let per_round = (pings / LOCKSTEP_ROUNDS).max(1);
    let mut rounds = Vec::new();
    for round in 0..LOCKSTEP_ROUNDS {
        let rtt = ping_pong(dir, per_round, low_latency, LocalLink::Tcp)?;
        rounds.push((rtt, lockstep_run(dir, round, low_latency)?));
    }
    let median = |f: &dyn Fn(&Round) -> f64| quantiles(rounds.iter().map(f).collect()).0;
    let (rtt50, rtt99) = (median(&|r| r.0.0), median(&|r| r.0.1));
    t.row(
        &format!("Zenoh ping-pong round trip, 2 processes{mode}"),
        format!("{rtt50:.0} µs (p99 {rtt99:.0})"),
        "JointState payload, callback + blocking receive; median of the rounds",
    );
    let (unix50, unix99) = ping_pong(dir, per_round, low_latency, LocalLink::Unix)?;
    t.row(
        &format!("Zenoh ping-pong round trip over a unix socket{mode}"),
        format!("{unix50:.0} µs (p99 {unix99:.0})"),
        "same, unixsock-stream instead of TCP on 127.0.0.1",
    );
    let period = median(&|r| r.1.stats.period_p50_us);
    t.row(
        &format!("lockstep control period{mode}"),
        format!(
            "{period:.0} µs (p99 {:.0})",
            median(&|r| r.1.stats.period_p99_us)
        ),
        "state → controller → command → twin step → state, measured by the twin",
    );
    t.row(
        &format!("lockstep state → command latency{mode}"),
        format!(
            "{:.0} µs (p99 {:.0})",
            median(&|r| r.1.stats.latency_p50_us),
            median(&|r| r.1.stats.latency_p99_us)
        ),
        "",
    );
    let ratios: Vec<String> = rounds
        .iter()
        .map(|(rtt, run)| format!("{:.2}", run.stats.period_p50_us / rtt.0))
        .collect();
    t.row(
        &format!("ratio lockstep period / Zenoh round trip{mode}"),
        format!("{:.2}", period / rtt50),
        &format!("goal ≤ 1.25; per round {}", ratios.join(", ")),
    );
    t.row(
        &format!("lockstep speed-up over real time{mode}"),
        format!("{:.1}×", median(&|r| r.1.simulated / r.1.wall)),
        "B-shape, one run incl. reset",
    );
    Ok(())
}

/// One round of the lockstep measurement: the round trip (p50, p99 µs) and the run.
type Round = ((f64, f64), LockstepRun);

/// One lockstep B-shape run on a fresh cell.
struct LockstepRun {
    /// The twin's counters after the run.
    stats: TwinStats,
    /// Simulated and wall time of the run, s.
    simulated: f64,
    wall: f64,
}

fn lockstep_run(dir: &Path, round: usize, low_latency: bool) -> anyhow::Result<LockstepRun> {
    let cell = format!("benchlock{}{low_latency}{round}", std::process::id());
    let both: Vec<String> = low_latency
        .then(|| "--low-latency".to_string())
        .into_iter()
        .collect();
    let local = cell_of(dir, &cell, vec![], both, &[])?;
    let (session, keys) = open(&cell, &local)?;
    let started = Instant::now();
    let simulated = run_task(&session, &keys, TaskKind::BShape, 1)?.achieved_p_tot;
    let wall = started.elapsed().as_secs_f64();
    Ok(LockstepRun {
        stats: twin_stats(&session, &keys)?,
        simulated,
        wall,
    })
}

/// The twin's own physics and shadow-twin benchmark (`octotwin-twin bench`).
fn physics(t: &mut Table) -> anyhow::Result<()> {
    let out = std::process::Command::new(sibling_binary("octotwin-twin")?)
        .arg("bench")
        .output()?;
    let p: PhysicsBench = serde_json::from_slice(&out.stdout)?;
    t.row(
        "physics: forward dynamics, both arms",
        format!("{:.2} µs", p.forward_dynamics_ns / 1e3),
        "",
    );
    t.row(
        "physics: one substep",
        format!("{:.2} µs", p.substep_ns / 1e3),
        "goal ≤ 2 µs",
    );
    match &p.mujoco {
        Ok(m) => {
            // The bar: MuJoCo's faster loop (its native rollout also copies each state out).
            let best = m.rollout_step_ns.min(m.python_step_ns);
            t.row(
                &format!("MuJoCo {}: one mj_step of the same robot", m.version),
                format!("{:.2} µs", best / 1e3),
                &format!(
                    "native rollout {:.2} µs, Python loop {:.2} µs; the substep is {:.1}× faster; goal ≥ 5×",
                    m.rollout_step_ns / 1e3,
                    m.python_step_ns / 1e3,
                    best / p.substep_ns
                ),
            );
        }
        Err(why) => t.row(
            "MuJoCo: one mj_step of the same robot",
            format!("not measured: {why}"),
            "pip install mujoco",
        ),
    }
    t.row(
        "physics: one control period (10 substeps)",
        format!("{:.1} µs", p.period_ns / 1e3),
        "goal ≤ 25 µs",
    );
    t.row(
        "shadow twin: one period (prediction + observer)",
        format!("{:.1} µs", p.shadow_step_ns / 1e3),
        "goal ≤ 25 µs",
    );
    let d = &p.shadow_detection;
    let ms = |v: Option<f64>| v.map_or("none".into(), |v| format!("{v:.0}"));
    t.row(
        "shadow twin: collision detection delay (24 steps of 20 % peak torque)",
        format!(
            "{} ms (p90 {}, max {})",
            ms(d.delay_p50_ms),
            ms(d.delay_p90_ms),
            ms(d.delay_max_ms)
        ),
        &format!(
            "{} missed, {} misclassified; goal ≤ 20 ms",
            d.missed, d.wrong
        ),
    );
    Ok(())
}

/// End to end: optimise the B-shape (10 via points, both arms), then the optimiser's wall
/// time per run against via points.
fn optimisation(dir: &Path, t: &mut Table) -> anyhow::Result<()> {
    let cell = format!("benchopt{}", std::process::id());
    let local = cell_of(dir, &cell, vec![], vec![], &[])?;
    let (runs, wall, simulated) = optimise(dir, &cell, &local, None, 20)?;
    t.row(
        "full optimisation of the B-shape (model, ≤ 20 runs)",
        format!("{runs} runs, {wall:.1} s wall"),
        &format!(
            "{:.1}× faster than the {simulated:.1} s simulated; goal ≤ 15 s",
            simulated / wall
        ),
    );
    for n in [5, 10, 20, 40] {
        let path = dir.join(format!("path{n}.json"));
        std::fs::write(&path, wave_path(n).to_string())?;
        let (runs, wall, simulated) = optimise(dir, &cell, &local, Some(&path), 10)?;
        t.row(
            &format!("optimiser, {n} via points (paper, 10 runs)"),
            format!("{:.2} s wall per run", wall / runs as f64),
            &format!("{:.1} s simulated per run", simulated / runs as f64),
        );
    }
    Ok(())
}

/// The optimiser's embedded evaluation and robust plans (`octotwin-optimizer bench`).
fn embedded(t: &mut Table) -> anyhow::Result<()> {
    let out = std::process::Command::new(sibling_binary("octotwin-optimizer")?)
        .arg("bench")
        .output()?;
    anyhow::ensure!(
        out.status.success(),
        "octotwin-optimizer bench: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let e: EmbeddedBench = serde_json::from_slice(&out.stdout)?;
    t.row(
        "embedded cell: one B-shape run (safe start, direct calls, one thread)",
        format!("{:.0}× real time", e.run_simulated_s / e.run_wall_s),
        &format!(
            "{:.1} s simulated in {:.3} s (median of 5); goal ≥ 30×",
            e.run_simulated_s, e.run_wall_s
        ),
    );
    t.row(
        "embedded cell: the same run's physics alone (the twin's simulation on its commands)",
        format!("{:.0}× real time", e.run_simulated_s / e.run_physics_wall_s),
        &format!(
            "{:.3} s wall; the embedded run at {:.0} % of this limit; goal ≥ 80 %",
            e.run_physics_wall_s,
            100.0 * e.run_physics_wall_s / e.run_wall_s
        ),
    );
    let p = &e.period;
    let rest = p.embedded_ns - p.physics_ns - p.controller_ns - p.record_ns;
    t.row(
        "embedded cell: one period, physics + controller (of it the limit monitor) + record + rest",
        format!(
            "{:.1} = {:.1} + {:.1} ({:.2}) + {:.2} + {:.1} µs",
            p.embedded_ns / 1e3,
            p.physics_ns / 1e3,
            p.controller_ns / 1e3,
            p.monitor_ns / 1e3,
            p.record_ns / 1e3,
            rest / 1e3
        ),
        "each timed alone on what passed in the run; rest: the cell's calls between them",
    );
    let [one, two] = e.throughput;
    t.row(
        "embedded cells: two in parallel (two threads) over one",
        format!("{:.2}× the runs per second", two / one),
        &format!("{one:.2} and {two:.2} runs/s; goal ≥ 1.8×"),
    );
    for r in &e.robust {
        t.row(
            &format!(
                "robust B-shape optimisation, {} plants ({}, paper)",
                r.plants, r.spread
            ),
            format!("{} runs, {:.1} s wall", r.runs, r.wall_s),
            "goal ≤ 3 min",
        );
        t.row(
            &format!("price of robustness ({}): p_tot robust / nominal", r.spread),
            format!(
                "{:.3} s / {:.3} s = ×{:.3}",
                r.robust_p_tot,
                r.nominal_p_tot,
                r.robust_p_tot / r.nominal_p_tot
            ),
            "goal ≤ ×1.05 (identified spreads)",
        );
        t.row(
            &format!(
                "fresh plants ({}) over a limit: nominal plan, robust plan",
                r.spread
            ),
            format!(
                "{} and {} of {}",
                r.nominal_over, r.robust_over, r.fresh_plants
            ),
            "goal: robust 0",
        );
    }
    Ok(())
}

/// Loop period against cells sharing one Zenoh network.
fn scaling(dir: &Path, t: &mut Table) -> anyhow::Result<()> {
    for cells in [1usize, 2, 4, 8] {
        let mut locals = Vec::new();
        let mut first: Vec<String> = Vec::new();
        for c in 0..cells {
            let name = format!("benchscale{}x{c}", std::process::id());
            let local = cell_of(dir, &name, vec![], vec![], &first)?;
            if first.is_empty() {
                first = vec![local.endpoints[0].clone()];
            }
            locals.push((name, local));
        }
        let periods: Vec<f64> = std::thread::scope(|scope| {
            let handles: Vec<_> = locals
                .iter()
                .map(|(name, local)| {
                    scope.spawn(move || -> anyhow::Result<f64> {
                        let (session, keys) = open(name, local)?;
                        run_task(&session, &keys, TaskKind::PegInHole, 1)?;
                        Ok(twin_stats(&session, &keys)?.period_p50_us)
                    })
                })
                .collect();
            handles
                .into_iter()
                .filter_map(|h| h.join().ok().and_then(|r| r.ok()))
                .collect()
        });
        anyhow::ensure!(periods.len() == cells, "a cell failed in the scaling run");
        let mean = periods.iter().sum::<f64>() / cells as f64;
        t.row(
            &format!("lockstep period with {cells} cells running at once"),
            format!("{mean:.0} µs"),
            "median per twin, mean over cells",
        );
    }
    Ok(())
}

/// A joint-space path of `n` via points: each joint swings on its own phase.
fn wave_path(n: usize) -> Value {
    let via: Vec<Vec<f64>> = (0..n)
        .map(|k| {
            (0..JOINTS)
                .map(|j| {
                    0.4 * ((k as f64 * 0.9) + j as f64).sin() * if j % 4 == 1 { 0.5 } else { 1.0 }
                })
                .collect()
        })
        .collect();
    serde_json::json!({ "via": via })
}

/// Runs the optimiser binary against `local`; returns (runs, wall s, simulated s).
fn optimise(
    dir: &Path,
    cell: &str,
    local: &LocalCell,
    path: Option<&Path>,
    runs: u32,
) -> anyhow::Result<(usize, f64, f64)> {
    let journal = dir.join("bench-journal.jsonl");
    let mut cmd = std::process::Command::new(sibling_binary("octotwin-optimizer")?);
    cmd.args(["--cell", cell, "--max-runs", &runs.to_string(), "--journal"])
        .arg(&journal);
    match path {
        Some(p) => cmd.args(["--method", "paper", "--path"]).arg(p),
        None => cmd.args(["--method", "model", "--task", "b-shape"]),
    };
    for e in &local.endpoints {
        cmd.args(["-e", e]);
    }
    cmd.arg("--out")
        .arg(dir.join("bench-best.json"))
        .current_dir(dir);
    cmd.stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    let started = Instant::now();
    let status = cmd.status()?;
    let wall = started.elapsed().as_secs_f64();
    anyhow::ensure!(status.success(), "the optimiser failed");
    let read = octotwin_core::journal::read::<Value>(&journal)?;
    anyhow::ensure!(read.problems.is_empty(), "{}", read.problems.join("; "));
    let simulated: Vec<f64> = read
        .lines
        .iter()
        .filter_map(|line| match line {
            octotwin_core::journal::Line::Iteration { record, .. } => Some(record.achieved_p_tot),
            octotwin_core::journal::Line::Header { .. } => None,
        })
        .collect();
    Ok((simulated.len(), wall, simulated.iter().sum()))
}
