//! Shared set-up of the optimiser's integration tests.

use std::path::PathBuf;

/// A fresh scratch directory `test-scratch/{name}` under the target directory, one per test
/// (the next run of the test clears it; nothing piles up in the system's temporary
/// directory).
pub fn scratch(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target directory")
        .join("test-scratch")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch directory");
    dir
}
