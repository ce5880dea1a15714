//! `octotwin bench --routers`: the lockstep period of 1, 4 and 16 cells running at once,
//! each behind one `octotwin router` (twin, controller and the bench's session its clients)
//! against the same cells peer to peer, in the same run; and the router's CPU per cell.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use octotwin_core::msg::TwinInfo;
use octotwin_core::process::{ChildGuard, free_loopback_port, sibling_binary};
use octotwin_core::session::{Mode, ZenohArgs};
use octotwin_core::tasks::TaskKind;
use octotwin_core::{Component, Keys};
use zenoh::Session;

use super::measure::{Table, cell_of, info_of, run_task};

/// Cells of each measurement.
const CELLS: [usize; 3] = [1, 4, 16];

/// Clock ticks per second of `/proc/{pid}/stat` (USER_HZ, 100 on Linux).
const USER_HZ: f64 = 100.0;

/// Measures the router rows.
pub fn measure(dir: &Path, t: &mut Table) -> anyhow::Result<()> {
    for cells in CELLS {
        let direct = peer_to_peer(dir, cells)?;
        let (routed, cpu) = behind_router(dir, cells)?;
        t.row(
            &format!("lockstep period, {cells} cells at once: behind one router, peer to peer"),
            format!("{routed:.0} µs, {direct:.0} µs"),
            "median per twin, mean over cells (peg-in-hole, safe timing)",
        );
        t.row(
            &format!("router CPU per cell, {cells} cells"),
            format!("{:.1} % of a core", 100.0 * cpu / cells as f64),
            "the router process's user + system time over the runs' wall time",
        );
    }
    Ok(())
}

/// One peg-in-hole run on every cell at once (cell `c` on `sessions[c]`); the mean of the
/// twins' median periods, µs.
fn run_all(sessions: &[(Session, Keys)]) -> anyhow::Result<f64> {
    let periods: Vec<f64> = std::thread::scope(|scope| {
        let runs: Vec<_> = sessions
            .iter()
            .enumerate()
            .map(|(c, (session, keys))| {
                scope.spawn(move || -> anyhow::Result<f64> {
                    run_task(session, keys, TaskKind::PegInHole, 1 + c as u64)?;
                    let info: TwinInfo = info_of(session, keys, Component::Twin)?;
                    Ok(info.stats.period_p50_us)
                })
            })
            .collect();
        runs.into_iter()
            .filter_map(|r| r.join().ok().and_then(Result::ok))
            .collect()
    });
    anyhow::ensure!(periods.len() == sessions.len(), "a cell failed");
    Ok(periods.iter().sum::<f64>() / periods.len() as f64)
}

/// The cells peer to peer, as `octotwin bench`'s scaling rows start them.
fn peer_to_peer(dir: &Path, cells: usize) -> anyhow::Result<f64> {
    let mut locals = Vec::new();
    let mut sessions = Vec::new();
    let mut first: Vec<String> = Vec::new();
    for c in 0..cells {
        let name = format!("benchp2p{}x{c}", std::process::id());
        let local = cell_of(dir, &name, vec![], vec![], &first)?;
        if first.is_empty() {
            first = vec![local.endpoints[0].clone()];
        }
        sessions.push(super::measure::open(&name, &local)?);
        locals.push(local);
    }
    run_all(&sessions)
}

/// The cells as clients of one router; the mean period and the router's CPU (cores).
fn behind_router(dir: &Path, cells: usize) -> anyhow::Result<(f64, f64)> {
    let config = dir.join("bench-router.json5");
    std::fs::write(
        &config,
        "{ mode: \"router\", scouting: { multicast: { enabled: false } } }\n",
    )?;
    let port = free_loopback_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = ChildGuard(
        Command::new(sibling_binary("octotwin")?)
            .args(["router", "-c"])
            .arg(&config)
            .args(["-l", &endpoint])
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?,
    );
    // The cells' processes are its clients, which give up at once when it is not there yet.
    router.await_listening(([127, 0, 0, 1], port).into(), Duration::from_secs(30))?;
    let mut children = Vec::new();
    let mut sessions = Vec::new();
    for c in 0..cells {
        let name = format!("benchrouted{}x{c}", std::process::id());
        for binary in ["octotwin-twin", "octotwin-controller"] {
            let child = Command::new(sibling_binary(binary)?)
                .args(["--cell", &name, "-m", "client", "-e", &endpoint])
                .current_dir(dir)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()?;
            children.push(ChildGuard(child));
        }
        let args = ZenohArgs {
            mode: Some(Mode::Client),
            ..ZenohArgs::endpoints(&name, &[], std::slice::from_ref(&endpoint))
        };
        sessions.push((args.open(Component::Launcher)?, args.keys()?));
    }
    // Every cell up before the clock starts.
    for (session, keys) in &sessions {
        let client = octotwin_core::client::CellClient { session, keys };
        client.wait_for(Component::Twin, Duration::from_secs(60))?;
        client.wait_for(Component::Controller, Duration::from_secs(60))?;
    }
    let (began, cpu_before) = (Instant::now(), cpu_seconds(router.id())?);
    let period = run_all(&sessions)?;
    let cpu = (cpu_seconds(router.id())? - cpu_before) / began.elapsed().as_secs_f64();
    drop(sessions);
    drop(children);
    Ok((period, cpu))
}

/// User + system CPU time of process `pid` so far, s.
fn cpu_seconds(pid: u32) -> anyhow::Result<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // The fields after the command name (which may hold spaces) in parentheses.
    let rest = stat
        .rsplit_once(')')
        .map(|(_, r)| r)
        .ok_or_else(|| anyhow::anyhow!("unreadable /proc/{pid}/stat"))?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line; those after the name begin at 3.
    let ticks = |i: usize| -> anyhow::Result<f64> {
        Ok(fields
            .get(i)
            .ok_or_else(|| anyhow::anyhow!("short /proc/{pid}/stat"))?
            .parse::<f64>()?)
    };
    Ok((ticks(11)? + ticks(12)?) / USER_HZ)
}
