//! The controller binary refuses bad options with a clear message instead of starting.
//! (Being an integration test of this package, it also makes `cargo test --workspace` build
//! the binary that the workspace's cross-component tests start.)

use std::process::Command;

#[test]
fn bad_options_are_refused_with_a_reason() {
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_octotwin-controller"))
            .args(args)
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (ok, err) = run(&["--trip-factor", "0.5"]);
    assert!(!ok && err.contains("trip factor"), "{err}");
    let (ok, err) = run(&["--bandwidth=-1"]);
    assert!(!ok && err.contains("positive"), "{err}");
    let (ok, err) = run(&["--cell", "a/b"]);
    assert!(!ok && err.contains("cell name"), "{err}");
}
