//! `octotwin fleet`: one web page for every cell on the Zenoh network.
//!
//! The fleet finds the cells by their liveliness tokens (`octotwin/*/alive/*`: a liveliness
//! subscriber with history, and one liveliness query at start) and follows what each cell
//! says of itself: the controller's status and active plan, the run records and the shadow
//! twin's alarms. When a cell's viewer appears the fleet asks the viewer's `info` for the
//! address of its web page (`config.web_viewer_url`), and again every [`ASK_AGAIN`] until it
//! has one. It is read-only: it subscribes and queries, and never publishes, answers or
//! declares a liveliness token ([`serve`] holds the network side).
//!
//! It serves over HTTP (`--http ADDR:PORT`, default `127.0.0.1:9091`, no login):
//!
//! - `/`: a self-contained page (inline script and style, nothing fetched from elsewhere)
//!   that polls `/fleet.json` every 0.5 s and shows one row per cell;
//! - `/fleet.json`: the same table as JSON, a [`Fleet`] (the field docs below say what each
//!   field means):
//!
//! ```json
//! { "cells": [
//!     { "name": "cell1",
//!       "components": { "controller": "up", "optimizer": "absent", "shadow": "up",
//!                       "twin": "down", "viewer": "up" },
//!       "run": { "run_id": 17, "event": "started", "label": "b-shape", "planned_p_tot": 13.79 },
//!       "last_event": { "run_id": 17, "event": "started", "detail": null },
//!       "last_run": { "run_id": 16, "label": "b-shape", "outcome": "tripped",
//!                     "planned_p_tot": 2.09, "achieved_p_tot": 0.51,
//!                     "trip": { "time": 0.5, "joint": 2, "kind": "velocity",
//!                               "value": 1.3, "level": 1.2 },
//!                     "reason": null },
//!       "alarms": { "count": 1, "last": { "schema": 3, "class": "collision", "joint": 6,
//!                   "step": 812, "sim_time": 0.812, "value": 31.5, "threshold": 12.0,
//!                   "refined": false } },
//!       "viewer_url": "http://ops-pc:9090/" } ],
//!   "rejected": 0,
//!   "uptime_s": 12.5 }
//! ```
//!
//! `trip` is a [`Trip`] and `alarms.last` a [`ShadowAlarm`] as they travel on the wire
//! (docs/wire.md). Everything received is decoded and validated; a payload, key or `info`
//! reply that fails is counted in `rejected` and logged (the first ten, then every
//! thousandth), never applied. The fleet only knows what it has heard since it started:
//! runs that ended before are not listed.

pub mod serve;

use std::collections::BTreeMap;
use std::collections::btree_map::Entry;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use octotwin_core::msg::{
    ComponentInfo, ControllerEvent, ControllerStatus, Plan, RunOutcome, RunRecord, ShadowAlarm,
    Trip, ViewerInfo,
};
use octotwin_core::session::ZenohArgs;
use octotwin_core::{Component, DecodeError, Keys, Message, RejectCounter};
use serde::Serialize;

/// Command-line arguments of `octotwin fleet`.
#[derive(clap::Args, Debug)]
pub struct FleetArgs {
    /// Zenoh endpoints and config (`--cell` is not used: every cell is watched).
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Address of the HTTP server. The page has no login: keep it on loopback or a trusted
    /// network.
    #[arg(long, default_value = "127.0.0.1:9091")]
    pub http: SocketAddr,
}

/// The components shown for each cell (the launcher's one-shot commands hold no token).
pub const SHOWN: [Component; 5] = [
    Component::Twin,
    Component::Controller,
    Component::Optimizer,
    Component::Viewer,
    Component::Shadow,
];
/// Most cells listed; anything of a further cell is rejected (a peer cannot make the fleet
/// hold without bound).
pub const MAX_CELLS: usize = 256;
/// Longest text (label, detail, reason) kept, in characters.
pub const MAX_TEXT: usize = 200;
/// Longest web viewer address accepted, in bytes.
pub const MAX_URL: usize = 2048;
/// How soon a viewer that gave no web page address (or no answer) is asked again.
pub const ASK_AGAIN: Duration = Duration::from_secs(5);

/// Whether a component of a cell runs, from its liveliness token.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Presence {
    /// Its token is alive.
    Up,
    /// Its token was seen and has vanished (stopped, killed, or its host unreachable).
    Down,
    /// Never seen since the fleet started.
    Absent,
}

/// The run a controller is executing.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ActiveRun {
    /// Run id.
    pub run_id: u64,
    /// `accepted` or `started`.
    pub event: ControllerEvent,
    /// The plan's label, once its active plan was seen.
    pub label: Option<String>,
    /// The plan's duration (p_tot, or its timing's), s, once its active plan was seen.
    pub planned_p_tot: Option<f64>,
}

/// The controller's last status event.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StatusEvent {
    /// Run concerned (0 for a plan that did not decode).
    pub run_id: u64,
    /// What happened.
    pub event: ControllerEvent,
    /// Reason or detail, cut to [`MAX_TEXT`] characters.
    pub detail: Option<String>,
}

/// The last run record of a cell.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LastRun {
    /// Run id.
    pub run_id: u64,
    /// Plan label.
    pub label: String,
    /// `completed`, `tripped` or `aborted`.
    pub outcome: RunOutcome,
    /// The plan's duration, s.
    pub planned_p_tot: f64,
    /// Time until the arms settled at the last via point, s.
    pub achieved_p_tot: f64,
    /// The limit trip, when tripped.
    pub trip: Option<Trip>,
    /// Why the run was aborted.
    pub reason: Option<String>,
}

/// The shadow twin's alarms in a cell.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Alarms {
    /// New alarms since the fleet started (refined estimates of an alarm not counted).
    pub count: u64,
    /// The latest alarm message, refined or not.
    pub last: Option<ShadowAlarm>,
}

/// One cell: a row of the page.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CellView {
    /// Cell name (`octotwin/{name}/…`).
    pub name: String,
    /// Presence of each of [`SHOWN`], by component name.
    pub components: BTreeMap<&'static str, Presence>,
    /// The run the controller is executing (none when idle or down).
    pub run: Option<ActiveRun>,
    /// The controller's last status event.
    pub last_event: Option<StatusEvent>,
    /// The last run record.
    pub last_run: Option<LastRun>,
    /// The shadow twin's alarms.
    pub alarms: Alarms,
    /// The viewer's web page, while a viewer that reported one is up.
    pub viewer_url: Option<String>,
}

/// The whole fleet: the body of `/fleet.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Fleet {
    /// Every cell seen, by name.
    pub cells: Vec<CellView>,
    /// Payloads, keys and `info` replies rejected since the fleet started.
    pub rejected: u64,
    /// Seconds since the fleet started.
    pub uptime_s: f64,
}

/// What a liveliness event says of a token.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Token {
    /// The subscriber saw it appear (or listed it in its history).
    Appeared,
    /// The subscriber saw it vanish.
    Vanished,
    /// The start-up liveliness query listed it: counts only for a component the subscriber
    /// has said nothing about (a late answer must not undo a vanishing).
    Listed,
}

/// A stream the fleet subscribes to over every cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Feed {
    /// `{p}/controller/status`: [`ControllerStatus`].
    Status,
    /// `{p}/controller/active_plan`: [`Plan`].
    Plan,
    /// `{p}/run/{id}/record`: [`RunRecord`].
    Record,
    /// `{p}/shadow/alarm`: [`ShadowAlarm`].
    Alarm,
}

impl Feed {
    /// Every feed.
    pub const ALL: [Feed; 4] = [Feed::Status, Feed::Plan, Feed::Record, Feed::Alarm];

    /// The key expression of this feed over every cell.
    pub fn key_expr(self) -> String {
        let every = Keys::every_cell();
        match self {
            Feed::Status => every.controller_status(),
            Feed::Plan => every.active_plan(),
            Feed::Record => every.run_records(),
            Feed::Alarm => every.shadow_alarm(),
        }
    }
}

/// A decoded, validated message of a feed.
enum Update {
    Status(ControllerStatus),
    Plan(Plan),
    Record(Box<RunRecord>),
    Alarm(ShadowAlarm),
}

/// The fleet's table, fed by the network and read by the HTTP server (pure: no I/O, the
/// time is given).
#[derive(Debug)]
pub struct FleetState {
    cells: BTreeMap<String, CellView>,
    /// When each cell's viewer is next asked for its web page address.
    asks: BTreeMap<String, Instant>,
    rejected: RejectCounter,
    started: Instant,
}

fn invalid(kind: &'static str, reason: String) -> DecodeError {
    DecodeError::Invalid { kind, reason }
}

/// The cell of `key` and its keys, or why not.
fn cell_of(key: &str) -> Result<(&str, Keys), DecodeError> {
    Keys::of_key(key).ok_or_else(|| invalid("key", format!("`{key}` names no cell")))
}

/// Checks that a message of `kind` arrived on the key it belongs on.
fn expect_key(kind: &'static str, key: &str, want: &str) -> Result<(), DecodeError> {
    if key == want {
        Ok(())
    } else {
        Err(invalid(
            kind,
            format!("arrived on `{key}`, belongs on `{want}`"),
        ))
    }
}

/// `text` cut to [`MAX_TEXT`] characters.
fn clip(text: &str) -> String {
    text.chars().take(MAX_TEXT).collect()
}

impl Update {
    /// Decodes and validates a payload of `feed` that arrived on `key` of cell `keys`.
    fn decode(feed: Feed, keys: &Keys, key: &str, payload: &[u8]) -> Result<Update, DecodeError> {
        match feed {
            Feed::Status => {
                expect_key(ControllerStatus::KIND, key, &keys.controller_status())?;
                Ok(Update::Status(ControllerStatus::decode(payload)?))
            }
            Feed::Plan => {
                expect_key(Plan::KIND, key, &keys.active_plan())?;
                Ok(Update::Plan(Plan::decode(payload)?))
            }
            Feed::Record => {
                let record = RunRecord::decode(payload)?;
                expect_key(RunRecord::KIND, key, &keys.run_record(record.run_id))?;
                if !(record.planned_p_tot.is_finite() && record.achieved_p_tot.is_finite()) {
                    return Err(invalid(RunRecord::KIND, "non-finite p_tot".into()));
                }
                Ok(Update::Record(Box::new(record)))
            }
            Feed::Alarm => {
                expect_key(ShadowAlarm::KIND, key, &keys.shadow_alarm())?;
                Ok(Update::Alarm(ShadowAlarm::decode(payload)?))
            }
        }
    }
}

impl CellView {
    fn new(name: &str) -> CellView {
        CellView {
            name: name.into(),
            components: SHOWN.map(|c| (c.name(), Presence::Absent)).into(),
            run: None,
            last_event: None,
            last_run: None,
            alarms: Alarms::default(),
            viewer_url: None,
        }
    }

    fn update(&mut self, update: Update) {
        match update {
            Update::Status(status) => self.status(&status),
            Update::Plan(plan) => {
                if self.run.as_ref().is_none_or(|r| r.run_id != plan.run_id) {
                    self.run = Some(ActiveRun::new(plan.run_id, ControllerEvent::Accepted));
                }
                if let Some(run) = &mut self.run {
                    run.label = Some(clip(&plan.label));
                    run.planned_p_tot = Some(plan.duration());
                }
            }
            Update::Record(r) => {
                self.end_run(r.run_id);
                self.last_run = Some(LastRun {
                    run_id: r.run_id,
                    label: clip(&r.label),
                    outcome: r.outcome,
                    planned_p_tot: r.planned_p_tot,
                    achieved_p_tot: r.achieved_p_tot,
                    trip: r.trip,
                    reason: r.reason.as_deref().map(clip),
                });
            }
            Update::Alarm(alarm) => {
                self.alarms.count += u64::from(!alarm.refined);
                self.alarms.last = Some(alarm);
            }
        }
    }

    fn status(&mut self, status: &ControllerStatus) {
        let event = status.event;
        use ControllerEvent::*;
        match event {
            Accepted | Started => match &mut self.run {
                Some(run) if run.run_id == status.run_id => run.event = event,
                _ => self.run = Some(ActiveRun::new(status.run_id, event)),
            },
            Completed | Tripped | Aborted => self.end_run(status.run_id),
            Rejected => {}
        }
        self.last_event = Some(StatusEvent {
            run_id: status.run_id,
            event,
            detail: status.detail.as_deref().map(clip),
        });
    }

    fn end_run(&mut self, run_id: u64) {
        if self.run.as_ref().is_some_and(|r| r.run_id == run_id) {
            self.run = None;
        }
    }
}

impl ActiveRun {
    fn new(run_id: u64, event: ControllerEvent) -> ActiveRun {
        ActiveRun {
            run_id,
            event,
            label: None,
            planned_p_tot: None,
        }
    }
}

/// Whether `url` may be shown as a link: http(s), bounded, nothing that could leave an
/// attribute.
fn plausible_url(url: &str) -> bool {
    (url.starts_with("http://") || url.starts_with("https://"))
        && url.len() <= MAX_URL
        && !url
            .chars()
            .any(|c| c.is_whitespace() || c.is_control() || "\"'<>\\`".contains(c))
}

/// The web page address in a viewer's `info` reply of cell `keys`: none when it serves none.
fn web_viewer_url(keys: &Keys, payload: &[u8]) -> Result<Option<String>, DecodeError> {
    let info = ComponentInfo::decode(payload)?;
    if info.component != Component::Viewer.name() || info.cell != keys.prefix() {
        let reason = format!("info of {} in {}", clip(&info.component), clip(&info.cell));
        return Err(invalid(ComponentInfo::KIND, reason));
    }
    match info.config_as::<ViewerInfo>()?.web_viewer_url {
        None => Ok(None),
        Some(url) if plausible_url(&url) => Ok(Some(url)),
        Some(other) => Err(invalid(
            ComponentInfo::KIND,
            format!("web_viewer_url {} is not an http(s) address", clip(&other)),
        )),
    }
}

impl FleetState {
    /// An empty table, started at `now`.
    pub fn new(now: Instant) -> FleetState {
        FleetState {
            cells: BTreeMap::new(),
            asks: BTreeMap::new(),
            rejected: RejectCounter::default(),
            started: now,
        }
    }

    /// The row of cell `name`, added if new and there is room.
    fn cell(&mut self, name: &str) -> Result<&mut CellView, DecodeError> {
        let full = self.cells.len() >= MAX_CELLS;
        match self.cells.entry(name.into()) {
            Entry::Occupied(e) => Ok(e.into_mut()),
            Entry::Vacant(_) if full => Err(invalid(
                "key",
                format!("more than {MAX_CELLS} cells: `{name}` not listed"),
            )),
            Entry::Vacant(e) => Ok(e.insert(CellView::new(name))),
        }
    }

    /// Applies a liveliness event of the token on `key` at `now`.
    pub fn liveliness(&mut self, key: &str, token: Token, now: Instant) {
        if let Err(e) = self.try_liveliness(key, token, now) {
            self.rejected.reject(key, &e);
        }
    }

    fn try_liveliness(&mut self, key: &str, token: Token, now: Instant) -> Result<(), DecodeError> {
        let (name, keys) = cell_of(key)?;
        let component = Component::ALL
            .into_iter()
            .find(|c| keys.alive(*c) == key)
            .ok_or_else(|| invalid("liveliness", format!("`{key}` names no component")))?;
        if !SHOWN.contains(&component) {
            return Ok(());
        }
        let cell = self.cell(name)?;
        let was = (cell.components.get(component.name()).copied()).unwrap_or(Presence::Absent);
        let now_up = match token {
            Token::Appeared => true,
            Token::Vanished => false,
            Token::Listed if was == Presence::Absent => true,
            Token::Listed => return Ok(()),
        };
        if now_up == (was == Presence::Up) {
            return Ok(());
        }
        let presence = if now_up { Presence::Up } else { Presence::Down };
        cell.components.insert(component.name(), presence);
        match component {
            Component::Controller if !now_up => cell.run = None,
            Component::Viewer => {
                cell.viewer_url = None;
                if now_up {
                    self.asks.insert(name.into(), now);
                } else {
                    self.asks.remove(name);
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Applies a payload of `feed` that arrived on `key`.
    pub fn apply(&mut self, feed: Feed, key: &str, payload: &[u8]) {
        let result = cell_of(key).and_then(|(name, keys)| {
            let update = Update::decode(feed, &keys, key, payload)?;
            self.cell(name).map(|cell| cell.update(update))
        });
        if let Err(e) = result {
            self.rejected.reject(key, &e);
        }
    }

    /// The cells whose viewer is due to be asked for its web page address at `now`; each is
    /// next due [`ASK_AGAIN`] later unless [`FleetState::viewer_info`] settles it.
    pub fn viewers_due(&mut self, now: Instant) -> Vec<String> {
        let due: Vec<String> = (self.asks.iter())
            .filter(|(_, at)| **at <= now)
            .map(|(cell, _)| cell.clone())
            .collect();
        for cell in &due {
            self.asks.insert(cell.clone(), now + ASK_AGAIN);
        }
        due
    }

    /// Applies the answer of cell `cell`'s viewer to an `info` query (`None`: no answer).
    pub fn viewer_info(&mut self, cell: &str, payload: Option<&[u8]>) {
        let (Some(payload), Ok(keys)) = (payload, Keys::new(cell)) else {
            return;
        };
        if !self.asks.contains_key(cell) {
            return; // the viewer vanished meanwhile
        }
        match web_viewer_url(&keys, payload) {
            Ok(Some(url)) => {
                self.asks.remove(cell);
                if let Some(view) = self.cells.get_mut(cell) {
                    view.viewer_url = Some(url);
                }
            }
            Ok(None) => {}
            Err(e) => self.rejected.reject(&keys.info(Component::Viewer), &e),
        }
    }

    /// The table at `now`.
    pub fn snapshot(&self, now: Instant) -> Fleet {
        Fleet {
            cells: self.cells.values().cloned().collect(),
            rejected: self.rejected.count(),
            uptime_s: now.saturating_duration_since(self.started).as_secs_f64(),
        }
    }
}

#[cfg(test)]
mod tests;
