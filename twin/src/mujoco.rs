//! MuJoCo's model of the same robot, for comparison: `twin/mujoco/octotwin_mujoco.py` (its
//! text is built in) run with python3 where the `mujoco` package is installed. It loads the
//! robot's URDF, adds the drive table's rotor inertias, friction and motors, and either
//! times MuJoCo's step at the twin's bench state or answers mass matrices and bias forces.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

use octotwin_core::Robot;
use octotwin_core::bench::MujocoBench;
use octotwin_core::robot::{DRIVES_FILE, URDF_FILE};

/// The script's text.
pub const SCRIPT: &str = include_str!("../mujoco/octotwin_mujoco.py");

/// The script's exit status when the `mujoco` package cannot be imported.
const ABSENT: i32 = 3;

/// Runs the script's `mode` on the robot directory `dir` with `input` on its standard input;
/// its standard output, or why there is none (python3 or mujoco absent, or the script failed).
pub fn run(mode: &str, dir: &Path, input: &str) -> Result<String, String> {
    let mut child = Command::new("python3")
        .arg("-c")
        .arg(SCRIPT)
        .arg(mode)
        .arg(dir)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("python3 does not start ({e})"))?;
    if let Some(mut stdin) = child.stdin.take() {
        stdin
            .write_all(input.as_bytes())
            .map_err(|e| format!("writing to the script: {e}"))?;
    }
    let out = child
        .wait_with_output()
        .map_err(|e| format!("waiting for the script: {e}"))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    let last = stderr.lines().last().unwrap_or_default().to_string();
    match out.status.code() {
        Some(0) => Ok(String::from_utf8_lossy(&out.stdout).into_owned()),
        Some(ABSENT) => Err(last),
        _ => Err(format!("the MuJoCo script failed ({}): {last}", out.status)),
    }
}

/// MuJoCo's step timed on the robot in `dir`, or on `robot`'s reference description
/// written to a scratch directory when there is no `dir`; why not, when it cannot be.
pub fn bench(dir: Option<&Path>) -> Result<MujocoBench, String> {
    let out = match dir {
        Some(dir) => run("bench", dir, ""),
        None => {
            let scratch =
                std::env::temp_dir().join(format!("octotwin-mujoco-{}", std::process::id()));
            let (urdf, drives) = Robot::reference_texts();
            std::fs::create_dir_all(&scratch)
                .and_then(|_| std::fs::write(scratch.join(URDF_FILE), urdf))
                .and_then(|_| std::fs::write(scratch.join(DRIVES_FILE), drives))
                .map_err(|e| format!("writing {}: {e}", scratch.display()))?;
            let out = run("bench", &scratch, "");
            let _ = std::fs::remove_dir_all(&scratch);
            out
        }
    }?;
    serde_json::from_str(out.trim()).map_err(|e| format!("the MuJoCo script's answer: {e}"))
}
