//! Multi-host: `deploy/netns/run.sh` puts twin, controller, optimiser and viewer on four
//! network namespaces joined by a bridge and runs the optimiser across them. Where the
//! machine cannot make namespaces (not root, no iproute2), the test says so and skips.

use octotwin_testkit as common;

use std::process::Command;

use octotwin_core::process::sibling_binary;

fn namespaces_available() -> Result<(), String> {
    let probe = format!("octoprobe{}", std::process::id());
    let add = Command::new("ip").args(["netns", "add", &probe]).output();
    match add {
        Ok(out) if out.status.success() => {
            let _ = Command::new("ip").args(["netns", "del", &probe]).status();
            Ok(())
        }
        Ok(out) => Err(String::from_utf8_lossy(&out.stderr).trim().to_string()),
        Err(e) => Err(format!("no `ip` command: {e}")),
    }
}

#[test]
fn the_optimiser_runs_across_four_network_namespaces() {
    if let Err(why) = namespaces_available() {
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
