//! `octotwin-twin model`: the JSON-lines filter through the real binary.

use std::io::Write;
use std::process::{Command, Stdio};

use octotwin_core::dynamics::RobotModel;
use octotwin_core::{JOINTS, Robot};

#[test]
fn model_filter_answers_each_line_and_survives_bad_ones() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_octotwin-twin"))
        .arg("model")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let q = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7, -0.8];
    let request = serde_json::json!({"q": q, "qd": vec![0.5; JOINTS], "qdd": vec![1.0; JOINTS], "payload": [1.0, 2.0]});
    let input = format!("{request}\nnot json\n{{\"q\":[1,2,3]}}\n{{\"q\":{q:?}}}\n");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4);
    assert!(lines[1]["error"].is_string() && lines[2]["error"].is_string());
    let want =
        RobotModel::new(&Robot::reference()).terms(&q, &[0.5; JOINTS], &[1.0; JOINTS], [1.0, 2.0]);
    let got = &lines[0];
    for j in 0..JOINTS {
        assert_eq!(got["gravity"][j].as_f64().unwrap(), want.gravity[j]);
        assert_eq!(
            got["inverse_dynamics"][j].as_f64().unwrap(),
            want.inverse_dynamics[j]
        );
        for c in 0..JOINTS {
            assert_eq!(
                got["mass_matrix"][j][c].as_f64().unwrap(),
                want.mass_matrix[(j, c)]
            );
        }
    }
    // Defaults: q̇ = q̈ = 0 and no payload, so inverse dynamics is the gravity vector.
    assert_eq!(lines[3]["inverse_dynamics"], lines[3]["gravity"]);
}
