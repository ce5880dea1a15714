//! Wire that keeps its clients: every message kind reads every version from its oldest
//! supported one to today's (docs/wire.md, "Versions").
//!
//! `tests/fixtures/wire/{Kind}.v{N}.{hex,json}` hold one message of each kind at each
//! version: the `v1` files are messages of the first wire, written from the schema-1 types;
//! the files of a kind's current version are today's encoding of the values below. Each
//! fixture of a version this build reads must decode (missing fields taking their defaults)
//! and come out carrying today's version; one older than the kind's oldest must be refused
//! naming both versions. Today's fixture must be exactly today's encoding, so a change of a
//! type that forgets to bump its kind's version fails here. `OCTOTWIN_BLESS=1` writes the
//! fixture of a version that has none yet and never rewrites one: old fixtures are history.

use std::fmt::Debug;
use std::path::PathBuf;

use octotwin_core::codec::Format;
use octotwin_core::msg::{
    AlarmClass, ComponentInfo, Constraint, ControllerStatus, EvalReply, EvalRequest, JointCommand,
    JointState, OptimizerStatus, PathTiming, Plan, PlanReply, ResetReply, ResetRequest, RunRecord,
    Setpoint, SetpointBatch, ShadowAlarm, ShadowResidual, StateBatch, StateFlags, StopReply,
    StopRequest, StreamSetpoint, TimeBound,
};
use octotwin_core::{DecodeError, JOINTS, Message};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/wire")
}

/// Distinct values per joint, so a swapped field or joint shows.
fn vector(base: f64) -> [f64; JOINTS] {
    std::array::from_fn(|j| base + 0.125 * j as f64 - 1.0)
}

fn extension<T: Message>() -> &'static str {
    match T::FORMAT {
        Format::Postcard => "hex",
        Format::Json => "json",
    }
}

/// The bytes of a fixture file: hex (whitespace ignored) for postcard, the text for JSON.
fn bytes<T: Message>(text: &str) -> Vec<u8> {
    match T::FORMAT {
        Format::Json => text.as_bytes().to_vec(),
        Format::Postcard => {
            let hex: String = text.split_whitespace().collect();
            (0..hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("a hex fixture"))
                .collect()
        }
    }
}

/// Today's encoding as a fixture's text.
fn fixture_text<T: Message>(value: &T) -> String {
    match T::FORMAT {
        Format::Json => serde_json::to_string_pretty(value).unwrap() + "\n",
        Format::Postcard => {
            let hex: String = value.encode().iter().map(|b| format!("{b:02x}")).collect();
            let lines: Vec<&str> = (0..hex.len())
                .step_by(64)
                .map(|i| &hex[i..(i + 64).min(hex.len())])
                .collect();
            lines.join("\n") + "\n"
        }
    }
}

/// Every fixture of kind `T` as (version, bytes).
fn fixtures<T: Message>() -> Vec<(u16, Vec<u8>)> {
    let prefix = format!("{}.v", T::KIND);
    let mut found: Vec<(u16, Vec<u8>)> = std::fs::read_dir(dir())
        .unwrap()
        .filter_map(|e| {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            let version = name
                .strip_prefix(&prefix)?
                .strip_suffix(&format!(".{}", extension::<T>()))?
                .parse()
                .ok()?;
            let text = std::fs::read_to_string(dir().join(&name)).unwrap();
            Some((version, bytes::<T>(&text)))
        })
        .collect();
    found.sort_by_key(|(v, _)| *v);
    found
}

/// The checks of one kind, with `today` the value of today's fixture.
fn check<T: Message + PartialEq + Debug>(today: T) {
    let (kind, oldest, version) = (T::KIND, T::OLDEST, T::VERSION);
    assert_eq!(today.schema(), version, "{kind}: today's value");
    let current = dir().join(format!("{kind}.v{version}.{}", extension::<T>()));
    if std::env::var_os("OCTOTWIN_BLESS").is_some_and(|v| v == "1") && !current.exists() {
        std::fs::write(&current, fixture_text(&today)).unwrap();
    }
    let found = fixtures::<T>();
    let versions: Vec<u16> = found.iter().map(|(v, _)| *v).collect();
    assert!(
        versions.contains(&oldest) && versions.contains(&version),
        "{kind}: fixtures of versions {versions:?}, need {oldest} (oldest read) and {version} \
         (today's; run this test with OCTOTWIN_BLESS=1 to write it)"
    );
    for (v, bytes) in &found {
        let decoded = T::decode(bytes);
        if (oldest..=version).contains(v) {
            let msg = decoded.unwrap_or_else(|e| panic!("{kind} v{v} is not read: {e}"));
            assert_eq!(msg.schema(), version, "{kind} v{v} read as today's version");
        } else {
            match decoded {
                Err(e @ DecodeError::Schema { got, .. }) if got == *v => {
                    let text = e.to_string();
                    assert!(
                        text.contains(&v.to_string()) && text.contains(&oldest.to_string()),
                        "{kind}: {text}"
                    );
                }
                other => panic!("{kind} v{v} is outside {oldest}..={version}: {other:?}"),
            }
        }
    }
    let (_, bytes) = found.iter().find(|(v, _)| *v == version).unwrap();
    assert_eq!(
        T::decode(bytes).unwrap(),
        today,
        "{kind}: today's fixture is not today's value: a change of the type needs a new \
         version of {kind} (bump it in its `wire_message!` line in core/src/msg/, then bless the new fixture)"
    );
    let same = match T::FORMAT {
        Format::Postcard => today.encode() == *bytes,
        Format::Json => {
            serde_json::from_slice::<serde_json::Value>(&today.encode()).unwrap()
                == serde_json::from_slice::<serde_json::Value>(bytes).unwrap()
        }
    };
    assert!(
        same,
        "{kind}: today's encoding differs from its v{version} fixture: bump the version"
    );
}

/// A fixture of the first wire, read by today's decoder.
fn first<T: Message>() -> T {
    let text = std::fs::read_to_string(dir().join(format!("{}.v1.{}", T::KIND, extension::<T>())))
        .unwrap();
    T::decode(&bytes::<T>(&text)).unwrap()
}

#[test]
fn the_per_period_streams_read_their_first_wire() {
    check(JointState {
        schema: JointState::VERSION,
        step: 300,
        sim_time: 0.3,
        q: vector(1.0),
        qd: vector(2.0),
        current: vector(3.0),
        torque: vector(4.0),
        flags: StateFlags(StateFlags::ENABLED.0 | StateFlags::VOLTAGE_SATURATED.0),
    });
    check(JointCommand {
        schema: JointCommand::VERSION,
        step: 300,
        current: vector(3.0),
        enable: true,
    });
    check(Setpoint {
        schema: Setpoint::VERSION,
        step: 300,
        run_id: 7,
        time: 0.25,
        segment: 1,
        q: vector(1.0),
        qd: vector(2.0),
        qdd: vector(0.5),
        current: vector(3.0),
    });
    check(ShadowResidual {
        schema: ShadowResidual::VERSION,
        step: 99,
        sim_time: 0.099,
        q: vector(1.0),
        qd: vector(2.0),
        current: vector(3.0),
        external_torque: vector(4.0),
    });
    check(StateBatch {
        schema: StateBatch::VERSION,
        states: vec![first::<JointState>(); 2],
    });
    check(SetpointBatch {
        schema: SetpointBatch::VERSION,
        setpoints: vec![first::<Setpoint>(); 2],
    });
    // The first wire's state is today's, field for field.
    let state: JointState = first();
    assert_eq!(
        (state.step, state.q, state.flags),
        (300, vector(1.0), StateFlags::ENABLED)
    );
}

#[test]
fn plans_and_their_answers_read_their_first_wire() {
    let plan: Plan = first();
    assert!(
        plan.constraints.is_empty() && plan.timing.is_none(),
        "{plan:?}"
    );
    let mut today = plan.clone();
    today.constraints = vec![Constraint::MinTime {
        segment: 1,
        seconds: 1.5,
    }];
    today.timing = Some(PathTiming {
        s: vec![0.0, 1.5, 3.0],
        sd: vec![0.0, 1.0, 0.0],
    });
    check(today);
    let reply: PlanReply = first();
    check(reply);
    let status: ControllerStatus = first();
    check(status);
}

#[test]
fn records_and_statuses_read_their_first_wire() {
    let mut record: RunRecord = first();
    assert!(record.bound.is_none() && record.tcp_accuracy.is_none() && record.alarm.is_none());
    record.bound = Some(TimeBound {
        seconds: 1.5,
        gap: 1.0,
    });
    record.peak_current = vector(3.0);
    record.alarm = Some(alarm());
    check(record);
    let mut status: OptimizerStatus = first();
    status.bound = Some(TimeBound {
        seconds: 2.25,
        gap: 1.0,
    });
    check(status);
    check(alarm());
}

#[test]
fn resets_and_info_read_their_first_wire() {
    let request: ResetRequest = first();
    check(request);
    let reply: ResetReply = first();
    check(reply);
    let mut info: ComponentInfo = first();
    assert!(info.joints.iter().all(|j| j.drive.is_empty()));
    for (j, joint) in info.joints.iter_mut().enumerate() {
        joint.drive = ["waist", "shoulder", "elbow", "wrist"][j % 4].into();
    }
    check(info);
}

#[test]
fn evaluations_read_their_first_wire() {
    let plan: Plan = first();
    let record: RunRecord = first();
    check(EvalRequest {
        schema: EvalRequest::VERSION,
        job: 3,
        plan,
        plant: serde_json::json!({"payload": [0.125, 0.0], "kt_scale": vector(2.0)}),
    });
    check(EvalReply {
        schema: EvalReply::VERSION,
        job: 3,
        record: Some(record),
        refused: None,
    });
}

fn alarm() -> ShadowAlarm {
    ShadowAlarm {
        schema: ShadowAlarm::VERSION,
        class: AlarmClass::DriveFault,
        joint: 6,
        step: 1234,
        sim_time: 1.234,
        value: 31.5,
        threshold: 12.0,
        refined: false,
    }
}

#[test]
fn stops_and_streamed_setpoints_read_their_first_wire() {
    check(StopRequest {
        schema: StopRequest::VERSION,
        run_id: Some(7),
        by: "a ROS 2 FollowJointTrajectory cancel".into(),
    });
    check(StopReply {
        schema: StopReply::VERSION,
        run_id: 7,
        stopped: true,
        reason: None,
    });
    check(StreamSetpoint {
        schema: StreamSetpoint::VERSION,
        run_id: 300,
        seq: 12,
        q: vector(1.0),
        end: false,
    });
}
