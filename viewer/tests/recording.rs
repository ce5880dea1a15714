//! The viewer saving a real short run to `.rrd`, read back with rerun's own decoder: the
//! expected entities are there with the expected sample counts.

use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use octotwin_core::Message;
use octotwin_core::client::CellClient;
use octotwin_core::msg::{OptimizerStatus, RunOutcome};
use octotwin_core::process::{ChildLog, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot};
use zenoh::Wait;

use octotwin_testkit as common;

/// Rows per entity path in an `.rrd` file.
fn rows_per_entity(path: &Path) -> HashMap<String, usize> {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut rows = HashMap::new();
    for msg in re_log_encoding::DecoderApp::decode_eager(file).unwrap() {
        if let re_log_types::LogMsg::ArrowMsg(_, arrow) = msg.unwrap() {
            let chunk = re_chunk::Chunk::from_arrow_msg(&arrow).unwrap();
            let name = chunk.entity_path().to_string();
            *rows
                .entry(name.trim_start_matches('/').to_string())
                .or_default() += chunk.num_rows();
        }
    }
    rows
}

/// The times (ns) on `timeline` of every row of `entity` in an `.rrd` file, sorted.
fn times_of(path: &Path, entity: &str, timeline: &str) -> Vec<i64> {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut times = Vec::new();
    for msg in re_log_encoding::DecoderApp::decode_eager(file).unwrap() {
        if let re_log_types::LogMsg::ArrowMsg(_, arrow) = msg.unwrap() {
            let chunk = re_chunk::Chunk::from_arrow_msg(&arrow).unwrap();
            if chunk.entity_path().to_string().trim_start_matches('/') != entity {
                continue;
            }
            for (name, column) in chunk.timelines() {
                if *name == timeline {
                    times.extend_from_slice(column.times_raw());
                }
            }
        }
    }
    times.sort();
    times
}

/// The text of every chunk outside the recording's own entities (the blueprint's views
/// and containers) in an `.rrd` file.
fn blueprint_text(path: &Path) -> String {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut text = String::new();
    for msg in re_log_encoding::DecoderApp::decode_eager(file).unwrap() {
        if let re_log_types::LogMsg::ArrowMsg(_, arrow) = msg.unwrap() {
            let chunk = re_chunk::Chunk::from_arrow_msg(&arrow).unwrap();
            let entity = chunk.entity_path().to_string();
            let data = ["track", "world", "runs", "optimizer"];
            if !data
                .iter()
                .any(|d| entity.trim_start_matches('/').starts_with(d))
            {
                text.push_str(&chunk.to_string());
            }
        }
    }
    text
}

#[test]
fn a_saved_run_reads_back_with_both_arms_and_the_track_records() {
    let name = "viewer-rrd";
    let dir = common::scratch(name);
    let mut local = spawn_local(
        name,
        &[
            ("octotwin-twin", vec![]),
            ("octotwin-controller", vec![]),
            ("octotwin-viewer", vec!["--save".into(), "run.rrd".into()]),
        ],
        &dir,
        ChildLog::Inherit,
    )
    .unwrap();
    let args = ZenohArgs::endpoints(name, &[], &local.endpoints);
    let session = args.open(Component::Launcher).unwrap();
    let keys = args.keys().unwrap();
    let client = CellClient {
        session: &session,
        keys: &keys,
    };
    for c in [Component::Twin, Component::Controller, Component::Viewer] {
        client.wait_for(c, Duration::from_secs(30)).unwrap();
    }
    let mut plan = tasks::build(&Robot::reference(), TaskKind::PegInHole, 2)
        .unwrap()
        .plan;
    plan.run_id = 7;
    let record = client.run(&plan).unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed);
    send_progress(&session, &keys, plan.p_tot());
    std::thread::sleep(Duration::from_millis(500)); // let the viewer drain its queue
    // Stop the viewer the way an operator does (SIGTERM); it finishes the file.
    let status = local.terminate("octotwin-viewer").unwrap();
    assert!(
        status.success(),
        "the viewer did not exit cleanly: {status}"
    );

    let rows = rows_per_entity(&dir.join("run.rrd"));
    let count = |e: &str| rows.get(e).copied().unwrap_or(0);
    // Every state of the run (plus the ones around it) is on the track record.
    let steps = record.steps as usize;
    for joint in ["left_1", "left_4", "right_2", "right_4"] {
        for q in ["position", "velocity", "torque", "current"] {
            let n = count(&format!("track/{joint}/{q}/actual"));
            assert!(
                n >= steps && n <= steps + 50,
                "track/{joint}/{q}/actual: {n} rows for {steps} steps"
            );
        }
        // Setpoints are published best-effort (congestion control Drop: monitoring never
        // holds up the control loop), so a loaded host loses a few: measured 8 and 15 of
        // 10 009 in two of this test's runs. At most 1 % may be missing.
        let desired = count(&format!("track/{joint}/position/desired"));
        assert!(
            desired + steps / 100 >= steps,
            "desired: {desired} rows for {steps} steps"
        );
        assert!(count(&format!("track/{joint}/current/limit_max")) >= 2);
    }
    // Both arms posed in 3D at 50 Hz, with TCP trail, planned path and payload.
    for arm in ["left", "right"] {
        for k in 1..=4 {
            let n = count(&format!("world/{arm}/link{k}"));
            assert!(n >= steps / 20, "world/{arm}/link{k}: {n} rows");
        }
        assert!(count(&format!("world/{arm}/tcp/path")) >= steps / 20);
        assert!(count(&format!("world/{arm}/plan")) >= 1);
        assert!(count(&format!("world/{arm}/link4/payload")) >= 1);
    }
    assert_eq!(count("runs/p_tot"), 1);

    assert_run_relative(&dir.join("run.rrd"), &count, steps);
    assert_comparison_layout(&dir.join("run.rrd"));
}

/// An optimiser's progress as the viewer receives it: run 7 first, a faster run 8 best,
/// then it stops.
fn send_progress(session: &zenoh::Session, keys: &octotwin_core::Keys, first_p_tot: f64) {
    for (iteration, run_id, p_tot, converged) in [(1, 7, first_p_tot, false), (2, 8, 1.0, true)] {
        let status = OptimizerStatus {
            schema: OptimizerStatus::VERSION,
            iteration,
            method: "paper".into(),
            run_id,
            p_tot,
            best_p_tot: Some(p_tot),
            step: 0.5,
            current_ratio: 0.5,
            velocity_ratio: 0.5,
            max_error: 1e-3,
            bound: None,
            accepted: true,
            converged,
        };
        session
            .put(keys.optimizer_status(), status.encode())
            .wait()
            .unwrap();
    }
}

/// The run-relative track record of run 7 in the recording.
fn assert_run_relative(rrd: &Path, count: &dyn Fn(&str) -> usize, steps: usize) {
    // The run-relative track record: one row per state paired with its setpoint (every
    // period but the last; setpoints are published without congestion blocking, so a few
    // may be dropped, as for the desired series), on `run_time` from the run's start.
    let desired = count("track/left_1/position/desired");
    for joint in ["left_1", "right_4"] {
        for q in ["position", "velocity", "torque", "current"] {
            let n = count(&format!("track/{joint}/{q}/run/7"));
            assert_eq!(
                n, desired,
                "track/{joint}/{q}/run/7: {n} rows, {desired} setpoints"
            );
        }
        assert!(count(&format!("track/{joint}/current/run/limit_max")) >= 2);
    }
    let times = times_of(rrd, "track/left_1/position/run/7", "run_time");
    assert_eq!(times.len() + 1, desired); // the style is a row too
    let period_ns = 1_000_000;
    let last = (steps as i64 - 2) * period_ns;
    // From the run's start to its end (give or take a dropped setpoint).
    assert!(times[0] <= 50 * period_ns && times[times.len() - 1] + 50 * period_ns >= last);
    for w in times.windows(2) {
        assert!(w[1] > w[0], "run_time not increasing: {w:?}");
    }
    for t in &times {
        let k = (t + period_ns / 2) / period_ns;
        assert!(
            (t - k * period_ns).abs() <= 1 && *t <= last,
            "run_time {t} ns"
        );
    }
}

/// The layout after the optimiser stopped.
fn assert_comparison_layout(rrd: &Path) {
    // The optimiser stopped: the layout shows its first and best run side by side (rerun
    // prints long lists of view contents cut short, so only the first rule is checked).
    let blueprint = blueprint_text(rrd);
    for expected in [
        "first vs best",
        "first: run 7",
        "best: run 8, p_tot 1.000 s",
        "+ track/left_1/position/run/7",
        "+ track/left_1/position/run/8",
        "run_time",
    ] {
        assert!(
            blueprint.contains(expected),
            "no {expected:?} in the blueprint"
        );
    }
}
