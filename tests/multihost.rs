//! Multi-host: `deploy/netns/run.sh` puts twin, controller, optimiser and viewer on four
//! network namespaces joined by a bridge and runs the optimiser across them. Where the
//! machine cannot make namespaces (not root, no iproute2), the test says so and skips.

use octotwin_testkit as common;

use std::process::Command;

use octotwin_core::process::sibling_binary;

#[test]
fn the_optimiser_runs_across_four_network_namespaces() {
    if let Err(why) = common::netns::available() {
        eprintln!("SKIPPED the multi-host test: network namespaces unavailable here ({why})");
        return;
    }
    let twin = sibling_binary("octotwin-twin").unwrap();
    let bin = twin.parent().unwrap();
    let script = common::repo_path("deploy/netns/run.sh");
    let stdout = common::stdout_of_success(
        Command::new("bash")
            .arg(script)
            .arg(bin)
            .args(["peg-in-hole", "3"])
            .env("OCTOTWIN_NETNS_TAG", (std::process::id() % 200).to_string()),
    );
    assert!(
        stdout.contains("netns: 3 run records") && stdout.contains("netns: OK"),
        "{stdout}"
    );
}
