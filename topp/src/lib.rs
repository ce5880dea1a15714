//! Time-optimal path parameterisation (TOPP-RA) of octotwin joint paths under the twin's
//! own limits: motor current, joint velocity and drive bus voltage.
//!
//! # Problem
//!
//! A geometric path q(s), s ∈ [s_0, s_N], is followed as q̇ = q′ṡ, q̈ = q′s̈ + q″ṡ². With the
//! state x = ṡ² and the control u = s̈ (dx/ds = 2u) the rigid-body inverse dynamics, rotor
//! inertia and payload included, is affine in (u, x):
//!
//! ```text
//! ID(q, q̇, q̈) = a(s)·u + b(s)·x + c(s),
//! c = ID(q, 0, 0),  a = ID(q, 0, q′) − c,  b = ID(q, q′, q″) − c.
//! ```
//!
//! The motor current of joint j and its drive's output voltage (inductance neglected) are
//!
//! ```text
//! i_j = (ID_j + Fv_j·q̇_j + Fc_j·sign(q̇_j)) / (N_j·Kt_j),
//! v_j = R_j·i_j + Kb_j·N_j·q̇_j,
//! ```
//!
//! and with the margin m of [`Limits`] the constraints are |i_j| ≤ (1 − m)·D_limit_j,
//! |q̇_j| ≤ (1 − m)·S_limit_j and |v_j| ≤ (1 − m)·V_bus.
//!
//! # Algorithm
//!
//! Reachability analysis on the grid s_0 < … < s_N with u constant per interval,
//! x_{i+1} = x_i + 2Δ_i·u_i (Pham & Pham 2018):
//!
//! * every stage holds rows α·u + β·x ≤ γ; with the *interpolation* discretisation stage i
//!   also carries the rows of stage i + 1 evaluated at (u_i, x_i + 2Δ_i·u_i);
//! * the velocity limit is a pure bound x ≤ min_j ((1 − m)·S_limit_j / |q′_j|)²;
//! * backward pass: the controllable sets K_N = {0}, K_i = {x : ∃u admissible with
//!   x + 2Δ_i·u ∈ K_{i+1}}, each an interval. For fixed x the admissible u is an interval
//!   [L(x), U(x)] with L convex and U concave piecewise linear, so K_i = {x : U(x) ≥ L(x)} is
//!   found exactly by a safeguarded Newton iteration on the concave U − L (finite on a
//!   piecewise-linear function), with an exact pairwise enumeration of the lines when the
//!   lower end of the x range is not admissible. No LP solver is needed;
//! * forward pass: x_0 = 0, u_i = U(x_i) (the greedy choice, optimal for the discretised
//!   problem); the duration is Σ 2Δ_i / (√x_i + √x_{i+1}).
//!
//! The constraints hold at the grid points (and, with interpolation, for each interval's
//! control at both its ends); between grid points the margin m absorbs the discretisation
//! error. Halving the grid spacing changes the duration by well under 1 % for smooth paths
//! of a few hundred points (see the tests).
//!
//! # Non-linear terms: conservative linearisation
//!
//! Viscous friction and back-EMF put a term κ·√x into the current and voltage rows. Each
//! one-sided row replaces √x by a linear bound that makes it *stricter*, so every profile
//! this crate returns satisfies the exact non-linear constraints:
//!
//! * where κ·√x pushes the row towards its bound, the tangent √x ≤ (x + x̄)/(2√x̄), exact at
//!   the linearisation point x̄ > 0;
//! * where it pulls away from the bound, the secant √x ≥ x/√x̂ on [0, x̂], x̂ the stage's
//!   velocity-limit bound on x.
//!
//! The first pass linearises at x̄ = x̂; each further pass ([`Limits::refinements`]) at the
//! previous profile. The previous profile satisfies the new rows (the tangent is exact
//! there), so the duration never grows from pass to pass (sequential linear programming);
//! the passes stop early once one shortens the duration by less than 10⁻⁶ of it.
//!
//! Coulomb friction enters with sign(q′_j) (ṡ ≥ 0); where q′_j changes sign or vanishes at a
//! grid point or its neighbours both signs are imposed (the worse one for each side).
//!
//! # Stops and dwells
//!
//! A grid point where the path's velocity q′ vanishes for every joint is a *stop*: the
//! profile rests there (x = 0), so each moving piece between stops is parameterised rest to
//! rest. Between two adjacent stops where the path does not move the parameter is taken as
//! time: for [`Path::from_plan`], where s is the plan's own time, that keeps the plan's
//! dwells (task constraints) unchanged. See [`plan_bound`].

#![warn(missing_docs)]

mod bound;
mod error;
mod lp;
mod path;
mod profile;
mod smooth;
mod solve;
mod stage;

pub use bound::{Bound, Plant, plan_bound, time_optimal, timed_plan, timed_plan_on};
pub use error::ToppError;
pub use path::Path;
pub use profile::{Profile, TimedSample};
pub use smooth::{END_WINDOW, SMOOTHING_WINDOW, executable_timing};
pub use solve::parameterize;

/// Which limits the parameterisation respects, and how tightly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Safety margin m ∈ [0, 1): every limit is scaled by (1 − m).
    pub margin: f64,
    /// Whether the bus-voltage constraint is imposed (off: current and velocity only).
    pub voltage: bool,
    /// Most re-linearisation passes after the first (0: linearise once at the velocity
    /// bound); fewer run when the duration has converged.
    pub refinements: usize,
    /// Per-joint factor on the current limit, on top of (1 − m): a correction learnt from
    /// measured runs (1 by default).
    pub current_scale: [f64; octotwin_core::JOINTS],
    /// Grid points on either side over which each point's velocity bound takes its minimum:
    /// 0 (the default) for the exact bound. Timings sent to the controller use 0 too: their
    /// profile is slowed down locally where its smoothing would exceed a limit (a window of
    /// 8 points, used before, cost the B-shape 3 % and kept no run further from a limit).
    pub velocity_window: usize,
}

impl Default for Limits {
    /// Margin 0.05, voltage on, two refinement passes.
    fn default() -> Self {
        Limits {
            margin: 0.05,
            voltage: true,
            refinements: 2,
            current_scale: [1.0; octotwin_core::JOINTS],
            velocity_window: 0,
        }
    }
}

impl Limits {
    /// The factor (1 − m) applied to every limit.
    pub fn scale(&self) -> f64 {
        1.0 - self.margin
    }

    fn check(&self) -> Result<(), ToppError> {
        if !(self.margin.is_finite() && (0.0..1.0).contains(&self.margin)) {
            return Err(ToppError::InvalidLimits(format!(
                "margin must be in [0, 1), got {}",
                self.margin
            )));
        }
        match self
            .current_scale
            .iter()
            .find(|k| !(k.is_finite() && **k > 0.0))
        {
            Some(k) => Err(ToppError::InvalidLimits(format!(
                "current scales must be positive and finite, got {k}"
            ))),
            None => Ok(()),
        }
    }
}
