//! `octotwin demo`: the first command of the README, end to end with every binary: it converges,
//! tells its story and nothing else (no log lines), runs the time-optimal timing of the best
//! path after the paper's rule, and writes its recording, its report and the faster plan.

use octotwin_testkit as common;

use std::process::Command;

use octotwin_core::Message;
use octotwin_core::msg::Plan;
use octotwin_core::process::sibling_binary;
use octotwin_core::tasks::{self, TaskKind};

#[test]
fn the_demo_converges_and_writes_a_recording() {
    let dir = common::scratch("demo");
    // As a user runs it: no RUST_LOG (the CI's own setting would turn the logs back on).
    let out = Command::new(sibling_binary("octotwin").unwrap())
        .args(["demo", "--method", "paper", "--max-runs", "20"])
        .env_remove("RUST_LOG")
        .current_dir(&dir)
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "{stdout}\n{stderr}");
    println!("{stdout}");
    assert!(stdout.contains("converged"), "{stdout}");
    // Nobody's log lines: not Zenoh's, not a component's, not the launcher's.
    let logged: Vec<&str> = [stdout.as_str(), stderr.as_str()]
        .into_iter()
        .flat_map(str::lines)
        .filter(|l| {
            [" INFO ", " WARN ", " DEBUG ", "zenoh"]
                .iter()
                .any(|w| l.contains(w))
        })
        .collect();
    assert!(
        logged.is_empty(),
        "log lines in the demo's output: {logged:#?}"
    );
    // The table shows every run's bound and gap, the summary both methods against it.
    assert!(stdout.contains("bound [s]    gap"), "{stdout}");
    assert!(stdout.contains("paper rule"), "{stdout}");
    let time_optimal = stdout
        .lines()
        .find(|l| l.trim_start().starts_with("time-optimal ") && l.contains(" s in "))
        .unwrap_or_else(|| panic!("no time-optimal line in the summary: {stdout}"));
    // The goal: the time-optimal timing of the best path within 3 % of its record's bound.
    let gap: f64 = time_optimal
        .split(", ")
        .nth(1)
        .and_then(|t| t.split(" % above its bound").next())
        .and_then(|g| g.trim().parse().ok())
        .unwrap_or_else(|| panic!("no gap in {time_optimal}"));
    assert!(gap <= 3.0, "{time_optimal}");
    // Every accepted run of the table, the paper rule's and the timing's, within the limits:
    // its current and velocity ratios at most 1.
    let accepted: Vec<Vec<&str>> = stdout
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|f| f.len() >= 9 && f[0].parse::<u32>().is_ok() && f.last() == Some(&"yes"))
        .collect();
    assert!(accepted.len() >= 2, "{stdout}");
    for f in &accepted {
        // run, p_tot, bound, gap and "%", current, velocity, …
        let ratio = |k: usize| f[k].parse::<f64>().unwrap_or(f64::INFINITY);
        assert!(ratio(5) <= 1.0 && ratio(6) <= 1.0, "{f:?}");
    }
    let best =
        Plan::decode(&std::fs::read(dir.join("octotwin-demo-best-plan.json")).unwrap()).unwrap();
    let start = tasks::build(&octotwin_core::Robot::reference(), TaskKind::BShape, 2)
        .unwrap()
        .plan;
    assert!(
        best.duration() < 0.5 * start.p_tot(),
        "{} vs {}",
        best.duration(),
        start.p_tot()
    );
    // The faster of the two is the one written: the time-optimal timing of the same path.
    assert!(
        best.timing.is_some(),
        "the best plan is not the time-optimal one"
    );
    assert!(
        stdout.contains(&format!("best plan ({:.3} s) written to", best.duration())),
        "{stdout}"
    );
    let rrd = std::fs::metadata(dir.join("octotwin-demo.rrd")).unwrap();
    assert!(rrd.len() > 1_000_000, "recording of {} bytes", rrd.len());
    // The report beside the recording, its path printed: every joint's track record.
    assert!(
        stdout.contains("report written to octotwin-demo.html"),
        "{stdout}"
    );
    let html = std::fs::read_to_string(dir.join("octotwin-demo.html")).unwrap();
    assert_eq!(html.matches("data-plot=\"track\"").count(), 8 * 3);
}
