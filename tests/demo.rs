//! `octotwin demo`: the first command of the README, end to end with every binary: it converges
//! and writes its recording and its report.

mod common;

use std::process::Command;

use octotwin_core::Message;
use octotwin_core::msg::Plan;
use octotwin_core::process::sibling_binary;
use octotwin_core::tasks::{self, TaskKind};

#[test]
fn the_demo_converges_and_writes_a_recording() {
    let dir = common::scratch("demo");
    let stdout = common::stdout_of_success(
        Command::new(sibling_binary("octotwin").unwrap())
            .args(["demo", "--method", "paper", "--max-runs", "20"])
            .current_dir(&dir),
    );
    assert!(stdout.contains("converged"), "{stdout}");
    let best =
        Plan::decode(&std::fs::read(dir.join("octotwin-demo-best-plan.json")).unwrap()).unwrap();
    let start = tasks::build(&octotwin_core::Robot::reference(), TaskKind::BShape, 2)
        .unwrap()
        .plan;
    assert!(
        best.p_tot() < 0.5 * start.p_tot(),
        "{} vs {}",
        best.p_tot(),
        start.p_tot()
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
