//! The launcher's supervision of the processes it starts: a one-shot process (the demo's
//! optimiser) runs to its end while the cell it works on stays up. If a component of that
//! cell exits first, the one-shot process is stopped and the launcher says which component
//! went, instead of the optimiser waiting out its timeouts for a cell that is gone.

use std::process::{Command, ExitStatus};
use std::time::Duration;

use octotwin_core::client::block_on;
use octotwin_core::process::LocalCell;

/// How often the cell's processes are looked at while the one-shot process runs.
const POLL: Duration = Duration::from_millis(200);

/// Runs `cmd` to its end while every process of `cell` lives: its exit status, or an error
/// naming the component that exited first (the process is then killed).
pub fn run_beside(cmd: Command, cell: &mut LocalCell) -> anyhow::Result<ExitStatus> {
    block_on(async {
        let mut child = tokio::process::Command::from(cmd)
            .kill_on_drop(true)
            .spawn()?;
        let mut poll = tokio::time::interval(POLL);
        loop {
            tokio::select! {
                status = child.wait() => return Ok(status?),
                _ = poll.tick() => {
                    if let Some((binary, status)) = cell.exited() {
                        anyhow::bail!("{binary} exited ({status}) while the cell was in use");
                    }
                }
            }
        }
    })?
}

#[cfg(test)]
use octotwin_testkit as common;

#[cfg(test)]
mod tests {
    use super::*;

    /// A real twin on a loopback port of its own, in a scratch directory.
    fn twin_cell(name: &str) -> super::common::TestCell {
        super::common::start(name, &[("octotwin-twin", Vec::new())])
    }

    #[test]
    fn a_process_that_ends_while_the_cell_lives_gives_its_status() {
        let mut cell = twin_cell("supervise-ends");
        let status = run_beside(Command::new("true"), &mut cell.local).expect("runs");
        assert!(status.success());
        let mut failing = Command::new("sh");
        failing.args(["-c", "exit 3"]);
        let status = run_beside(failing, &mut cell.local).expect("runs");
        assert_eq!(status.code(), Some(3));
    }

    #[test]
    fn a_component_that_exits_stops_the_process_and_is_named() {
        let mut cell = twin_cell("supervise-crash");
        let pid = cell.local.child("octotwin-twin").expect("the twin").id();
        // The twin is killed a second into a process that would run for ten minutes.
        let killer = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs(1));
            std::process::Command::new("kill")
                .args(["-9", &pid.to_string()])
                .status()
        });
        let mut long = Command::new("sleep");
        long.arg("600");
        let err = run_beside(long, &mut cell.local).expect_err("the twin exited");
        assert!(err.to_string().contains("octotwin-twin exited"), "{err}");
        assert!(killer.join().expect("joins").expect("kill runs").success());
    }
}
