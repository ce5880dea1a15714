//! A plant that is not its description (`octotwin-twin --perturb`), as real processes: the
//! twin says how it is perturbed, carries a payload nobody told the controller about, and the
//! same plan then draws measurably more current than on the nominal plant.

use octotwin_testkit as common;

use octotwin_core::msg::{Plan, RunOutcome, RunRecord, TwinInfo};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot};

fn run(name: &str, twin: Vec<String>, plan: &Plan) -> (RunRecord, TwinInfo) {
    let cell = common::start(
        name,
        &[("octotwin-twin", twin), ("octotwin-controller", vec![])],
    );
    let client = cell.client();
    for c in [Component::Twin, Component::Controller] {
        client
            .wait_for(c, std::time::Duration::from_secs(20))
            .unwrap();
    }
    let record = client.run(plan).expect("run");
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    (record, common::info(&cell, Component::Twin))
}

#[test]
fn a_hidden_payload_is_carried_reported_in_the_info_and_costs_current() {
    let mut plan = tasks::build(&Robot::reference(), TaskKind::BShape, 2)
        .unwrap()
        .plan;
    plan.run_id = 1;
    let file = common::repo_path("robot/perturbed/payload.toml");
    let twin = vec!["--perturb".to_string(), file.display().to_string()];
    let (nominal, _) = run("perturbed-nominal", vec![], &plan);
    let (loaded, info) = run("perturbed-payload", twin, &plan);
    // The twin states its perturbation and carries the plan's payload plus the hidden one.
    assert_eq!(info.perturbation["payload"], serde_json::json!([0.4, 0.4]));
    assert_eq!(info.requested_payload, plan.payload);
    assert_eq!(info.payload, [0.4, 0.4]);
    // The controller's gravity feed-forward does not know the 0.4 kg: the shoulders, which
    // hold it, draw more current (measured 3.29 → 3.46 A: the lockstep twin without noise is
    // deterministic, so any difference is the plant's), and the tracking is worse (the
    // wrists' error doubled, 0.62 → 1.36 mrad).
    let shoulder = |r: &RunRecord| r.peak_current[1].max(r.peak_current[5]);
    println!(
        "shoulder peak current {:.3} → {:.3} A, max error {:?} → {:?}",
        shoulder(&nominal),
        shoulder(&loaded),
        nominal.max_error,
        loaded.max_error
    );
    assert!(shoulder(&loaded) > shoulder(&nominal) + 0.1);
    let worst = |r: &RunRecord| r.max_error.iter().fold(0.0f64, |m, e| m.max(*e));
    assert!(worst(&loaded) > 1.5 * worst(&nominal));
}
