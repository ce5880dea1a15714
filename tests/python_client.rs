//! The Python client of `examples/python` (eclipse-zenoh, written from `docs/wire.md`) on a
//! real cell: it decodes a state by hand, runs a plan, reads its record and a refusal, and
//! each of those is checked against what the Rust side decoded or wrote. Its offline decoder
//! refuses the payloads the Rust decoder refuses.

use octotwin_testkit as common;

use std::io::Read;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use octotwin_core::msg::{JointState, Plan, RunOutcome, RunRecord, StateFlags};
use octotwin_core::{JOINTS, Message};
use zenoh::Wait;

const CLIENT: &str = "examples/python/octotwin_client.py";

/// Why `python3` with `import zenoh` is not usable here, if it is not.
fn python_with_zenoh() -> Result<String, String> {
    common::python_with(
        &["zenoh"],
        &["eclipse-zenoh"],
        "python3 -m pip install eclipse-zenoh==1.10.2",
    )
}

/// Runs the client with `args`, killed after `timeout`: (success, stdout, stderr).
fn run_client(args: &[String], timeout: Duration) -> (bool, String, String) {
    let mut child = Command::new("python3")
        .arg(common::repo_path(CLIENT))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 starts");
    let drain = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = pipe.read_to_string(&mut text);
            text
        })
    };
    let stdout = drain(Box::new(child.stdout.take().unwrap()));
    let stderr = drain(Box::new(child.stderr.take().unwrap()));
    let deadline = Instant::now() + timeout;
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for python3") {
            break Some(status);
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let (stdout, stderr) = (stdout.join().unwrap(), stderr.join().unwrap());
    assert!(
        status.is_some(),
        "the client did not end within {timeout:?}\n{stdout}\n{stderr}"
    );
    (status.unwrap().success(), stdout, stderr)
}

/// The rest of the first line of `text` that starts with `prefix`.
fn line_after<'a>(text: &'a str, prefix: &str) -> &'a str {
    text.lines()
        .find_map(|l| l.strip_prefix(prefix))
        .unwrap_or_else(|| panic!("no line `{prefix}…` in\n{text}"))
}

/// The number after `name ` in a `, `-separated line (`outcome completed, steps 12`).
fn field<'a>(line: &'a str, name: &str) -> &'a str {
    line.split(", ")
        .find_map(|part| part.strip_prefix(name)?.strip_prefix(' '))
        .unwrap_or_else(|| panic!("no `{name}` in `{line}`"))
        .trim_end_matches(" s")
}

#[test]
fn the_python_client_decodes_a_state_runs_a_plan_and_reports_a_refusal() {
    let version = match python_with_zenoh() {
        Ok(v) => v,
        Err(why) => {
            println!("SKIPPED: {why}");
            return;
        }
    };
    println!("python3 with eclipse-zenoh {version}");
    let cell = common::twin_and_controller("python-client");

    // Leave the robot resting at a pose with a different angle on every joint, after a few
    // thousand steps (a step of two varint bytes at least), so the state the client decodes
    // has something to get wrong.
    let pose: [f64; JOINTS] = [0.10, 0.20, -0.30, 0.15, -0.10, -0.20, 0.30, -0.15];
    let setup = Plan {
        schema: Plan::VERSION,
        run_id: 60,
        via: vec![[0.0; JOINTS], pose],
        segment_times: vec![2.0],
        transition_times: vec![0.4, 0.4],
        payload: [0.0; 2],
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: "rest pose for the python client".into(),
    };
    let setup = cell.client().run(&setup).expect("the set-up run");
    assert_eq!(setup.outcome, RunOutcome::Completed, "{:?}", setup.reason);

    // Every state published from now on, as the Rust decoder reads it.
    let states: Arc<Mutex<Vec<JointState>>> = Arc::default();
    let seen = states.clone();
    let _sub = cell
        .session
        .declare_subscriber(cell.keys.twin_state())
        .callback(move |s| {
            if let Ok(state) = JointState::decode(&s.payload().to_bytes()) {
                seen.lock().unwrap().push(state);
            }
        })
        .wait()
        .expect("state subscriber");
    std::thread::sleep(Duration::from_millis(200)); // a few republished states

    let mut args = vec!["--cell".to_string(), cell.name.clone()];
    for e in &cell.local.endpoints {
        args.extend(["-e".to_string(), e.clone()]);
    }
    args.extend(["--run-id".into(), "61".into()]);
    let (ok, out, err) = run_client(&args, Duration::from_secs(120));
    println!("{out}");
    if !err.is_empty() {
        println!("stderr: {err}");
    }
    assert!(ok, "the client failed\n{out}\n{err}");

    // (a) The state it decoded by hand is one the twin published, field for field.
    let decoded: JointState =
        serde_json::from_str(line_after(&out, "JointState JSON: ")).expect("state JSON");
    assert!(
        states.lock().unwrap().contains(&decoded),
        "the client's state {decoded:?} was never published"
    );
    assert!(
        decoded.step >= setup.steps && decoded.step >= 128,
        "{decoded:?}"
    );
    assert!(decoded.flags.contains(StateFlags::BRAKES), "{decoded:?}");
    for (q, want) in decoded.q.iter().zip(pose) {
        assert!((q - want).abs() < 5e-3, "{:?} against {pose:?}", decoded.q);
    }
    let summary = line_after(&out, "JointState: ");
    assert!(
        summary.starts_with(&format!("step {}, ", decoded.step)),
        "{summary}"
    );

    // (b), (c) The run it planned completed, and the record it printed is the one on disk.
    assert!(out.contains("plan 61: accepted"), "{out}");
    let line = line_after(&out, "RunRecord 61: ");
    let record =
        RunRecord::decode(&std::fs::read(cell.dir.join("runs/run-000061.json")).unwrap()).unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    assert_eq!(field(line, "outcome"), "completed", "{line}");
    assert_eq!(field(line, "steps"), record.steps.to_string(), "{line}");
    let number = |name| field(line, name).parse::<f64>().expect(name);
    assert_eq!(number("planned_p_tot"), record.planned_p_tot, "{line}");
    assert_eq!(number("achieved_p_tot"), record.achieved_p_tot, "{line}");
    assert_eq!(record.label, "python client");
    assert!(record.within_limits(), "{record:?}");

    // The plan outside the limits was refused with the controller's reason and never ran.
    let reason = line_after(&out, "plan 62 (outside the limits): refused: ");
    assert!(
        reason.contains("via point 1 joint 2") && reason.contains("outside"),
        "{reason}"
    );
    assert!(!cell.dir.join("runs/run-000062.json").exists());
    assert!(out.lines().any(|l| l == "ok"), "{out}");
}

#[test]
fn the_python_decoder_refuses_what_the_rust_decoder_refuses() {
    if let Err(why) = Command::new("python3").arg("--version").output() {
        println!("SKIPPED: python3 does not start ({why})");
        return;
    }
    let dir = common::scratch("python-decoder");
    let state = JointState {
        schema: JointState::VERSION,
        step: 1 << 40,
        sim_time: 1099511627.776,
        q: std::array::from_fn(|j| 0.1 * j as f64 - 0.35),
        qd: std::array::from_fn(|j| -0.01 * j as f64),
        current: std::array::from_fn(|j| 1.5 - j as f64),
        torque: std::array::from_fn(|j| 3.25 * j as f64),
        flags: StateFlags(StateFlags::ENABLED.0 | StateFlags::VOLTAGE_SATURATED.0),
    };
    let good = state.encode();
    let mut trailing = good.clone();
    trailing.push(0);
    let nan = JointState {
        torque: [f64::NAN; JOINTS],
        ..state.clone()
    }
    .encode();
    let newer = JointState {
        schema: JointState::VERSION + 1,
        ..state.clone()
    }
    .encode();
    let mut overlong = vec![0x03];
    overlong.extend([0xff; 11]);
    let cases: [(&str, Vec<u8>, Option<&str>); 6] = [
        ("good", good.clone(), None),
        (
            "truncated",
            good[..good.len() - 3].to_vec(),
            Some("truncated"),
        ),
        ("trailing", trailing, Some("1 bytes left over")),
        ("nan", nan, Some("non-finite")),
        ("newer-version", newer, Some("schema version 4")),
        (
            "overlong-varint",
            overlong,
            Some("varint longer than 10 bytes"),
        ),
    ];
    let mut args = Vec::new();
    for (name, bytes, _) in &cases {
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        args.push(path.display().to_string());
    }
    let mut all = vec!["--decode".to_string()];
    all.extend(args.iter().cloned());
    let (ok, out, err) = run_client(&all, Duration::from_secs(30));
    println!("{out}{err}");
    assert!(!ok, "bad payloads must make the decoder fail");
    for ((name, bytes, why), path) in cases.iter().zip(&args) {
        let verdict = line_after(&out, &format!("{path}: "));
        match why {
            None => {
                let decoded: JointState = serde_json::from_str(
                    verdict
                        .strip_prefix("JointState JSON: ")
                        .unwrap_or_else(|| panic!("{name}: {verdict}")),
                )
                .unwrap();
                assert_eq!(decoded, state);
                assert_eq!(JointState::decode(bytes).unwrap(), state);
            }
            Some(why) => {
                assert!(
                    verdict.starts_with("refused: ") && verdict.contains(why),
                    "{name}: {verdict}"
                );
                assert!(JointState::decode(bytes).is_err(), "{name}");
            }
        }
    }
}
