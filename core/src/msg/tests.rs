//! Unit tests of the wire messages: round trips, versions, content checks.

use super::*;
use crate::{DecodeError, Message, Robot};

fn state() -> JointState {
    JointState {
        schema: JointState::VERSION,
        step: 42,
        sim_time: 0.042,
        q: [0.1; 8],
        qd: [0.0; 8],
        current: [1.0; 8],
        torque: [2.0; 8],
        flags: StateFlags::ENABLED,
    }
}

#[test]
fn round_trip_and_rejections() {
    let s = state();
    assert_eq!(JointState::decode(&s.encode()).unwrap(), s);
    let mut bytes = s.encode();
    bytes.push(0);
    assert!(matches!(
        JointState::decode(&bytes),
        Err(DecodeError::Malformed { .. })
    ));
    let bytes = s.encode();
    assert!(JointState::decode(&bytes[..bytes.len() - 3]).is_err());
    let old = JointState {
        schema: 9,
        ..s.clone()
    };
    assert!(matches!(
        JointState::decode(&old.encode()),
        Err(DecodeError::Schema { got: 9, .. })
    ));
    let nan = JointState {
        sim_time: f64::NAN,
        ..s
    };
    assert!(matches!(
        JointState::decode(&nan.encode()),
        Err(DecodeError::Invalid { .. })
    ));
}

fn plan() -> Plan {
    Plan {
        schema: Plan::VERSION,
        run_id: 3,
        via: vec![[0.0; 8], [0.5; 8], [0.2; 8]],
        segment_times: vec![1.0, 1.0],
        transition_times: vec![0.3, 0.4, 0.3],
        payload: [0.0; 2],
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: String::new(),
    }
}

/// A plan with a stop: P_1 = P_2, segment 2 rests 0.3 s between its transitions.
fn plan_with_stop() -> Plan {
    Plan {
        via: vec![[0.0; 8], [0.5; 8], [0.5; 8], [0.2; 8]],
        segment_times: vec![1.0, 1.0, 1.0],
        transition_times: vec![0.3, 0.4, 0.3, 0.3],
        constraints: vec![
            Constraint::Stop {
                segment: 2,
                dwell: 0.3,
            },
            Constraint::MinTime {
                segment: 3,
                seconds: 1.0,
            },
        ],
        ..plan()
    }
}

#[test]
fn constraints_are_validated_with_reasons() {
    let ok = plan_with_stop();
    assert_eq!(Plan::decode(&ok.encode()).unwrap(), ok);
    let with = |c: Constraint| Plan {
        constraints: vec![c],
        ..plan_with_stop()
    };
    let cases = [
        (
            with(Constraint::Stop {
                segment: 1,
                dwell: 0.0,
            }),
            "via points differ",
        ),
        (
            with(Constraint::Stop {
                segment: 2,
                dwell: 0.4,
            }),
            "its dwell is 0.4",
        ),
        (
            with(Constraint::MinTime {
                segment: 1,
                seconds: 1.5,
            }),
            "minimum time is 1.5",
        ),
        (
            with(Constraint::MinTime {
                segment: 4,
                seconds: 1.0,
            }),
            "names segment 4",
        ),
        (
            with(Constraint::MaxTcpSpeed {
                segment: 1,
                speed: -1.0,
            }),
            "invalid value",
        ),
    ];
    for (bad, why) in cases {
        let reason = bad.validate().unwrap_err();
        assert!(reason.contains(why), "{reason}");
        assert!(Plan::decode(&bad.encode()).is_err());
    }
    // A TCP speed limit needs the robot: 0.5 rad on every joint in 1 s is far faster
    // than 1 mm/s.
    let fast = with(Constraint::MaxTcpSpeed {
        segment: 1,
        speed: 1e-3,
    });
    assert_eq!(fast.validate(), Ok(()));
    let reason = fast.check_limits(&Robot::reference()).unwrap_err();
    assert!(reason.contains("TCP speed limit"), "{reason}");
    // An unknown kind of constraint is malformed, not ignored.
    let unknown = br#"{"schema":3,"run_id":1,"via":[[0,0,0,0,0,0,0,0],[1,0,0,0,0,0,0,0]],"segment_times":[1],"transition_times":[0.2,0.2],"constraints":[{"kind":"max_jerk","segment":1}]}"#;
    assert!(matches!(
        Plan::decode(unknown),
        Err(DecodeError::Malformed { .. })
    ));
}

#[test]
fn a_plan_of_the_first_schema_is_read_and_an_unknown_version_refused_naming_both() {
    // Schema 1 had no constraints and no timing: it reads with none, as it meant.
    let first = r#"{"schema":1,"run_id":1,"via":[[0,0,0,0,0,0,0,0],[1,0,0,0,0,0,0,0]],"segment_times":[1],"transition_times":[0.2,0.2]}"#;
    let plan = Plan::decode(first.as_bytes()).unwrap();
    assert_eq!(plan.schema, Plan::VERSION);
    assert!(plan.constraints.is_empty() && plan.timing.is_none());
    let newer = first.replace(r#""schema":1"#, r#""schema":4"#);
    let err = Plan::decode(newer.as_bytes()).unwrap_err();
    assert!(matches!(err, DecodeError::Schema { got: 4, .. }));
    assert!(
        err.to_string()
            .contains("Plan has schema version 4, newer than this build's 3"),
        "{err}"
    );
    let older = first.replace(r#""schema":1"#, r#""schema":0"#);
    let err = Plan::decode(older.as_bytes()).unwrap_err();
    assert!(
        err.to_string()
            .contains("schema version 0, older than the oldest this build reads (1"),
        "{err}"
    );
}

#[test]
fn plans_are_validated_with_reasons() {
    let ok = plan();
    assert_eq!(Plan::decode(&ok.encode()).unwrap(), ok);
    assert!((ok.p_tot() - 2.6).abs() < 1e-12);
    let cases: Vec<(Plan, &str)> = vec![
        (
            Plan {
                segment_times: vec![1.0],
                ..plan()
            },
            "segment times",
        ),
        (
            Plan {
                segment_times: vec![1.0, 0.6],
                ..plan()
            },
            "less than its transitions",
        ),
        (
            Plan {
                transition_times: vec![0.3, -0.4, 0.3],
                ..plan()
            },
            "positive",
        ),
        (
            Plan {
                via: vec![[0.0; 8]],
                segment_times: vec![],
                transition_times: vec![1.0],
                ..plan()
            },
            "via points",
        ),
        (
            Plan {
                payload: [f64::NAN, 0.0],
                ..plan()
            },
            "payload",
        ),
        (
            Plan {
                via: vec![[0.0; 8], [f64::INFINITY; 8], [0.0; 8]],
                ..plan()
            },
            "non-finite",
        ),
    ];
    for (bad, why) in cases {
        let reason = bad.validate().unwrap_err();
        assert!(reason.contains(why), "{reason}");
        // Over the wire it is refused too (JSON cannot even carry NaN: malformed).
        assert!(Plan::decode(&bad.encode()).is_err());
    }
    let mut far = plan();
    far.via[1][2] = 3.0;
    let robot = Robot::reference();
    assert!(far.check_limits(&robot).unwrap_err().contains("joint 3"));
    assert!(plan().check_limits(&robot).is_ok());
    let seven = br#"{"schema":3,"run_id":1,"via":[[0,0,0,0,0,0,0],[0,0,0,0,0,0,0]],"segment_times":[1],"transition_times":[0.2,0.2]}"#;
    assert!(matches!(
        Plan::decode(seven),
        Err(DecodeError::Malformed { .. })
    ));
}

#[test]
fn json_reset_requests_are_checked() {
    let ok = br#"{"schema":3,"q":[0,0,0,0,0,0,0,0],"payload":[0.5,0]}"#;
    assert_eq!(ResetRequest::decode(ok).unwrap().payload, Some([0.5, 0.0]));
    let seven = br#"{"schema":3,"q":[0,0,0,0,0,0,0]}"#;
    assert!(ResetRequest::decode(seven).is_err());
    let negative = br#"{"schema":3,"payload":[-1,0]}"#;
    assert!(matches!(
        ResetRequest::decode(negative),
        Err(DecodeError::Invalid { .. })
    ));
    let future = br#"{"schema":4,"payload":[1,0],"extra":true}"#;
    assert!(matches!(
        ResetRequest::decode(future),
        Err(DecodeError::Schema { got: 4, .. })
    ));
    assert!(ResetRequest::decode(b"\xff\x00garbage").is_err());
}
