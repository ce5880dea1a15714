//! `octotwin bench` rows of the identification: `octotwin-identify` from one, two and three
//! excitation runs of 10 s, recorded by a lockstep cell on the plant of
//! `robot/perturbed/identification.toml` (sensor noise on).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use octotwin_core::process::sibling_binary;
use octotwin_core::tasks::TaskKind;

use super::measure::{Table, cell_of, open, quantiles, run_task};

/// The plant, embedded so the bench runs from any directory.
const PLANT: &str = include_str!("../../robot/perturbed/identification.toml");

/// Timed repetitions of each identification (the median is reported).
const REPEATS: usize = 3;

/// Records three excitation runs and times the identification from the first n of them.
pub(super) fn measure(dir: &Path, t: &mut Table) -> anyhow::Result<()> {
    let plant = dir.join("identification-plant.toml");
    std::fs::write(&plant, PLANT)?;
    let name = format!("benchident{}", std::process::id());
    let twin = vec!["--perturb".to_string(), plant.display().to_string()];
    let local = cell_of(dir, &name, twin, vec![], &[])?;
    let (session, keys) = open(&name, &local)?;
    let mut csvs: Vec<PathBuf> = Vec::new();
    for id in 1..=3 {
        let record = run_task(&session, &keys, TaskKind::Excitation, id)?;
        let file = record
            .samples_file
            .ok_or_else(|| anyhow::anyhow!("excitation run {id} wrote no samples"))?;
        csvs.push(dir.join(file));
    }
    drop(local);
    for n in 1..=csvs.len() {
        let samples: usize = csvs[..n]
            .iter()
            .map(|c| octotwin_core::samples::read_csv(c).map(|r| r.rows.len()))
            .sum::<std::io::Result<_>>()?;
        let wall = (0..REPEATS)
            .map(|k| identify(&csvs[..n], &dir.join(format!("identified-{n}-{k}"))))
            .collect::<anyhow::Result<Vec<f64>>>()?;
        t.row(
            &format!("identification from {n} excitation run(s) of 10 s ({samples} samples)"),
            format!("{:.3} s", quantiles(wall).0),
            &format!("`octotwin-identify` process wall time, median of {REPEATS}"),
        );
    }
    Ok(())
}

/// Wall time of one `octotwin-identify` process on `csvs`.
fn identify(csvs: &[PathBuf], out: &Path) -> anyhow::Result<f64> {
    let started = Instant::now();
    let output = Command::new(sibling_binary("octotwin-identify")?)
        .args(csvs)
        .arg("--out")
        .arg(out)
        .output()?;
    let wall = started.elapsed().as_secs_f64();
    anyhow::ensure!(
        output.status.success(),
        "octotwin-identify failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    Ok(wall)
}
