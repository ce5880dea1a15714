//! From run samples to an identified robot description.
//!
//! Per run: the measured positions are low-pass filtered forward and backward (zero phase,
//! [`Options::cutoff_hz`]) and differentiated by central differences; the current that
//! acted at each sample is the drive's response to the controller's setpoints fitted to the
//! measured current ([`crate::drive`]: the sensor's noise leaves, the drive's lag and its
//! error while the back-EMF ramps stay). Per arm and joint that gives, sample by sample,
//! τ = N·Kt·i = Y_b(q, q̇, q̈)·β with Y_b the base-parameter columns of the regressor.
//!
//! The equation holds at every instant, so it holds for any linear filter applied to τ and
//! to every column of Y_b alike: both are low-passed at the regression band
//! ([`Options::band_hz`]). Filtering the regressor rather than the signals keeps the equation
//! exact through Coulomb friction's sign(q̇), which does not commute with a filter; the band
//! keeps the motion (the excitation lies below 1 Hz) and drops most of the current the
//! controller drives at higher frequencies in answer to encoder noise. A joint's rows within
//! [`Options::reversal_guard`] of its reversals are left out (where it may stick and the
//! sign is ambiguous), and so are the filter's edges.
//!
//! Weighted least squares with faer ([`crate::wls`]) gives β, its rank, condition number and
//! standard errors; the fitted rows are closer together than the band resolves, so the
//! standard errors are scaled up for their correlation. The standard parameters written out
//! are the nominal ones moved just enough to have the identified base parameters.
//!
//! What is identifiable: the base parameters of each arm (inertial combinations, the rotor
//! inertias not merged into link inertias, viscous and Coulomb friction per joint). The
//! payload at a TCP is part of link 4 and only separable from it given link 4's own
//! parameters: the reported payload is the point mass at the TCP that best explains the
//! change from the description of the base parameters that only link 4 and the payload
//! enter (generalised least squares with their covariance), so it assumes link 4 as
//! described and nothing of links 1–3, the rotors or friction. The torque constant Kt is not
//! identifiable from currents and motion alone: i = Y·θ/(N·Kt) is unchanged when θ and Kt
//! scale together, so the description's Kt is kept and the parameters come out in its
//! units (a known added mass would fix it).

use std::path::Path;

use anyhow::{Context, ensure};
use octotwin_core::kinematics::arm_q;
use octotwin_core::regressor::{
    ARM_PARAMS, BaseStructure, LINK_PARAMS, arm_regressor, link_parameters, standard_parameters,
};
use octotwin_core::robot::{ARM_JOINTS, Arm, JOINTS, Robot};
use octotwin_core::samples::SampleRow;
use serde::{Deserialize, Serialize};

use crate::drive::{DriveResponse, at_instants};
use crate::filter::{Butterworth, derivatives};
use crate::wls::Problem;

/// Options of the identification.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Options {
    /// Cut-off of the zero-phase low-pass on the positions before they are differentiated,
    /// Hz.
    pub cutoff_hz: f64,
    /// Band of the regression, Hz: every regressor column and the torque are low-passed
    /// alike at this cut-off before they are fitted.
    pub band_hz: f64,
    /// Fit every n-th band-limited sample.
    pub decimate: usize,
    /// A joint slower than this is near a reversal, where Coulomb friction's sign is
    /// ambiguous and the joint may stick, rad/s.
    pub min_speed: f64,
    /// Rows this close in time to a joint's reversal are left out for that joint, s.
    pub reversal_guard: f64,
    /// Samples this close to a run's start or end are left out, s (at least one period of
    /// the band, where its filter starts).
    pub edge: f64,
    /// Shortest usable run, s.
    pub min_duration: f64,
    /// Payload the runs' plans declared at the left and right TCP, kg (not identified).
    pub known_payload: [f64; 2],
    /// Fit the measured current itself instead of the drive's fitted response to its
    /// setpoints ([`crate::drive`]): the sensor's noise then stays in the fit.
    pub measured_current: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            cutoff_hz: 20.0,
            band_hz: 8.0,
            decimate: 5,
            min_speed: 0.05,
            reversal_guard: 0.1,
            edge: 0.2,
            min_duration: 2.0,
            known_payload: [0.0; 2],
            measured_current: false,
        }
    }
}

/// One identified parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Base parameter as a combination of standard ones, e.g. `MX3 + 0.36·M4`.
    pub name: String,
    /// Value of the description.
    pub nominal: f64,
    /// Identified value.
    pub value: f64,
    /// Standard error.
    pub std_err: f64,
    /// RMS over the fitted rows of the torque one unit of this parameter makes.
    pub column_rms: f64,
}

/// The identification of one arm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmReport {
    /// Which arm.
    pub arm: Arm,
    /// Number of base parameters.
    pub rank: usize,
    /// Condition number of the scaled, weighted base regressor.
    pub condition: f64,
    /// Factor by which the standard errors were scaled up for the correlation of the fitted
    /// rows' residuals.
    pub std_err_inflation: f64,
    /// Rows used per joint.
    pub rows: Vec<usize>,
    /// Residual torque RMS per joint of the weighted fit, N·m.
    pub torque_rms: Vec<f64>,
    /// RMS of measured (unfiltered) minus predicted current per joint, A, over every sample
    /// clear of reversals: it includes what the controller drives above the regression
    /// band (encoder noise through its derivative term), which no motion measurement shows.
    pub current_rms: Vec<f64>,
    /// The same with measured and predicted current band-limited alike, A: how well the
    /// model explains the current the motion determines.
    pub band_current_rms: Vec<f64>,
    /// [`ArmReport::band_current_rms`] of the nominal description, for comparison, A.
    pub nominal_band_current_rms: Vec<f64>,
    /// Base parameters.
    pub parameters: Vec<Estimate>,
    /// Payload at the TCP beyond the known one, kg, fitted to
    /// [`ArmReport::payload_parameters`]: it assumes link 4 as described and leaves links
    /// 1–3, the rotors and friction free (none if no base parameter carries it).
    pub payload: Option<f64>,
    /// Its standard error, kg.
    pub payload_std_err: Option<f64>,
    /// The base parameters the payload is fitted to: those that only link 4's inertial
    /// parameters (and so the payload at the TCP) enter and that the payload changes
    /// (empty in a report written before it was recorded).
    #[serde(default)]
    pub payload_parameters: Vec<String>,
    /// The standard parameters written out: the identified base parameters, the dependent
    /// standard ones kept at their nominal values.
    #[serde(skip)]
    pub standard: Vec<f64>,
}

/// The identification of the whole robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Options used.
    pub options: Options,
    /// Runs used.
    pub runs: usize,
    /// Samples read over all runs.
    pub samples: usize,
    /// Left and right arm.
    pub arms: Vec<ArmReport>,
    /// Each run's fitted drive response per joint.
    pub drive: Vec<Vec<DriveResponse>>,
    /// What could not be identified and why.
    pub notes: Vec<String>,
}

/// One run's signals at each sample instant: positions low-passed and differentiated, the
/// current that acted (fitted or measured, see [`Options::measured_current`]) and the
/// measured one.
struct Prepared {
    dt: f64,
    q: Vec<[f64; JOINTS]>,
    qd: Vec<[f64; JOINTS]>,
    qdd: Vec<[f64; JOINTS]>,
    current: Vec<[f64; JOINTS]>,
    measured: Vec<[f64; JOINTS]>,
    drive: Vec<DriveResponse>,
}

/// Checks one run's sample times: enough, evenly spaced, long enough. Returns the period.
fn check_times(rows: &[SampleRow], opts: &Options, index: usize) -> anyhow::Result<f64> {
    ensure!(
        rows.len() >= 3,
        "run {index}: {} samples, too few",
        rows.len()
    );
    let duration = rows[rows.len() - 1].t - rows[0].t;
    let dt = duration / (rows.len() - 1) as f64;
    ensure!(dt > 0.0 && dt.is_finite(), "run {index}: bad sample times");
    ensure!(
        duration >= opts.min_duration,
        "run {index}: {duration:.3} s of samples, at least {} s needed to identify",
        opts.min_duration
    );
    if let Some(w) = rows
        .windows(2)
        .find(|w| ((w[1].t - w[0].t) - dt).abs() > 0.01 * dt)
    {
        anyhow::bail!(
            "run {index}: samples are not evenly spaced (gap at t = {:.4} s)",
            w[0].t
        );
    }
    Ok(dt)
}

/// Checks one run and prepares its signals.
fn prepare(rows: &[SampleRow], opts: &Options, index: usize) -> anyhow::Result<Prepared> {
    let dt = check_times(rows, opts, index)?;
    let filter = low_pass(opts.cutoff_hz, dt)?;
    let n = rows.len();
    let mut p = Prepared {
        dt,
        q: vec![[0.0; JOINTS]; n],
        qd: vec![[0.0; JOINTS]; n],
        qdd: vec![[0.0; JOINTS]; n],
        current: vec![[0.0; JOINTS]; n],
        measured: vec![[0.0; JOINTS]; n],
        drive: Vec::with_capacity(JOINTS),
    };
    for j in 0..JOINTS {
        let q = filter.apply(&rows.iter().map(|r| r.q[j]).collect::<Vec<_>>());
        let (qd, qdd) = derivatives(&q, dt);
        let drive = if opts.measured_current {
            DriveResponse::IDEAL
        } else {
            DriveResponse::fit(rows, &qdd, j)
        };
        let measured = at_instants(&rows.iter().map(|r| r.current[j]).collect::<Vec<_>>());
        let fitted = at_instants(
            &(0..n)
                .map(|s| drive.current(rows, &qdd, j, s))
                .collect::<Vec<_>>(),
        );
        let current = if opts.measured_current {
            &measured
        } else {
            &fitted
        };
        for s in 0..n {
            (p.q[s][j], p.qd[s][j], p.qdd[s][j]) = (q[s], qd[s], qdd[s]);
            (p.current[s][j], p.measured[s][j]) = (current[s], measured[s]);
        }
        p.drive.push(drive);
    }
    Ok(p)
}

/// A zero-phase low-pass at `cutoff_hz` for samples `dt` apart, with its edge padding.
struct LowPass {
    filter: Butterworth,
    pad: usize,
}

impl LowPass {
    fn apply(&self, x: &[f64]) -> Vec<f64> {
        self.filter.filtfilt(x, self.pad)
    }
}

fn low_pass(cutoff_hz: f64, dt: f64) -> anyhow::Result<LowPass> {
    let filter = Butterworth::low_pass(cutoff_hz, 1.0 / dt)
        .with_context(|| format!("cut-off {cutoff_hz} Hz is not below the Nyquist rate"))?;
    let pad = ((3.0 / (cutoff_hz * dt)) as usize).max(10);
    Ok(LowPass { filter, pad })
}

/// One joint's equation τ = y·β over a run, sample by sample: the base-regressor columns
/// and the torque, from the current that is fitted and from the measured one.
#[derive(Clone, Debug, Default)]
struct Channels {
    /// `cols[c][s]`: column c at sample s.
    cols: Vec<Vec<f64>>,
    /// Joint torque N·Kt·i minus the known payload's, N·m.
    tau: Vec<f64>,
    /// The same from the measured current.
    measured: Vec<f64>,
}

impl Channels {
    fn predicted(&self, beta: &[f64], s: usize) -> f64 {
        self.cols.iter().zip(beta).map(|(c, b)| c[s] * b).sum()
    }

    fn filtered(&self, band: &LowPass) -> Channels {
        Channels {
            cols: self.cols.iter().map(|c| band.apply(c)).collect(),
            tau: band.apply(&self.tau),
            measured: band.apply(&self.measured),
        }
    }
}

/// One arm's regression system over one run: per joint the raw equation, the same equation
/// band-limited, and which samples may be fitted.
struct ArmSystem {
    raw: Vec<Channels>,
    band: Vec<Channels>,
    fit: Vec<Vec<bool>>,
    /// First and one-past-last sample clear of the band filter's edges.
    span: (usize, usize),
}

/// The regression system of `arm` over one run.
///
/// τ = Y(q, q̇, q̈)·β holds at every instant, so it also holds for any linear filter applied
/// to τ and to every column of Y alike — including Coulomb friction's sign(q̇) column, for
/// which filtering the signals first would not commute. Low-passing both sides at the
/// regression band keeps the motion (the excitation lies below 1 Hz) and removes most of
/// the current the controller drives at higher frequencies from encoder noise.
fn arm_system(
    nominal: &Robot,
    arm: Arm,
    base: &BaseStructure,
    run: &Prepared,
    opts: &Options,
) -> anyhow::Result<ArmSystem> {
    let chain = nominal.arm(arm);
    let known = standard_parameters(&zero_links(nominal), arm, opts.known_payload[arm.index()]);
    let n = run.q.len();
    let empty = Channels {
        cols: vec![vec![0.0; n]; base.rank()],
        tau: vec![0.0; n],
        measured: vec![0.0; n],
    };
    let mut raw = vec![empty; ARM_JOINTS];
    for s in 0..n {
        let y = arm_regressor(
            chain,
            &arm_q(&run.q[s], arm),
            &arm_q(&run.qd[s], arm),
            &arm_q(&run.qdd[s], arm),
        );
        for (k, joint) in raw.iter_mut().enumerate() {
            let d = &nominal.drives[arm.offset() + k];
            // The known payload's torque is not part of what is identified.
            let known_tau: f64 = y[k].iter().zip(&known).map(|(a, b)| a * b).sum();
            let j = arm.offset() + k;
            joint.tau[s] = d.torque_per_amp() * run.current[s][j] - known_tau;
            joint.measured[s] = d.torque_per_amp() * run.measured[s][j] - known_tau;
            for (c, &col) in base.independent.iter().enumerate() {
                joint.cols[c][s] = y[k][col];
            }
        }
    }
    let band = low_pass(opts.band_hz, run.dt)?;
    let filtered = raw.iter().map(|j| j.filtered(&band)).collect();
    let edge = ((opts.edge.max(1.0 / opts.band_hz) / run.dt) as usize).min(n / 2);
    let guard = (opts.reversal_guard / run.dt).round() as usize;
    let fit = (0..ARM_JOINTS)
        .map(|k| clear_of_reversals(&run.qd, arm.offset() + k, opts.min_speed, guard))
        .collect();
    Ok(ArmSystem {
        raw,
        band: filtered,
        fit,
        span: (edge, n - edge),
    })
}

/// Per sample: joint `j` is no slower than `min_speed` within `guard` samples either side.
fn clear_of_reversals(qd: &[[f64; JOINTS]], j: usize, min_speed: f64, guard: usize) -> Vec<bool> {
    let n = qd.len();
    let mut clear = vec![true; n];
    for (s, v) in qd.iter().enumerate() {
        if v[j].abs() < min_speed {
            let (lo, hi) = (s.saturating_sub(guard), (s + guard + 1).min(n));
            clear[lo..hi].iter_mut().for_each(|c| *c = false);
        }
    }
    clear
}

/// Reads one run's samples file for identification: every line must parse and every value
/// be finite; an empty file, a foreign header or a truncated line is an error naming it.
pub fn read_run(path: &Path) -> anyhow::Result<Vec<SampleRow>> {
    let read = octotwin_core::samples::read_csv(path)
        .with_context(|| format!("reading {}", path.display()))?;
    if let Some(problem) = read.problem {
        anyhow::bail!(
            "{}: {problem} (a truncated file, or not a samples file)",
            path.display()
        );
    }
    ensure!(
        !read.rows.is_empty(),
        "{}: empty, no samples",
        path.display()
    );
    if let Some(i) = read.rows.iter().position(|row| !row.is_finite()) {
        anyhow::bail!("{}: line {}: a non-finite value", path.display(), i + 2);
    }
    Ok(read.rows)
}

/// Identifies both arms of `nominal` from the samples of one or more runs.
pub fn identify(
    nominal: &Robot,
    runs: &[Vec<SampleRow>],
    opts: &Options,
) -> anyhow::Result<(Robot, Report)> {
    ensure!(!runs.is_empty(), "no runs given");
    ensure!(
        opts.decimate >= 1
            && opts.min_speed >= 0.0
            && opts.edge >= 0.0
            && opts.reversal_guard >= 0.0
            && opts.reversal_guard.is_finite()
            && opts.cutoff_hz > 0.0
            && opts.band_hz > 0.0
            && opts.min_duration.is_finite(),
        "decimation must be ≥ 1, speed threshold, edge and reversal guard ≥ 0 (and finite), \
         cut-off and band > 0"
    );
    ensure!(
        opts.known_payload
            .iter()
            .all(|m| m.is_finite() && *m >= 0.0),
        "known payloads must be finite and ≥ 0 kg, got {:?}",
        opts.known_payload
    );
    let prepared: Vec<Prepared> = runs
        .iter()
        .enumerate()
        .map(|(i, r)| prepare(r, opts, i + 1))
        .collect::<anyhow::Result<_>>()?;
    let mut robot = nominal.clone();
    let mut arms = Vec::new();
    for arm in Arm::BOTH {
        let report = identify_arm(nominal, arm, &prepared, opts)
            .with_context(|| format!("{} arm", arm.name()))?;
        let theta: [f64; ARM_PARAMS] = report
            .standard
            .clone()
            .try_into()
            .map_err(|_| anyhow::anyhow!("internal: wrong parameter count"))?;
        octotwin_core::regressor::apply_parameters(&mut robot, arm, &theta)
            .context("the identified parameters are not physical")?;
        arms.push(report);
    }
    let report = Report {
        options: opts.clone(),
        runs: runs.len(),
        samples: runs.iter().map(Vec::len).sum(),
        arms,
        drive: prepared.iter().map(|p| p.drive.clone()).collect(),
        notes: vec![
            "Kt is not identifiable from currents and motion alone (θ and Kt scale together): \
             the description's Kt is kept."
                .into(),
            "The payload is part of link 4's parameters: the reported mass is fitted to the base \
             parameters only link 4 and the payload enter (named per arm), so it assumes link 4 \
             as described; links 1–3, the rotors and friction are free."
                .into(),
        ],
    };
    Ok((robot, report))
}

/// `robot` with massless links, no rotor inertia and no friction: its standard parameters
/// are a payload's alone.
fn zero_links(robot: &Robot) -> Robot {
    let mut r = robot.clone();
    for chain in r.arms.iter_mut() {
        for l in chain.links.iter_mut() {
            l.mass = 0.0;
            l.com *= 0.0;
            l.inertia *= 0.0;
        }
    }
    for d in r.drives.iter_mut() {
        (d.rotor_inertia, d.viscous, d.coulomb) = (0.0, 0.0, 0.0);
    }
    r
}

fn identify_arm(
    nominal: &Robot,
    arm: Arm,
    runs: &[Prepared],
    opts: &Options,
) -> anyhow::Result<ArmReport> {
    let base = BaseStructure::of(nominal.arm(arm), 60);
    let names: Vec<String> = (0..base.rank()).map(|i| base.describe(i)).collect();
    let systems: Vec<ArmSystem> = runs
        .iter()
        .map(|run| arm_system(nominal, arm, &base, run, opts))
        .collect::<anyhow::Result<_>>()?;
    let mut problem = Problem::new(base.rank());
    let mut row = vec![0.0; base.rank()];
    for sys in &systems {
        for s in (sys.span.0..sys.span.1).step_by(opts.decimate) {
            for (k, joint) in sys.band.iter().enumerate() {
                if sys.fit[k][s] {
                    row.iter_mut().zip(&joint.cols).for_each(|(r, c)| *r = c[s]);
                    problem.push(&row, joint.tau[s], k);
                }
            }
        }
    }
    let mut sol = problem.solve(&names)?;
    let inflation = residual_inflation(&systems, &sol, opts, runs[0].dt);
    sol.std_err.iter_mut().for_each(|e| *e *= inflation);
    sol.covariance
        .iter_mut()
        .for_each(|c| *c *= inflation * inflation);
    let column_rms = problem.column_rms();
    let theta_nom = standard_parameters(nominal, arm, 0.0);
    let beta_nom = base.base_of(&theta_nom);
    let rms = |beta: &[f64], band: bool| current_rms(nominal, arm, &systems, beta, band);
    let carriers = payload_carriers(nominal, arm, &base);
    let payload = payload_estimate(&carriers, &beta_nom, &sol);
    let parameters = (0..base.rank())
        .map(|i| Estimate {
            name: names[i].clone(),
            nominal: beta_nom[i],
            value: sol.x[i],
            std_err: sol.std_err[i],
            column_rms: column_rms[i],
        })
        .collect();
    Ok(ArmReport {
        arm,
        rank: sol.rank,
        condition: sol.condition,
        std_err_inflation: inflation,
        rows: sol.group_rows.clone(),
        torque_rms: sol.group_rms.clone(),
        current_rms: rms(&sol.x, false),
        band_current_rms: rms(&sol.x, true),
        nominal_band_current_rms: rms(&beta_nom, true),
        parameters,
        payload: payload.map(|p| p.0),
        payload_std_err: payload.map(|p| p.1),
        payload_parameters: carriers.iter().map(|c| names[c.0].clone()).collect(),
        standard: base.standard_from_base(&sol.x, &theta_nom),
    })
}

/// How much the least-squares standard errors understate the true ones because the fitted
/// rows, band-limited and closer together than the band resolves, are correlated: the
/// square root of the long-run variance of the weighted residuals over their variance,
/// 1 + 2·Σ_k (1 − k/(L+1))·ρ_k (Newey–West, Bartlett weights), from each joint's residual
/// series over lags up to L, twice the band filter's correlation length. That length is
/// 1/(2B) with B the equivalent noise bandwidth of the band filter
/// ([`crate::filter::noise_bandwidth`]).
fn residual_inflation(
    systems: &[ArmSystem],
    sol: &crate::wls::Solution,
    opts: &Options,
    dt: f64,
) -> f64 {
    let bandwidth = crate::filter::noise_bandwidth(opts.band_hz);
    let lags = (1.0 / (bandwidth * opts.decimate as f64 * dt)).ceil() as usize;
    let (mut c0, mut c) = (0.0, vec![0.0; lags + 1]);
    for sys in systems {
        for (k, joint) in sys.band.iter().enumerate() {
            let weight = sol
                .group_rms
                .get(k)
                .map_or(0.0, |s| if *s > 0.0 { 1.0 / s } else { 0.0 });
            let series: Vec<Option<f64>> = (sys.span.0..sys.span.1)
                .step_by(opts.decimate)
                .map(|s| {
                    sys.fit[k][s].then(|| weight * (joint.tau[s] - joint.predicted(&sol.x, s)))
                })
                .collect();
            for (i, a) in series.iter().enumerate() {
                let Some(a) = a else { continue };
                c0 += a * a;
                for (lag, acc) in c.iter_mut().enumerate().skip(1) {
                    if let Some(Some(b)) = series.get(i + lag) {
                        *acc += a * b;
                    }
                }
            }
        }
    }
    if c0 <= 0.0 || !c0.is_finite() {
        return 1.0;
    }
    let long_run: f64 = 1.0
        + 2.0
            * (1..=lags)
                .map(|lag| (1.0 - lag as f64 / (lags + 1) as f64) * c[lag] / c0)
                .sum::<f64>();
    long_run.max(1.0).sqrt()
}

/// RMS per joint of the measured minus the predicted current (A) over every sample clear of
/// reversals and edges: raw, or both band-limited alike (`band`).
fn current_rms(
    nominal: &Robot,
    arm: Arm,
    systems: &[ArmSystem],
    beta: &[f64],
    band: bool,
) -> Vec<f64> {
    (0..ARM_JOINTS)
        .map(|k| {
            let (mut ss, mut count) = (0.0, 0usize);
            for sys in systems {
                let joint = if band { &sys.band[k] } else { &sys.raw[k] };
                for s in (sys.span.0..sys.span.1).filter(|&s| sys.fit[k][s]) {
                    ss += (joint.measured[s] - joint.predicted(beta, s)).powi(2);
                    count += 1;
                }
            }
            let tpa = nominal.drives[arm.offset() + k].torque_per_amp();
            if count > 0 {
                (ss / count as f64).sqrt() / tpa
            } else {
                0.0
            }
        })
        .collect()
}

/// The base parameters that carry the payload and nothing but link 4: every standard
/// parameter entering them is one of link 4's ten inertial ones (a point mass at the TCP
/// is part of link 4), and a payload changes them. Each with its change per kg at the TCP,
/// ∂β_i/∂m (from the point mass's mass, first moment and inertia about the joint).
fn payload_carriers(nominal: &Robot, arm: Arm, base: &BaseStructure) -> Vec<(usize, f64)> {
    let tcp = nominal.arm(arm).tcp.translation;
    let point = link_parameters(1.0, &tcp, &nalgebra::Matrix3::zeros());
    let link4 = (ARM_JOINTS - 1) * LINK_PARAMS..ARM_JOINTS * LINK_PARAMS;
    let mut unit = [0.0; ARM_PARAMS];
    unit[link4.clone()].copy_from_slice(&point);
    let per_kg = base.base_of(&unit);
    (0..base.rank())
        .filter(|&i| base.terms(i).all(|(c, _)| link4.contains(&c)))
        .filter(|&i| per_kg[i].abs() > 1e-9)
        .map(|i| (i, per_kg[i]))
        .collect()
}

/// The TCP point mass m that best explains the carriers' change from the description,
/// β̂ − β_nominal ≈ s·m with s their change per kg ([`payload_carriers`]): generalised
/// least squares with their covariance C, m = sᵀC⁻¹(β̂ − β_nominal) / sᵀC⁻¹s, standard
/// error (sᵀC⁻¹s)^(−1/2). `None` without carriers or with a covariance that is not
/// positive definite.
fn payload_estimate(
    carriers: &[(usize, f64)],
    beta_nom: &[f64],
    sol: &crate::wls::Solution,
) -> Option<(f64, f64)> {
    let (n, p) = (carriers.len(), sol.x.len());
    if n == 0 {
        return None;
    }
    let cov = nalgebra::DMatrix::from_fn(n, n, |a, b| {
        sol.covariance[carriers[a].0 * p + carriers[b].0]
    });
    let s = nalgebra::DVector::from_iterator(n, carriers.iter().map(|c| c.1));
    let d =
        nalgebra::DVector::from_iterator(n, carriers.iter().map(|&(i, _)| sol.x[i] - beta_nom[i]));
    let cs = cov.cholesky()?.solve(&s);
    let information = s.dot(&cs);
    let (mass, err) = (d.dot(&cs) / information, information.sqrt().recip());
    (information > 0.0 && mass.is_finite() && err.is_finite()).then_some((mass, err))
}

/// The report's file in an identified robot directory.
pub const REPORT_FILE: &str = "identification.json";

/// Reads the report of an identified robot directory.
pub fn read_report(dir: &Path) -> anyhow::Result<Report> {
    let path = dir.join(REPORT_FILE);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Writes `robot` as a directory `--robot DIR` accepts (URDF from `urdf_text` with the
/// identified inertias, drive table) plus the report ([`REPORT_FILE`]). Nothing is written unless
/// every file could be made.
pub fn write_dir(
    dir: &Path,
    urdf_text: &str,
    robot: &Robot,
    report: &Report,
) -> anyhow::Result<()> {
    let urdf = robot.write_urdf(urdf_text)?;
    let drives = robot.drives_toml()?;
    let json = serde_json::to_string_pretty(report).context("writing the report")?;
    // Check the description reads back before anything touches the disk.
    Robot::from_strs(&urdf, &drives).context("the identified description does not read back")?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
    };
    write(octotwin_core::robot::URDF_FILE, &urdf)?;
    write(octotwin_core::robot::DRIVES_FILE, &drives)?;
    write(REPORT_FILE, &json)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wls::Solution;

    /// Base parameters `x` identified exactly, with independent standard errors `sigma`.
    fn exact(x: Vec<f64>, sigma: Vec<f64>) -> Solution {
        let p = x.len();
        let mut covariance = vec![0.0; p * p];
        (0..p).for_each(|i| covariance[i * p + i] = sigma[i] * sigma[i]);
        Solution {
            x,
            std_err: sigma,
            covariance,
            rank: p,
            condition: 1.0,
            group_rms: vec![],
            group_rows: vec![],
        }
    }

    #[test]
    fn payload_from_link_4_alone_whatever_links_1_to_3() {
        let nominal = Robot::reference();
        let mut truth = nominal.clone();
        for chain in truth.arms.iter_mut() {
            for (k, link) in chain.links.iter_mut().take(3).enumerate() {
                link.mass *= [1.08, 0.92, 1.06][k];
                link.com *= [0.95, 1.08, 0.92][k];
            }
        }
        for (arm, m) in [(Arm::Left, 0.6), (Arm::Right, 0.25)] {
            let base = BaseStructure::of(nominal.arm(arm), 60);
            let beta_nom = base.base_of(&standard_parameters(&nominal, arm, 0.0));
            let x = base.base_of(&standard_parameters(&truth, arm, m));
            let sigma: Vec<f64> = x.iter().map(|b| 0.01 * b.abs().max(1e-3)).collect();
            let sol = exact(x, sigma.clone());
            let carriers = payload_carriers(&nominal, arm, &base);
            let (mass, err) = payload_estimate(&carriers, &beta_nom, &sol).unwrap();
            assert!((mass - m).abs() < 1e-9, "{mass} kg vs {m}");
            let information: f64 = carriers.iter().map(|(i, s)| (s / sigma[*i]).powi(2)).sum();
            assert!((err - information.sqrt().recip()).abs() < 1e-12);
            // The reference TCP lies on link 4's x axis: its point mass changes MX4 by m·x,
            // and YY4 and ZZ4 − XX4 by m·x² (the other link-4 terms not at all).
            let mut own: Vec<String> = carriers
                .iter()
                .map(|c| octotwin_core::regressor::param_name(base.independent[c.0]))
                .collect();
            own.sort();
            assert_eq!(own, ["MX4", "YY4", "ZZ4"]);
            // The payload also changes base parameters that links 2–3 enter
            // (`MX3 + 0.36·M4`, …); their change is not the payload's alone, which is why
            // they are left out.
            let tcp = nominal.arm(arm).tcp.translation;
            let unit = link_parameters(1.0, &tcp, &nalgebra::Matrix3::zeros());
            let mut theta = [0.0; ARM_PARAMS];
            theta[(ARM_JOINTS - 1) * LINK_PARAMS..ARM_JOINTS * LINK_PARAMS].copy_from_slice(&unit);
            let per_kg = base.base_of(&theta);
            let misled = (0..base.rank())
                .filter(|i| per_kg[*i].abs() > 1e-9 && !carriers.iter().any(|c| c.0 == *i))
                .filter(|&i| (sol.x[i] - beta_nom[i] - per_kg[i] * m).abs() > 3.0 * sigma[i])
                .count();
            assert!(misled > 0, "{misled}");
        }
    }

    #[test]
    fn no_carriers_no_payload() {
        let sol = exact(vec![1.0], vec![0.1]);
        assert_eq!(payload_estimate(&[], &[1.0], &sol), None);
        let singular = Solution {
            covariance: vec![0.0],
            ..sol
        };
        assert_eq!(payload_estimate(&[(0, 1.0)], &[0.0], &singular), None);
    }
}
