//! `octotwin bench --ros2`: what the ROS 2 bridge costs a cell — the lockstep period without
//! and with `octotwin-ros2` (rounds alternated on fresh cells, so that a drift of the host's
//! speed falls on both), and in real time the bridge's own time from a twin state's arrival
//! to its `/joint_states` sample put. The lockstep rounds run the bridge as a cell starts it
//! and with its thread at nice 10 (`octotwin-ros2 --nice 10`).

use std::path::Path;
use std::time::{Duration, Instant};

use octotwin_core::client::{CellClient, block_on};
use octotwin_core::msg::{RunOutcome, RunRecord, TwinInfo};
use octotwin_core::process::{ChildLog, spawn_local};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Message, Robot};
use octotwin_ros2::node::Ros2Info;
use zenoh::Wait;

use super::measure::{Table, info_of, open, quantiles, run_task};

/// The build the figures come from (the components are the launcher's siblings).
fn build() -> &'static str {
    if cfg!(debug_assertions) {
        "dev build (numeric crates and the bridge optimised)"
    } else {
        "release build"
    }
}

/// The bridge's arguments in the lockstep rounds: as a cell starts it, and with its thread
/// at a lower priority.
const BRIDGES: [&[&str]; 2] = [&[], &["--nice", "10"]];

/// A lockstep run's record must come within this: a liveness bound with room for a dev
/// build on a busy host (a client's usual 30 s + 3 p_tot is not enough there).
const LOCKSTEP_RECORD: Duration = Duration::from_secs(600);

/// Measures the bridge's cost over `rounds` lockstep rounds and adds the rows to `t`.
pub(super) fn measure(dir: &Path, t: &mut Table, rounds: u64) -> anyhow::Result<()> {
    let mut periods: [Vec<f64>; 3] = Default::default();
    // States the bridge received from its batches, and the twin's steps, over the rounds.
    let mut seen = [(0, 0); 2];
    for r in 0..rounds as usize {
        periods[0].push(round(dir, r, None, false)?.0);
        for (k, args) in BRIDGES.iter().enumerate() {
            let (period, info, _, steps) = round(dir, r, Some(args), false)?;
            periods[k + 1].push(period);
            seen[k] = (seen[k].0 + info.states, seen[k].1 + steps);
        }
    }
    let p0 = quantiles(periods[0].clone()).0;
    t.row(
        "lockstep period, no ROS 2 bridge",
        format!("{p0:.0} µs"),
        &format!("B-shape, median of {rounds} fresh cells; {}", build()),
    );
    for (k, what) in ["", " --nice 10"].iter().enumerate() {
        let p1 = quantiles(periods[k + 1].clone()).0;
        let per_round: Vec<String> = periods[0]
            .iter()
            .zip(&periods[k + 1])
            .map(|(a, b)| format!("{:.2}", b / a))
            .collect();
        t.row(
            &format!("lockstep period with octotwin-ros2{what} (every state on /joint_states, /tf, /robot_joint_states)"),
            format!("{p1:.0} µs, ratio {:.3}", p1 / p0),
            &format!(
                "goal ratio ≤ 1.05 ({}); per round {}; states the bridge received: {} for {} twin steps (idle republications add)",
                if p1 / p0 <= 1.05 { "met" } else { "missed" },
                per_round.join(", "),
                seen[k].0,
                seen[k].1
            ),
        );
    }
    let (_, info, outcome, _) = round(dir, 0, Some(BRIDGES[0]), true)?;
    let l = info.latency;
    t.row(
        "real time: twin state → its /joint_states put, in the bridge",
        format!(
            "{:.0} µs (p99 {:.0}, max {:.0})",
            l.p50_us, l.p99_us, l.max_us
        ),
        &format!(
            "goal p99 ≤ 50 µs ({}); B-shape at 1 kHz ({}), {} states on /joint_states; {}",
            if l.p99_us <= 50.0 { "met" } else { "missed" },
            outcome,
            info.joint_states,
            build()
        ),
    );
    Ok(())
}

/// One B-shape run on a fresh cell, with the bridge (its arguments) or without, lockstep or
/// in real time (default scheduler): the twin's median period, µs, the bridge's info, the
/// run's outcome (with the reason of a run that did not complete) and the twin's steps.
fn round(
    dir: &Path,
    index: usize,
    bridge: Option<&[&str]>,
    realtime: bool,
) -> anyhow::Result<(f64, Ros2Info, String, u64)> {
    let setup = bridge.map_or("none".to_string(), |a| a.join(""));
    let cell = format!("benchros{}x{index}x{setup}x{realtime}", std::process::id());
    let rt: Vec<String> = if realtime {
        vec!["--realtime".into(), "--no-rt-measures".into()]
    } else {
        Vec::new()
    };
    let mut components = vec![("octotwin-twin", rt.clone()), ("octotwin-controller", rt)];
    if let Some(args) = bridge {
        components.push((
            "octotwin-ros2",
            args.iter().map(|a| a.to_string()).collect(),
        ));
    }
    let local = spawn_local(&cell, &components, dir, ChildLog::Silent)?;
    let (session, keys) = open(&cell, &local)?;
    let client = CellClient {
        session: &session,
        keys: &keys,
    };
    if bridge.is_some() {
        client.wait_for(Component::Ros2, Duration::from_secs(60))?;
    }
    let record = if realtime {
        run_task(&session, &keys, TaskKind::BShape, 1)?
    } else {
        run_lockstep(&client)?
    };
    let outcome = match (record.outcome, record.reason) {
        (RunOutcome::Completed, _) | (_, None) => format!("{:?}", record.outcome),
        (o, Some(why)) => format!("{o:?}: {why}"),
    };
    let twin: TwinInfo = info_of(&session, &keys, Component::Twin)?;
    let info = if bridge.is_some() {
        // Answered after the states queued before it: the bridge has published the run.
        info_of(&session, &keys, Component::Ros2)?
    } else {
        Ros2Info::default()
    };
    Ok((twin.stats.period_p50_us, info, outcome, twin.stats.steps))
}

/// The B-shape's safe plan on a lockstep cell, its record awaited for [`LOCKSTEP_RECORD`]:
/// its record.
fn run_lockstep(client: &CellClient) -> anyhow::Result<RunRecord> {
    client.wait_for(Component::Twin, Duration::from_secs(30))?;
    client.wait_for(Component::Controller, Duration::from_secs(30))?;
    let mut plan = tasks::build(&Robot::reference(), TaskKind::BShape, 2)?.plan;
    plan.run_id = 1;
    let records = client
        .session
        .declare_subscriber(client.keys.run_record(plan.run_id))
        .wait()
        .map_err(|e| anyhow::anyhow!("record subscriber: {e}"))?;
    block_on(client.send(&plan))??;
    let deadline = Instant::now() + LOCKSTEP_RECORD;
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        let Ok(sample) = records.recv_timeout(left) else {
            break;
        };
        match sample.map(|s| RunRecord::decode(&s.payload().to_bytes())) {
            Some(Ok(r)) if r.run_id == plan.run_id => return Ok(r),
            _ => {}
        }
    }
    anyhow::bail!("no record of the lockstep B-shape run within {LOCKSTEP_RECORD:?}")
}
