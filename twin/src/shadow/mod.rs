//! The shadow twin's core: follows a robot from its measured states and the commands it was
//! sent, predicts each next state, and says when the robot stops behaving like its model.
//! No networking here: [`node`] puts this on Zenoh, [`replay`] feeds it a recorded bag and
//! [`exercise`] a simulated robot in process.
//!
//! Per state k (period T), with v_k the encoder velocity (mean over [k−1, k]):
//! - **Prediction.** The nominal plant, started from state k−1 (velocity extrapolated to
//!   t_{k−1}: 1.5·v_{k−1} − 0.5·v_{k−2}; current loop at its steady state) and driven by the
//!   command of period k−1, predicts state k. Predicted − measured q, q̇ and current are the
//!   published residuals; a position residual over its threshold is an encoder jump, one
//!   that stays over it for `lost_periods` means the model is lost.
//! - **Momentum observer** (De Luca–Mattone): with p = M(q)·q̇ and Ṁ = C + Cᵀ,
//!   ṗ = τ_m − C·q̇ − g − τ_f + Ṁ·q̇ + τ_ext. Evaluated at t_{k−1} on the midpoint momenta
//!   p_k = M(q̄_k)·v_k, q̄_k = (q_{k−1} + q_k)/2, this gives one sample of the external
//!   torque, τ̂_k = (p_k − p_{k−1})/T − τ_m + RNEA(q_{k−1}, q̇, 0) + τ_f − (M_k − M_{k−1})·q̇/T
//!   with q̇ = (v_{k−1} + v_k)/2 and τ_m the measured current torque over that span. The
//!   residual r_k = (1 − K·T)·r_{k−1} + K·T·τ̂_k is the observer's first-order low-pass
//!   ṙ = K·(τ_ext − r) in discrete form; it needs neither q̈ nor M⁻¹. Velocity noise reaches
//!   that residual un-integrated (r ≈ K·M_jj·σ_v) and mostly near the Nyquist frequency, so
//!   a second first-order stage at the same K follows: at K = 200 rad/s it carries 3.3× less
//!   noise than one stage at 100 rad/s, which reaches half a step about as fast (7 and 8
//!   periods). A joint slower than
//!   `stick_counts` encoder counts per period may be sticking: its Coulomb friction is taken
//!   as whatever explains the sample, up to ±F (the plant's stick–slip model).
//! - **Alarms.** A joint whose |r_j| stays above its threshold for `confirm` periods raises
//!   an alarm for its arm. The arm's residual is compared, in threshold units, with the
//!   torque a 1 kg TCP point mass needs (its regressor, from the same inverse dynamics and
//!   through the same filters): close to the regressor's line it is a payload change,
//!   otherwise a collision on the highest joint over threshold (a contact on link j moves
//!   only joints ≤ j). The value is the size of the step whose filtered response best fits
//!   the last 40 residuals; a payload change is re-estimated over the next 200 ms. A second observer with a slow gain sees friction: a
//!   residual that opposes the motion of one joint while the fast one stays quiet. After a
//!   restart the observers alarm only once their start-up transient has decayed (30
//!   periods).
//! - **Drive faults** ([`drive`]). A drive whose gain is off by δ (Kt, or the current
//!   sensor's scale) gives τ_ext = δ·τ_m, the joint's own reported torque. A third channel,
//!   two stages at 20 rad/s (encoder noise, blue, mostly gone), keeps 500 samples per joint
//!   with the motor torque and the model's friction through the same stages; the joint's
//!   residual is fitted by least squares with a step (a contact), δ·τ_m and a friction
//!   factor, each from its best onset. Before a collision or friction change is raised the
//!   drive is weighed, and a collision is weighed again every 10 periods for as long as its
//!   onset is in the window: the drive is blamed when its fit explains 90 % of the residual
//!   and leaves at most half the misfit of the others (and 100 noise variances less). The
//!   shadow then takes the drive as it is, (1 + δ)·τ_m, so that residual fades. A residual
//!   present from the first sample followed (no onset seen) may wait up to 200 samples after
//!   the arming to be told.
//!
//! Thresholds follow from the description's noise levels (see [`Thresholds::from_noise`]):
//! velocity noise enters the residual un-integrated, r ≈ K·M_jj·σ_v.

use std::collections::{HashSet, VecDeque};

use nalgebra::{Matrix4, Vector4};
use octotwin_core::Message;
use octotwin_core::msg::{
    AlarmClass, JointCommand, JointState, ShadowAlarm, ShadowResidual, ShadowStats, StateFlags,
};
use octotwin_core::robot::{ARM_JOINTS, Arm, JOINTS, JointVec, Robot};
use serde::Serialize;

use crate::plant::{DriveInput, Plant, PlantConfig, PlantState};
use octotwin_core::dynamics::RobotModel;

mod drive;
pub mod exercise;
pub mod node;
pub mod replay;
use drive::{Evidence, Window};

/// Tuning of the shadow twin.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ShadowConfig {
    /// Bandwidth K of the momentum observer and of the second low-pass stage after it, rad/s.
    pub gain: f64,
    /// Bandwidth of the slow observer that sees friction, rad/s.
    pub slow_gain: f64,
    /// Bandwidth of the two stages of the drive channel, in which a residual is fitted to
    /// the joint's motor torque (drive faults), rad/s.
    pub drive_bandwidth: f64,
    /// Periods a residual must stay over its threshold before an alarm.
    pub confirm: u32,
    /// Thresholds at this many standard deviations of the noise.
    pub sigmas: f64,
    /// Periods of position residuals over threshold after which the model is lost.
    pub lost_periods: u32,
    /// Below this many encoder counts per period a joint may be sticking.
    pub stick_counts: f64,
    /// Integration substep of the prediction, s. Twice the plant twin's default: the
    /// position residuals on the unit tests' exercise are the same (0.72 of their threshold
    /// at most, with noise) at half the cost.
    pub prediction_substep: f64,
}

impl Default for ShadowConfig {
    fn default() -> Self {
        ShadowConfig {
            gain: 200.0,
            slow_gain: 5.0,
            drive_bandwidth: 20.0,
            confirm: 5,
            sigmas: 6.0,
            lost_periods: 10,
            stick_counts: 2.0,
            prediction_substep: 2e-4,
        }
    }
}

/// Alarm thresholds per joint, stated in the shadow's `info`. The observers' thresholds
/// follow the pose: the momentum p_j = Σ_i M_ji·q̇_i carries the velocity noise of every
/// joint of the arm, so th_j = sigmas·g·√(Σ_i (M_ji·σ_q,i)²) + offset_j, with g the
/// observer's noise gain ([`noise_gains`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Thresholds {
    /// Standard deviation of each encoder reading (noise and quantisation), rad.
    pub encoder_sigma: JointVec,
    /// Momentum observer (collision, payload): sigmas × its noise gain, 1/s².
    pub torque_gain: f64,
    /// Momentum observer: the part independent of the pose (current noise, stick–slip), N·m.
    pub torque_offset: JointVec,
    /// Slow observer (friction): sigmas × its noise gain, 1/s².
    pub friction_gain: f64,
    /// Slow observer: the part independent of the pose, N·m.
    pub friction_offset: JointVec,
    /// Drive channel (drive faults, not alarmed on its own): sigmas × its noise gain, 1/s².
    pub drive_gain: f64,
    /// Drive channel: the part independent of the pose, N·m.
    pub drive_offset: JointVec,
    /// One-period position prediction (encoder jump, model lost), rad.
    pub position: JointVec,
}

impl Thresholds {
    /// Thresholds at `config.sigmas` standard deviations of the residuals that encoder
    /// quantisation and noise and current noise alone produce, plus a share of each joint's
    /// Coulomb friction for the stick–slip ambiguity. The standard deviations are the noise
    /// levels of the description passed through the observers' own discrete filters
    /// ([`noise_gains`]).
    pub fn from_noise(robot: &Robot, config: &ShadowConfig, period: f64) -> Self {
        let e = &robot.electronics;
        let zero = [0.0; JOINTS];
        let fast = noise_gains(&[config.gain, config.gain], period);
        let slow = noise_gains(&[config.slow_gain], period);
        let drive = noise_gains(&[config.drive_bandwidth; 2], period);
        let mut t = Thresholds {
            encoder_sigma: zero,
            torque_gain: config.sigmas * fast.0,
            torque_offset: zero,
            friction_gain: config.sigmas * slow.0,
            friction_offset: zero,
            drive_gain: config.sigmas * drive.0,
            drive_offset: zero,
            position: zero,
        };
        for j in 0..JOINTS {
            let d = &robot.drives[j];
            let resolution = d.encoder_resolution(e.encoder_counts_per_rev);
            let sigma_q = resolution * (e.noise_position_counts.powi(2) + 1.0 / 12.0).sqrt();
            let sigma_tau = d.torque_per_amp() * e.noise_current;
            let n = config.sigmas;
            t.encoder_sigma[j] = sigma_q;
            t.torque_offset[j] = n * sigma_tau * fast.1 + 0.5 * d.coulomb;
            t.friction_offset[j] = n * sigma_tau * slow.1 + 0.5 * d.coulomb;
            t.drive_offset[j] = n * sigma_tau * drive.1 + 0.5 * d.coulomb;
            // Prediction: measurement noise plus that of the extrapolated velocity (√5·σ_q
            // over one period; measured 1.4× that on nominal runs), and two counts for the
            // model's own discretisation.
            t.position[j] = n * 3.5 * sigma_q + 2.0 * resolution;
        }
        t
    }

    /// √(Σ_i (M_ji·σ_q,i)²) for joint `j` of an arm whose mass matrix is `mass`, kg·m².
    fn momentum_noise(&self, arm: Arm, mass: &Matrix4<f64>, j: usize) -> f64 {
        let k = j - arm.offset();
        (0..ARM_JOINTS)
            .map(|i| (mass[(k, i)] * self.encoder_sigma[arm.offset() + i]).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// Momentum-observer threshold of joint `j` of `arm` at mass matrix `mass`, N·m.
    pub fn torque(&self, arm: Arm, mass: &Matrix4<f64>, j: usize) -> f64 {
        self.torque_gain * self.momentum_noise(arm, mass, j) + self.torque_offset[j]
    }

    /// Slow-observer threshold of joint `j` of `arm` at mass matrix `mass`, N·m.
    pub fn friction(&self, arm: Arm, mass: &Matrix4<f64>, j: usize) -> f64 {
        self.friction_gain * self.momentum_noise(arm, mass, j) + self.friction_offset[j]
    }

    /// Drive-channel threshold of joint `j` of `arm` at mass matrix `mass`, N·m.
    pub fn drive(&self, arm: Arm, mass: &Matrix4<f64>, j: usize) -> f64 {
        self.drive_gain * self.momentum_noise(arm, mass, j) + self.drive_offset[j]
    }
}

/// Standard deviation of an observer's residual per unit white encoder noise (rad, through
/// the velocity difference and the momentum of a unit inertia) and per unit white torque
/// noise (N·m), for first-order stages of bandwidths `gains` in series: the root of the
/// squared sum of the filters' impulse response.
pub fn noise_gains(gains: &[f64], period: f64) -> (f64, f64) {
    const SAMPLES: usize = 20_000;
    let mut position = vec![0.0; gains.len()];
    let mut torque = vec![0.0; gains.len()];
    let (mut sum_p, mut sum_t) = (0.0, 0.0);
    let noise = |k: usize| if k == 0 { 1.0 } else { 0.0 };
    let velocity = |k: usize| (noise(k) - if k > 0 { noise(k - 1) } else { 0.0 }) / period;
    for k in 0..SAMPLES {
        // τ̂ = Δp/T (unit inertia) for the encoder; −(τ_{k−1} + τ_k)/2 for the torque.
        let mut x_p = (velocity(k) - if k > 0 { velocity(k - 1) } else { 0.0 }) / period;
        let mut x_t = -0.5 * (noise(k) + if k > 0 { noise(k - 1) } else { 0.0 });
        for (i, g) in gains.iter().enumerate() {
            let a = g * period;
            position[i] += a * (x_p - position[i]);
            torque[i] += a * (x_t - torque[i]);
            (x_p, x_t) = (position[i], torque[i]);
        }
        sum_p += x_p * x_p;
        sum_t += x_t * x_t;
    }
    (sum_p.sqrt(), sum_t.sqrt())
}

/// What the shadow makes of one state.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Output {
    /// The residuals of this state, when the shadow could follow it.
    pub residual: Option<ShadowResidual>,
    /// Alarms raised at this state.
    pub alarms: Vec<ShadowAlarm>,
}

/// One measured state, as the shadow keeps it.
#[derive(Clone, Debug)]
struct Sample {
    step: u64,
    q: JointVec,
    v: JointVec,
    current: JointVec,
    torque: JointVec,
    enabled: bool,
}

/// Momentum and mass matrices at the last midpoint.
#[derive(Clone, Debug)]
struct Momentum {
    p: JointVec,
    mass: [Matrix4<f64>; 2],
}

/// Recent residuals of one arm, and its payload and drive regressors through the
/// observer's filters.
#[derive(Clone, Debug)]
struct ArmHistory {
    /// Last [`HISTORY`] residuals, oldest first.
    r: VecDeque<Vector4<f64>>,
    /// Last [`DRIVE_WINDOW`] residuals and motor torques, oldest first.
    drive: VecDeque<DriveSample>,
    /// Payload regressor after the first and the second stage.
    y_first: Vector4<f64>,
    y: Vector4<f64>,
    /// Motor torques and model friction through the drive channel's two stages.
    torque: [Vector4<f64>; 2],
    friction: [Vector4<f64>; 2],
    /// Whether the arm's residual is below half its threshold on every joint.
    quiet: bool,
}

impl Default for ArmHistory {
    fn default() -> Self {
        ArmHistory {
            r: VecDeque::with_capacity(HISTORY),
            drive: VecDeque::with_capacity(DRIVE_WINDOW),
            y_first: Vector4::zeros(),
            y: Vector4::zeros(),
            torque: [Vector4::zeros(); 2],
            friction: [Vector4::zeros(); 2],
            quiet: true,
        }
    }
}

/// One sample of an arm's drive channel, and through the channel's first and second stage
/// its motor torques (nominal N·Kt·i, the period means that entered the residual) and the
/// model's friction torques.
#[derive(Clone, Copy, Debug)]
struct DriveSample {
    r: Vector4<f64>,
    torque: [Vector4<f64>; 2],
    friction: [Vector4<f64>; 2],
}

/// Appends to a window of `len` samples.
fn push_window<T>(window: &mut VecDeque<T>, sample: T, len: usize) {
    if window.len() == len {
        window.pop_front();
    }
    window.push_back(sample);
}

/// A payload change being re-estimated after its alarm.
#[derive(Clone, Debug)]
struct Refinement {
    alarm: ShadowAlarm,
    /// Samples since the alarm.
    age: usize,
    sum_ry: f64,
    sum_yy: f64,
}

/// Samples after a payload alarm before and until which the estimate is refined: from when
/// the observer's step response has settled to 200 ms.
const REFINE_FROM: usize = 20;
const REFINE_UNTIL: usize = 200;

/// Observer samples after a restart before the observers may alarm. The first momentum
/// carries its velocity's encoder noise un-cancelled (in steady state each reading enters
/// two differences of opposite sign): a transient of the size of a single stage's noise,
/// r ≈ K·M·σ_v, that has decayed below 1 % after 30 samples at K·T = 0.2.
const ARMING: usize = 30;

/// Observer samples after the arming during which a residual there since the observers
/// started is weighed again before it is called a collision: it struck before the shadow
/// saw it, so it has no onset to be timed from, and a drive holding a load is told from a
/// contact only once its torque changes (a 25 % weak shoulder was told 110 samples after
/// the arming on the B-shape).
const START_WAIT: usize = 200;

/// Onsets up to this many samples into the observation count as there from the start (the
/// fitted onset of a residual present from the first sample, with noise).
const START_ONSET: usize = 5;

/// Periods between two fits of a collision's residual for a drive while its arm is latched.
const REWEIGH: usize = 10;

/// States this many steps behind the last one are late (reordered); further back, the
/// robot or twin restarted its count.
const REORDER_WINDOW: u64 = 64;

/// Periods between two encoder-jump alarms of one joint.
const JUMP_HOLDOFF: u64 = 100;

/// Periods over which the friction velocity is averaged.
const FRICTION_SPAN: usize = 6;

/// Residuals kept per arm for the fit of a fault's onset and size.
const HISTORY: usize = 40;

/// Samples per arm kept for the drive-fault fit: a gain change shows only as the joint's
/// torque changes, which on the B-shape takes 100–250 ms (the drive channel's own response
/// takes about 150 ms to settle).
const DRIVE_WINDOW: usize = 500;

/// The shadow twin (see the module docs).
#[derive(Clone, Debug)]
pub struct Shadow {
    model: RobotModel,
    predictor: Plant,
    substeps: usize,
    period: f64,
    config: ShadowConfig,
    thresholds: Thresholds,
    payload: [f64; 2],
    /// Gain change δ of each joint's drive found by a drive-fault alarm, kept across
    /// restarts (it is the hardware's): the model takes the drive's torque as (1 + δ)·τ_m.
    gain_change: JointVec,
    coulomb: JointVec,
    viscous: JointVec,
    stick_velocity: JointVec,
    resistance: JointVec,
    back_emf: JointVec,
    limits: [octotwin_core::robot::JointLimit; JOINTS],
    /// Step of each joint's last encoder-jump alarm.
    last_jump: [Option<u64>; JOINTS],
    /// Last state and the velocity before it.
    last: Option<Sample>,
    /// The last [`FRICTION_SPAN`] + 1 positions, oldest first, for the friction velocity.
    positions: VecDeque<JointVec>,
    v_before: Option<JointVec>,
    momentum: Option<Momentum>,
    /// First stage of the momentum observer.
    r_first: JointVec,
    /// Its second stage: the published external torque estimate.
    r: JointVec,
    r_slow: JointVec,
    /// The drive channel's two stages (see [`drive`]).
    r_drive_first: JointVec,
    r_drive: JointVec,
    above: [u32; JOINTS],
    above_slow: [u32; JOINTS],
    history: [ArmHistory; 2],
    /// Response of the two observer stages to a unit step, per sample since its onset.
    step_response: [f64; HISTORY],
    refinements: [Option<Refinement>; 2],
    /// Whether the fast observer alarmed for the arm since it was last quiet.
    arm_alarmed: [bool; 2],
    /// The arm's last collision still weighed for a drive: the joint weighed and the
    /// observer sample of the alarm.
    contact: [Option<(usize, usize)>; 2],
    /// Mass matrices at the last midpoint.
    mass: [Matrix4<f64>; 2],
    lost: u32,
    /// Observer samples since the last restart.
    observed: usize,
    latched: HashSet<(AlarmClass, usize)>,
    stats: ShadowStats,
}

impl Shadow {
    /// A shadow of `robot` (its nominal description) for states every `period` s; the
    /// observers' discrete filters need K·T ≤ 1 (monotone step response).
    pub fn new(robot: &Robot, config: ShadowConfig, period: f64) -> anyhow::Result<Shadow> {
        anyhow::ensure!(
            period > 0.0
                && config.gain * period <= 1.0
                && config.slow_gain * period <= 1.0
                && config.drive_bandwidth * period <= 1.0
                && config.prediction_substep > 0.0,
            "the shadow needs a positive period with K·T ≤ 1 (K = {} rad/s, T = {period} s)",
            config.gain
        );
        let thresholds = Thresholds::from_noise(robot, &config, period);
        let response = step_response(config.gain * period);
        let substeps = ((period / config.prediction_substep).round() as usize).max(1);
        let plant_config = PlantConfig {
            substep: period / substeps as f64,
            ..PlantConfig::default()
        };
        let counts = robot.electronics.encoder_counts_per_rev;
        let d = &robot.drives;
        Ok(Shadow {
            model: RobotModel::new(robot),
            predictor: Plant::new(robot, plant_config),
            substeps,
            period,
            thresholds,
            payload: [0.0; 2],
            gain_change: [0.0; JOINTS],
            coulomb: std::array::from_fn(|j| d[j].coulomb),
            viscous: std::array::from_fn(|j| d[j].viscous),
            stick_velocity: std::array::from_fn(|j| {
                config.stick_counts * d[j].encoder_resolution(counts) / period
            }),
            resistance: std::array::from_fn(|j| d[j].resistance),
            back_emf: std::array::from_fn(|j| d[j].kb * d[j].gear),
            limits: robot.limits,
            last_jump: [None; JOINTS],
            config,
            last: None,
            positions: VecDeque::with_capacity(FRICTION_SPAN + 1),
            v_before: None,
            momentum: None,
            r_first: [0.0; JOINTS],
            r: [0.0; JOINTS],
            r_slow: [0.0; JOINTS],
            r_drive_first: [0.0; JOINTS],
            r_drive: [0.0; JOINTS],
            above: [0; JOINTS],
            above_slow: [0; JOINTS],
            history: Default::default(),
            step_response: response,
            arm_alarmed: [false; 2],
            contact: [None; 2],
            refinements: [None, None],
            mass: [Matrix4::zeros(); 2],
            lost: 0,
            observed: 0,
            latched: HashSet::new(),
            stats: ShadowStats::default(),
        })
    }

    /// The payload the robot is known to carry at each TCP, kg (from the running plan).
    pub fn set_payload(&mut self, payload: [f64; 2]) {
        if payload != self.payload {
            self.payload = payload;
            self.predictor.payload = payload;
            self.restart();
        }
    }

    /// The alarm thresholds.
    pub fn thresholds(&self) -> &Thresholds {
        &self.thresholds
    }

    /// The tuning.
    pub fn config(&self) -> &ShadowConfig {
        &self.config
    }

    /// The counters.
    pub fn stats(&self) -> &ShadowStats {
        &self.stats
    }

    /// The slow observer's residual (friction channel), N·m.
    pub fn slow_residual(&self) -> &JointVec {
        &self.r_slow
    }

    /// Takes state k and the command that drove period k−1 → k (None if it never came).
    pub fn step(&mut self, state: &JointState, command: Option<&JointCommand>) -> Output {
        self.stats.states += 1;
        let mut sample = Sample {
            step: state.step,
            q: state.q,
            v: state.qd,
            current: state.current,
            torque: state.torque,
            enabled: state.flags.contains(StateFlags::ENABLED),
        };
        if !self.plausible(&sample) {
            // Finite but beyond any joint's reach or speed: a sensor or driver fault that
            // would only make the model's numbers meaningless.
            self.stats.implausible += 1;
            self.restart();
            return Output::default();
        }
        let Some(last) = self.last.take() else {
            self.last = Some(sample);
            return Output::default();
        };
        if sample.step <= last.step && sample.step + REORDER_WINDOW > last.step {
            self.stats.reordered += 1;
            self.last = Some(last);
            return Output::default();
        }
        if !(sample.enabled && last.enabled) {
            // Drives off, a stop or a reset (which also skips a step): nothing to follow.
            return self.restart_at(sample);
        }
        if last.step.checked_add(1) != Some(sample.step) {
            // A jump forward (lost states) or far back (a restarted robot or twin).
            self.stats.gaps += 1;
            self.stats.missing_states += sample.step.saturating_sub(last.step + 1);
            return self.restart_at(sample);
        }
        let Some(command) = command.filter(|c| c.enable) else {
            self.stats.missing_commands += 1;
            return self.restart_at(sample);
        };
        let mut out = Output::default();
        let predicted = self.predict(&last, command);
        let residual = ShadowResidual {
            schema: ShadowResidual::VERSION,
            step: state.step,
            sim_time: state.sim_time,
            q: std::array::from_fn(|j| predicted.q[j] - sample.q[j]),
            qd: std::array::from_fn(|j| (predicted.q[j] - last.q[j]) / self.period - sample.v[j]),
            current: std::array::from_fn(|j| predicted.current[j] - sample.current[j]),
            external_torque: self.r,
        };
        if self.check_position(&residual.q, state, &mut out.alarms) {
            // The jump corrupts this velocity sample: keep the previous one, and follow the
            // momentum again from here (the observers re-arm).
            sample.v = last.v;
            self.momentum = None;
            self.observed = 0;
            self.positions.clear();
        } else {
            if self.positions.len() > FRICTION_SPAN {
                self.positions.pop_front();
            }
            self.positions.push_back(sample.q);
            self.observe(&last, &sample);
            self.detect(state, &mut out.alarms);
        }
        self.v_before = Some(last.v);
        self.last = Some(sample);
        self.stats.followed += 1;
        out.residual = Some(ShadowResidual {
            external_torque: self.r,
            ..residual
        });
        out
    }

    /// Whether a state is within reach of the robot: positions within a radian of the joint
    /// ranges, velocities within ten times the limits.
    fn plausible(&self, s: &Sample) -> bool {
        (0..JOINTS).all(|j| {
            let l = &self.limits[j];
            (l.lower - 1.0..=l.upper + 1.0).contains(&s.q[j]) && s.v[j].abs() <= 10.0 * l.velocity
        })
    }

    /// Forgets the history (gap, drives off, reset) and clears every residual and latch.
    pub fn restart(&mut self) {
        if self.momentum.is_some() {
            self.stats.restarts += 1;
        }
        self.last = None;
        self.positions.clear();
        self.v_before = None;
        self.momentum = None;
        self.r_first = [0.0; JOINTS];
        self.r = [0.0; JOINTS];
        self.r_slow = [0.0; JOINTS];
        self.r_drive_first = [0.0; JOINTS];
        self.r_drive = [0.0; JOINTS];
        self.above = [0; JOINTS];
        self.above_slow = [0; JOINTS];
        self.history = Default::default();
        self.arm_alarmed = [false; 2];
        self.contact = [None; 2];
        self.refinements = [None, None];
        self.lost = 0;
        self.observed = 0;
        self.last_jump = [None; JOINTS];
        self.latched.clear();
    }

    fn restart_at(&mut self, sample: Sample) -> Output {
        self.restart();
        self.last = Some(sample);
        Output::default()
    }

    /// The nominal plant's state k from state k−1 under `command`.
    fn predict(&mut self, last: &Sample, command: &JointCommand) -> PlantState {
        let qd: JointVec = match self.v_before {
            Some(before) => std::array::from_fn(|j| 1.5 * last.v[j] - 0.5 * before[j]),
            None => last.v,
        };
        self.predictor.state = PlantState {
            q: last.q,
            qd,
            current: last.current,
            // A settled current loop holds V = R·i + Kb·N·q̇ in its integrator.
            loop_integral: std::array::from_fn(|j| {
                self.resistance[j] * last.current[j] + self.back_emf[j] * qd[j]
            }),
        };
        let input = DriveInput {
            current: command.current,
            enabled: true,
        };
        self.predictor.advance(&input, self.substeps);
        self.predictor.state.clone()
    }

    /// Encoder jump and model-lost checks on the position residual; true after a jump.
    fn check_position(
        &mut self,
        residual: &JointVec,
        state: &JointState,
        alarms: &mut Vec<ShadowAlarm>,
    ) -> bool {
        let over = |j: &usize| residual[*j].abs() > self.thresholds.position[*j];
        if !(0..JOINTS).any(|j| over(&j)) {
            self.lost = 0;
            return false;
        }
        self.lost = self.lost.saturating_add(1);
        if self.lost >= self.config.lost_periods {
            let j = worst(residual, &self.thresholds.position);
            self.raise(
                AlarmClass::ModelLost,
                j,
                residual[j],
                self.thresholds.position[j],
                state,
                alarms,
            );
            return true;
        }
        if self.lost == 1 {
            for j in (0..JOINTS).filter(over) {
                // Each jump is its own event, but one joint alarms at most every
                // JUMP_HOLDOFF periods (a residual hovering at its threshold is one fault).
                if self.last_jump[j].is_some_and(|k| state.step < k + JUMP_HOLDOFF) {
                    continue;
                }
                self.last_jump[j] = Some(state.step);
                self.stats.alarms += 1;
                alarms.push(alarm(
                    AlarmClass::EncoderJump,
                    j,
                    -residual[j],
                    self.thresholds.position[j],
                    state,
                ));
            }
        }
        true
    }

    /// One momentum-observer sample from states k−1 (`last`) and k.
    fn observe(&mut self, last: &Sample, now: &Sample) {
        let t = self.period;
        let mid: JointVec = std::array::from_fn(|j| 0.5 * (last.q[j] + now.q[j]));
        let mass = Arm::BOTH.map(|arm| {
            let frames =
                self.model.arms[arm.index()].frames(&part(&mid, arm), self.payload[arm.index()]);
            self.model.arms[arm.index()].mass_matrix(&frames)
        });
        let mut p = [0.0; JOINTS];
        for arm in Arm::BOTH {
            let v = mass[arm.index()] * Vector4::from(part(&now.v, arm));
            p[arm.offset()..arm.offset() + ARM_JOINTS].copy_from_slice(v.as_slice());
        }
        self.mass = mass;
        let Some(before) = self.momentum.replace(Momentum { p, mass }) else {
            return;
        };
        let a = self.config.gain * t;
        let a_slow = self.config.slow_gain * t;
        let a_drive = self.config.drive_bandwidth * t;
        let tau = self.external_torque_sample(last, now, &before, &p, &mass);
        self.observed += 1;
        for j in 0..JOINTS {
            self.r_first[j] += a * (tau[j] - self.r_first[j]);
            self.r[j] += a * (self.r_first[j] - self.r[j]);
            self.r_slow[j] += a_slow * (tau[j] - self.r_slow[j]);
            self.r_drive_first[j] += a_drive * (tau[j] - self.r_drive_first[j]);
            self.r_drive[j] += a_drive * (self.r_drive_first[j] - self.r_drive[j]);
        }
        self.record_history(last, now);
    }

    /// τ̂_k of the module docs.
    fn external_torque_sample(
        &self,
        last: &Sample,
        now: &Sample,
        before: &Momentum,
        p: &JointVec,
        mass: &[Matrix4<f64>; 2],
    ) -> JointVec {
        let t = self.period;
        let qd: JointVec = std::array::from_fn(|j| 0.5 * (last.v[j] + now.v[j]));
        let slip = self.friction_velocity(&qd);
        let mut tau = [0.0; JOINTS];
        for arm in Arm::BOTH {
            let (o, i) = (arm.offset(), arm.index());
            let model = &self.model.arms[i];
            let frames = model.frames(&part(&last.q, arm), self.payload[i]);
            let bias = model.rnea(&frames, &part(&qd, arm), &[0.0; ARM_JOINTS], 1.0);
            let m_dot_qd = (mass[i] - before.mass[i]) * Vector4::from(part(&qd, arm)) / t;
            for k in 0..ARM_JOINTS {
                let j = o + k;
                // A drive found off its gain delivers (1 + δ) times what it reports.
                let motor = (1.0 + self.gain_change[j]) * 0.5 * (last.torque[j] + now.torque[j]);
                let without_friction = (p[j] - before.p[j]) / t - motor + bias[k] - m_dot_qd[k];
                let friction = if slip[j].abs() < self.stick_velocity[j] {
                    // Possibly sticking: friction is whatever holds, up to ±F.
                    (-without_friction).clamp(-self.coulomb[j], self.coulomb[j])
                } else {
                    self.model_friction(j, &qd, &slip)
                };
                tau[j] = without_friction + friction;
            }
        }
        tau
    }

    /// The model's friction torque at joint `j` while slipping (none while it may stick:
    /// then friction is whatever holds), N·m.
    fn model_friction(&self, j: usize, qd: &JointVec, slip: &JointVec) -> f64 {
        if slip[j].abs() < self.stick_velocity[j] {
            0.0
        } else {
            self.coulomb[j] * slip[j].signum() + self.viscous[j] * qd[j]
        }
    }

    /// The velocity that decides the Coulomb friction's sign and sticking: the mean over the
    /// last [`FRICTION_SPAN`] periods. A single encoder difference is too noisy: creeping
    /// joints would get friction of random sign, on average too little, which the slow
    /// observer would take for a friction rise.
    fn friction_velocity(&self, qd: &JointVec) -> JointVec {
        match (self.positions.front(), self.positions.back()) {
            (Some(first), Some(last)) if self.positions.len() > FRICTION_SPAN => {
                let span = FRICTION_SPAN as f64 * self.period;
                std::array::from_fn(|j| (last[j] - first[j]) / span)
            }
            _ => *qd,
        }
    }

    /// Keeps each arm's residuals and filters its payload and drive regressors like the
    /// residual.
    fn record_history(&mut self, last: &Sample, now: &Sample) {
        let a = self.config.gain * self.period;
        let a_drive = self.config.drive_bandwidth * self.period;
        let qd: JointVec = std::array::from_fn(|j| 0.5 * (last.v[j] + now.v[j]));
        let slip = self.friction_velocity(&qd);
        for arm in Arm::BOTH {
            let o = arm.offset();
            let quiet =
                (o..o + ARM_JOINTS).all(|j| self.r[j].abs() <= 0.5 * self.torque_threshold(j));
            // Filtered all along: its acceleration term is as noisy as the residual.
            let y = self.payload_regressor(arm, last, now);
            let torque = Vector4::from_fn(|k, _| 0.5 * (last.torque[o + k] + now.torque[o + k]));
            let friction = Vector4::from_fn(|k, _| self.model_friction(o + k, &qd, &slip));
            let h = &mut self.history[arm.index()];
            h.y_first += (y - h.y_first) * a;
            h.y += (h.y_first - h.y) * a;
            for (stages, x) in [(&mut h.torque, torque), (&mut h.friction, friction)] {
                stages[0] += (x - stages[0]) * a_drive;
                stages[1] += (stages[0] - stages[1]) * a_drive;
            }
            push_window(&mut h.r, Vector4::from(part(&self.r, arm)), HISTORY);
            let sample = DriveSample {
                r: Vector4::from(part(&self.r_drive, arm)),
                torque: h.torque,
                friction: h.friction,
            };
            push_window(&mut h.drive, sample, DRIVE_WINDOW);
            h.quiet = quiet;
            if quiet && std::mem::take(&mut self.arm_alarmed[arm.index()]) {
                // A quiet arm may alarm again; the slow observer still holds the event the
                // fast one reported, which it must not report again as friction.
                self.forget_slow(arm);
            }
        }
    }

    /// Clears the slow observer of one arm.
    fn forget_slow(&mut self, arm: Arm) {
        for j in arm.offset()..arm.offset() + ARM_JOINTS {
            self.r_slow[j] = 0.0;
            self.above_slow[j] = 0;
        }
    }

    /// Joint torques a 1 kg point mass at the TCP needs at state k−1 (the dynamics are
    /// linear in the payload mass).
    fn payload_regressor(&self, arm: Arm, last: &Sample, now: &Sample) -> Vector4<f64> {
        let model = &self.model.arms[arm.index()];
        let q = part(&last.q, arm);
        let qd: [f64; ARM_JOINTS] =
            std::array::from_fn(|k| 0.5 * (last.v[arm.offset() + k] + now.v[arm.offset() + k]));
        let qdd: [f64; ARM_JOINTS] = std::array::from_fn(|k| {
            (now.v[arm.offset() + k] - last.v[arm.offset() + k]) / self.period
        });
        let with = model.rnea(&model.frames(&q, 1.0), &qd, &qdd, 1.0);
        let without = model.rnea(&model.frames(&q, 0.0), &qd, &qdd, 1.0);
        Vector4::from_fn(|k, _| with[k] - without[k])
    }

    /// Threshold checks of both observers; raises the alarms they confirm.
    fn detect(&mut self, state: &JointState, alarms: &mut Vec<ShadowAlarm>) {
        if self.observed < ARMING {
            return;
        }
        let slip = self.friction_velocity(&state.qd);
        for j in 0..JOINTS {
            self.above[j] = if self.r[j].abs() > self.torque_threshold(j) {
                self.above[j].saturating_add(1)
            } else {
                0
            };
            // Friction opposes the motion: τ_ext = −Δf·sign(q̇).
            let opposing = self.r_slow[j] * slip[j] < 0.0;
            self.above_slow[j] = if opposing && self.r_slow[j].abs() > self.friction_threshold(j) {
                self.above_slow[j].saturating_add(1)
            } else {
                0
            };
        }
        for arm in Arm::BOTH {
            self.refine(arm, state, alarms);
            let o = arm.offset();
            let joints = o..o + ARM_JOINTS;
            if self.observed.is_multiple_of(REWEIGH) {
                self.reweigh(arm, state, alarms);
            }
            if joints.clone().any(|j| self.above[j] >= self.config.confirm) {
                if !self.arm_alarmed[arm.index()]
                    && let Some((class, j, value, threshold)) = self.classify(arm)
                {
                    self.arm_alarmed[arm.index()] = true;
                    self.raise_fast(arm, (class, j, value, threshold), state, alarms);
                }
            } else if self.history[arm.index()].quiet {
                for j in joints {
                    if self.above_slow[j] < self.config.confirm {
                        continue;
                    }
                    // A drive too little off its gain for the fast channel is no friction
                    // change; once one is said, it stands.
                    let said = self.latched.contains(&(AlarmClass::FrictionChange, j));
                    if !said && let Some((drive, true)) = self.drive_fault(arm, j) {
                        self.raise_drive_fault(arm, drive, state, alarms);
                        break;
                    }
                    // The friction torque the model lacks: the residual opposes the motion.
                    let (extra, threshold) = (self.r_slow[j].abs(), self.friction_threshold(j));
                    self.raise(
                        AlarmClass::FrictionChange,
                        j,
                        extra,
                        threshold,
                        state,
                        alarms,
                    );
                }
            }
        }
    }

    /// Raises a classified alarm of the momentum observer.
    fn raise_fast(
        &mut self,
        arm: Arm,
        (class, j, value, threshold): (AlarmClass, usize, f64, f64),
        state: &JointState,
        alarms: &mut Vec<ShadowAlarm>,
    ) {
        if class == AlarmClass::DriveFault {
            self.raise_drive_fault(arm, (class, j, value, threshold), state, alarms);
            return;
        }
        if class == AlarmClass::Collision {
            self.contact[arm.index()] = Some((self.furthest_over(arm), self.observed));
        }
        self.stats.alarms += 1;
        let raised = alarm(class, j, value, threshold, state);
        if class == AlarmClass::PayloadChange {
            self.refinements[arm.index()] = Some(Refinement {
                alarm: raised.clone(),
                age: 0,
                sum_ry: 0.0,
                sum_yy: 0.0,
            });
        }
        alarms.push(raised);
    }

    /// Least squares r ≈ −Δm·ŷ (threshold units) over the settled part of the 200 ms after
    /// a payload alarm; the refined alarm at the end.
    fn refine(&mut self, arm: Arm, state: &JointState, alarms: &mut Vec<ShadowAlarm>) {
        let o = arm.offset();
        let weight = Vector4::from_fn(|k, _| 1.0 / self.torque_threshold(o + k));
        let u = self.history[arm.index()].y.component_mul(&weight);
        let r = Vector4::from(part(&self.r, arm)).component_mul(&weight);
        let Some(refining) = &mut self.refinements[arm.index()] else {
            return;
        };
        refining.age += 1;
        if refining.age >= REFINE_FROM {
            refining.sum_ry += r.dot(&u);
            refining.sum_yy += u.norm_squared();
        }
        if refining.age < REFINE_UNTIL {
            return;
        }
        let mut refined = refining.alarm.clone();
        refined.value = -refining.sum_ry / refining.sum_yy.max(1e-12);
        refined.step = state.step;
        refined.sim_time = state.sim_time;
        refined.refined = true;
        self.refinements[arm.index()] = None;
        // The robot carries it now: the model takes it on, so the residual of this change
        // fades and only a further change alarms (until the next plan says otherwise).
        let i = arm.index();
        self.payload[i] = (self.payload[i] + refined.value).max(0.0);
        self.predictor.payload[i] = self.payload[i];
        self.forget_slow(arm);
        alarms.push(refined);
    }

    /// Payload change, drive fault or collision, from the arm's recent residuals (see the
    /// module docs); none while a residual there since the observers started cannot yet be
    /// told from a drive's.
    fn classify(&self, arm: Arm) -> Option<(AlarmClass, usize, f64, f64)> {
        let o = arm.offset();
        let h = &self.history[arm.index()];
        let weight = Vector4::from_fn(|k, _| 1.0 / self.torque_threshold(o + k));
        let contact = (o..o + ARM_JOINTS)
            .rev()
            .find(|&j| self.r[j].abs() * weight[j - o] > 1.0)
            .unwrap_or(o + ARM_JOINTS - 1);
        // In threshold units, a payload change Δm gives r ≈ −Δm·ŷ: r is parallel to ŷ.
        let u = h.y.component_mul(&weight);
        let r = Vector4::from(part(&self.r, arm)).component_mul(&weight);
        let cosine = r.dot(&u) / (r.norm() * u.norm()).max(1e-12);
        let misfit = (r - u * (r.dot(&u) / u.norm_squared().max(1e-12))).norm();
        if cosine.abs() >= PAYLOAD_COSINE && misfit <= PAYLOAD_MISFIT {
            let along: Vec<f64> =
                h.r.iter()
                    .map(|r| r.component_mul(&weight).dot(&u) / u.norm())
                    .collect();
            let mass = -self.fit_step(&along) / u.norm();
            // The smallest mass change whose torque reaches a threshold at this pose.
            let detectable = 1.0 / u.amax().max(1e-12);
            return Some((
                AlarmClass::PayloadChange,
                o + ARM_JOINTS - 1,
                mass,
                detectable,
            ));
        }
        if let Some((drive, is_drive)) = self.drive_fault(arm, self.furthest_over(arm)) {
            if is_drive {
                return Some(drive);
            }
            if self.observed < ARMING + START_WAIT {
                return None;
            }
        }
        let k = contact - o;
        let at_contact: Vec<f64> = h.r.iter().map(|r| r[k]).collect();
        Some((
            AlarmClass::Collision,
            contact,
            self.fit_step(&at_contact),
            1.0 / weight[k],
        ))
    }

    /// The drive-fault alarm for joint `j` of the arm (the joint, the drive's gain change
    /// from its description with any found before, and the smallest change a threshold
    /// sees at the joint's present torque), with true when the joint's own motor torque
    /// explains its residual (see [`drive`]) and false while that may still be told (the
    /// residual was there when the observers started, so no onset was seen, and neither
    /// hypothesis is yet clearly the better); none otherwise.
    fn drive_fault(&self, arm: Arm, j: usize) -> Option<((AlarmClass, usize, f64, f64), bool)> {
        let (o, h) = (arm.offset(), &self.history[arm.index()]);
        let threshold = |k: usize| self.torque_threshold(o + k);
        let k = j.checked_sub(o).filter(|&k| k < ARM_JOINTS)?;
        let column = |f: fn(&DriveSample) -> Vector4<f64>| -> Vec<f64> {
            h.drive.iter().map(|s| f(s)[k]).collect()
        };
        let r = column(|s| s.r);
        let torque = [column(|s| s.torque[0]), column(|s| s.torque[1])];
        let friction = [column(|s| s.friction[0]), column(|s| s.friction[1])];
        let window = Window {
            r: &r,
            torque: [&torque[0], &torque[1]],
            friction: [&friction[0], &friction[1]],
        };
        let evidence = Evidence::weigh(window, self.config.drive_bandwidth * self.period);
        let sigma = self.thresholds.drive(arm, &self.mass[arm.index()], o + k) / self.config.sigmas;
        let is_drive = evidence.is_drive(sigma);
        // A residual since the observers' first sample: it struck before the shadow saw it.
        let from_start = h.drive.len() == self.observed
            && evidence.step_onset.is_none_or(|onset| onset <= START_ONSET);
        if !is_drive && (evidence.is_contact(sigma) || !from_start) {
            return None;
        }
        let torque = h.drive.back().map_or(0.0, |s| s.torque[1][k].abs());
        let j = o + k;
        let drive = (
            AlarmClass::DriveFault,
            j,
            self.gain_change[j] + evidence.gain_change,
            threshold(k) / torque.max(1e-9),
        );
        Some((drive, is_drive))
    }

    /// The arm's joint furthest over its threshold, in threshold units.
    fn furthest_over(&self, arm: Arm) -> usize {
        let over = |j: usize| self.r[j].abs() / self.torque_threshold(j);
        let joints = arm.offset()..arm.offset() + ARM_JOINTS;
        joints
            .max_by(|&a, &b| over(a).total_cmp(&over(b)))
            .unwrap_or(arm.offset())
    }

    /// Weighs the arm's last collision again, for as long as its onset is in the drive
    /// window: a residual that turns out to follow the joint's own torque is the drive's.
    fn reweigh(&mut self, arm: Arm, state: &JointState, alarms: &mut Vec<ShadowAlarm>) {
        let Some((j, since)) = self.contact[arm.index()] else {
            return;
        };
        if self.observed.saturating_sub(since) > DRIVE_WINDOW {
            self.contact[arm.index()] = None;
        } else if let Some((drive, true)) = self.drive_fault(arm, j) {
            self.raise_drive_fault(arm, drive, state, alarms);
        }
    }

    /// Raises a drive-fault alarm and takes the drive as it is into the model: the
    /// observers lose the residual it explains (the gain change times the motor torque
    /// through their stages) and the arm's windows start again, so only a further change
    /// alarms.
    fn raise_drive_fault(
        &mut self,
        arm: Arm,
        (class, j, value, threshold): (AlarmClass, usize, f64, f64),
        state: &JointState,
        alarms: &mut Vec<ShadowAlarm>,
    ) {
        let change = value - self.gain_change[j];
        let h = &mut self.history[arm.index()];
        let k = j - arm.offset();
        // The fast observer's residual fades within its step response while the arm is
        // latched; the drive channel's, slow, is taken off at once.
        self.r_drive_first[j] -= change * h.torque[0][k];
        self.r_drive[j] -= change * h.torque[1][k];
        h.r.clear();
        h.drive.clear();
        self.gain_change[j] = value;
        self.contact[arm.index()] = None;
        self.forget_slow(arm);
        self.stats.alarms += 1;
        alarms.push(alarm(class, j, value, threshold, state));
    }

    /// Size of the step whose filtered response best fits `samples` (oldest first), over
    /// every onset within them: the least-squares size per onset, the onset of least misfit.
    fn fit_step(&self, samples: &[f64]) -> f64 {
        let n = samples.len();
        let mut best = (f64::INFINITY, samples.last().copied().unwrap_or(0.0));
        for onset in 0..n {
            let s = |i: usize| {
                if i < onset {
                    0.0
                } else {
                    self.step_response[i - onset]
                }
            };
            let (sy, ss) = (0..n).fold((0.0, 0.0), |(sy, ss), i| {
                (sy + s(i) * samples[i], ss + s(i) * s(i))
            });
            if ss < 1e-12 {
                continue;
            }
            let size = sy / ss;
            let misfit: f64 = (0..n).map(|i| (samples[i] - size * s(i)).powi(2)).sum();
            if misfit < best.0 {
                best = (misfit, size);
            }
        }
        best.1
    }

    /// The momentum-observer threshold of joint `j` at the current pose, N·m.
    pub fn torque_threshold(&self, j: usize) -> f64 {
        let arm = Arm::of_joint(j);
        self.thresholds.torque(arm, &self.mass[arm.index()], j)
    }

    /// The slow-observer threshold of joint `j` at the current pose, N·m.
    pub fn friction_threshold(&self, j: usize) -> f64 {
        let arm = Arm::of_joint(j);
        self.thresholds.friction(arm, &self.mass[arm.index()], j)
    }

    fn raise(
        &mut self,
        class: AlarmClass,
        joint: usize,
        value: f64,
        threshold: f64,
        state: &JointState,
        alarms: &mut Vec<ShadowAlarm>,
    ) {
        if self.latched.insert((class, joint)) {
            self.stats.alarms += 1;
            alarms.push(alarm(class, joint, value, threshold, state));
        }
    }
}

/// Smallest |cosine| (in threshold units) between an arm's residual and its payload
/// regressor still called a payload change…
const PAYLOAD_COSINE: f64 = 0.8;

/// … and the largest distance of the residual from the regressor's line, in threshold units
/// (one is 6 σ of the noise). The distance does not grow with a payload change's size (it is
/// noise) but grows with a contact's: measured at confirmation on the unit tests' exercise,
/// 0.10–0.58 for payload changes of 1.5–3 kg, 0.80–1.49 for contacts of 20 % peak torque on
/// a wrist or an elbow (a wrist torque alone is nearly parallel to the regressor, whose
/// wrist component dominates in threshold units).
const PAYLOAD_MISFIT: f64 = 0.7;

/// Unit-step response of two first-order stages with K·T = `a`, sample 0 being the first
/// sample that carries the step.
fn step_response(a: f64) -> [f64; HISTORY] {
    let (mut first, mut second) = (0.0, 0.0);
    std::array::from_fn(|_| {
        first += a * (1.0 - first);
        second += a * (first - second);
        second
    })
}

fn alarm(
    class: AlarmClass,
    joint: usize,
    value: f64,
    threshold: f64,
    state: &JointState,
) -> ShadowAlarm {
    ShadowAlarm {
        schema: ShadowAlarm::VERSION,
        class,
        joint,
        step: state.step,
        sim_time: state.sim_time,
        value,
        threshold,
        refined: false,
    }
}

/// The joint with the largest |value| / threshold.
fn worst(values: &JointVec, thresholds: &JointVec) -> usize {
    (0..JOINTS)
        .max_by(|&a, &b| {
            (values[a].abs() / thresholds[a]).total_cmp(&(values[b].abs() / thresholds[b]))
        })
        .unwrap_or(0)
}

fn part(v: &JointVec, arm: Arm) -> [f64; ARM_JOINTS] {
    std::array::from_fn(|k| v[arm.offset() + k])
}

#[cfg(test)]
mod tests {
    use super::exercise::exercise;
    use super::*;
    use crate::fault::{Fault, FaultKind};

    #[test]
    fn the_noise_gain_of_one_stage_matches_its_closed_form() {
        // One stage: r ≈ K·M·σ_v up to the velocity difference's colouring; white torque
        // noise through the two-sample mean: σ·√(KT/(2 − KT))·√(1/2 + …) — checked here
        // against the direct sum for K·T = 1, where r_k = τ_k exactly.
        let (p, t) = noise_gains(&[1000.0], 1e-3);
        assert!((t - 0.5f64.sqrt()).abs() < 1e-9, "{t}");
        // r_k = Δv/T: coefficients 1, −2, 1 over T², root sum of squares √6/T².
        assert!((p - 6f64.sqrt() * 1e6).abs() < 1e-3, "{p}");
        // Two stages at 200 rad/s carry 3.3× less encoder noise than one at 100 rad/s, whose
        // step response reaches half a step about as fast (7 and 8 periods).
        let one = noise_gains(&[100.0], 1e-3).0;
        let two = noise_gains(&[200.0, 200.0], 1e-3).0;
        assert!((one / two - 3.26).abs() < 0.05, "{}", one / two);
    }

    #[test]
    fn nominal_runs_raise_no_alarm() {
        for noise in [None, Some(1), Some(2)] {
            let seen = exercise(&Robot::reference(), &[], noise, 4.0);
            println!(
                "noise {noise:?}: fast {:.2}, slow {:.2}, position {:.2} of threshold",
                seen.worst_fast, seen.worst_slow, seen.worst_position
            );
            assert!(seen.alarms.is_empty(), "{:?}", seen.alarms);
        }
    }

    #[test]
    fn injected_faults_are_alarmed_in_time_with_joint_and_class() {
        let cases = [
            ("torque:2:1.0:30", AlarmClass::Collision, 2),
            ("torque:5:1.0:40", AlarmClass::Collision, 5),
            ("payload:1:1.0:3", AlarmClass::PayloadChange, 7),
            ("encoder:0:1.0:0.002", AlarmClass::EncoderJump, 0),
            ("friction:0:1.0:3", AlarmClass::FrictionChange, 0),
        ];
        for (spec, class, joint) in cases {
            let fault: Fault = spec.parse().unwrap();
            let seen = exercise(&Robot::reference(), &[fault], Some(3), 1.6);
            let onset = seen.onset.expect("the fault struck");
            let first = seen.alarms.first().expect("an alarm");
            println!("{spec}: {:?} after {:.3} s", first, first.sim_time - onset);
            assert_eq!((first.class, first.joint), (class, joint), "{spec}");
            if fault.kind != FaultKind::Friction {
                let delay = first.sim_time - onset;
                assert!(delay <= 0.020 + 1e-9, "{spec}: {delay} s");
            }
            if fault.kind == FaultKind::Payload {
                let refined = seen
                    .alarms
                    .iter()
                    .find(|a| a.refined)
                    .expect("a refined estimate");
                assert!(
                    (refined.value - fault.value).abs() <= 0.1 * fault.value,
                    "{refined:?}"
                );
            }
        }
    }

    #[test]
    fn a_gain_change_is_found_on_its_joint_and_a_contact_there_is_no_drive_fault() {
        // Kt −40 % on a shoulder 1 s in: the exercise swings it fast enough to tell.
        for (spec, joint) in [("kt:1:1.0:0.6", 1), ("kt:5:1.0:0.6", 5)] {
            let fault: Fault = spec.parse().unwrap();
            let seen = exercise(&Robot::reference(), &[fault], Some(3), 1.6);
            let onset = seen.onset.expect("the fault struck");
            println!("{spec}: {:#?}", seen.alarms);
            assert!(seen.alarms.iter().all(|a| a.joint == joint), "{spec}");
            let found = seen
                .alarms
                .iter()
                .find(|a| a.class == AlarmClass::DriveFault)
                .expect("a drive fault");
            assert!((found.value + 0.4).abs() <= 0.02, "{spec}: {found:?}");
            assert!(found.sim_time - onset <= 0.5, "{spec}: {found:?}");
            let contact_after = seen
                .alarms
                .iter()
                .any(|a| a.class == AlarmClass::Collision && a.sim_time > found.sim_time);
            assert!(!contact_after, "{spec}: {:?}", seen.alarms);
        }
        // A contact on the same joints, left on until the end: never a drive fault.
        for (spec, joint) in [("torque:1:1.0:40", 1), ("torque:5:1.0:40", 5)] {
            let fault: Fault = spec.parse().unwrap();
            let seen = exercise(&Robot::reference(), &[fault], Some(3), 1.6);
            let first = seen.alarms.first().expect("an alarm");
            assert_eq!((first.class, first.joint), (AlarmClass::Collision, joint));
            let drive = seen
                .alarms
                .iter()
                .any(|a| a.class == AlarmClass::DriveFault);
            assert!(!drive, "{spec}: {:?}", seen.alarms);
        }
    }

    #[test]
    fn no_contact_and_no_friction_rise_is_taken_for_a_drive_fault() {
        // On every joint: a contact of 20 % of its peak torque and a threefold friction
        // rise, each left on for 1.2 s, with the controller answering them.
        let robot = Robot::reference();
        for j in 0..JOINTS {
            let contact = Fault {
                kind: FaultKind::Torque,
                target: j,
                at: 0.6,
                value: 0.2 * robot.drives[j].peak_torque(),
            };
            let friction = Fault {
                kind: FaultKind::Friction,
                target: j,
                at: 0.6,
                value: 3.0,
            };
            for fault in [contact, friction] {
                let seen = exercise(&robot, &[fault], Some(j as u64 + 1), 1.8);
                let drive = seen
                    .alarms
                    .iter()
                    .any(|a| a.class == AlarmClass::DriveFault);
                assert!(!drive, "{fault:?}: {:?}", seen.alarms);
            }
        }
    }

    #[test]
    fn gaps_restart_the_shadow_without_an_alarm_and_are_counted() {
        let robot = Robot::reference();
        let mut shadow = Shadow::new(&robot, ShadowConfig::default(), 1e-3).unwrap();
        let state = |step: u64| JointState {
            schema: JointState::VERSION,
            step,
            sim_time: step as f64 * 1e-3,
            q: [0.0; JOINTS],
            qd: [0.0; JOINTS],
            current: [0.0; JOINTS],
            torque: [0.0; JOINTS],
            flags: StateFlags::ENABLED,
        };
        let command = JointCommand {
            schema: JointCommand::VERSION,
            step: 0,
            current: [0.0; JOINTS],
            enable: true,
        };
        // A jump forward, a late state, a republished one, a restarted count (far back).
        for step in [100, 102, 105, 104, 105, 130, 3] {
            let out = shadow.step(&state(step), Some(&command));
            assert!(out.alarms.is_empty() && out.residual.is_none());
        }
        let s = shadow.stats();
        assert_eq!((s.gaps, s.missing_states, s.reordered), (4, 1 + 2 + 24, 2));
    }
}
