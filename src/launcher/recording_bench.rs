//! `octotwin bench` rows of the MCAP recording (`octotwin-viewer --save-mcap`): the size of
//! 60 s of a real-time cell at 1 kHz, beside the `.rrd` the same viewer saves of the same
//! 60 s, and what recording costs the lockstep period.

use std::path::Path;
use std::time::{Duration, Instant};

use octotwin_core::Component;
use octotwin_core::msg::{TwinInfo, ViewerInfo};
use octotwin_core::process::{ChildLog, LocalCell, spawn_local};
use octotwin_core::tasks::TaskKind;

use super::measure::{Table, info_of, open, quantiles, run_task};

/// The span the goal is stated for, s: sizes are scaled to it.
const SPAN: f64 = 60.0;

/// Lockstep runs with and without the recorder, alternating.
const ROUNDS: usize = 3;

/// Twin and controller (with `cell_args` each), and a viewer with `viewer` arguments.
fn cell_with_viewer(
    dir: &Path,
    cell: &str,
    cell_args: &[&str],
    viewer: Option<Vec<String>>,
) -> anyhow::Result<LocalCell> {
    let args: Vec<String> = cell_args.iter().map(|s| s.to_string()).collect();
    let mut components = vec![
        ("octotwin-twin", args.clone()),
        ("octotwin-controller", args),
    ];
    components.extend(viewer.map(|v| ("octotwin-viewer", v)));
    spawn_local(cell, &components, dir, ChildLog::Silent)
}

/// Stops the viewer of `local` as an operator does (SIGTERM) and waits for its file.
fn stop_viewer(local: &mut LocalCell) -> anyhow::Result<()> {
    let status = local.terminate("octotwin-viewer")?;
    anyhow::ensure!(status.success(), "the viewer failed: {status}");
    Ok(())
}

/// Both rows, the real-time cell recorded for `secs` (`--realtime-secs`; the goal's 60 s by
/// default).
pub(super) fn measure(dir: &Path, t: &mut Table, secs: f64) -> anyhow::Result<()> {
    size(dir, t, secs)?;
    cost(dir, t)
}

/// `secs` of B-shape runs back to back in a real-time cell, recorded to MCAP and `.rrd` by
/// one viewer; sizes scaled to exactly 60 s of states.
fn size(dir: &Path, t: &mut Table, secs: f64) -> anyhow::Result<()> {
    let cell = format!("benchmcap{}", std::process::id());
    let viewer = ["--save-mcap", "span.mcap", "--save", "span.rrd"]
        .map(String::from)
        .to_vec();
    let mut local = cell_with_viewer(dir, &cell, &["--realtime"], Some(viewer))?;
    let (session, keys) = open(&cell, &local)?;
    let client = octotwin_core::client::CellClient {
        session: &session,
        keys: &keys,
    };
    client.wait_for(Component::Viewer, Duration::from_secs(30))?;
    let until = Instant::now() + Duration::from_secs_f64(secs);
    let mut id = 1;
    while Instant::now() < until {
        run_task(&session, &keys, TaskKind::BShape, id)?;
        id += 1;
    }
    // The viewer answers after what it queued before: on a loaded host it may be behind.
    let drained = Instant::now() + Duration::from_secs(120);
    let viewer: ViewerInfo = loop {
        match info_of(&session, &keys, Component::Viewer) {
            Ok(info) => break info,
            Err(e) if Instant::now() > drained => return Err(e),
            Err(_) => continue,
        }
    };
    stop_viewer(&mut local)?;
    // 60 s at 1 kHz is 60 000 states: the bag's own count (the viewer's counter is the
    // rerun bridge's when it has one).
    let topics = octotwin_viewer::bag::topic_sizes(&dir.join("span.mcap"))?;
    let states = topics
        .iter()
        .find(|(topic, _, _)| topic == "/joint_states")
        .map_or(1.0, |(_, n, _)| (*n).max(1) as f64);
    let scale = SPAN * 1e3 / states;
    let per_span = |file: &str| -> anyhow::Result<f64> {
        let bytes = std::fs::metadata(dir.join(file))?.len() as f64;
        Ok(bytes * scale / 1e6)
    };
    let (mcap, rrd) = (per_span("span.mcap")?, per_span("span.rrd")?);
    let topics: Vec<String> = topics
        .iter()
        .map(|(topic, n, bytes)| {
            format!(
                "{topic} {:.0} messages {:.2} MB",
                *n as f64 * scale,
                *bytes as f64 * scale / 1e6
            )
        })
        .collect();
    t.row(
        "MCAP recording of 60 s of a real-time cell at 1 kHz",
        format!("{mcap:.2} MB"),
        &format!(
            "goal ≤ 10 MB; the `.rrd` of the same 60 s {rrd:.2} MB; {} runs, {states:.0} \
             states in the bag (sizes scaled to 60 000), {} dropped by the viewer; per \
             topic per 60 s, before compression: {}",
            id - 1,
            viewer.stats.dropped,
            topics.join(", ")
        ),
    );
    Ok(())
}

/// Lockstep B-shape runs without a viewer and with `--save-mcap`, alternating; the twin's
/// median period of each.
fn cost(dir: &Path, t: &mut Table) -> anyhow::Result<()> {
    let mut periods = [Vec::new(), Vec::new()];
    for round in 0..ROUNDS {
        for (recording, list) in periods.iter_mut().enumerate() {
            let cell = format!("benchmcaplock{}x{round}x{recording}", std::process::id());
            let viewer = (recording == 1).then(|| {
                ["--save-mcap", &format!("lockstep-{round}.mcap")]
                    .map(String::from)
                    .to_vec()
            });
            let local = cell_with_viewer(dir, &cell, &[], viewer)?;
            let (session, keys) = open(&cell, &local)?;
            if recording == 1 {
                let client = octotwin_core::client::CellClient {
                    session: &session,
                    keys: &keys,
                };
                client.wait_for(Component::Viewer, Duration::from_secs(30))?;
            }
            run_task(&session, &keys, TaskKind::BShape, 1)?;
            let twin: TwinInfo = info_of(&session, &keys, Component::Twin)?;
            list.push(twin.stats.period_p50_us);
        }
    }
    let without = quantiles(periods[0].clone()).0;
    let with = quantiles(periods[1].clone()).0;
    t.row(
        "lockstep control period while the viewer records MCAP",
        format!(
            "{with:.0} µs against {without:.0} µs ({:+.1} %)",
            100.0 * (with / without - 1.0)
        ),
        &format!("goal ≤ +5 %; B-shape, median of {ROUNDS} alternating runs each"),
    );
    Ok(())
}
