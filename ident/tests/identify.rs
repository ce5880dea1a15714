//! Identification from real twin + controller processes: a perturbed plant with sensor
//! noise runs the excitation task three times; `octotwin-identify` on the three samples
//! files recovers the true base parameters and predicts the measured current to the noise
//! level; the controller with the identified description tracks the B-shape on the
//! perturbed plant several times better than with the nominal one; on a plant whose links
//! 1–3 are off and link 4 is as described, the payload in each hand comes out within
//! 0.02 kg; bad input is refused and writes nothing.

use octotwin_testkit as common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, MutexGuard, PoisonError};

use octotwin_core::msg::{Plan, RunOutcome, RunRecord};
use octotwin_core::process::sibling_binary;
use octotwin_core::regressor::{BaseStructure, coulomb_col, standard_parameters, viscous_col};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{ARM_JOINTS, Arm, Robot};
use octotwin_ident::identify::{Report, read_report};
use octotwin_twin::perturb::Perturbation;

/// The perturbed plant (payloads unknown to the controller, links, friction and rotor
/// inertias off, the drive table's sensor noise on), shared with the bench.
const PLANT: &str = include_str!("../../robot/perturbed/identification.toml");

/// The payload estimate's plant: 0.6 and 0.25 kg unknown in the hands, links 1–3 off by up
/// to 8 %, link 4 as described.
const PAYLOAD_PLANT: &str = include_str!("../../robot/perturbed/identification-payload.toml");

/// The payload goal, kg.
const PAYLOAD_TOLERANCE: f64 = 0.02;

/// The injected current-sensor noise σ (the drive table's), A.
fn noise() -> f64 {
    Robot::reference().electronics.noise_current
}

fn write_plant(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join("plant.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The cells take turns: three lockstep excitation runs of debug builds at once on two
/// loaded cores would crawl (and once outlasted the client's own wait for a record).
static TURN: Mutex<()> = Mutex::new(());

/// A cell of twin and controller that holds the turn while it lives.
struct TurnCell {
    cell: common::TestCell,
    _turn: MutexGuard<'static, ()>,
}

impl std::ops::Deref for TurnCell {
    type Target = common::TestCell;
    fn deref(&self) -> &common::TestCell {
        &self.cell
    }
}

fn cell(name: &str, plant: &Path, robot: Option<&Path>) -> TurnCell {
    let turn = TURN.lock().unwrap_or_else(PoisonError::into_inner);
    let mut controller: Vec<String> = Vec::new();
    if let Some(dir) = robot {
        controller.extend(["--robot".to_string(), dir.display().to_string()]);
    }
    let twin = vec!["--perturb".to_string(), plant.display().to_string()];
    let cell = common::start(
        name,
        &[("octotwin-twin", twin), ("octotwin-controller", controller)],
    );
    let client = cell.client();
    for c in [
        octotwin_core::Component::Twin,
        octotwin_core::Component::Controller,
    ] {
        client
            .wait_for(c, std::time::Duration::from_secs(30))
            .expect("component up");
    }
    TurnCell { cell, _turn: turn }
}

/// The longest a run's record is waited for. The client's own wait (30 s + 3·p_tot, 60 s
/// for an excitation run) is a real-time run's: a lockstep cell of debug builds sharing two
/// cores with this file's other tests (their identifications) and parallel builds outlasted
/// it, the bag test's most often, whose viewer is a third process in the loop.
const RUN_WAIT: std::time::Duration = std::time::Duration::from_secs(600);

fn run(cell: &common::TestCell, mut plan: Plan, id: u64) -> (RunRecord, PathBuf) {
    use octotwin_core::Message;
    use zenoh::Wait;
    plan.run_id = id;
    // Declared before the plan is sent: the record cannot come before it.
    let records = cell
        .session
        .declare_subscriber(cell.keys.run_record(id))
        .wait()
        .unwrap();
    octotwin_core::client::block_on(cell.client().send(&plan))
        .unwrap()
        .expect("the controller accepts the run");
    let sample = records
        .recv_timeout(RUN_WAIT)
        .expect("the session is open")
        .unwrap_or_else(|| panic!("no record for run {id} within {RUN_WAIT:?}"));
    let record = RunRecord::decode(&sample.payload().to_bytes()).expect("a record");
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    let csv = cell
        .dir
        .join(record.samples_file.as_ref().expect("a samples file"));
    (record, csv)
}

fn identify(csvs: &[PathBuf], out: &Path) -> std::process::Output {
    Command::new(sibling_binary("octotwin-identify").unwrap())
        .args(csvs)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// A base parameter whose true torque contribution (|β|·column RMS over the fitted rows) is
/// below this is judged in torque terms, N·m: 2 % of a value near zero (the products of
/// inertia of a symmetric link) is no measure.
const SIGNIFICANT: f64 = 0.05;

/// The parameters outside the goal's tolerance, with a table of all of them: a significant
/// parameter within 2 % of the true plant's (friction 5 %); any other within 3 standard
/// errors of the truth, with 3 standard errors worth less than `SIGNIFICANT` of torque (the
/// identification knows it is insignificant).
fn check_parameters(report: &Report, truth: &Robot, payload: [f64; 2]) -> Vec<String> {
    let mut failures = Vec::new();
    for (a, arm) in Arm::BOTH.into_iter().enumerate() {
        let base = BaseStructure::of(truth.arm(arm), 60);
        let beta = base.base_of(&standard_parameters(truth, arm, payload[a]));
        let friction: Vec<usize> = (0..ARM_JOINTS)
            .flat_map(|k| [viscous_col(k), coulomb_col(k)])
            .collect();
        for (i, est) in report.arms[a].parameters.iter().enumerate() {
            let err = (est.value - beta[i]).abs();
            let tol = if friction.contains(&base.independent[i]) {
                0.05
            } else {
                0.02
            };
            let significant = beta[i].abs() * est.column_rms >= SIGNIFICANT;
            let ok = if significant {
                err <= tol * beta[i].abs()
            } else {
                err <= 3.0 * est.std_err && 3.0 * est.std_err * est.column_rms < SIGNIFICANT
            };
            println!(
                "{:>5} {:<60} true {:>9.5} identified {:>9.5} ± {:.5} {}",
                arm.name(),
                est.name,
                beta[i],
                est.value,
                est.std_err,
                if significant {
                    format!(
                        "error {:.2} % (tolerance {} %)",
                        100.0 * err / beta[i].abs(),
                        100.0 * tol
                    )
                } else {
                    format!("insignificant: error {:.1} σ", err / est.std_err)
                }
            );
            if !ok {
                failures.push(format!("{} {}", arm.name(), est.name));
            }
        }
    }
    failures
}

#[test]
fn identification_recovers_the_perturbed_plant() {
    let scratch = common::scratch("ident-plant");
    let plant = write_plant(&scratch, PLANT);
    let robot = Robot::reference();
    let excitation = tasks::build(&robot, TaskKind::Excitation, 1).unwrap().plan;
    let c = cell("ident-runs", &plant, None);
    let csvs: Vec<PathBuf> = (1..=3)
        .map(|id| run(&c, excitation.clone(), id).1)
        .collect();
    drop(c);
    let out = scratch.join("identified");
    let output = identify(&csvs, &out);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    println!("{stdout}");
    assert!(!stdout.contains("NaN"));
    let report = read_report(&out).unwrap();
    let perturbation = Perturbation::from_toml(PLANT).unwrap();
    assert!(
        perturbation.noise_seed.is_some(),
        "the plant has sensor noise on"
    );
    let truth = perturbation.apply(&robot);
    let failures = check_parameters(&report, &truth, perturbation.payload);
    assert!(failures.is_empty(), "outside tolerance: {failures:?}");
    // The current the motion determines, predicted to the noise: measured and predicted
    // current low-passed alike (the part above the band is the controller's answer to
    // encoder noise, 0.2–0.3 A RMS on waist and shoulder, which no model of the motion
    // predicts). Within the goal's 1.2 σ, and within twice what of the sensor's white noise
    // passes the band filter (σ·√(2·B·dt), B its noise bandwidth), which the
    // nominal description must exceed on every joint, or the check proves nothing.
    let bandwidth = octotwin_ident::filter::noise_bandwidth(report.options.band_hz);
    let floor = noise() * (2.0 * bandwidth * 1e-3).sqrt();
    for a in &report.arms {
        println!(
            "{}: band-limited current RMS error {:?} A identified, {:?} A nominal; raw {:?} A",
            a.arm.name(),
            a.band_current_rms,
            a.nominal_band_current_rms,
            a.current_rms
        );
        assert!(
            a.band_current_rms
                .iter()
                .all(|e| *e <= 1.2 * noise() && *e <= 2.0 * floor),
            "{:?} (band-limited noise {floor:.5} A)",
            a.band_current_rms
        );
        assert!(
            a.nominal_band_current_rms.iter().all(|e| *e > 2.0 * floor),
            "{:?}",
            a.nominal_band_current_rms
        );
    }
    // The written directory is a description the robot loader accepts.
    Robot::load(&out).unwrap();
}

/// Whether base parameter `name` (e.g. `ZZ4 − 1.0000·XX4`) is made of link 4's inertial
/// parameters alone.
fn of_link_4_alone(name: &str) -> bool {
    name.split_whitespace()
        .filter(|t| !matches!(*t, "+" | "−"))
        .map(|t| t.rsplit('·').next().unwrap_or(t))
        .all(|p| p.ends_with('4') && !["Ia", "Fv", "Fc"].iter().any(|d| p.starts_with(d)))
}

#[test]
fn payload_is_identified_whatever_links_1_to_3() {
    let scratch = common::scratch("ident-payload");
    let plant = write_plant(&scratch, PAYLOAD_PLANT);
    let perturbation = Perturbation::from_toml(PAYLOAD_PLANT).unwrap();
    // The case at issue: links 1–3 off, link 4 as described, sensor noise on.
    let link4 = [ARM_JOINTS - 1, 2 * ARM_JOINTS - 1];
    for scale in [
        &perturbation.mass_scale,
        &perturbation.com_scale,
        &perturbation.inertia_scale,
    ] {
        assert!(link4.iter().all(|&j| scale[j] == 1.0), "{scale:?}");
    }
    assert!(perturbation.mass_scale.iter().any(|s| *s != 1.0));
    assert!(perturbation.noise_seed.is_some());
    let robot = Robot::reference();
    let excitation = tasks::build(&robot, TaskKind::Excitation, 1).unwrap().plan;
    let c = cell("ident-payload-runs", &plant, None);
    let csvs: Vec<PathBuf> = (1..=3)
        .map(|id| run(&c, excitation.clone(), id).1)
        .collect();
    drop(c);
    let out = scratch.join("identified");
    let output = identify(&csvs, &out);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    println!("{stdout}");
    let report = read_report(&out).unwrap();
    for (a, arm) in report.arms.iter().enumerate() {
        // No payload is declared to the identification: it finds the plan's and the unknown
        // one together.
        let truth = excitation.payload[a] + perturbation.payload[a];
        let m = arm.payload.expect("a payload estimate");
        let e = arm.payload_std_err.expect("its standard error");
        println!(
            "{}: payload {m:.4} ± {e:.4} kg, true {truth} kg, from {:?}",
            arm.arm.name(),
            arm.payload_parameters
        );
        assert!(e.is_finite() && e > 0.0, "standard error {e}");
        assert!(
            (m - truth).abs() <= PAYLOAD_TOLERANCE,
            "{}: {m} kg vs {truth} kg",
            arm.arm.name()
        );
        assert!(!arm.payload_parameters.is_empty());
        assert!(
            arm.payload_parameters.iter().all(|n| of_link_4_alone(n)),
            "{:?}",
            arm.payload_parameters
        );
    }
}

/// The B-shape with a timing planned on the description's model at half the limits: the
/// controller feeds that model's inverse dynamics forward (an RCCL plan gets the per-joint
/// feed-forward, which leaves the coupled dynamics to the PID whatever the description).
fn timed_b_shape(robot: &Robot) -> Plan {
    let plan = tasks::build(robot, TaskKind::BShape, 1).unwrap().plan;
    let limits = octotwin_topp::Limits {
        margin: 0.5,
        ..Default::default()
    };
    octotwin_topp::timed_plan(robot, &plan, &limits, 1000)
        .unwrap()
        .0
}

#[test]
fn identified_description_tracks_the_perturbed_plant_better() {
    let scratch = common::scratch("ident-tracking");
    let plant = write_plant(&scratch, PLANT);
    let robot = Robot::reference();
    let excitation = tasks::build(&robot, TaskKind::Excitation, 1).unwrap().plan;
    let bshape = timed_b_shape(&robot);
    let c = cell("ident-track-nominal", &plant, None);
    let csvs: Vec<PathBuf> = (1..=3)
        .map(|id| run(&c, excitation.clone(), id).1)
        .collect();
    let (nominal, _) = run(&c, bshape.clone(), 10);
    drop(c);
    let out = scratch.join("identified");
    let output = identify(&csvs, &out);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let c = cell("ident-track-identified", &plant, Some(&out));
    let (identified, _) = run(&c, bshape, 11);
    drop(c);
    let worst = |r: &RunRecord| r.max_error.iter().copied().fold(0.0, f64::max);
    let (e_nom, e_id) = (worst(&nominal), worst(&identified));
    println!(
        "timed B-shape on the perturbed plant: max tracking error {e_nom:.3e} rad with the \
         nominal description, {e_id:.3e} rad with the identified one ({:.1}× smaller)",
        e_nom / e_id
    );
    assert!(e_nom >= 3.0 * e_id, "{e_nom} vs {e_id}");
}

#[test]
fn bad_input_is_refused_and_writes_nothing() {
    let dir = common::scratch("ident-bad");
    let good_header = octotwin_core::samples::SampleRow::header();
    let row = |t: f64| {
        let mut s = format!("{t},1");
        for _ in 0..64 {
            s.push_str(",0.1");
        }
        s
    };
    let short: String = std::iter::once(good_header.clone())
        .chain((0..500).map(|i| row(i as f64 * 1e-3)))
        .collect::<Vec<_>>()
        .join("\n");
    let mut truncated = short.clone();
    truncated.truncate(short.len() - 7);
    let nan = short.replacen(",0.1,0.1", ",NaN,0.1", 3);
    let six = good_header
        .split(',')
        .filter(|c| !c.ends_with('7') && !c.ends_with('8'))
        .collect::<Vec<_>>()
        .join(",");
    let cases = [
        ("empty", String::new(), "empty"),
        ("truncated", truncated, "truncated"),
        ("nan", nan, "non-finite"),
        ("short", short, "at least"),
        ("six-joints", six, "header"),
    ];
    for (name, text, expect) in cases {
        let csv = dir.join(format!("{name}.csv"));
        std::fs::write(&csv, text).unwrap();
        let out = dir.join(format!("out-{name}"));
        let output = identify(&[csv], &out);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{name}: accepted");
        assert!(stderr.contains(expect), "{name}: {stderr}");
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
        assert!(!out.exists(), "{name}: wrote {}", out.display());
    }
    let output = identify(&[dir.join("missing.csv")], &dir.join("out-missing"));
    assert!(!output.status.success());
}

/// The same three excitation runs of the perturbed plant, recorded by the viewer as one MCAP
/// bag (`--save-mcap`), identify to within 1 % of their samples files: every base
/// parameter's torque contribution (value × column RMS) within 1 % of the CSV result's, or
/// of `SIGNIFICANT` for a parameter whose contribution is below it.
#[test]
fn a_recorded_bag_identifies_as_its_samples_files() {
    let scratch = common::scratch("ident-bag");
    let plant = write_plant(&scratch, PLANT);
    let excitation = tasks::build(&Robot::reference(), TaskKind::Excitation, 1)
        .unwrap()
        .plan;
    let turn = TURN.lock().unwrap_or_else(PoisonError::into_inner);
    let twin = vec!["--perturb".to_string(), plant.display().to_string()];
    let viewer = vec!["--save-mcap".to_string(), "runs.mcap".to_string()];
    let mut cell = common::start(
        "ident-bag-runs",
        &[
            ("octotwin-twin", twin),
            ("octotwin-controller", vec![]),
            ("octotwin-viewer", viewer),
        ],
    );
    for c in [
        octotwin_core::Component::Twin,
        octotwin_core::Component::Controller,
        octotwin_core::Component::Viewer,
    ] {
        cell.client()
            .wait_for(c, std::time::Duration::from_secs(30))
            .expect("component up");
    }
    let csvs: Vec<PathBuf> = (1..=3)
        .map(|id| run(&cell, excitation.clone(), id).1)
        .collect();
    // Every state the twin published is logged before the viewer is stopped (the info
    // queries travel beside, not behind, the twin's and the controller's traffic).
    let steps = common::twin_stats(&cell.session, &cell.keys).steps;
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    loop {
        let info: octotwin_core::msg::ViewerInfo =
            common::info(&cell, octotwin_core::Component::Viewer);
        println!("viewer {:?}, twin steps {steps}", info.stats);
        assert_eq!(info.stats.dropped, 0, "the viewer's queue overflowed");
        if info.stats.states >= steps {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the viewer never caught up"
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let stopped = cell.local.terminate("octotwin-viewer").unwrap();
    assert!(
        stopped.success(),
        "the viewer did not exit cleanly: {stopped}"
    );
    let bag = cell.dir.join("runs.mcap");
    drop(cell);
    drop(turn);

    let reports = [("csv", csvs), ("mcap", vec![bag])].map(|(name, inputs)| {
        let out = scratch.join(name);
        let output = identify(&inputs, &out);
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert!(
            output.status.success(),
            "{name}: {stdout}\n{}",
            String::from_utf8_lossy(&output.stderr)
        );
        println!("{name}:\n{stdout}");
        read_report(&out).unwrap()
    });
    let [csv, mcap] = &reports;
    assert_eq!(mcap.runs, 3, "one run per excitation run in the bag");
    let mut failures = Vec::new();
    for (a, m) in csv.arms.iter().zip(&mcap.arms) {
        for (c, b) in a.parameters.iter().zip(&m.parameters) {
            assert_eq!(c.name, b.name);
            let contribution = (c.value * c.column_rms).abs().max(SIGNIFICANT);
            let off = ((b.value - c.value) * c.column_rms).abs() / contribution;
            println!(
                "{:>5} {:<60} csv {:>10.5} mcap {:>10.5} off {:.3} %",
                a.arm.name(),
                c.name,
                c.value,
                b.value,
                100.0 * off
            );
            if off > 0.01 {
                failures.push(format!("{} {}", a.arm.name(), c.name));
            }
        }
    }
    assert!(failures.is_empty(), "more than 1 % off: {failures:?}");
}
