//! The optimiser against the real twin and controller over Zenoh: every method shortens the
//! path by a stated factor without accepting a run over a limit, and a killed optimiser
//! resumed from its journal ends with the same plan as an uninterrupted one, and so does one
//! whose twin is killed and restarted in the middle of a run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use octotwin_core::client::CellClient;
use octotwin_core::msg::{
    Constraint, ControllerEvent, ControllerStatus, Plan, RunOutcome, RunRecord,
};
use octotwin_core::process::{
    ChildGuard, ChildLog, LocalCell, free_loopback_port, sibling_binary, spawn_local,
};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Message, Robot};
use octotwin_optimizer::node::{LoopOptions, Outcome, optimize};
use octotwin_optimizer::runner::Distributed;
use octotwin_optimizer::tuner::{Method, Settings};
use zenoh::Wait;

use octotwin_testkit as common;

/// The scratch directory of test `name`.
fn scratch(name: &str) -> PathBuf {
    common::scratch(&format!("opt-{name}"))
}

/// Twin + controller; the twin with `perturb` (a file of `robot/perturbed/`) if given.
fn cell(name: &str, dir: &Path, perturb: Option<&str>) -> LocalCell {
    let controller: Vec<String> = Vec::new();
    let twin = match perturb {
        Some(file) => {
            // Cargo's run-time value first: a binary built in another checkout sharing the
            // target directory would carry that checkout's path.
            let crate_dir = std::env::var_os("CARGO_MANIFEST_DIR")
                .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
            let path = crate_dir.join("../robot/perturbed").join(file);
            vec!["--perturb".to_string(), path.display().to_string()]
        }
        None => vec![],
    };
    spawn_local(
        name,
        &[("octotwin-twin", twin), ("octotwin-controller", controller)],
        dir,
        ChildLog::Silent,
    )
    .unwrap()
}

fn settings(method: Method, max_runs: u32) -> Settings {
    Settings {
        max_runs,
        ..Settings::new(method)
    }
}

/// Every run record the controller wrote into `dir/runs`.
fn records(dir: &Path) -> Vec<RunRecord> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    files
        .iter()
        .map(|f| RunRecord::decode(&std::fs::read(f).unwrap()).unwrap())
        .collect()
}

/// Optimises `kind` with `method` (on a plant perturbed by `perturb`, if given); returns the
/// optimisation and its scratch directory.
fn optimise(
    kind: TaskKind,
    method: Method,
    max_runs: u32,
    perturb: Option<&str>,
) -> (Plan, Outcome, PathBuf) {
    let plant = perturb.map_or("", |p| p.trim_end_matches(".toml"));
    let name = format!("opt-{}-{kind:?}{plant}", method.name());
    let dir = scratch(&name);
    let local = cell(&name, &dir, perturb);
    let args = ZenohArgs::endpoints(&name, &[], &local.endpoints);
    let session = args.open(Component::Launcher).unwrap();
    let keys = args.keys().unwrap();
    let client = CellClient {
        session: &session,
        keys: &keys,
    };
    let robot = Robot::reference();
    let mut start = tasks::build(&robot, kind, 2).unwrap().plan;
    start.run_id = 1000;
    let options = LoopOptions {
        journal: None,
        resume: false,
        progress: false,
    };
    let mut cell = Distributed {
        client: &client,
        wait: Duration::from_secs(20),
    };
    let outcome = optimize(
        &mut cell,
        &robot,
        start.clone(),
        settings(method, max_runs),
        &options,
    )
    .unwrap();
    (start, outcome, dir)
}

/// Optimises the peg-in-hole task with `method` (on a perturbed plant, if given) and checks
/// the gain, the safety rule and the task's constraints in every run.
fn shortens(method: Method, max_runs: u32, factor: f64, perturb: Option<&str>) {
    let robot = Robot::reference();
    let (start, outcome, dir) = optimise(TaskKind::PegInHole, method, max_runs, perturb);
    let (best, record) = outcome.best.clone().expect("an accepted run");
    let gain = start.p_tot() / best.p_tot();
    assert!(
        gain >= factor,
        "{}: p_tot {:.3} → {:.3} s, ×{gain:.2} < ×{factor}",
        method.name(),
        start.p_tot(),
        best.p_tot()
    );
    assert!(record.within_limits(), "the best run is over a limit");
    for it in &outcome.history {
        if it.accepted {
            assert!(
                it.current_ratio <= 1.0 && it.velocity_ratio <= 1.0 && !it.tripped,
                "{it:?}"
            );
        }
    }
    // Every plan sent was consistent and within the velocity limits by construction.
    best.validate().unwrap();
    let speed = robot.velocity_limits();
    for i in 1..best.via.len() {
        let dq = best.displacement(i);
        for j in 0..dq.len() {
            assert!(dq[j].abs() / best.segment_times[i - 1] <= speed[j] + 1e-9);
        }
    }
    best.check_limits(&robot).unwrap();
    // In every run of the optimisation, accepted or not, the peg moves inside the hole at
    // most at the task's TCP speed (measured by forward kinematics of the encoders), and it
    // reaches the bottom within 0.5 mm.
    let runs = records(&dir);
    assert_eq!(runs.len(), outcome.history.len());
    for record in runs.iter().filter(|r| r.usable()) {
        for c in &start.constraints {
            if let Constraint::MaxTcpSpeed { segment, speed } = c {
                let peak = record.segments[segment - 1].peak_tcp_speed;
                assert!(
                    peak.iter().all(|v| v <= speed),
                    "run {} segment {segment}: {peak:?} over {speed} m/s",
                    record.run_id
                );
            }
        }
        let lowest = record.tcp_accuracy.as_ref().unwrap().lowest;
        assert!(
            lowest.iter().all(|z| (z - tasks::PEG_BOTTOM).abs() <= 5e-4),
            "{lowest:?}"
        );
    }
}

/// The B-shape optimised: strokes within 2 mm and corners within 3 mm in every accepted
/// run, the optimised plan at least ×4 faster than the safe one.
#[test]
fn the_optimised_b_shape_still_traces_the_letter() {
    let (start, outcome, dir) = optimise(TaskKind::BShape, Method::Paper, 12, None);
    let (best, _) = outcome.best.clone().expect("an accepted run");
    let gain = start.p_tot() / best.p_tot();
    assert!(
        gain >= 4.0,
        "p_tot {:.3} → {:.3} s",
        start.p_tot(),
        best.p_tot()
    );
    for record in records(&dir).iter().filter(|r| r.within_limits()) {
        let acc = record.tcp_accuracy.as_ref().unwrap();
        assert!(acc.worst_stroke() <= 2e-3, "run {}: {acc:?}", record.run_id);
        assert!(acc.worst_corner() <= 3e-3, "run {}: {acc:?}", record.run_id);
    }
}

// Stated factor ×1.9 in 8 runs (peg-in-hole with its constraints — insertion and extraction
// planned at 85 % of 0.06 m/s, 0.3 s at the bottom, 0.2 s settling above the hole, exact
// stops): measured ×1.98–2.12 with the insertion at 90 % (the constrained insertion and
// extraction, 0.16 m at 0.051 m/s, alone take 3.1 s); the black-box search gains far less
// in 12 runs.
#[test]
fn paper_method_shortens_the_path() {
    shortens(Method::Paper, 8, 1.9, None);
}

#[test]
fn sqrt_method_shortens_the_path() {
    shortens(Method::Sqrt, 8, 1.9, None);
}

#[test]
fn model_method_shortens_the_path() {
    shortens(Method::Model, 8, 1.9, None);
}

// The seed's claim, that the update rules need no accurate model: on a plant carrying 0.4 kg
// in each hand that neither the controller nor the optimiser knows of, the paper's rule still
// shortens the peg-in-hole path by the stated factor, and every accepted run is within the
// limits as measured on that plant (checked in `shortens`).
#[test]
fn paper_method_shortens_the_path_on_a_plant_it_does_not_know() {
    shortens(Method::Paper, 8, 1.9, Some("payload.toml"));
}

#[test]
fn black_box_search_shortens_the_path() {
    shortens(Method::Search, 12, 1.05, None);
}

fn journal_lines(path: &Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |t| t.lines().count())
}

fn optimizer(
    endpoints: &[String],
    name: &str,
    dir: &Path,
    journal: &str,
    out: &str,
    resume: bool,
) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_octotwin-optimizer"));
    cmd.args([
        "--cell",
        name,
        "--task",
        "peg-in-hole",
        "--max-runs",
        "6",
        "--journal",
        journal,
        "--out",
        out,
    ]);
    for e in endpoints {
        cmd.args(["-e", e]);
    }
    if resume {
        cmd.arg("--resume");
    }
    cmd.current_dir(dir);
    cmd
}

fn read_plan(path: &Path) -> Plan {
    let mut plan = Plan::decode(&std::fs::read(path).unwrap()).unwrap();
    plan.run_id = 0;
    plan
}

#[test]
fn resume_after_a_killed_optimizer_gives_the_same_final_plan() {
    let name = "opt-resume";
    let dir = scratch(name);
    let local = cell(name, &dir, None);
    // Uninterrupted.
    let status = optimizer(&local.endpoints, name, &dir, "a.jsonl", "a.json", false)
        .status()
        .unwrap();
    assert!(status.success());
    // Killed after its third iteration was journaled, then resumed.
    let child = ChildGuard(
        optimizer(&local.endpoints, name, &dir, "b.jsonl", "b.json", false)
            .spawn()
            .unwrap(),
    );
    let deadline = Instant::now() + Duration::from_secs(120);
    while journal_lines(&dir.join("b.jsonl")) < 4 {
        assert!(Instant::now() < deadline, "the optimiser made no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(child); // SIGKILL
    let status = optimizer(&local.endpoints, name, &dir, "b.jsonl", "b.json", true)
        .status()
        .unwrap();
    assert!(status.success());
    assert_eq!(
        read_plan(&dir.join("a.json")),
        read_plan(&dir.join("b.json"))
    );
    // Nothing lost, nothing repeated: the same number of iterations in both journals.
    assert_eq!(
        journal_lines(&dir.join("a.jsonl")),
        journal_lines(&dir.join("b.jsonl"))
    );
}

#[test]
fn a_twin_killed_mid_run_is_waited_for_and_its_aborted_run_not_counted() {
    let name = "opt-twin-killed";
    let dir = scratch(name);
    let endpoint = || format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
    let (twin_ep, controller_ep) = (endpoint(), endpoint());
    let twin = || {
        ChildGuard(
            Command::new(sibling_binary("octotwin-twin").unwrap())
                .args(["--cell", name, "-l", &twin_ep])
                .current_dir(&dir)
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        )
    };
    let mut running_twin = Some(twin());
    let _controller = ChildGuard(
        Command::new(sibling_binary("octotwin-controller").unwrap())
            .args(["--cell", name, "-l", &controller_ep, "-e", &twin_ep])
            .current_dir(&dir)
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let endpoints = [twin_ep.clone(), controller_ep.clone()];
    // Every record the controller publishes, as the optimiser sees them.
    let args = ZenohArgs::endpoints(name, &[], &endpoints);
    let session = args.open(Component::Launcher).unwrap();
    let keys = args.keys().unwrap();
    let (tx, records) = std::sync::mpsc::channel();
    let _records = session
        .declare_subscriber(keys.run_records())
        .callback(move |s| {
            let _ = tx.send(RunRecord::decode(&s.payload().to_bytes()).unwrap());
        })
        .wait()
        .unwrap();

    // Uninterrupted.
    let status = optimizer(&endpoints, name, &dir, "a.jsonl", "a.json", false)
        .status()
        .unwrap();
    assert!(status.success());
    let _ = records.try_iter().count();
    // The twin is killed during the optimiser's second run and restarted 2 s later.
    let (tx, status) = std::sync::mpsc::channel();
    let _status = session
        .declare_subscriber(keys.controller_status())
        .callback(move |s| {
            if let Ok(st) = ControllerStatus::decode(&s.payload().to_bytes()) {
                let _ = tx.send(st.event);
            }
        })
        .wait()
        .unwrap();
    let (tx, steps) = std::sync::mpsc::channel();
    let _states = session
        .declare_subscriber(keys.twin_state())
        .callback(move |_| {
            let _ = tx.send(());
        })
        .wait()
        .unwrap();
    let child = ChildGuard(
        optimizer(&endpoints, name, &dir, "b.jsonl", "b.json", false)
            .spawn()
            .unwrap(),
    );
    // Kill when the second run has started and 300 periods of it went by.
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut started = 0;
    while started < 2 {
        assert!(Instant::now() < deadline, "the optimiser made no progress");
        if let Ok(event) = status.recv_timeout(Duration::from_millis(100)) {
            started += usize::from(event == ControllerEvent::Started);
        }
    }
    let _ = steps.try_iter().count();
    for _ in 0..300 {
        steps
            .recv_timeout(Duration::from_secs(10))
            .expect("the second run goes on");
    }
    running_twin.take(); // SIGKILL
    std::thread::sleep(Duration::from_secs(2));
    running_twin = Some(twin());
    let mut child = child;
    let status = child.0.wait().unwrap();
    assert!(status.success());
    drop(running_twin);

    let outcomes: Vec<RunOutcome> = records.try_iter().map(|r| r.outcome).collect();
    assert!(
        outcomes.contains(&RunOutcome::Aborted),
        "no run was aborted: {outcomes:?}"
    );
    // On disk the aborted attempt is kept beside its rerun under the same run id.
    let runs = dir.join("runs");
    let rerun = std::fs::read_dir(&runs)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .find(|n| n.ends_with(".2.json"))
        .expect("a rerun record run-N.2.json");
    let first = runs.join(rerun.replace(".2.json", ".json"));
    let outcome = |p: &Path| {
        RunRecord::decode(&std::fs::read(p).unwrap())
            .unwrap()
            .outcome
    };
    assert_eq!(outcome(&first), RunOutcome::Aborted);
    assert_eq!(outcome(&runs.join(&rerun)), RunOutcome::Completed);
    // The aborted run was run again and not counted: the same iterations, the same plan.
    assert_eq!(
        journal_lines(&dir.join("a.jsonl")),
        journal_lines(&dir.join("b.jsonl"))
    );
    assert_eq!(
        read_plan(&dir.join("a.json")),
        read_plan(&dir.join("b.json"))
    );
}
