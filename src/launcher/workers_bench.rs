//! `octotwin bench --workers`: evaluations spread over `octotwin-optimizer worker`
//! processes (one evaluation thread each) on this host, against the same evaluations in
//! this process, and the projection for several hosts from the measured costs.

use std::path::Path;
use std::time::{Duration, Instant};

use octotwin_core::msg::{EvalReply, EvalRequest, Plan};
use octotwin_core::process::{ChildGuard, free_loopback_port, sibling_binary};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Message, Robot};
use octotwin_optimizer::runner::{Spread, draw};
use octotwin_optimizer::workers::{IN_FLIGHT, OnWorkers, Workers, evaluate};

use super::measure::Table;

/// Plants of each measured batch (evaluations of one plan).
const PLANTS: u64 = 12;

/// Hosts of the projection.
const HOSTS: [usize; 3] = [4, 16, 64];

/// Measures the worker rows.
pub fn measure(dir: &Path, t: &mut Table) -> anyhow::Result<()> {
    let robot = Robot::reference();
    let mut plan = tasks::build(&robot, TaskKind::BShape, 2)?.plan;
    plan.run_id = 1;
    let plants = draw(Spread::AsBuilt, (PLANTS, 1))?;
    let (eval_s, asker_s) = in_process_costs(&robot, &plan, &plants)?;
    let cell = format!("benchworkers{}", std::process::id());
    let listen = format!("tcp/127.0.0.1:{}", free_loopback_port()?);
    let args = ZenohArgs::endpoints(&cell, std::slice::from_ref(&listen), &[]);
    let session = args.open(Component::Optimizer)?;
    let workers = Workers::new(&session, &args.keys()?, IN_FLIGHT, Duration::from_secs(300))?;
    let mut started = Vec::new();
    let mut rates = Vec::new();
    for n in [1, 2] {
        started.push(worker(dir, &cell, &listen, n)?);
        anyhow::ensure!(
            workers.wait_for(n, Duration::from_secs(30)),
            "{n} workers not up"
        );
        let mut cell = OnWorkers::new(&workers, &robot, &plants)?;
        cell.run_each(&plan)?; // warm: the links and the workers' first cells
        let began = Instant::now();
        cell.run_each(&plan)?;
        let wall = began.elapsed().as_secs_f64();
        anyhow::ensure!(
            cell.tally.local == 0,
            "evaluations ran in the bench's process"
        );
        rates.push(PLANTS as f64 / wall);
    }
    let [one, two] = [rates[0], rates[1]];
    t.row(
        "evaluation workers: two over one (one evaluation thread each, this host)",
        format!("{:.2}× the evaluations per second", two / one),
        &format!(
            "{one:.2} and {two:.2} evaluations/s ({PLANTS} plants of a B-shape plan, \
             {IN_FLIGHT} in flight per worker); goal ≥ 1.8×"
        ),
    );
    // One worker keeps one evaluation running and the next queued: the time above one
    // in-process evaluation is what the network and the coding add per evaluation.
    let network_s = (1.0 / one - eval_s).max(0.0);
    t.row(
        "evaluation cost: in process, added by a worker, the asker's share",
        format!(
            "{:.0} ms, {:.1} ms, {:.2} ms",
            eval_s * 1e3,
            network_s * 1e3,
            asker_s * 1e3
        ),
        "one evaluation on a fresh embedded cell; 1/(one worker's rate) − that; \
         encoding the request and decoding the reply",
    );
    for hosts in HOSTS {
        // Each host's 2 workers answer at 1/(eval + network); the asker codes every
        // evaluation on one thread, which bounds the whole.
        let rate = (hosts as f64 * 2.0 / (eval_s + network_s)).min(1.0 / asker_s);
        t.row(
            &format!("projected: {hosts} hosts of 2 cores, 2 workers each"),
            format!("{rate:.0} evaluations/s"),
            &format!(
                "min(hosts·2/(eval + network), 1/asker) from the row above; a robust \
                 batch of 16 plants in {:.2} s",
                (16.0 / (hosts as f64 * 2.0)).ceil() * (eval_s + network_s)
            ),
        );
    }
    drop(started);
    let _ = zenoh::Wait::wait(session.close());
    Ok(())
}

/// Median wall time of one evaluation in this process (five plants, one thread), and the
/// asker's coding of one request and its reply.
fn in_process_costs(
    robot: &Robot,
    plan: &Plan,
    plants: &[impl serde::Serialize],
) -> anyhow::Result<(f64, f64)> {
    let mut walls = Vec::new();
    let mut coding = Vec::new();
    for (job, plant) in plants.iter().take(5).enumerate() {
        let request = EvalRequest {
            schema: EvalRequest::VERSION,
            job: job as u64,
            plan: plan.clone(),
            plant: serde_json::to_value(plant)?,
        };
        let began = Instant::now();
        let reply = evaluate(robot, &request);
        walls.push(began.elapsed().as_secs_f64());
        let answer = reply.encode();
        let began = Instant::now();
        let bytes = request.encode();
        let decoded = EvalReply::decode(&answer)?;
        coding.push(began.elapsed().as_secs_f64());
        anyhow::ensure!(decoded.record.is_some() && !bytes.is_empty(), "no record");
    }
    walls.sort_by(f64::total_cmp);
    coding.sort_by(f64::total_cmp);
    Ok((walls[walls.len() / 2], coding[coding.len() / 2]))
}

/// Starts worker `n` of `cell`, connected to `listen`.
fn worker(dir: &Path, cell: &str, listen: &str, n: usize) -> anyhow::Result<ChildGuard> {
    let own = format!("tcp/127.0.0.1:{}", free_loopback_port()?);
    let child = std::process::Command::new(sibling_binary("octotwin-optimizer")?)
        .args([
            "worker",
            "--cell",
            cell,
            "--id",
            &format!("w{n}"),
            "--threads",
            "1",
        ])
        .args(["-l", &own, "-e", listen])
        .current_dir(dir)
        .stdin(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()?;
    Ok(ChildGuard(child))
}
