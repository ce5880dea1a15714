//! The crate floors of docs/architecture.md: which workspace crate may import which. Read
//! from `cargo metadata`, so a new arrow up (or a new crate not placed on a floor) fails
//! here. Only normal dependencies count; tests and benchmarks may use any crate.

use std::collections::{BTreeMap, BTreeSet};

/// Each workspace crate and the workspace crates it may depend on.
const FLOORS: &[(&str, &[&str])] = &[
    // Floor 0: messages, robot description, kinematics, dynamics, trajectories, the client.
    ("octotwin-core", &[]),
    // Floor 1: the time-optimal bound; ROS 2 messages, their CDR and MCAP files of them.
    ("octotwin-topp", &["octotwin-core"]),
    ("octotwin-rosmsg", &["octotwin-core"]),
    // Test support, a dev-dependency only (no crate may depend on it for its build).
    ("octotwin-testkit", &["octotwin-core"]),
    // Floor 2: the controller (plans, the bound in every record); never the plant. The
    // plant simulator (with the shadow's replay of MCAP bags) and identification (from run
    // files or MCAP bags).
    ("octotwin-controller", &["octotwin-core", "octotwin-topp"]),
    ("octotwin-twin", &["octotwin-core", "octotwin-rosmsg"]),
    ("octotwin-ident", &["octotwin-core", "octotwin-rosmsg"]),
    // Floor 3: the optimiser (embedded cells run the plant and the controller), the viewer.
    (
        "octotwin-optimizer",
        &[
            "octotwin-core",
            "octotwin-topp",
            "octotwin-controller",
            "octotwin-twin",
        ],
    ),
    ("octotwin-viewer", &["octotwin-core", "octotwin-rosmsg"]),
    // The ROS 2 bridge: the cell's messages on rmw_zenoh.
    ("octotwin-ros2", &["octotwin-core", "octotwin-rosmsg"]),
    // Floor 4: the launcher, which starts every component.
    (
        "octotwin",
        &[
            "octotwin-core",
            "octotwin-ident",
            "octotwin-optimizer",
            "octotwin-ros2",
            "octotwin-viewer",
        ],
    ),
];

/// Every workspace crate's normal dependencies on other workspace crates.
fn workspace_arrows() -> BTreeMap<String, BTreeSet<String>> {
    let out = std::process::Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata starts");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let packages = meta["packages"].as_array().unwrap();
    let members: BTreeSet<String> = packages
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect();
    packages
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].is_null())
                .map(|d| d["name"].as_str().unwrap().to_string())
                .filter(|name| members.contains(name))
                .collect();
            (p["name"].as_str().unwrap().to_string(), deps)
        })
        .collect()
}

#[test]
fn no_crate_imports_a_crate_above_its_floor() {
    let allowed: BTreeMap<&str, BTreeSet<&str>> = FLOORS
        .iter()
        .map(|(name, deps)| (*name, deps.iter().copied().collect()))
        .collect();
    let arrows = workspace_arrows();
    let mut wrong = Vec::new();
    for (name, deps) in &arrows {
        let Some(may) = allowed.get(name.as_str()) else {
            wrong.push(format!(
                "{name} is on no floor (add it to FLOORS and the doc)"
            ));
            continue;
        };
        for dep in deps {
            if !may.contains(dep.as_str()) {
                wrong.push(format!("{name} → {dep}"));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "arrows the floors do not allow: {wrong:?}"
    );
    // The floors name no crate that is gone.
    for name in allowed.keys() {
        assert!(arrows.contains_key(*name), "{name} is not in the workspace");
    }
}
