//! Why a path or a plan cannot be parameterised.

/// A refused input or an infeasible problem, with the reason.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ToppError {
    /// Fewer than two grid points.
    #[error("a path needs at least 2 grid points, got {0}")]
    TooFewPoints(usize),
    /// The sample vectors differ in length.
    #[error("path samples differ in length: {s} values of s, {q} of q, {dq} of q′, {ddq} of q″")]
    LengthMismatch {
        /// Number of s values.
        s: usize,
        /// Number of positions.
        q: usize,
        /// Number of first derivatives.
        dq: usize,
        /// Number of second derivatives.
        ddq: usize,
    },
    /// A NaN or an infinity in the input.
    #[error("non-finite {what} at grid point {index}")]
    NonFinite {
        /// Which quantity (`s`, `q`, `q′`, `q″`, `payload`).
        what: &'static str,
        /// Grid point.
        index: usize,
    },
    /// The path parameter does not increase strictly.
    #[error("s must increase strictly: s[{index}] = {value} after {previous}")]
    NotIncreasing {
        /// Grid point.
        index: usize,
        /// s at that point.
        value: f64,
        /// s at the point before.
        previous: f64,
    },
    /// The path does not move at all (zero length, or every via point the same).
    #[error("the path does not move: {0}")]
    Stationary(String),
    /// A moving stretch between two adjacent stops has no grid point inside.
    #[error(
        "the path moves between the stops at grid points {index} and {} but has no grid point in between",
        index + 1
    )]
    UnresolvedMotion {
        /// The first of the two stops.
        index: usize,
    },
    /// A joint leaves its position range.
    #[error(
        "joint {joint} at grid point {index} is at {q:.4} rad, outside [{lower:.4}, {upper:.4}]"
    )]
    OutsideLimits {
        /// Joint, 1-based.
        joint: usize,
        /// Grid point.
        index: usize,
        /// Position, rad.
        q: f64,
        /// Lower limit, rad.
        lower: f64,
        /// Upper limit, rad.
        upper: f64,
    },
    /// No admissible profile: the start is not controllable (or some stage admits nothing).
    #[error("infeasible at grid point {index} (s = {s}): {reason}")]
    Infeasible {
        /// Grid point.
        index: usize,
        /// Path parameter there.
        s: f64,
        /// What failed.
        reason: String,
    },
    /// The plan failed its own validation.
    #[error("invalid plan: {0}")]
    InvalidPlan(String),
    /// A bad argument (a sampling step that is not positive and finite).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// Bad limit settings (margin outside [0, 1)).
    #[error("invalid limits: {0}")]
    InvalidLimits(String),
}
