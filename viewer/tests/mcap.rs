//! The viewer recording a real lockstep run to MCAP (`--save-mcap`), read back by other
//! tools: Foxglove's Python `mcap` with `mcap-ros2-support` finds the ROS 2 profile, the
//! compressed indexed chunks and every channel, and decodes every `/joint_states` message to
//! the very state the twin published (none missing beyond what the viewer reports dropped);
//! the pinned rerun 0.36.3 CLI converts the file to an `.rrd` with `/joint_states` as scalar
//! series. A viewer killed with SIGKILL leaves a file read up to its last finished chunk; a
//! full disk stops the viewer with an error naming the file.
//! The Python checks say SKIPPED without the packages, the rerun one without the CLI.

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use octotwin_core::client::CellClient;
use octotwin_core::msg::{JointState, OptimizerStatus, RunOutcome, RunRecord, ViewerInfo};
use octotwin_core::process::{ChildLog, LocalCell, sibling_binary, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Keys, Message, Robot};
use octotwin_rosmsg::bag::read_topic;
use octotwin_rosmsg::convert::Converter;
use octotwin_rosmsg::msgs;
use serde_json::Value;
use zenoh::{Session, Wait};

use octotwin_testkit as common;

const SCRIPT: &str = "tests/python/read_mcap.py";

/// A cell of twin, controller and viewer (with `viewer` arguments) and a test session that
/// keeps every state the twin publishes.
struct Recorded {
    local: LocalCell,
    session: Session,
    keys: Keys,
    published: Arc<Mutex<Vec<JointState>>>,
}

fn start(name: &str, dir: &Path, viewer: &[&str]) -> Recorded {
    let viewer = viewer.iter().map(|s| s.to_string()).collect();
    let local = spawn_local(
        name,
        &[
            ("octotwin-twin", vec![]),
            ("octotwin-controller", vec![]),
            ("octotwin-viewer", viewer),
        ],
        dir,
        ChildLog::Inherit,
    )
    .unwrap();
    let args = ZenohArgs::endpoints(name, &[], &local.endpoints);
    let session = args.open(Component::Launcher).unwrap();
    let keys = args.keys().unwrap();
    let published = Arc::new(Mutex::new(Vec::new()));
    let sink = published.clone();
    session
        .declare_subscriber(keys.twin_state())
        .callback(move |s| {
            if let Ok(state) = JointState::decode(&s.payload().to_bytes()) {
                sink.lock().unwrap().push(state);
            }
        })
        .background()
        .wait()
        .unwrap();
    let client = CellClient {
        session: &session,
        keys: &keys,
    };
    for c in [Component::Twin, Component::Controller, Component::Viewer] {
        client.wait_for(c, Duration::from_secs(30)).unwrap();
    }
    // The idle twin republishes its state every 20 ms: once one has come, this session
    // sees every state from then on (a peer's token can come through another peer before
    // the direct link to the twin is up, so the tokens alone do not say that).
    let started = Instant::now();
    while published.lock().unwrap().is_empty() {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "no state reached the test"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    Recorded {
        local,
        session,
        keys,
        published,
    }
}

impl Recorded {
    /// Runs `plan` to its record, waiting up to 5 minutes (the client's own wait, 30 s +
    /// 3·p_tot, is short for debug builds on a machine loaded by parallel builds).
    fn run(&self, plan: &octotwin_core::msg::Plan) -> RunRecord {
        let (tx, rx) = std::sync::mpsc::channel();
        let _records = self
            .session
            .declare_subscriber(self.keys.run_records())
            .callback(move |s| {
                if let Ok(r) = RunRecord::decode(&s.payload().to_bytes()) {
                    let _ = tx.send(r);
                }
            })
            .wait()
            .unwrap();
        let (session, keys, submitted) = (self.session.clone(), self.keys.clone(), plan.clone());
        std::thread::spawn(move || {
            let client = CellClient {
                session: &session,
                keys: &keys,
            };
            let _ = client.run(&submitted);
        });
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let record = rx
                .recv_timeout(left)
                .expect("the run's record within 5 minutes");
            if record.run_id == plan.run_id {
                return record;
            }
        }
    }

    fn client(&self) -> CellClient<'_> {
        CellClient {
            session: &self.session,
            keys: &self.keys,
        }
    }

    /// The published states, each step once (a republished state is the same state).
    fn states(&self) -> Vec<JointState> {
        let mut states = self.published.lock().unwrap().clone();
        states.dedup_by_key(|s| s.step);
        states
    }
}

/// The B-shaped letter at its safe segment times / 2.5 (5.5 s; the joints stay within their
/// limits, as in the shadow's tests) as run `id`.
fn plan(id: u64) -> octotwin_core::msg::Plan {
    let mut plan = tasks::build(&Robot::reference(), TaskKind::BShape, 2)
        .unwrap()
        .plan;
    plan.run_id = id;
    for t in &mut plan.segment_times {
        *t /= 2.5;
    }
    plan
}

/// The ROS message of a twin state as the bridge converts it.
fn ros(state: &JointState) -> msgs::JointState {
    static CONVERTER: OnceLock<Converter> = OnceLock::new();
    let converter = CONVERTER
        .get_or_init(|| Converter::new(Robot::reference(), Robot::reference_texts().0).unwrap());
    converter.joint_state(state).unwrap()
}

/// The idle twin's states (its first, and the controller's drives-off step) that the viewer
/// may record before the test's subscription is up.
const BEFORE_THE_TEST: usize = 2;

/// Checks that `recorded` is `published` in order with at most `lost` left out; recorded
/// states before the first published one are skipped, at most [`BEFORE_THE_TEST`] of them.
/// Returns how many were skipped and how many left out.
fn assert_subsequence(
    recorded: &[msgs::JointState],
    published: &[JointState],
    lost: u64,
) -> (usize, u64) {
    let early = published
        .first()
        .and_then(|p| recorded.iter().position(|r| ros(p) == *r))
        .unwrap_or(0);
    assert!(
        early <= BEFORE_THE_TEST,
        "{early} recorded states before the test's first one"
    );
    let mut next = published.iter();
    let mut skipped = 0u64;
    for (i, r) in recorded.iter().enumerate().skip(early) {
        loop {
            let p = next
                .next()
                .unwrap_or_else(|| panic!("recorded state {i} ({r:?}) was never published"));
            if ros(p) == *r {
                break;
            }
            skipped += 1;
        }
    }
    skipped += next.count() as u64;
    assert!(
        skipped <= lost,
        "{skipped} published states missing from the recording, the viewer dropped {lost}"
    );
    (early, skipped)
}

/// Why python3 with `mcap` and `mcap-ros2-support` is not usable here, if it is not.
fn python_with_mcap() -> Result<String, String> {
    common::python_with(
        &["mcap", "mcap_ros2.decoder"],
        &["mcap", "mcap-ros2-support"],
        "python3 -m pip install mcap==1.6.0 mcap-ros2-support==0.6.0",
    )
}

/// Stops `binary` the way an operator does (SIGTERM) and checks that it exits cleanly.
fn stop(local: &mut LocalCell, binary: &str) {
    let status = local.terminate(binary).unwrap();
    assert!(status.success(), "{binary} did not exit cleanly: {status}");
}

#[test]
fn a_recorded_run_reads_back_in_python_mcap_and_rerun() {
    let name = "viewer-mcap";
    let dir = common::scratch(name);
    let mut cell = start(
        name,
        &dir,
        &["--save-mcap", "run.mcap", "--save", "run.rrd"],
    );
    let plan = plan(3);
    let record = cell.run(&plan);
    assert_eq!(record.outcome, RunOutcome::Completed);
    let status = OptimizerStatus {
        schema: OptimizerStatus::VERSION,
        iteration: 1,
        method: "paper".into(),
        run_id: 3,
        p_tot: plan.p_tot(),
        best_p_tot: Some(plan.p_tot()),
        step: 0.5,
        current_ratio: 0.5,
        velocity_ratio: 0.5,
        max_error: 1e-3,
        bound: None,
        accepted: true,
        converged: false,
    };
    cell.session
        .put(cell.keys.optimizer_status(), status.encode())
        .wait()
        .unwrap();
    // Answered after everything queued before it: the viewer has logged the run.
    let info: ViewerInfo = cell.client().info(Component::Viewer).unwrap();
    stop(&mut cell.local, "octotwin-viewer");
    let published = cell.states();
    drop(cell);

    let path = dir.join("run.mcap");
    // Our own reader first: every state, in order.
    let read = read_topic::<msgs::JointState>(&path, "/joint_states").unwrap();
    assert_eq!((read.undecodable, read.truncated.as_deref()), (0, None));
    let ours: Vec<msgs::JointState> = read.messages.into_iter().map(|(_, m)| m).collect();
    let (_, skipped) = assert_subsequence(&ours, &published, info.stats.dropped);
    println!(
        "{} states published, {} recorded, {skipped} missing, {} dropped by the viewer",
        published.len(),
        ours.len(),
        info.stats.dropped
    );
    assert!(published.len() as u64 >= record.steps);

    match python_with_mcap() {
        Ok(_) => check_with_python(&path, &ours),
        Err(why) => println!("SKIPPED the Python mcap check: {why}"),
    }
    check_with_rerun(&dir, &path);
}

/// The file as Foxglove's Python readers see it: profile, chunks, channels, counts, and
/// every `/joint_states` message equal to ours.
fn check_with_python(path: &Path, ours: &[msgs::JointState]) {
    let out = Command::new("python3")
        .arg(SCRIPT)
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(seen["profile"], "ros2");
    assert!(seen["chunks"].as_u64().unwrap() >= 2, "{}", seen["chunks"]);
    assert_eq!(seen["compression"], serde_json::json!(["zstd"]));
    let channels = seen["channels"].as_object().unwrap();
    for (topic, ty) in [
        ("/joint_states", "sensor_msgs/msg/JointState"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/robot_description", "std_msgs/msg/String"),
        ("/octotwin/setpoint", "sensor_msgs/msg/JointState"),
        ("/octotwin/alarms", "std_msgs/msg/String"),
    ] {
        let c = &channels[topic];
        assert_eq!(c["schema"], ty, "{topic}");
        assert_eq!(c["schema_encoding"], "ros2msg", "{topic}");
        assert_eq!(c["message_encoding"], "cdr", "{topic}");
        let meta = &c["metadata"];
        assert!(
            meta["topic_type_hash"]
                .as_str()
                .unwrap()
                .starts_with("RIHS01_")
        );
        assert!(
            meta["offered_qos_profiles"]
                .as_str()
                .unwrap()
                .contains("reliable")
        );
    }
    for (topic, kind) in [
        ("/octotwin/active_plan", "Plan"),
        ("/octotwin/run_record", "RunRecord"),
        ("/octotwin/optimizer_status", "OptimizerStatus"),
    ] {
        let c = &channels[topic];
        assert_eq!(c["schema"], kind, "{topic}");
        assert_eq!(c["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(c["message_encoding"], "json");
        let versions = seen["json_schema_versions"][topic].as_array().unwrap();
        assert!(
            !versions.is_empty() && versions.iter().all(|v| v.is_u64()),
            "{topic}"
        );
    }
    let count = |t: &str| seen["counts"][t].as_u64().unwrap_or(0);
    // Every CDR message decodes with mcap-ros2-support, on every topic and chunk index.
    for (topic, c) in channels {
        if c["message_encoding"] == "cdr" {
            assert_eq!(
                seen["decoded_counts"][topic], seen["counts"][topic],
                "{topic}"
            );
        }
        if count(topic) > 0 {
            assert!(
                c["indexed"].as_u64().unwrap() >= 1,
                "{topic} not in a chunk index"
            );
        }
    }
    let states = count("/joint_states");
    assert_eq!(states, ours.len() as u64);
    assert_eq!(count("/robot_description"), 1);
    // /tf at 50 Hz of the twin's 1 kHz.
    let tf = count("/tf");
    assert!(
        tf * 20 >= states - 20 && tf * 20 <= states + 40,
        "{tf} /tf, {states} states"
    );
    assert!(count("/octotwin/setpoint") * 100 >= states * 99);
    assert_eq!(count("/octotwin/run_record"), 1);
    let theirs = seen["joint_states"].as_array().unwrap();
    for (i, (t, o)) in theirs.iter().zip(ours).enumerate() {
        let stamp = (t["sec"].as_i64().unwrap(), t["nanosec"].as_u64().unwrap());
        assert_eq!(
            stamp,
            (
                i64::from(o.header.stamp.sec),
                u64::from(o.header.stamp.nanosec)
            ),
            "message {i}"
        );
        let v = |f: &str| -> Vec<f64> { serde_json::from_value(t[f].clone()).unwrap() };
        assert_eq!(
            (v("position"), v("velocity"), v("effort")),
            (o.position.clone(), o.velocity.clone(), o.effort.clone()),
            "message {i}"
        );
        assert_eq!(t["name"], serde_json::json!(o.name));
    }
}

/// `rerun mcap convert` of the pinned CLI, and `/joint_states` as scalar series in its
/// output.
fn check_with_rerun(dir: &Path, path: &Path) {
    let version = Command::new("rerun").arg("--version").output();
    let version = match version {
        Ok(out) if out.status.success() => String::from_utf8_lossy(&out.stdout).into_owned(),
        _ => {
            println!(
                "SKIPPED the rerun check: no `rerun` CLI (python3 -m pip install \
                 rerun-sdk==0.36.3)"
            );
            return;
        }
    };
    assert!(
        version.contains(" 0.36.3 "),
        "rerun is not 0.36.3: {version}"
    );
    let rrd = dir.join("converted.rrd");
    let out = Command::new("rerun")
        .args(["mcap", "convert"])
        .arg(path)
        .arg("-o")
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rerun mcap convert: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let series = scalar_entities(&rrd);
    for field in ["position", "velocity", "effort"] {
        let entity = format!("joint_states/{field}");
        assert!(
            series.iter().any(|e| e.starts_with(&entity)),
            "no scalar series under /{entity} in {series:?}"
        );
    }
}

/// The entity paths (without the leading `/`) that carry a `Scalars` component in an
/// `.rrd` file.
fn scalar_entities(path: &Path) -> Vec<String> {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut entities = Vec::new();
    for msg in re_log_encoding::DecoderApp::decode_eager(file).unwrap() {
        if let re_log_types::LogMsg::ArrowMsg(_, arrow) = msg.unwrap() {
            let chunk = re_chunk::Chunk::from_arrow_msg(&arrow).unwrap();
            let scalar = chunk.to_string().contains("Scalars:scalars");
            let entity = chunk.entity_path().to_string();
            let entity = entity.trim_start_matches('/').to_string();
            if scalar && !entities.contains(&entity) {
                entities.push(entity);
            }
        }
    }
    entities
}

#[test]
fn a_killed_recorder_leaves_its_finished_chunks_readable() {
    let name = "viewer-mcap-kill";
    let dir = common::scratch(name);
    let mut cell = start(name, &dir, &["--save-mcap", "killed.mcap"]);
    let (session, keys) = (cell.session.clone(), cell.keys.clone());
    let runner = std::thread::spawn(move || {
        let client = CellClient {
            session: &session,
            keys: &keys,
        };
        client.run(&plan(4))
    });
    // SIGKILL once several flush periods of the run are recorded.
    let started = Instant::now();
    while cell.states().len() < 3000 && started.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let viewer = cell.local.child("octotwin-viewer").unwrap();
    viewer.kill().unwrap();
    viewer.wait().unwrap();
    let published = cell.states();
    let _ = runner.join();
    drop(cell);

    let read = read_topic::<msgs::JointState>(&dir.join("killed.mcap"), "/joint_states").unwrap();
    println!(
        "killed after {} published states: {} read back, stopped by {:?}",
        published.len(),
        read.messages.len(),
        read.truncated
    );
    assert!(
        read.truncated.is_some(),
        "a killed recorder wrote no footer"
    );
    assert_eq!(read.undecodable, 0);
    let ours: Vec<msgs::JointState> = read.messages.into_iter().map(|(_, m)| m).collect();
    // What was flushed is the published states in order, with no gap, up to the last
    // finished chunk; one flush period (1 s) or so of them is at most missing at the end.
    assert!(ours.len() >= 1000, "{} states readable", ours.len());
    let (early, _) = assert_subsequence(&ours, &published, published.len() as u64);
    let first = published
        .iter()
        .position(|p| ros(p) == ours[early])
        .unwrap();
    for (o, p) in ours[early..].iter().zip(&published[first..]) {
        assert_eq!(*o, ros(p), "a gap in the killed recording");
    }
}

#[test]
fn a_full_disk_stops_the_recorder_with_an_error_naming_the_file() {
    if !Path::new("/dev/full").exists() {
        println!("SKIPPED: no /dev/full on this host");
        return;
    }
    let name = "viewer-mcap-full";
    let cell = common::twin_and_controller(name);
    let mut viewer = Command::new(sibling_binary("octotwin-viewer").unwrap())
        .args(["--cell", name, "--save-mcap", "/dev/full"])
        .args(cell.local.endpoints.iter().flat_map(|e| ["-e", e.as_str()]))
        .current_dir(&cell.dir)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The URDF on /robot_description fills the first buffer: the first write to reach the
    // disk fails at once, before any state.
    let started = Instant::now();
    let status = loop {
        if let Some(status) = viewer.try_wait().unwrap() {
            break status;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the viewer still runs on a full disk"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut viewer.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(!status.success());
    assert!(
        stderr.contains("writing /dev/full") && stderr.contains("No space left"),
        "{stderr}"
    );
}
