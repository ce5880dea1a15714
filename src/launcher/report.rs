//! `octotwin report`: an optimisation as one self-contained HTML page of SVG plots — the
//! first and the best run's track records (position, velocity, current per joint against
//! time, with the limits), p_tot and the worst current and velocity ratios per iteration,
//! the TCP paths against the commanded one in the plane of the task, and the table of
//! iterations.
//!
//! Input is a runs directory (`run-N.json` + `run-N.csv`, as the controller writes them) and
//! the optimiser's journal. Whatever cannot be read — a missing directory or journal, a line
//! that does not parse, a record without its samples — is reported (on stderr and in the
//! page) and the page shows what could be read.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use octotwin_core::journal::Line;
use octotwin_core::kinematics::arm_q;
use octotwin_core::msg::{Plan, RunRecord};
use octotwin_core::samples::{SampleRow, read_csv};
use octotwin_core::{Arm, JOINTS, Message, Robot};

use super::svg::{HLine, Plot, Series, escape};

/// Colours of the first and the best run in every plot.
const FIRST_COLOUR: &str = "#1f77b4";
const BEST_COLOUR: &str = "#ff7f0e";
/// Quantities of the track record: (key, title, unit).
pub const QUANTITIES: [(&str, &str, &str); 3] = [
    ("position", "position", "rad"),
    ("velocity", "velocity", "rad/s"),
    ("current", "current", "A"),
];

/// One iteration of the optimisation: from the journal, or from a record alone.
#[derive(Clone, Debug)]
pub struct Iteration {
    /// 1-based run count (the journal's), or the record's rank in the runs directory.
    pub run: u32,
    /// The plan that ran, when the journal has it.
    pub plan: Option<Plan>,
    /// Its record.
    pub record: RunRecord,
    /// The record's file in the runs directory, when found.
    pub file: Option<PathBuf>,
}

/// A run whose samples were read.
#[derive(Clone, Debug)]
pub struct Track {
    /// `first` or `best`.
    pub role: &'static str,
    /// Which iteration.
    pub iteration: Iteration,
    /// Its samples.
    pub rows: Vec<SampleRow>,
}

/// Everything read, and what could not be.
#[derive(Debug, Default)]
pub struct Inputs {
    /// The journal's header settings, if read.
    pub settings: Option<serde_json::Value>,
    /// The starting plan of the journal's header.
    pub start: Option<Plan>,
    /// The iterations, in order.
    pub iterations: Vec<Iteration>,
    /// Messages about input that could not be read.
    pub problems: Vec<String>,
}

/// Records in the runs directory by run id, each with its file, in file-name order.
fn read_runs(dir: &Path, problems: &mut Vec<String>) -> BTreeMap<u64, Vec<(PathBuf, RunRecord)>> {
    let mut runs: BTreeMap<u64, Vec<(PathBuf, RunRecord)>> = BTreeMap::new();
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => {
            problems.push(format!("runs directory {}: {e}", dir.display()));
            return runs;
        }
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            name.starts_with("run-") && name.ends_with(".json")
        })
        .collect();
    files.sort();
    for file in files {
        let record = std::fs::read(&file)
            .map_err(|e| e.to_string())
            .and_then(|b| RunRecord::decode(&b).map_err(|e| e.to_string()));
        match record {
            Ok(r) => runs.entry(r.run_id).or_default().push((file, r)),
            Err(e) => problems.push(format!("{}: not a run record ({e})", file.display())),
        }
    }
    if runs.is_empty() {
        problems.push(format!("no run records in {}", dir.display()));
    }
    runs
}

/// Reads the runs directory and the journal; never fails.
pub fn read_inputs(runs_dir: &Path, journal: &Path) -> Inputs {
    let mut inputs = Inputs::default();
    let mut runs = read_runs(runs_dir, &mut inputs.problems);
    match octotwin_core::journal::read::<serde_json::Value>(journal) {
        Err(e) => inputs
            .problems
            .push(format!("journal {}: {e}", journal.display())),
        Ok(read) => {
            inputs.problems.extend(read.problems);
            for line in read.lines {
                match line {
                    Line::Header { settings, start } => {
                        inputs.settings = Some(settings);
                        inputs.start = Some(start);
                    }
                    Line::Iteration { run, plan, record } => {
                        let file = take_file(&mut runs, &record);
                        if file.is_none() {
                            inputs.problems.push(format!(
                                "iteration {run}: no record of run {} in {}",
                                record.run_id,
                                runs_dir.display()
                            ));
                        }
                        inputs.iterations.push(Iteration {
                            run,
                            plan: Some(plan),
                            record,
                            file,
                        });
                    }
                }
            }
        }
    }
    if inputs.iterations.is_empty() {
        // No journal to go by: every record in the directory, in run-id order.
        inputs.iterations = runs
            .into_values()
            .flatten()
            .zip(1..)
            .map(|((file, record), run)| Iteration {
                run,
                plan: None,
                record,
                file: Some(file),
            })
            .collect();
    }
    inputs
}

/// The file of the journal's `record`: the one on disk equal to it (a retried run has
/// several under its id), else the last under its id.
fn take_file(
    runs: &mut BTreeMap<u64, Vec<(PathBuf, RunRecord)>>,
    record: &RunRecord,
) -> Option<PathBuf> {
    let candidates = runs.get_mut(&record.run_id)?;
    let k = candidates
        .iter()
        .position(|(_, r)| r == record)
        .unwrap_or(candidates.len().checked_sub(1)?);
    Some(candidates.remove(k).0)
}

/// The first iteration and the best (the fastest plan within every limit; the first when
/// none is).
pub fn first_and_best(iterations: &[Iteration]) -> Option<(&Iteration, &Iteration)> {
    let first = iterations.first()?;
    let best = iterations
        .iter()
        .filter(|i| i.record.within_limits())
        .min_by(|a, b| a.record.planned_p_tot.total_cmp(&b.record.planned_p_tot))
        .unwrap_or(first);
    Some((first, best))
}

/// The samples of `iteration`, from the CSV beside its record.
fn track(role: &'static str, iteration: &Iteration, problems: &mut Vec<String>) -> Option<Track> {
    let id = iteration.record.run_id;
    let Some(json) = &iteration.file else {
        problems.push(format!("run {id}: no record file, so no samples"));
        return None;
    };
    let csv = json.with_extension("csv");
    match read_csv(&csv) {
        Err(e) => {
            problems.push(format!("run {id}: samples {} missing ({e})", csv.display()));
            None
        }
        Ok(read) => {
            if let Some(p) = read.problem {
                problems.push(format!(
                    "run {id}: {}: {p} (the {} rows before it are shown)",
                    csv.display(),
                    read.rows.len()
                ));
            }
            Some(Track {
                role,
                iteration: iteration.clone(),
                rows: read.rows,
            })
        }
    }
}

/// Writes the report of `runs_dir` and `journal` to `out`; returns the problems met (also
/// listed in the page). Fails only when the page cannot be written.
pub fn write_report(
    runs_dir: &Path,
    journal: &Path,
    robot: &Robot,
    out: &Path,
) -> anyhow::Result<Vec<String>> {
    let mut inputs = read_inputs(runs_dir, journal);
    let mut tracks = Vec::new();
    if let Some((first, best)) = first_and_best(&inputs.iterations) {
        let (first, best) = (first.clone(), best.clone());
        tracks.extend(track("first", &first, &mut inputs.problems));
        if best.record.run_id != first.record.run_id || best.file != first.file {
            tracks.extend(track("best", &best, &mut inputs.problems));
        }
    }
    let html = render(&inputs, &tracks, robot);
    std::fs::write(out, html)
        .map_err(|e| anyhow::anyhow!("writing the report {}: {e}", out.display()))?;
    Ok(inputs.problems)
}

/// The HTML page.
fn render(inputs: &Inputs, tracks: &[Track], robot: &Robot) -> String {
    let mut body = String::new();
    let _ = write!(body, "<h1>octotwin optimisation report</h1>");
    let _ = write!(
        body,
        "<p class=\"summary\">{}</p>",
        escape(&summary(inputs))
    );
    if !inputs.problems.is_empty() {
        body.push_str("<section id=\"problems\"><h2>Input that could not be read</h2><ul>");
        for p in &inputs.problems {
            let _ = write!(body, "<li>{}</li>", escape(p));
        }
        body.push_str("</ul></section>");
    }
    body.push_str(&track_section(tracks, robot));
    body.push_str(&iteration_section(&inputs.iterations));
    body.push_str(&tcp_section(inputs, tracks, robot));
    body.push_str(&table_section(&inputs.iterations));
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>octotwin report</title><style>{STYLE}</style></head><body>{body}</body></html>\n"
    )
}

const STYLE: &str = "body{font-family:sans-serif;margin:16px;color:#222}h1{font-size:20px;margin:0 0 4px}\
h2{font-size:16px;margin:18px 0 6px}.grid{display:grid;grid-template-columns:repeat(3,auto);gap:4px;justify-content:start}\
table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}\
#problems{color:#a00}.summary{margin:0 0 8px}";

fn summary(inputs: &Inputs) -> String {
    let Some((first, best)) = first_and_best(&inputs.iterations) else {
        return "No runs could be read.".into();
    };
    format!(
        "{} iterations; first run {}: p_tot {:.3} s; best run {} (iteration {}): p_tot {:.3} s, worst current ratio {:.3}, worst velocity ratio {:.3}.",
        inputs.iterations.len(),
        first.record.run_id,
        first.record.planned_p_tot,
        best.record.run_id,
        best.run,
        best.record.planned_p_tot,
        best.record.worst_current_ratio,
        best.record.worst_velocity_ratio
    )
}

/// Value of `quantity` of joint `j` in `row`.
fn value(row: &SampleRow, quantity: &str, j: usize) -> f64 {
    match quantity {
        "position" => row.q[j],
        "velocity" => row.qd[j],
        _ => row.current[j],
    }
}

/// The limits of `quantity` of joint `j`: position range, ±S_limit, ±D_limit.
fn limits(robot: &Robot, quantity: &str, j: usize) -> Vec<HLine> {
    let l = &robot.limits[j];
    let (lo, hi) = match quantity {
        "position" => (l.lower, l.upper),
        "velocity" => (-l.velocity, l.velocity),
        _ => {
            let d = robot.drives[j].current_limit;
            (-d, d)
        }
    };
    [lo, hi]
        .map(|y| HLine {
            y,
            label: "limit".into(),
        })
        .to_vec()
}

impl Track {
    /// Legend text: the role (the caption of the section names the runs).
    fn label(&self) -> String {
        self.role.to_string()
    }

    /// `first: run 12, iteration 1, p_tot 4.609 s`.
    fn caption(&self) -> String {
        let r = &self.iteration.record;
        format!(
            "{}: run {} (iteration {}), p_tot {:.3} s",
            self.role, r.run_id, self.iteration.run, r.planned_p_tot
        )
    }

    fn colour(&self) -> &'static str {
        if self.role == "first" {
            FIRST_COLOUR
        } else {
            BEST_COLOUR
        }
    }
}

/// Per joint, position, velocity and current of the first and the best run against time.
fn track_section(tracks: &[Track], robot: &Robot) -> String {
    let mut s = String::from("<section id=\"track\"><h2>Track record: first and best run</h2>");
    if tracks.is_empty() {
        s.push_str("<p>No samples could be read.</p></section>");
        return s;
    }
    let runs: Vec<String> = tracks
        .iter()
        .map(|t| t.iteration.record.run_id.to_string())
        .collect();
    let captions: Vec<String> = tracks.iter().map(Track::caption).collect();
    let _ = write!(
        s,
        "<p>{}; time since each run's start, limits dashed red.</p><div class=\"grid\">",
        escape(&captions.join("; "))
    );
    for j in 0..JOINTS {
        let joint = octotwin_core::robot::joint_name(j);
        for (key, title, unit) in QUANTITIES {
            let series = tracks
                .iter()
                .map(|t| Series {
                    name: t.label(),
                    colour: t.colour(),
                    points: t.rows.iter().map(|r| (r.t, value(r, key, j))).collect(),
                    run: Some(t.iteration.record.run_id),
                    ..Default::default()
                })
                .collect();
            let plot = Plot {
                title: format!("{joint} {title}"),
                x_label: "time since the run's start [s]".into(),
                y_label: format!("{title} [{unit}]"),
                series,
                limits: limits(robot, key, j),
                size: (450.0, 210.0),
                attrs: vec![
                    ("data-plot".into(), "track".into()),
                    ("data-joint".into(), joint.clone()),
                    ("data-quantity".into(), key.into()),
                    ("data-runs".into(), runs.join(" ")),
                ],
                ..Default::default()
            };
            s.push_str(&plot.to_svg());
        }
    }
    s.push_str("</div></section>");
    s
}

/// p_tot and the worst ratios per iteration.
fn iteration_section(iterations: &[Iteration]) -> String {
    let mut s =
        String::from("<section id=\"iterations\"><h2>Per iteration</h2><div class=\"grid\">");
    let per = |f: fn(&RunRecord) -> f64| -> Vec<(f64, f64)> {
        iterations
            .iter()
            .map(|i| (f64::from(i.run), f(&i.record)))
            .collect()
    };
    let p_tot = Plot {
        title: "p_tot".into(),
        x_label: "iteration".into(),
        y_label: "p_tot [s]".into(),
        series: vec![Series {
            name: "planned p_tot".into(),
            colour: FIRST_COLOUR,
            points: per(|r| r.planned_p_tot),
            markers: true,
            ..Default::default()
        }],
        size: (450.0, 240.0),
        attrs: vec![("data-plot".into(), "p_tot".into())],
        ..Default::default()
    };
    let ratios = Plot {
        title: "worst ratios".into(),
        x_label: "iteration".into(),
        y_label: "|value| / limit".into(),
        series: vec![
            Series {
                name: "current".into(),
                colour: "#2ca02c",
                points: per(|r| r.worst_current_ratio),
                markers: true,
                ..Default::default()
            },
            Series {
                name: "velocity".into(),
                colour: "#9467bd",
                points: per(|r| r.worst_velocity_ratio),
                markers: true,
                ..Default::default()
            },
        ],
        limits: vec![HLine {
            y: 1.0,
            label: "limit".into(),
        }],
        size: (450.0, 240.0),
        attrs: vec![("data-plot".into(), "ratios".into())],
        ..Default::default()
    };
    s.push_str(&p_tot.to_svg());
    s.push_str(&ratios.to_svg());
    s.push_str("</div></section>");
    s
}

/// The commanded TCP path of the task: the plan of the best run, else the journal's start.
fn commanded(inputs: &Inputs, tracks: &[Track]) -> Option<Vec<octotwin_core::msg::TcpPoint>> {
    tracks
        .iter()
        .rev()
        .filter_map(|t| t.iteration.plan.as_ref())
        .chain(inputs.start.as_ref())
        .find_map(|p| p.tcp_path.clone())
}

/// The two world axes (0 = x, 1 = y, 2 = z) along which `points` spread most, in axis order:
/// the plane the task is drawn in.
fn plane_axes(points: &[[f64; 3]]) -> [usize; 2] {
    let spread = |a: usize| {
        let (lo, hi) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                (l.min(p[a]), h.max(p[a]))
            });
        hi - lo
    };
    let mut axes = [0, 1, 2];
    axes.sort_by(|a, b| spread(*b).total_cmp(&spread(*a)));
    let mut two = [axes[0], axes[1]];
    two.sort();
    two
}

/// Both TCPs of the first and the best run against the commanded path.
fn tcp_section(inputs: &Inputs, tracks: &[Track], robot: &Robot) -> String {
    let mut s = String::from("<section id=\"tcp\"><h2>TCP path in the plane of the task</h2>");
    let Some(path) = commanded(inputs, tracks) else {
        s.push_str("<p>The plans have no Cartesian path (a joint-space task).</p></section>");
        return s;
    };
    let all: Vec<[f64; 3]> = path.iter().flatten().copied().collect();
    let [a, b] = plane_axes(&all);
    let name = ["x", "y", "z"];
    let mut series = Vec::new();
    for arm in Arm::BOTH {
        series.push(Series {
            name: "commanded".into(),
            colour: "#888888",
            points: path
                .iter()
                .map(|p| (p[arm.index()][a], p[arm.index()][b]))
                .collect(),
            dashed: true,
            markers: true,
            ..Default::default()
        });
        for t in tracks {
            let chain = robot.arm(arm);
            let points = t
                .rows
                .iter()
                .map(|r| {
                    let p = chain.pose(&arm_q(&r.q, arm)).tcp.translation;
                    (p[a], p[b])
                })
                .collect();
            series.push(Series {
                name: t.label(),
                colour: t.colour(),
                points,
                run: Some(t.iteration.record.run_id),
                ..Default::default()
            });
        }
    }
    let plot = Plot {
        title: "TCP, both arms".into(),
        x_label: format!("{} [m]", name[a]),
        y_label: format!("{} [m]", name[b]),
        series,
        equal_aspect: true,
        size: (900.0, 460.0),
        attrs: vec![("data-plot".into(), "tcp".into())],
        ..Default::default()
    };
    s.push_str(&plot.to_svg());
    s.push_str("</section>");
    s
}

/// A numeric cell: the exact value in `data-value`, `digits` decimals shown.
fn table_number(v: f64, digits: usize) -> String {
    format!("<td data-value=\"{v}\">{v:.digits$}</td>")
}

/// The table of iterations.
fn table_section(iterations: &[Iteration]) -> String {
    let mut s = String::from(
        "<section id=\"table\"><h2>Iterations</h2><table><tr><th>iteration</th><th>run id</th>\
<th>outcome</th><th>within limits</th><th>planned p_tot [s]</th><th>settled after [s]</th>\
<th>worst current ratio</th><th>worst velocity ratio</th><th>max tracking error [rad]</th>\
<th>steps</th></tr>",
    );
    for i in iterations {
        let r = &i.record;
        let max_error = r.max_error.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        let _ = write!(
            s,
            "<tr data-run=\"{}\" data-run-id=\"{}\"><td>{}</td><td>{}</td><td>{:?}</td><td>{}</td>{}{}{}{}{}<td data-value=\"{}\">{}</td></tr>",
            i.run,
            r.run_id,
            i.run,
            r.run_id,
            r.outcome,
            if r.within_limits() { "yes" } else { "no" },
            table_number(r.planned_p_tot, 4),
            table_number(r.achieved_p_tot, 4),
            table_number(r.worst_current_ratio, 4),
            table_number(r.worst_velocity_ratio, 4),
            table_number(max_error, 6),
            r.steps,
            r.steps
        );
    }
    s.push_str("</table></section>");
    s
}

/// Options of `octotwin report`.
#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// The controller's runs directory (`run-N.json` + `run-N.csv`).
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// The optimiser's journal (JSON lines).
    #[arg(long, default_value = "optimizer-journal.jsonl")]
    pub journal: PathBuf,
    /// Where to write the report.
    #[arg(long, default_value = "octotwin-report.html")]
    pub out: PathBuf,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long)]
    pub robot: Option<PathBuf>,
}

/// Writes the report, says on stderr what could not be read and prints the report's path.
pub fn write_and_say(
    runs: &std::path::Path,
    journal: &std::path::Path,
    robot: &Robot,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    let problems = write_report(runs, journal, robot, out)?;
    for p in &problems {
        eprintln!("report: {p}");
    }
    println!("report written to {}", out.display());
    Ok(())
}
