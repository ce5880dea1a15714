//! The fleet's table on synthetic events with known answers.

use super::*;
use octotwin_core::msg::AlarmClass;
use octotwin_core::{Message, Robot};
use serde_json::json;

fn keys(cell: &str) -> Keys {
    Keys::new(cell).unwrap()
}

fn t0() -> Instant {
    Instant::now()
}

fn up(state: &mut FleetState, cell: &str, components: &[Component], now: Instant) {
    for c in components {
        state.liveliness(&keys(cell).alive(*c), Token::Appeared, now);
    }
}

fn presence(state: &FleetState, cell: &str, component: Component) -> Presence {
    let fleet = state.snapshot(Instant::now());
    let view = fleet.cells.iter().find(|c| c.name == cell).unwrap();
    view.components[component.name()]
}

fn view(state: &FleetState, cell: &str) -> CellView {
    let fleet = state.snapshot(Instant::now());
    fleet.cells.into_iter().find(|c| c.name == cell).unwrap()
}

fn status(state: &mut FleetState, cell: &str, run_id: u64, event: ControllerEvent) {
    let s = ControllerStatus {
        schema: ControllerStatus::VERSION,
        run_id,
        event,
        detail: None,
    };
    state.apply(Feed::Status, &keys(cell).controller_status(), &s.encode());
}

fn plan(run_id: u64) -> Plan {
    let mut end = [0.0; 8];
    end[2] = 0.1;
    Plan {
        schema: Plan::VERSION,
        run_id,
        via: vec![[0.0; 8], end],
        segment_times: vec![1.0],
        transition_times: vec![0.3, 0.3],
        payload: [0.0; 2],
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: "nudge".into(),
    }
}

fn record(run_id: u64, outcome: &str, planned: f64) -> Vec<u8> {
    let zeros = [0.0; 8];
    let trip = (outcome == "tripped").then(|| {
        serde_json::json!({"time": 0.5, "joint": 2, "kind": "velocity", "value": 1.3, "level": 1.2})
    });
    serde_json::to_vec(&serde_json::json!({
        "schema": RunRecord::VERSION, "run_id": run_id, "label": "nudge", "outcome": outcome,
        "trip": trip, "planned_p_tot": planned, "achieved_p_tot": planned + 0.05,
        "segment_times": [1.0], "transition_times": [0.3, 0.3], "transitions": [],
        "segments": [], "max_error": zeros, "rms_error": zeros, "final_error": zeros,
        "worst_current_ratio": 0.4, "worst_velocity_ratio": 0.2, "steps": 1650,
    }))
    .unwrap()
}

fn alarm(refined: bool, value: f64) -> Vec<u8> {
    ShadowAlarm {
        schema: ShadowAlarm::VERSION,
        class: AlarmClass::PayloadChange,
        joint: 3,
        step: 800,
        sim_time: 0.8,
        value,
        threshold: 0.2,
        refined,
    }
    .encode()
}

fn viewer_info(cell: &str, config: serde_json::Value) -> Vec<u8> {
    let prefix = keys(cell).prefix().to_string();
    ComponentInfo::new("viewer", &prefix, &Robot::reference(), config).encode()
}

#[test]
fn tokens_appear_and_vanish_and_a_late_listing_does_not_undo_a_vanishing() {
    let now = t0();
    let mut state = FleetState::new(now);
    up(
        &mut state,
        "a",
        &[Component::Twin, Component::Controller],
        now,
    );
    up(&mut state, "b", &[Component::Twin], now);
    assert_eq!(presence(&state, "a", Component::Twin), Presence::Up);
    assert_eq!(presence(&state, "a", Component::Shadow), Presence::Absent);
    state.liveliness(&keys("a").alive(Component::Twin), Token::Vanished, now);
    assert_eq!(presence(&state, "a", Component::Twin), Presence::Down);
    // The start-up query's answer arrives after the vanishing: it is stale.
    state.liveliness(&keys("a").alive(Component::Twin), Token::Listed, now);
    assert_eq!(presence(&state, "a", Component::Twin), Presence::Down);
    // For a component the subscriber said nothing of, a listing counts.
    state.liveliness(&keys("b").alive(Component::Shadow), Token::Listed, now);
    assert_eq!(presence(&state, "b", Component::Shadow), Presence::Up);
    // A restart.
    state.liveliness(&keys("a").alive(Component::Twin), Token::Appeared, now);
    assert_eq!(presence(&state, "a", Component::Twin), Presence::Up);
    // The launcher holds no token worth a column; it is neither shown nor rejected.
    state.liveliness(&keys("c").alive(Component::Launcher), Token::Appeared, now);
    let fleet = state.snapshot(now + Duration::from_millis(1500));
    let names: Vec<&str> = fleet.cells.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["a", "b"]);
    assert_eq!(fleet.rejected, 0);
    assert_eq!(fleet.uptime_s, 1.5);
    for bad in [
        "octotwin/a/alive/robot",
        "octotwin/*/alive/twin",
        "elsewhere/a/alive/twin",
    ] {
        state.liveliness(bad, Token::Appeared, now);
    }
    assert_eq!(state.snapshot(now).rejected, 3);
    assert_eq!(state.snapshot(now).cells.len(), 2);
}

#[test]
fn a_run_goes_from_accepted_to_its_record() {
    let now = t0();
    let mut state = FleetState::new(now);
    up(
        &mut state,
        "a",
        &[Component::Twin, Component::Controller],
        now,
    );
    status(&mut state, "a", 7, ControllerEvent::Accepted);
    let run = view(&state, "a").run.unwrap();
    assert_eq!(
        (run.run_id, run.event, run.label),
        (7, ControllerEvent::Accepted, None)
    );
    state.apply(Feed::Plan, &keys("a").active_plan(), &plan(7).encode());
    status(&mut state, "a", 7, ControllerEvent::Started);
    // A plan refused meanwhile (busy) is the last event but not the run.
    status(&mut state, "a", 8, ControllerEvent::Rejected);
    let cell = view(&state, "a");
    let run = cell.run.unwrap();
    assert_eq!(run.event, ControllerEvent::Started);
    assert_eq!(run.label.as_deref(), Some("nudge"));
    assert_eq!(run.planned_p_tot, Some(1.6));
    assert_eq!(cell.last_event.unwrap().event, ControllerEvent::Rejected);
    assert!(cell.last_run.is_none());

    state.apply(
        Feed::Record,
        &keys("a").run_record(7),
        &record(7, "tripped", 1.6),
    );
    status(&mut state, "a", 7, ControllerEvent::Tripped);
    let cell = view(&state, "a");
    assert!(cell.run.is_none());
    let last = cell.last_run.unwrap();
    assert_eq!((last.run_id, last.outcome), (7, RunOutcome::Tripped));
    assert_eq!((last.planned_p_tot, last.achieved_p_tot), (1.6, 1.6 + 0.05));
    assert_eq!(last.trip.unwrap().joint, 2);

    // A controller that vanishes mid-run runs nothing.
    status(&mut state, "a", 9, ControllerEvent::Started);
    state.liveliness(
        &keys("a").alive(Component::Controller),
        Token::Vanished,
        now,
    );
    assert!(view(&state, "a").run.is_none());
    assert_eq!(state.snapshot(now).rejected, 0);
}

#[test]
fn alarms_are_counted_without_their_refinements() {
    let mut state = FleetState::new(t0());
    let key = keys("a").shadow_alarm();
    state.apply(Feed::Alarm, &key, &alarm(false, 3.1));
    state.apply(Feed::Alarm, &key, &alarm(true, 2.98));
    state.apply(Feed::Alarm, &key, &alarm(false, 1.0));
    state.apply(Feed::Alarm, &key, &alarm(true, 1.02));
    let alarms = view(&state, "a").alarms;
    assert_eq!(alarms.count, 2);
    let last = alarms.last.unwrap();
    assert!(last.refined && last.value == 1.02);
}

#[test]
fn bad_payloads_and_keys_are_counted_and_change_nothing() {
    let now = t0();
    let mut state = FleetState::new(now);
    up(&mut state, "a", &[Component::Controller], now);
    let before = view(&state, "a");
    let k = keys("a");
    let garbage: Vec<(Feed, String, Vec<u8>)> = vec![
        (Feed::Status, k.controller_status(), b"\xff\x00garbage".to_vec()),
        (Feed::Status, k.controller_status(), br#"{"schema":3,"run_id":1,"event":"exploded","detail":null}"#.to_vec()),
        // A status of a version newer than this build's (an older one is read).
        (Feed::Status, k.controller_status(), br#"{"schema":4,"run_id":1,"event":"started","detail":null}"#.to_vec()),
        (Feed::Plan, k.active_plan(), br#"{"schema":3,"run_id":1,"via":[],"segment_times":[],"transition_times":[]}"#.to_vec()),
        // A record on another run's key, a record with a truncated body.
        (Feed::Record, k.run_record(8), record(7, "completed", 1.6)),
        (Feed::Record, k.run_record(7), record(7, "completed", 1.6)[..40].to_vec()),
        (Feed::Alarm, k.shadow_alarm(), br#"{"schema":3,"class":"collision","joint":9,"step":1,"sim_time":0,"value":1,"threshold":1}"#.to_vec()),
        // A status on the alarm's key, anything on a key of no cell.
        (Feed::Alarm, k.controller_status(), alarm(false, 1.0)),
        (Feed::Status, "octotwin/*/controller/status".into(), Vec::new()),
    ];
    let n = garbage.len() as u64;
    for (feed, key, payload) in garbage {
        state.apply(feed, &key, &payload);
    }
    assert_eq!(state.snapshot(now).rejected, n);
    assert_eq!(view(&state, "a"), before);
    assert_eq!(state.snapshot(now).cells.len(), 1);
}

#[test]
fn the_table_holds_at_most_max_cells() {
    let now = t0();
    let mut state = FleetState::new(now);
    for i in 0..MAX_CELLS + 3 {
        up(&mut state, &format!("c{i}"), &[Component::Twin], now);
    }
    let fleet = state.snapshot(now);
    assert_eq!(fleet.cells.len(), MAX_CELLS);
    assert_eq!(fleet.rejected, 3);
}

/// The info reply of cell `cell`'s viewer serving `url`.
fn serving(cell: &str, url: &str) -> Vec<u8> {
    viewer_info(cell, typed_viewer_info(Some(url)))
}

/// A viewer's info `config` as the viewer writes it.
fn typed_viewer_info(url: Option<&str>) -> serde_json::Value {
    serde_json::to_value(ViewerInfo {
        stats: Default::default(),
        web_viewer_url: url.map(String::from),
        web_stream_dropped: url.map(|_| 0),
    })
    .unwrap()
}

const URL: &str = "http://ops-pc:9090/?url=rerun%2Bhttp://ops-pc:9876/proxy";

#[test]
fn a_viewer_is_asked_for_its_web_page_until_it_gives_one() {
    let now = t0();
    let mut state = FleetState::new(now);
    up(&mut state, "a", &[Component::Viewer, Component::Twin], now);
    assert_eq!(state.viewers_due(now), ["a"]);
    assert!(state.viewers_due(now).is_empty(), "asked twice at once");
    // No answer, then an answer without an address: asked again ASK_AGAIN later.
    state.viewer_info("a", None);
    let without = viewer_info("a", typed_viewer_info(None));
    state.viewer_info("a", Some(&without));
    assert!(state.viewers_due(now + ASK_AGAIN / 2).is_empty());
    assert_eq!(state.viewers_due(now + ASK_AGAIN), ["a"]);
    state.viewer_info("a", Some(&serving("a", URL)));
    assert_eq!(view(&state, "a").viewer_url.as_deref(), Some(URL));
    let later = now + 10 * ASK_AGAIN;
    assert!(
        state.viewers_due(later).is_empty(),
        "asked after it answered"
    );
    // A repeated appearance changes nothing; a vanishing drops the link.
    up(&mut state, "a", &[Component::Viewer], now);
    assert_eq!(view(&state, "a").viewer_url.as_deref(), Some(URL));
    state.liveliness(&keys("a").alive(Component::Viewer), Token::Vanished, now);
    assert_eq!(view(&state, "a").viewer_url, None);
    assert!(state.viewers_due(later).is_empty());
    // A late answer of the vanished viewer is not applied.
    state.viewer_info("a", Some(&serving("a", URL)));
    assert_eq!(view(&state, "a").viewer_url, None);
    assert_eq!(state.snapshot(now).rejected, 0);
}

#[test]
fn unsafe_addresses_and_foreign_info_are_refused() {
    let now = t0();
    let mut state = FleetState::new(now);
    up(&mut state, "a", &[Component::Viewer], now);
    let twin = ComponentInfo::new("twin", keys("a").prefix(), &Robot::reference(), json!({}));
    let bad = [
        serving("a", "javascript:alert(1)"),
        serving("a", "http://x/\"><script>"),
        serving("a", &format!("http://x/{}", "a".repeat(MAX_URL))),
        viewer_info(
            "a",
            json!({"stats": {"states": 0, "dropped": 0, "rejected": 0},
                "web_viewer_url": 9090, "web_stream_dropped": 0}),
        ),
        serving("b", URL),
        twin.encode(),
        b"not json".to_vec(),
    ];
    for payload in &bad {
        state.viewer_info("a", Some(payload));
    }
    assert_eq!(state.snapshot(now).rejected, bad.len() as u64);
    assert_eq!(view(&state, "a").viewer_url, None);
    // Still asked: a good answer may follow.
    assert_eq!(state.viewers_due(now), ["a"]);
}

#[test]
fn the_json_has_the_documented_shape() {
    let now = t0();
    let mut state = FleetState::new(now);
    up(&mut state, "cell1", &[Component::Twin], now);
    state.apply(
        Feed::Record,
        &keys("cell1").run_record(16),
        &record(16, "completed", 2.09),
    );
    let json = serde_json::to_value(state.snapshot(now)).unwrap();
    let cell = &json["cells"][0];
    assert_eq!(cell["name"], "cell1");
    assert_eq!(
        cell["components"],
        serde_json::json!({"controller": "absent", "optimizer": "absent", "shadow": "absent",
                           "twin": "up", "viewer": "absent"})
    );
    assert_eq!(cell["run"], serde_json::Value::Null);
    assert_eq!(cell["last_run"]["outcome"], "completed");
    assert_eq!(cell["last_run"]["planned_p_tot"], 2.09);
    assert_eq!(
        cell["alarms"],
        serde_json::json!({"count": 0, "last": null})
    );
    assert_eq!(cell["viewer_url"], serde_json::Value::Null);
    assert_eq!(json["rejected"], 0);
}
