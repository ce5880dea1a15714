//! Evaluation workers: real `octotwin-optimizer worker` processes serve plan evaluations
//! over Zenoh to this test's session, which spreads them as the optimiser does.
//!
//! - With 0, 1 and 2 workers the records of three plans on four perturbed plants are those
//!   of the in-process robust cells, field for field (0: run here; 1 and 2: every
//!   evaluation answered by the workers, both of them used).
//! - A worker SIGKILLed in the middle of an evaluation costs a retry on the other: every
//!   record comes, once, and equal to the in-process one.
//! - `octotwin-optimizer --robust 2 --workers` with two workers writes the best plan of the
//!   same search in process.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use octotwin_core::msg::{Plan, RunRecord};
use octotwin_core::process::{ChildGuard, free_loopback_port};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Message, Robot};
use octotwin_optimizer::runner::{Embedded, Spread, draw};
use octotwin_optimizer::workers::{OnWorkers, Workers};
use octotwin_twin::perturb::Perturbation;

use octotwin_testkit as common;

/// Long enough for a loaded machine; an evaluation takes a fraction of a second.
const UP: Duration = Duration::from_secs(60);

/// A test session listening on its own loopback port, which the workers connect to.
struct Farm {
    name: String,
    listen: String,
    workers: Workers,
    dir: PathBuf,
}

impl Farm {
    fn new(name: &str) -> Farm {
        let listen = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
        let args = ZenohArgs::endpoints(name, std::slice::from_ref(&listen), &[]);
        let session = args.open(Component::Optimizer).expect("test session");
        let keys = args.keys().unwrap();
        let workers = Workers::new(&session, &keys, 2, UP).unwrap();
        Farm {
            name: name.into(),
            listen,
            workers,
            dir: common::scratch(&format!("workers-{name}")),
        }
    }

    /// Starts worker `id` (one evaluation thread); its log lines arrive on the receiver.
    fn worker(&self, id: &str) -> (ChildGuard, mpsc::Receiver<String>) {
        let own = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
        let mut child = Command::new(env!("CARGO_BIN_EXE_octotwin-optimizer"))
            .args(["worker", "--cell", &self.name, "--id", id, "--threads", "1"])
            .args(["-l", &own, "-e", &self.listen])
            .current_dir(&self.dir)
            // The kill test waits for the worker's info line "evaluating", whatever the
            // caller's (CI's) RUST_LOG says.
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the worker starts");
        let stderr = child.stderr.take().unwrap();
        let (lines, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                eprintln!("[worker] {line}");
                let _ = lines.send(line);
            }
        });
        (ChildGuard(child), rx)
    }

    fn wait_for(&self, n: usize) {
        assert!(self.workers.wait_for(n, UP), "{n} workers not up");
    }
}

/// The B-shape's safe start, the same path at 60 % of its times, and the peg-in-hole task.
fn plans(robot: &Robot) -> Vec<Plan> {
    let safe = tasks::build(robot, TaskKind::BShape, 2).unwrap().plan;
    let mut faster = safe.clone();
    faster.segment_times.iter_mut().for_each(|t| *t *= 0.6);
    faster.transition_times.iter_mut().for_each(|t| *t *= 0.6);
    let peg = tasks::build(robot, TaskKind::PegInHole, 2).unwrap().plan;
    let mut plans = [safe, faster, peg];
    for (k, p) in plans.iter_mut().enumerate() {
        p.run_id = 9000 + k as u64;
    }
    plans.to_vec()
}

/// The records of `plans` on the in-process robust cells of `plants` (one cell per plant,
/// each running the plans one after the other).
fn in_process(robot: &Robot, plants: &[Perturbation], plans: &[Plan]) -> Vec<Vec<RunRecord>> {
    let mut cells = Embedded::new(robot, plants, 1).unwrap();
    plans.iter().map(|p| cells.run_each(p).unwrap()).collect()
}

#[test]
fn records_are_the_in_process_ones_with_zero_one_and_two_workers() {
    let robot = Robot::reference();
    let plants = draw(Spread::AsBuilt, (4, 1)).unwrap();
    let plans = plans(&robot);
    let expected = in_process(&robot, &plants, &plans);
    let farm = Farm::new("workers-equal");
    let spread = |workers: usize| {
        let mut cell = OnWorkers::new(&farm.workers, &robot, &plants).unwrap();
        for (plan, expected) in plans.iter().zip(&expected) {
            let records = cell.run_each(plan).unwrap();
            assert!(
                records == *expected,
                "run {} with {workers} workers: records differ from in-process",
                plan.run_id
            );
        }
        cell.tally
    };
    let evaluations = plans.len() * plants.len();
    let none = spread(0);
    assert_eq!((none.local, none.remote.len()), (evaluations, 0));
    let _first = farm.worker("w1");
    farm.wait_for(1);
    let one = spread(1);
    assert_eq!(one.local, 0);
    assert_eq!(one.remote.get("w1"), Some(&evaluations), "{one:?}");
    let _second = farm.worker("w2");
    farm.wait_for(2);
    let two = spread(2);
    assert_eq!(two.local, 0);
    assert_eq!(two.remote.values().sum::<usize>(), evaluations, "{two:?}");
    assert!(two.remote.len() == 2, "one worker did all: {two:?}");
}

#[test]
fn a_worker_killed_mid_evaluation_costs_a_retry_and_no_record() {
    let robot = Robot::reference();
    let plants = draw(Spread::AsBuilt, (8, 11)).unwrap();
    let plan = plans(&robot).remove(0);
    let expected = in_process(&robot, &plants, std::slice::from_ref(&plan)).remove(0);
    let farm = Farm::new("workers-kill");
    let (mut doomed, log) = farm.worker("doomed");
    let _survivor = farm.worker("survivor");
    farm.wait_for(2);
    let mut cell = OnWorkers::new(&farm.workers, &robot, &plants).unwrap();
    let records = std::thread::scope(|scope| {
        let spread = scope.spawn(|| cell.run_each(&plan));
        // SIGKILL as soon as the doomed worker has started an evaluation.
        loop {
            let line = log.recv_timeout(UP).expect("the doomed worker evaluates");
            if line.contains("evaluating") {
                break;
            }
        }
        doomed.0.kill().unwrap();
        spread.join().unwrap()
    })
    .unwrap();
    let tally = &cell.tally;
    assert!(records == expected, "records differ from in-process");
    assert!(tally.retried >= 1, "nothing was asked again: {tally:?}");
    assert_eq!(
        tally.remote.values().sum::<usize>() + tally.local,
        plants.len(),
        "{tally:?}"
    );
    assert!(
        tally
            .remote
            .get("survivor")
            .is_some_and(|n| *n >= plants.len() / 2)
    );
}

fn read_plan(path: &Path) -> Plan {
    let mut plan = Plan::decode(&std::fs::read(path).unwrap()).unwrap();
    plan.run_id = 0;
    plan
}

#[test]
fn the_robust_optimiser_on_two_workers_finds_the_plan_it_finds_alone() {
    let farm = Farm::new("workers-robust");
    let _workers = [farm.worker("r1"), farm.worker("r2")];
    farm.wait_for(2);
    let optimise = |out: &str, workers: bool| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_octotwin-optimizer"));
        cmd.args(["--task", "peg-in-hole", "--robust", "3", "--max-runs", "4"])
            .args(["--out", out, "--journal", &format!("{out}.jsonl")])
            .current_dir(&farm.dir);
        if workers {
            let own = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
            cmd.args([
                "--workers",
                "--cell",
                &farm.name,
                "-l",
                &own,
                "-e",
                &farm.listen,
            ]);
        }
        let out = cmd.output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "{stderr}");
        stderr
    };
    optimise("alone.json", false);
    let stderr = optimise("spread.json", true);
    let line = stderr
        .lines()
        .find(|l| l.starts_with("evaluations:"))
        .unwrap_or_else(|| panic!("no tally: {stderr}"));
    assert!(
        line.contains("\"r1\"") && line.contains("\"r2\"") && line.contains(" 0 asked again"),
        "{line}"
    );
    assert_eq!(
        read_plan(&farm.dir.join("alone.json")),
        read_plan(&farm.dir.join("spread.json"))
    );
}
