//! `octotwin report` on a real short optimisation (peg-in-hole, the paper's rule, 3 runs):
//! every track plot with the points of the runs it names, the journal's numbers in the table,
//! rendered by headless Chromium, and bad input reported, never a crash.

use octotwin_testkit as common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use octotwin_core::journal::{self, Line};
use octotwin_core::msg::RunRecord;
use octotwin_core::process::sibling_binary;
use octotwin_core::robot::joint_name;

/// A finished optimisation: its runs directory and journal.
struct Optimised {
    runs: PathBuf,
    journal: PathBuf,
}

/// The optimisation every test here reads (run once per test binary; its processes are
/// stopped once it is done).
fn optimised() -> &'static Optimised {
    static ONCE: OnceLock<Optimised> = OnceLock::new();
    ONCE.get_or_init(|| {
        let cell = common::twin_and_controller("report");
        let mut cmd = Command::new(sibling_binary("octotwin-optimizer").unwrap());
        cmd.args(["--cell", &cell.name, "--task", "peg-in-hole"])
            .args(["--method", "paper", "--max-runs", "3"])
            .args(["--journal", "journal.jsonl", "--out", "best.json"])
            .current_dir(&cell.dir);
        for e in &cell.local.endpoints {
            cmd.args(["-e", e]);
        }
        common::stdout_of_success(&mut cmd);
        Optimised {
            runs: cell.dir.join("runs"),
            journal: cell.dir.join("journal.jsonl"),
        }
    })
}

/// The journal's iterations: (run, record).
fn iterations(journal: &Path) -> Vec<(u32, RunRecord)> {
    let read = journal::read::<serde_json::Value>(journal).unwrap();
    assert!(read.problems.is_empty(), "{:?}", read.problems);
    read.lines
        .into_iter()
        .filter_map(|l| match l {
            Line::Iteration { run, record, .. } => Some((run, record)),
            Line::Header { .. } => None,
        })
        .collect()
}

/// Runs `octotwin report` in `dir`; it must succeed whatever the input.
fn report(dir: &Path, runs: &Path, journal: &Path) -> (String, String) {
    let out: Output = Command::new(sibling_binary("octotwin").unwrap())
        .arg("report")
        .arg("--runs")
        .arg(runs)
        .arg("--journal")
        .arg(journal)
        .args(["--out", "report.html"])
        .current_dir(dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "report failed: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("report.html"));
    (
        std::fs::read_to_string(dir.join("report.html")).unwrap(),
        stderr,
    )
}

/// The value of attribute `name` in the first tag of `text`.
fn attr<'a>(text: &'a str, name: &str) -> Option<&'a str> {
    let tag = &text[..text.find('>')?];
    let from = tag.find(&format!(" {name}=\""))? + name.len() + 3;
    Some(&tag[from..from + tag[from..].find('"')?])
}

/// Every element `<name …>` of `html`, from its start.
fn elements<'a>(html: &'a str, name: &str) -> Vec<&'a str> {
    html.match_indices(&format!("<{name} "))
        .map(|(i, _)| &html[i..])
        .collect()
}

/// One track plot of the page.
struct TrackPlot {
    joint: String,
    quantity: String,
    /// The runs it names (`data-runs`).
    runs: String,
    /// Its run series: (run, points).
    series: Vec<(u64, usize)>,
}

/// The track plots of `html`.
fn track_plots(html: &str) -> Vec<TrackPlot> {
    elements(html, "svg")
        .into_iter()
        .filter(|svg| attr(svg, "data-plot") == Some("track"))
        .map(|svg| {
            let body = &svg[..svg.find("</svg>").unwrap()];
            let series = elements(body, "polyline")
                .into_iter()
                .filter_map(|p| {
                    let run = attr(p, "data-run")?.parse().unwrap();
                    let points = attr(p, "points").unwrap().split_whitespace().count();
                    assert_eq!(attr(p, "data-points"), Some(points.to_string().as_str()));
                    Some((run, points))
                })
                .collect();
            let get = |n| attr(svg, n).unwrap().to_string();
            TrackPlot {
                joint: get("data-joint"),
                quantity: get("data-quantity"),
                runs: get("data-runs"),
                series,
            }
        })
        .collect()
}

/// First and best run ids of the journal's iterations (best: the fastest within limits).
fn first_and_best(iterations: &[(u32, RunRecord)]) -> (u64, u64) {
    let first = iterations[0].1.run_id;
    let best = iterations
        .iter()
        .filter(|(_, r)| r.within_limits())
        .min_by(|a, b| a.1.planned_p_tot.total_cmp(&b.1.planned_p_tot))
        .map_or(first, |(_, r)| r.run_id);
    (first, best)
}

/// Table rows: (iteration, numbers in `data-value` order).
fn table(html: &str) -> Vec<(u32, Vec<f64>)> {
    elements(html, "tr")
        .into_iter()
        .filter_map(|tr| {
            let run = attr(tr, "data-run")?.parse().unwrap();
            let row = &tr[..tr.find("</tr>").unwrap()];
            let cells = elements(row, "td")
                .into_iter()
                .filter_map(|td| {
                    let exact: f64 = attr(td, "data-value")?.parse().unwrap();
                    let shown: f64 = td[td.find('>').unwrap() + 1..td.find("</td>").unwrap()]
                        .parse()
                        .unwrap();
                    // What is shown is the exact value rounded to the digits shown.
                    assert!(
                        (shown - exact).abs() <= 0.5e-4 * 1.0001,
                        "{shown} vs {exact}"
                    );
                    Some(exact)
                })
                .collect();
            Some((run, cells))
        })
        .collect()
}

#[test]
fn the_report_of_a_real_optimisation_has_every_track_and_the_journals_numbers() {
    let o = optimised();
    let dir = common::scratch("report-good");
    let (html, stderr) = report(&dir, &o.runs, &o.journal);
    assert!(
        !stderr.contains("report:"),
        "problems with good input: {stderr}"
    );
    let iterations = iterations(&o.journal);
    assert_eq!(iterations.len(), 3);
    let (first, best) = first_and_best(&iterations);
    assert_ne!(first, best, "the optimisation improved nothing");
    let steps = |id: u64| {
        iterations
            .iter()
            .find(|(_, r)| r.run_id == id)
            .unwrap()
            .1
            .steps
    };
    // The CSV beside each record has one row per step of the record.
    for id in [first, best] {
        let csv = std::fs::read_to_string(o.runs.join(format!("run-{id:06}.csv"))).unwrap();
        assert_eq!(csv.lines().count() as u64 - 1, steps(id));
    }

    let plots = track_plots(&html);
    assert_eq!(plots.len(), 8 * 3);
    for j in 0..8 {
        for q in ["position", "velocity", "current"] {
            let matching: Vec<_> = plots
                .iter()
                .filter(|p| p.joint == joint_name(j) && p.quantity == q)
                .collect();
            assert_eq!(matching.len(), 1, "{} {q}", joint_name(j));
            let TrackPlot { runs, series, .. } = matching[0];
            assert_eq!(runs, &format!("{first} {best}"));
            let expected: Vec<(u64, usize)> = [first, best]
                .iter()
                .map(|id| (*id, steps(*id) as usize))
                .collect();
            assert_eq!(series, &expected, "{} {q}", joint_name(j));
        }
    }
    // Both limits drawn on every track plot.
    for svg in elements(&html, "svg") {
        if attr(svg, "data-plot") == Some("track") {
            let body = &svg[..svg.find("</svg>").unwrap()];
            assert_eq!(body.matches("class=\"limit\"").count(), 2);
        }
    }

    let rows = table(&html);
    assert_eq!(rows.len(), iterations.len());
    for ((run, cells), (journal_run, r)) in rows.iter().zip(&iterations) {
        assert_eq!(run, journal_run);
        let max_error = r.max_error.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        let expected = [
            r.planned_p_tot,
            r.achieved_p_tot,
            r.worst_current_ratio,
            r.worst_velocity_ratio,
            max_error,
            r.steps as f64,
        ];
        assert_eq!(cells, &expected.to_vec(), "iteration {run}");
    }
    for plot in ["p_tot", "ratios", "tcp"] {
        assert!(
            html.contains(&format!("data-plot=\"{plot}\"")),
            "no {plot} plot"
        );
    }
}

/// Headless Chromium on `page` with `args`; (stdout, stderr).
fn headless(browser: &str, profile: &Path, page: &Path, args: &[&str]) -> (String, String) {
    let out = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--enable-logging=stderr",
        ])
        .args(["--v=0", "--window-size=1400,1000"])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .arg(format!("file://{}", page.display()))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "chromium failed: {stderr}");
    (String::from_utf8_lossy(&out.stdout).into_owned(), stderr)
}

#[test]
fn headless_chromium_renders_the_report_without_console_errors() {
    let browser = match common::chromium() {
        Ok(b) => b,
        Err(why) => {
            eprintln!("SKIPPED: chromium cannot start ({why})");
            return;
        }
    };
    let o = optimised();
    let dir = common::scratch("report-chromium");
    let (html, _) = report(&dir, &o.runs, &o.journal);
    let page = dir.join("report.html");
    let png = dir.join("report.png");
    let screenshot = format!("--screenshot={}", png.display());
    let (_, stderr) = headless(browser, &dir.join("profile"), &page, &[&screenshot]);
    let console: Vec<&str> = stderr.lines().filter(|l| l.contains("CONSOLE")).collect();
    assert!(console.is_empty(), "console messages: {console:?}");
    // The browser's DOM has every plot and series of the file.
    let (dom, _) = headless(browser, &dir.join("profile"), &page, &["--dump-dom"]);
    for element in ["<svg ", "<polyline "] {
        assert_eq!(dom.matches(element).count(), html.matches(element).count());
    }

    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    assert_eq!((info.width, info.height), (1400, 1000));
    let channels = info.color_type.samples();
    let rgb: Vec<[u8; 3]> = pixels[..info.buffer_size()]
        .chunks(channels)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    let near = |c: [u8; 3]| {
        rgb.iter()
            .filter(|p| (0..3).all(|k| p[k].abs_diff(c[k]) < 40))
            .count()
    };
    let white = near([255, 255, 255]);
    assert!(
        white < rgb.len() * 97 / 100,
        "blank: {white} of {} white",
        rgb.len()
    );
    // The first (blue) and best (orange) run are drawn in the visible part.
    assert!(near([0x1f, 0x77, 0xb4]) > 500, "first run not drawn");
    assert!(near([0xff, 0x7f, 0x0e]) > 500, "best run not drawn");
    common::bless_picture(&png, "report.png");
}

#[test]
fn bad_input_gives_a_message_and_a_report_of_what_could_be_read() {
    let o = optimised();
    let iterations = iterations(&o.journal);
    let (first, best) = first_and_best(&iterations);

    // An empty runs directory: the journal's table, no track record.
    let dir = common::scratch("report-empty-runs");
    std::fs::create_dir_all(dir.join("runs")).unwrap();
    let (html, stderr) = report(&dir, &dir.join("runs"), &o.journal);
    assert!(stderr.contains("no run records in"), "{stderr}");
    assert_eq!(table(&html).len(), 3);
    assert!(track_plots(&html).is_empty());
    assert!(html.contains("id=\"problems\""));

    // A journal line that does not parse: the other iterations.
    let dir = common::scratch("report-bad-line");
    let text = std::fs::read_to_string(&o.journal).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines[2] = "{\"kind\":\"iteration\",\"run\":2,\"plan\":"; // iteration 2, torn
    std::fs::write(
        dir.join("journal.jsonl"),
        lines.join("\n") + "\n\u{0}\u{ff}garbage\n",
    )
    .unwrap();
    let (html, stderr) = report(&dir, &o.runs, &dir.join("journal.jsonl"));
    assert!(
        stderr.contains("journal.jsonl:3: line does not parse"),
        "{stderr}"
    );
    assert!(
        stderr.contains("journal.jsonl:5: line does not parse"),
        "{stderr}"
    );
    let runs: Vec<u32> = table(&html).iter().map(|r| r.0).collect();
    assert_eq!(runs, vec![1, 3]);

    // A record whose CSV is missing: the other run's track record.
    let dir = common::scratch("report-missing-csv");
    let runs_dir = dir.join("runs");
    std::fs::create_dir_all(&runs_dir).unwrap();
    for entry in std::fs::read_dir(&o.runs).unwrap() {
        let path = entry.unwrap().path();
        std::fs::copy(&path, runs_dir.join(path.file_name().unwrap())).unwrap();
    }
    let missing = format!("run-{first:06}.csv");
    std::fs::remove_file(runs_dir.join(&missing)).unwrap();
    let (html, stderr) = report(&dir, &runs_dir, &o.journal);
    assert!(
        stderr.contains(&missing) && stderr.contains("missing"),
        "{stderr}"
    );
    let plots = track_plots(&html);
    assert_eq!(plots.len(), 24);
    assert!(
        plots
            .iter()
            .all(|p| p.runs == best.to_string() && p.series.len() == 1)
    );

    // No journal at all: every record of the runs directory.
    let dir = common::scratch("report-no-journal");
    let (html, stderr) = report(&dir, &o.runs, &dir.join("absent.jsonl"));
    assert!(stderr.contains("absent.jsonl"), "{stderr}");
    assert_eq!(table(&html).len(), 3);
    assert_eq!(track_plots(&html).len(), 24);
}
