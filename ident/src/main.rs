//! `octotwin-identify`: identify the robot's dynamic parameters from run samples.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use octotwin_core::Robot;
use octotwin_ident::identify::{self, Options, Report};

/// Identify base inertial parameters, friction and payload from the samples (CSV) of one or
/// more runs, or from MCAP bags of a robot's `/joint_states` (with efforts; optionally the
/// commands on `/octotwin/setpoint`), and write a robot directory for `--robot DIR`.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    /// Samples files of the runs (`runs/run-NNNNNN.csv`) or MCAP bags (`*.mcap`: each
    /// stretch of states answered by setpoints is a run, a bag without setpoints one run).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Where the identified description is written.
    #[arg(long)]
    out: PathBuf,
    /// The nominal description (default: the reference robot).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Cut-off of the zero-phase low-pass on the positions before differentiation, Hz.
    #[arg(long, default_value_t = Options::default().cutoff_hz)]
    cutoff: f64,
    /// Band of the regression: regressor and torque low-passed alike, Hz.
    #[arg(long, default_value_t = Options::default().band_hz)]
    band: f64,
    /// Fit the measured current itself, not the drive's fitted response to its setpoints
    /// (the sensor's noise then stays in the fit).
    #[arg(long)]
    measured_current: bool,
    /// Payload the runs' plans declared at the left and right TCP, kg.
    #[arg(long, num_args = 2, value_names = ["LEFT", "RIGHT"], default_values_t = [0.0, 0.0])]
    known_payload: Vec<f64>,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let nominal = Robot::load_or_reference(cli.robot.as_deref())?;
    let urdf = match &cli.robot {
        Some(dir) => {
            let path = dir.join(octotwin_core::robot::URDF_FILE);
            std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?
        }
        None => Robot::reference_texts().0.to_string(),
    };
    let mut measured_current = cli.measured_current;
    let mut runs = Vec::with_capacity(cli.runs.len());
    for path in &cli.runs {
        if path.extension().is_some_and(|e| e == "mcap") {
            let min_duration = Options::default().min_duration;
            let bag = octotwin_ident::bag::read_bag(path, &nominal, min_duration)?;
            if !bag.commands && !measured_current {
                println!(
                    "note: {} has no setpoints: the measured current is fitted (as with \
                     --measured-current)",
                    path.display()
                );
                measured_current = true;
            }
            if bag.short_stretches > 0 {
                println!(
                    "note: {}: {} stretches of commanded states shorter than {min_duration} s \
                     left out",
                    path.display(),
                    bag.short_stretches
                );
            }
            runs.extend(bag.runs);
        } else {
            runs.push(identify::read_run(path)?);
        }
    }
    let opts = Options {
        cutoff_hz: cli.cutoff,
        band_hz: cli.band,
        measured_current,
        known_payload: [cli.known_payload[0], cli.known_payload[1]],
        ..Options::default()
    };
    let started = std::time::Instant::now();
    let (robot, report) = identify::identify(&nominal, &runs, &opts)?;
    let elapsed = started.elapsed().as_secs_f64();
    identify::write_dir(&cli.out, &urdf, &robot, &report)?;
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report, elapsed);
        println!("wrote {}", cli.out.display());
    }
    Ok(())
}

fn print_report(report: &Report, elapsed: f64) {
    println!(
        "{} runs, {} samples, identified in {:.3} s",
        report.runs, report.samples, elapsed
    );
    for a in &report.arms {
        println!(
            "\n{} arm: {} base parameters, condition number {:.1}, rows per joint {:?}, \
             standard errors ×{:.2} for correlated rows",
            a.arm.name(),
            a.rank,
            a.condition,
            a.rows,
            a.std_err_inflation
        );
        let fmt = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{:.4}", x))
                .collect::<Vec<_>>()
                .join(" ")
        };
        println!(
            "  current RMS error per joint, band-limited [A]: {} (nominal description: {})",
            fmt(&a.band_current_rms),
            fmt(&a.nominal_band_current_rms)
        );
        println!(
            "  current RMS error per joint, raw [A]: {} (includes what the controller drives \
             above the band)",
            fmt(&a.current_rms)
        );
        match (a.payload, a.payload_std_err) {
            (Some(m), Some(e)) => println!(
                "  payload at the TCP: {m:.4} ± {e:.4} kg (link 4 as described, links 1–3 \
                 free: from {})",
                a.payload_parameters.join(", ")
            ),
            _ => println!(
                "  payload at the TCP: not identified (no base parameter of link 4 alone \
                 carries it, or their covariance is singular)"
            ),
        }
        println!(
            "  {:<44} {:>12} {:>12} {:>10} {:>7}",
            "base parameter", "nominal", "identified", "std err", "%σ"
        );
        for p in &a.parameters {
            // Relative only where the value stands out of its own uncertainty.
            let rel = if p.value.abs() > 3.0 * p.std_err {
                format!("{:.2}", 100.0 * p.std_err / p.value.abs())
            } else {
                "-".to_string()
            };
            println!(
                "  {:<44} {:>12.5} {:>12.5} {:>10.2e} {:>7}",
                p.name, p.nominal, p.value, p.std_err, rel
            );
        }
    }
    for n in &report.notes {
        println!("note: {n}");
    }
}
