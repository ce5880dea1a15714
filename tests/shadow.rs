//! The shadow twin (`octotwin-twin --shadow`) as real processes beside a plant twin and a
//! controller: the plant develops a fault the shadow does not know (`--fault`), and the
//! shadow must alarm it within 20 ms of its onset with the right joint and class; a weak
//! drive (`--perturb`, `--fault kt:…`) must be told from a contact on the same joint; over
//! nominal runs with sensor noise it must raise none, in lockstep and in real time.

use octotwin_testkit as common;

use std::sync::mpsc;
use std::time::Duration;

use octotwin_core::msg::{
    AlarmClass, Plan, RunOutcome, ShadowAlarm, ShadowInfo, ShadowStats, TwinInfo,
};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Message, Robot};

/// The detection goal: an alarm within 20 ms of the fault's onset.
const DETECTION: f64 = 0.020;

/// The B-shaped letter at its safe segment times / 2.5 (5.5 s instead of 13.8 s; the
/// joints stay within their limits), so that 20 runs take little time.
fn b_shape(run_id: u64) -> Plan {
    let mut plan = tasks::build(&Robot::reference(), TaskKind::BShape, 2)
        .unwrap()
        .plan;
    plan.run_id = run_id;
    for t in &mut plan.segment_times {
        *t /= 2.5;
    }
    plan
}

/// Twin (with `twin_args`, sensor noise on), controller and shadow, all up; and the alarms
/// the shadow publishes.
fn cell(
    name: &str,
    twin_args: &[&str],
    controller_args: &[&str],
) -> (
    common::TestCell,
    mpsc::Receiver<ShadowAlarm>,
    zenoh::pubsub::Subscriber<()>,
) {
    let mut twin: Vec<String> = vec!["--noise-seed".into(), "1".into()];
    twin.extend(twin_args.iter().map(|a| a.to_string()));
    let mut controller: Vec<String> = vec![];
    controller.extend(controller_args.iter().map(|a| a.to_string()));
    let cell = common::start(
        name,
        &[
            ("octotwin-twin", twin),
            ("octotwin-controller", controller),
            ("octotwin-twin", vec!["--shadow".into()]),
        ],
    );
    let client = cell.client();
    for c in [Component::Twin, Component::Controller, Component::Shadow] {
        client.wait_for(c, Duration::from_secs(20)).unwrap();
    }
    let (rx, sub) = common::alarm_stream(&cell.session, &cell.keys);
    (cell, rx, sub)
}

use common::info;

/// Runs the B-shape with `fault` injected 1 s into the run; returns the alarms (after the
/// shadow had time to refine them) and the fault's onset.
fn faulty_run(name: &str, fault: &str) -> (Vec<ShadowAlarm>, f64) {
    let (cell, alarms, _sub) = cell(name, &["--fault", fault], &[]);
    let record = cell.client().run(&b_shape(1)).expect("run");
    std::thread::sleep(Duration::from_millis(300));
    let onset = info::<TwinInfo>(&cell, Component::Twin).faults[0]["onset"]
        .as_f64()
        .expect("the fault struck");
    let alarms: Vec<ShadowAlarm> = alarms.try_iter().collect();
    println!(
        "{fault}: {:?}, onset {onset:.3} s, alarms {alarms:#?}",
        record.outcome
    );
    (alarms, onset)
}

fn assert_first(alarms: &[ShadowAlarm], onset: f64, class: AlarmClass, joint: usize) {
    let first = alarms.first().expect("an alarm");
    assert_eq!((first.class, first.joint), (class, joint), "{alarms:?}");
    let delay = first.sim_time - onset;
    assert!(
        (0.0..=DETECTION + 1e-9).contains(&delay),
        "alarmed {delay:.3} s after the onset"
    );
}

#[test]
fn a_collision_is_alarmed_within_20_ms_on_the_contact_joint() {
    // 30 N·m on the left elbow (joint 2): 20 % of its peak torque.
    let (alarms, onset) = faulty_run("shadow-collision", "torque:2:1.0:30");
    assert_first(&alarms, onset, AlarmClass::Collision, 2);
}

#[test]
fn a_payload_change_is_alarmed_within_20_ms_and_estimated_within_10_percent() {
    // 3 kg picked up at the right TCP, unknown to the controller and the shadow.
    let (alarms, onset) = faulty_run("shadow-payload", "payload:1:1.0:3");
    assert_first(&alarms, onset, AlarmClass::PayloadChange, 7);
    let refined = alarms
        .iter()
        .find(|a| a.refined)
        .expect("a refined estimate");
    assert!(
        (refined.value - 3.0).abs() <= 0.3,
        "estimated {:.3} kg",
        refined.value
    );
}

#[test]
fn an_encoder_jump_is_alarmed_within_20_ms() {
    let (alarms, onset) = faulty_run("shadow-encoder", "encoder:4:1.0:0.002");
    assert_first(&alarms, onset, AlarmClass::EncoderJump, 4);
}

#[test]
fn a_friction_rise_is_alarmed_on_its_joint() {
    // Friction is the slow channel (time constant 200 ms): no 20 ms goal, see the docs.
    let (alarms, onset) = faulty_run("shadow-friction", "friction:2:1.0:3");
    let first = alarms.first().expect("an alarm");
    assert_eq!((first.class, first.joint), (AlarmClass::FrictionChange, 2));
    println!(
        "friction alarmed {:.3} s after the onset",
        first.sim_time - onset
    );
}

/// The goal for a drive's estimated gain change: within 0.02 of the true one (8 % of a 25 %
/// weaker motor).
const GAIN_CHANGE: f64 = 0.02;

fn drive_faults(alarms: &[ShadowAlarm]) -> Vec<&ShadowAlarm> {
    alarms
        .iter()
        .filter(|a| a.class == AlarmClass::DriveFault)
        .collect()
}

#[test]
fn a_weak_drive_is_alarmed_as_a_drive_fault_on_its_joint_not_as_a_collision() {
    // The left shoulder's motor (left_2, joint 1) 25 % weaker than its data sheet from the
    // start, unknown to the controller and the shadow.
    let perturb = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/robot/perturbed/weak-drive.toml"
    );
    let (cell, alarms, _sub) = cell("shadow-weak-drive", &["--perturb", perturb], &[]);
    let record = cell.client().run(&b_shape(1)).expect("run");
    std::thread::sleep(Duration::from_millis(300));
    let alarms: Vec<ShadowAlarm> = alarms.try_iter().collect();
    println!("{:?}, alarms {alarms:#?}", record.outcome);
    assert_eq!(record.outcome, RunOutcome::Completed);
    let drive = drive_faults(&alarms);
    let first = drive.first().expect("a drive fault");
    assert_eq!(first.joint, 1, "{alarms:?}");
    assert!(
        (first.value + 0.25).abs() <= GAIN_CHANGE,
        "estimated {:.3}",
        first.value
    );
    // Nothing else: no contact, and once taken into the model the drive alarms no more.
    assert_eq!(drive.len(), alarms.len(), "{alarms:?}");
    assert_eq!(drive.len(), 1, "{alarms:?}");
}

#[test]
fn a_drive_weakened_during_a_run_is_found_on_its_joint() {
    // Kt −25 % on the left shoulder 1 s into the run. While its torque holds still the
    // residual is a step like a contact's: the first alarm may be a collision, which the
    // shadow then finds to follow the drive's current.
    let (alarms, onset) = faulty_run("shadow-drive-fault", "kt:1:1.0:0.75");
    assert!(alarms.iter().all(|a| a.joint == 1), "{alarms:?}");
    let drive = drive_faults(&alarms);
    let found = drive.first().expect("a drive fault");
    assert!(
        (found.value + 0.25).abs() <= GAIN_CHANGE,
        "estimated {:.3}",
        found.value
    );
    println!(
        "drive fault found {:.3} s after the onset",
        found.sim_time - onset
    );
    // Taken into the model: no contact is alarmed after it.
    assert!(
        alarms
            .iter()
            .all(|a| a.sim_time <= found.sim_time || a.class != AlarmClass::Collision),
        "{alarms:?}"
    );
}

#[test]
fn a_collision_on_the_shoulder_is_a_collision_not_a_drive_fault() {
    // 30 N·m on the left shoulder (the joint of the drive-fault tests), 25 % of its peak
    // torque, from 1 s into the run until its end.
    let (alarms, onset) = faulty_run("shadow-collision-shoulder", "torque:1:1.0:30");
    assert_first(&alarms, onset, AlarmClass::Collision, 1);
    assert!(drive_faults(&alarms).is_empty(), "{alarms:?}");
}

#[test]
fn a_controller_told_to_stop_on_collisions_stops_the_run_and_names_the_alarm() {
    let (cell, _alarms, _sub) = cell(
        "shadow-stop",
        &["--fault", "torque:2:1.0:30"],
        &["--stop-on", "collision,encoder_jump"],
    );
    let record = cell.client().run(&b_shape(1)).expect("run");
    assert_eq!(record.outcome, RunOutcome::Aborted, "{record:?}");
    let alarm = record.alarm.as_ref().expect("the record names the alarm");
    assert_eq!((alarm.class, alarm.joint), (AlarmClass::Collision, 2));
    let reason = record.reason.as_deref().unwrap_or_default();
    assert!(reason.contains("collision"), "{reason}");
    // Stopped at the alarm, within 20 ms of the onset 1 s into a 5.5 s run (the record's
    // steps count from the run's start).
    assert!(record.steps <= 1000 + 20 + 2, "{} steps", record.steps);
}

/// Runs `runs` nominal B-shapes and returns the alarms and the shadow's counters.
fn nominal_runs(name: &str, twin_args: &[&str], runs: u64) -> (Vec<ShadowAlarm>, ShadowStats, u64) {
    let (cell, alarms, _sub) = cell(name, twin_args, &[]);
    let mut completed = 0;
    for id in 1..=runs {
        let record = cell.client().run(&b_shape(id)).expect("run");
        completed += u64::from(record.outcome == RunOutcome::Completed);
    }
    std::thread::sleep(Duration::from_millis(300));
    let stats = info::<ShadowInfo>(&cell, Component::Shadow).stats;
    (alarms.try_iter().collect(), stats, completed)
}

#[test]
fn twenty_nominal_lockstep_runs_with_noise_raise_no_alarm() {
    let (alarms, stats, completed) = nominal_runs("shadow-nominal", &[], 20);
    println!("lockstep: {completed}/20 completed, shadow {stats:?}");
    assert!(alarms.is_empty(), "{alarms:#?}");
    assert_eq!(completed, 20);
    // The shadow followed the runs (about 5.5 s of states each).
    assert!(stats.followed > 20 * 1500, "{stats:?}");
}

#[test]
fn twenty_nominal_realtime_runs_with_noise_raise_no_alarm() {
    let (alarms, stats, completed) = nominal_runs(
        "shadow-nominal-rt",
        &["--realtime", "--watchdog", "200"],
        20,
    );
    println!("real time: {completed}/20 completed, shadow {stats:?}");
    assert!(alarms.is_empty(), "{alarms:#?}");
    assert!(stats.followed > 20 * 1000, "{stats:?}");
}

/// A collision recorded by the viewer (`--save-mcap`) and the bag replayed into a fresh
/// shadow twin (`octotwin-twin --shadow --replay`): the replay raises the live shadow's
/// first alarm, same class, joint and step.
#[test]
fn a_recorded_collision_replayed_raises_the_live_alarm_at_the_same_step() {
    let mut cell = common::start(
        "shadow-replay",
        &[
            (
                "octotwin-twin",
                ["--noise-seed", "1", "--fault", "torque:2:1.0:30"]
                    .map(String::from)
                    .to_vec(),
            ),
            ("octotwin-controller", vec![]),
            ("octotwin-twin", vec!["--shadow".into()]),
            (
                "octotwin-viewer",
                vec!["--save-mcap".into(), "collision.mcap".into()],
            ),
        ],
    );
    let client = cell.client();
    for c in [
        Component::Twin,
        Component::Controller,
        Component::Shadow,
        Component::Viewer,
    ] {
        client.wait_for(c, Duration::from_secs(30)).unwrap();
    }
    let (rx, _sub) = common::alarm_stream(&cell.session, &cell.keys);
    cell.client().run(&b_shape(1)).expect("run");
    std::thread::sleep(Duration::from_millis(300));
    // Answered after what the viewer queued before: the run is recorded.
    let _: octotwin_core::msg::ViewerInfo = info(&cell, Component::Viewer);
    let stopped = cell.local.terminate("octotwin-viewer").unwrap();
    assert!(
        stopped.success(),
        "the viewer did not exit cleanly: {stopped}"
    );
    let live: Vec<ShadowAlarm> = rx.try_iter().collect();

    let bag = cell.dir.join("collision.mcap");
    let twin = octotwin_core::process::sibling_binary("octotwin-twin").unwrap();
    let started = std::time::Instant::now();
    let stdout = common::stdout_of_success(
        std::process::Command::new(twin)
            .args(["--shadow", "--replay"])
            .arg(&bag),
    );
    println!("replayed in {:.2} s", started.elapsed().as_secs_f64());
    let replayed: Vec<ShadowAlarm> = stdout
        .lines()
        .map(|l| ShadowAlarm::decode(l.as_bytes()).unwrap())
        .collect();
    let key = |a: &ShadowAlarm| (a.class, a.joint, a.step);
    println!("live {live:#?}\nreplayed {replayed:#?}");
    let first = live.first().expect("the live shadow alarmed");
    assert_eq!((first.class, first.joint), (AlarmClass::Collision, 2));
    assert_eq!(replayed.first().map(key), Some(key(first)));
}
