//! The helpers every part of `octotwin bench` uses: its table, a launcher session on a
//! local cell, a component's info, quantiles, a local twin + controller and a task's run.

use std::path::Path;
use std::time::Duration;

use octotwin_core::client::CellClient;
use octotwin_core::msg::RunRecord;
use octotwin_core::process::{ChildLog, LocalCell, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot};
use zenoh::Session;

/// The bench's Markdown table, printed row by row as it is measured.
#[derive(Default)]
pub(super) struct Table(Vec<[String; 3]>);

impl Table {
    /// Prints and keeps one row.
    pub(super) fn row(&mut self, what: &str, value: String, note: &str) {
        println!("| {what} | {value} | {note} |");
        self.0.push([what.into(), value, note.into()]);
    }
}

/// A session of the launcher connected to every process of `local`.
pub(super) fn open(
    cell: &str,
    local: &LocalCell,
) -> anyhow::Result<(Session, octotwin_core::Keys)> {
    let args = ZenohArgs::endpoints(cell, &[], &local.endpoints);
    Ok((args.open(Component::Launcher)?, args.keys()?))
}

/// `component`'s info `config`, read as its struct `T` ([`TwinInfo`], …).
pub(super) fn info_of<T: serde::de::DeserializeOwned>(
    session: &Session,
    keys: &octotwin_core::Keys,
    component: Component,
) -> anyhow::Result<T> {
    CellClient { session, keys }.info(component)
}

/// Median and 99th percentile of `v`.
pub(super) fn quantiles(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(0.99))
}

/// Twin + controller; `twin` extra arguments for the twin, `both` for both of them.
pub(super) fn cell_of(
    dir: &Path,
    cell: &str,
    twin: Vec<String>,
    both: Vec<String>,
    extra_connect: &[String],
) -> anyhow::Result<LocalCell> {
    let connect: Vec<String> = extra_connect
        .iter()
        .flat_map(|e| ["-e".to_string(), e.clone()])
        .collect();
    let controller = [vec![], connect.clone(), both.clone()].concat();
    spawn_local(
        cell,
        &[
            ("octotwin-twin", [twin, connect, both].concat()),
            ("octotwin-controller", controller),
        ],
        dir,
        ChildLog::Silent,
    )
}

/// Runs a task's safe plan; returns its record.
pub(super) fn run_task(
    session: &Session,
    keys: &octotwin_core::Keys,
    kind: TaskKind,
    id: u64,
) -> anyhow::Result<RunRecord> {
    let client = CellClient { session, keys };
    client.wait_for(Component::Twin, Duration::from_secs(30))?;
    client.wait_for(Component::Controller, Duration::from_secs(30))?;
    let mut plan = tasks::build(&Robot::reference(), kind, 2)?.plan;
    plan.run_id = id;
    Ok(client.run(&plan)?)
}
