//! TOPP-RA against analytic optima, the twin's own model, grid refinement, the voltage
//! limit, degenerate input and the reference tasks' plans.

use octotwin_core::Robot;
use octotwin_core::dynamics::RobotModel;
use octotwin_core::robot::{JOINTS, JointVec};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_topp::{Limits, Path, Profile, ToppError, parameterize, plan_bound};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

/// Mid-range configuration of both arms.
fn home() -> JointVec {
    [0.1, 0.3, -0.6, 0.4, -0.1, 0.3, -0.6, 0.4]
}

/// A straight path moving joint `j` by `length` rad from `home()`, s = joint angle offset.
fn straight(j: usize, length: f64, points: usize) -> Path {
    let s: Vec<f64> = (0..points)
        .map(|k| length * k as f64 / (points - 1) as f64)
        .collect();
    let q = s
        .iter()
        .map(|&s| {
            let mut q = home();
            q[j] += s;
            q
        })
        .collect();
    let mut e = [0.0; JOINTS];
    e[j] = 1.0;
    Path::from_samples(s, q, vec![e; points], vec![[0.0; JOINTS]; points]).unwrap()
}

/// The reference robot with friction off and every limit but joint `j`'s current out of reach.
fn only_current_of(j: usize) -> Robot {
    let mut robot = Robot::reference();
    for (k, d) in robot.drives.iter_mut().enumerate() {
        d.coulomb = 0.0;
        d.viscous = 0.0;
        if k != j {
            d.current_limit = 1e6;
        }
    }
    for l in robot.limits.iter_mut() {
        l.velocity = 1e4;
    }
    robot.electronics.bus_voltage = 1e9;
    robot
}

#[test]
fn bang_bang_under_a_constant_current_limit_matches_the_analytic_minimum_time() {
    // Waist (left joint 1): vertical axis, so M_11 is constant along the motion and gravity
    // exerts no torque on it; the optimum accelerates at the current limit to the middle.
    let j = 0;
    let robot = only_current_of(j);
    let model = RobotModel::new(&robot);
    let limits = Limits::default();
    let length = 1.2;
    let path = straight(j, length, 201);
    let profile = parameterize(&robot, &model, [0.0; 2], &path, &limits).unwrap();
    let m11 = model
        .terms(&home(), &[0.0; JOINTS], &[0.0; JOINTS], [0.0; 2])
        .mass_matrix[(j, j)];
    let d = &robot.drives[j];
    let a_max = limits.scale() * d.current_limit * d.torque_per_amp() / m11;
    let want = 2.0 * (length / a_max).sqrt();
    let err = (profile.duration - want).abs() / want;
    println!(
        "bang-bang: {} s, analytic {want} s, error {err:.2e}",
        profile.duration
    );
    assert!(
        err < 1e-3,
        "t = {} s, analytic {want} s ({err:.2e})",
        profile.duration
    );
}

#[test]
fn velocity_limited_move_matches_the_analytic_trapezoid() {
    let j = 0;
    let mut robot = only_current_of(j);
    robot.limits[j].velocity = 1.5;
    let model = RobotModel::new(&robot);
    let limits = Limits::default();
    let length = 1.2;
    let path = straight(j, length, 1001);
    let profile = parameterize(&robot, &model, [0.0; 2], &path, &limits).unwrap();
    let m11 = model
        .terms(&home(), &[0.0; JOINTS], &[0.0; JOINTS], [0.0; 2])
        .mass_matrix[(j, j)];
    let d = &robot.drives[j];
    let a = limits.scale() * d.current_limit * d.torque_per_amp() / m11;
    let v = limits.scale() * 1.5;
    assert!(v * v / a < length, "the test needs a cruise phase");
    let want = length / v + v / a;
    let err = (profile.duration - want).abs() / want;
    println!(
        "trapezoid: {} s, analytic {want} s, error {err:.2e}",
        profile.duration
    );
    assert!(
        err < 1e-3,
        "t = {} s, analytic {want} s ({err:.2e})",
        profile.duration
    );
}

/// A seeded smooth 8-joint path: q_j(s) = c_j + A_j·sin(ω_j s + φ_j), s ∈ [0, 1], within
/// the position limits.
fn random_path(robot: &Robot, seed: u64, points: usize) -> Path {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut unit = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    let mut params = Vec::new();
    for j in 0..JOINTS {
        let l = &robot.limits[j];
        let amp = 0.1 + 0.4 * unit();
        let room = 0.5 * (l.upper - l.lower) - amp - 0.05;
        let c = 0.5 * (l.upper + l.lower) + room * (2.0 * unit() - 1.0);
        params.push((c, amp, 1.0 + 3.0 * unit(), std::f64::consts::TAU * unit()));
    }
    let s: Vec<f64> = (0..points)
        .map(|k| k as f64 / (points - 1) as f64)
        .collect();
    let eval = |d: usize| -> Vec<JointVec> {
        s.iter()
            .map(|&s| {
                std::array::from_fn(|j| {
                    let (c, a, w, p) = params[j];
                    let arg = w * s + p;
                    match d {
                        0 => c + a * arg.sin(),
                        1 => a * w * arg.cos(),
                        _ => -a * w * w * arg.sin(),
                    }
                })
            })
            .collect()
    };
    Path::from_samples(s.clone(), eval(0), eval(1), eval(2)).unwrap()
}

/// The largest ratio to its limit of current, velocity and (if `voltage`) bus voltage over
/// the profile, recomputed with the twin's model: at grid points i and i+1 of every interval
/// with that interval's s̈ (the interpolation discretisation constrains both).
fn worst_ratio(
    robot: &Robot,
    payload: [f64; 2],
    path: &Path,
    profile: &Profile,
    limits: &Limits,
) -> (f64, f64, f64) {
    let model = RobotModel::new(robot);
    let m = limits.scale();
    let (mut ic, mut vel, mut volt) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..profile.sdd.len() {
        let u = profile.sdd[i];
        for k in [i, i + 1] {
            let (dq, ddq, sd) = (path.dq(k), path.ddq(k), profile.sd[k]);
            let qd: JointVec = std::array::from_fn(|j| dq[j] * sd);
            let qdd: JointVec = std::array::from_fn(|j| dq[j] * u + ddq[j] * sd * sd);
            let tau = model.terms(path.q(k), &qd, &qdd, payload).inverse_dynamics;
            for j in 0..JOINTS {
                let d = &robot.drives[j];
                let sign = if qd[j] > 0.0 {
                    1.0
                } else if qd[j] < 0.0 {
                    -1.0
                } else {
                    0.0
                };
                let current = (tau[j] + d.viscous * qd[j] + d.coulomb * sign) / d.torque_per_amp();
                let v = d.resistance * current + d.kb * d.gear * qd[j];
                ic = ic.max(current.abs() / (m * d.current_limit));
                vel = vel.max(qd[j].abs() / (m * robot.limits[j].velocity));
                volt = volt.max(v.abs() / (m * robot.electronics.bus_voltage));
            }
        }
    }
    (ic, vel, volt)
}

#[test]
fn random_paths_respect_every_limit_and_converge_with_the_grid() {
    let robot = Robot::reference();
    let model = RobotModel::new(&robot);
    let limits = Limits::default();
    for seed in 0..6 {
        let payload = [0.25 * seed as f64, 0.1 * seed as f64];
        let coarse = random_path(&robot, seed, 401);
        let fine = random_path(&robot, seed, 801);
        let p1 = parameterize(&robot, &model, payload, &coarse, &limits).unwrap();
        let p2 = parameterize(&robot, &model, payload, &fine, &limits).unwrap();
        for (path, profile) in [(&coarse, &p1), (&fine, &p2)] {
            let (ic, vel, volt) = worst_ratio(&robot, payload, path, profile, &limits);
            println!(
                "seed {seed}, {} points: {:.5} s, worst current {ic:.6}, velocity {vel:.6}, voltage {volt:.6}",
                path.len(),
                profile.duration
            );
            let tol = 1.0 + 1e-9;
            assert!(
                ic <= tol && vel <= tol && volt <= tol,
                "seed {seed}: {ic} {vel} {volt}"
            );
            // Time-optimal: some limit is reached.
            assert!(ic.max(vel).max(volt) > 0.99, "seed {seed}: nothing binds");
        }
        let change = (p1.duration - p2.duration).abs() / p2.duration;
        println!(
            "seed {seed}: grid halving changes the duration by {:.3} %",
            100.0 * change
        );
        assert!(
            change < 5e-3,
            "seed {seed}: {} s → {} s",
            p1.duration,
            p2.duration
        );
    }
}

#[test]
fn voltage_aware_bound_is_longer_and_stays_within_the_bus() {
    // The left elbow on a 45 V bus (42.75 V with the margin): at the velocity limit and full
    // current the drive would need R·i + Kb·N·q̇ ≈ 11·2.85 + 48.6·0.95 ≈ 77 V, and cruising at
    // the velocity limit alone ≈ 46 V.
    let mut robot = Robot::reference();
    robot.electronics.bus_voltage = 45.0;
    let model = RobotModel::new(&robot);
    let path = straight(2, 1.5, 601);
    let on = Limits::default();
    let off = Limits {
        voltage: false,
        ..on
    };
    let fast = parameterize(&robot, &model, [0.0; 2], &path, &off).unwrap();
    let safe = parameterize(&robot, &model, [0.0; 2], &path, &on).unwrap();
    let (_, _, volt_fast) = worst_ratio(&robot, [0.0; 2], &path, &fast, &on);
    let (ic, vel, volt) = worst_ratio(&robot, [0.0; 2], &path, &safe, &on);
    println!(
        "current-only {:.4} s needs {volt_fast:.3} × the bus; voltage-aware {:.4} s, worst voltage {volt:.6}",
        fast.duration, safe.duration
    );
    assert!(
        volt_fast > 1.05,
        "current-only profile needs {volt_fast} × the bus"
    );
    assert!(volt <= 1.0 + 1e-9 && ic <= 1.0 + 1e-9 && vel <= 1.0 + 1e-9);
    assert!(volt > 0.98, "the voltage limit binds: {volt}");
    assert!(
        safe.duration > fast.duration * 1.01,
        "voltage-aware {} s vs current-only {} s",
        safe.duration,
        fast.duration
    );
}

#[test]
fn degenerate_paths_are_refused_with_a_reason() {
    let robot = Robot::reference();
    let model = RobotModel::new(&robot);
    let limits = Limits::default();
    let n = 5;
    let s: Vec<f64> = (0..n).map(|k| k as f64).collect();
    let still = vec![home(); n];
    let zero = vec![[0.0; JOINTS]; n];
    // Zero length.
    let err = Path::from_samples(s.clone(), still.clone(), zero.clone(), zero.clone()).unwrap_err();
    assert!(matches!(err, ToppError::Stationary(_)), "{err}");
    assert!(err.to_string().contains("does not move"));
    // NaN.
    let mut q = still.clone();
    q[2][3] = f64::NAN;
    let err = Path::from_samples(s.clone(), q, zero.clone(), zero.clone()).unwrap_err();
    assert_eq!(
        err,
        ToppError::NonFinite {
            what: "q",
            index: 2
        }
    );
    let mut bad_s = s.clone();
    bad_s[1] = f64::INFINITY;
    let err = Path::from_samples(bad_s, still.clone(), zero.clone(), zero.clone()).unwrap_err();
    assert!(matches!(
        err,
        ToppError::NonFinite {
            what: "s",
            index: 1
        }
    ));
    // Too few points, non-increasing s, mismatched lengths.
    let one = Path::from_samples(
        vec![0.0],
        vec![home()],
        vec![[0.0; JOINTS]],
        vec![[0.0; JOINTS]],
    );
    assert_eq!(one.unwrap_err(), ToppError::TooFewPoints(1));
    let path = straight(0, 0.5, n);
    let mut flat_s = s.clone();
    flat_s[3] = flat_s[2];
    let err = Path::from_samples(flat_s, still.clone(), zero.clone(), zero.clone()).unwrap_err();
    assert!(
        matches!(err, ToppError::NotIncreasing { index: 3, .. }),
        "{err}"
    );
    let err = Path::from_samples(s.clone(), still.clone(), zero.clone(), vec![]).unwrap_err();
    assert!(matches!(err, ToppError::LengthMismatch { .. }));
    // A plan whose via points are all the same (a repeated via point only).
    let mut plan = tasks::build(&robot, TaskKind::BShape, 1).unwrap().plan;
    let p0 = plan.via[0];
    plan.via.iter_mut().for_each(|v| *v = p0);
    let err = plan_bound(&robot, &plan, &limits, 200).unwrap_err();
    assert!(matches!(err, ToppError::Stationary(_)), "{err}");
    let plan = tasks::build(&robot, TaskKind::BShape, 1).unwrap().plan;
    assert_eq!(
        plan_bound(&robot, &plan, &limits, 1).unwrap_err(),
        ToppError::TooFewPoints(1)
    );
    // Outside the joint limits, an impossible payload, a bad margin.
    let far = straight(1, 3.0, n);
    let err = parameterize(&robot, &model, [0.0; 2], &far, &limits).unwrap_err();
    assert!(
        matches!(err, ToppError::OutsideLimits { joint: 2, .. }),
        "{err}"
    );
    let err = parameterize(&robot, &model, [500.0, 0.0], &path, &limits).unwrap_err();
    assert!(matches!(err, ToppError::Infeasible { .. }), "{err}");
    let bad = Limits {
        margin: 1.0,
        ..limits
    };
    let err = parameterize(&robot, &model, [0.0; 2], &path, &bad).unwrap_err();
    assert!(matches!(err, ToppError::InvalidLimits(_)));
}

#[test]
fn reference_task_bounds_are_shorter_than_their_safe_plans() {
    let robot = Robot::reference();
    let limits = Limits::default();
    for kind in [TaskKind::BShape, TaskKind::PegInHole] {
        let plan = tasks::build(&robot, kind, 1).unwrap().plan;
        let bound = plan_bound(&robot, &plan, &limits, 1000).unwrap();
        println!("{kind:?}: p_tot {:.3} s, bound {bound:?}", plan.p_tot());
        assert!(bound.seconds.is_finite() && bound.seconds > 0.0);
        assert!(bound.seconds < plan.p_tot(), "{kind:?}: {bound:?}");
        // The plan's own rests are kept unchanged.
        let rest = plan_rest(&plan);
        assert!(
            (bound.dwell_seconds - rest).abs() < 1e-9,
            "{bound:?} vs {rest}"
        );
        assert!(bound.grid_points >= 1000);
    }
}

#[test]
fn peg_in_hole_rests_at_its_exact_stops() {
    // Above the hole, at its mouth, at the bottom and at the mouth on the way out: the plan's
    // four exact stops are the path's interior rests.
    let robot = Robot::reference();
    let plan = tasks::build(&robot, TaskKind::PegInHole, 1).unwrap().plan;
    let path = Path::from_plan(&plan, 500).unwrap();
    let interior = (1..path.len() - 1).filter(|&i| path.is_stop(i)).count();
    let stops = (1..plan.via.len()).filter(|&i| plan.is_stop(i)).count();
    // Each rest begins and ends at a grid point.
    assert_eq!((interior, stops), (8, 4));
}

/// The time the plan is at rest: on each zero-length segment i between its transitions
/// (τ_i − T_{i−1} − T_i) and over each transition between two of them (2·T_i).
fn plan_rest(plan: &octotwin_core::msg::Plan) -> f64 {
    let n = plan.via.len() - 1;
    let still = |i: usize| i == 0 || i > n || plan.displacement(i).iter().all(|d| *d == 0.0);
    let segments: f64 = (1..=n)
        .filter(|&i| still(i))
        .map(|i| plan.cruise_time(i))
        .sum();
    let transitions: f64 = (0..=n)
        .filter(|&i| still(i) && still(i + 1))
        .map(|i| 2.0 * plan.transition_times[i])
        .sum();
    segments + transitions
}

#[test]
fn dwells_keep_the_plan_time() {
    let robot = Robot::reference();
    let plan = tasks::build(&robot, TaskKind::Repeatability, 2)
        .unwrap()
        .plan;
    let limits = Limits::default();
    let bound = plan_bound(&robot, &plan, &limits, 800).unwrap();
    let want = plan_rest(&plan);
    assert!(want > 0.0);
    println!(
        "repeatability (2 cycles): p_tot {:.3} s, {bound:?}",
        plan.p_tot()
    );
    assert!(
        (bound.dwell_seconds - want).abs() < 1e-9,
        "{bound:?} vs {want}"
    );
    assert!(bound.seconds < plan.p_tot() && bound.moving_seconds > 0.0);
}

#[test]
fn the_timed_trajectory_follows_the_path_and_rests_at_both_ends() {
    let robot = Robot::reference();
    let model = RobotModel::new(&robot);
    let path = random_path(&robot, 7, 301);
    let profile = parameterize(&robot, &model, [0.0; 2], &path, &Limits::default()).unwrap();
    let samples = profile.sample_every(&path, 1e-3).unwrap();
    let (first, last) = (samples[0], samples[samples.len() - 1]);
    assert_eq!(last.t, profile.duration);
    for j in 0..JOINTS {
        assert!((first.q[j] - path.q(0)[j]).abs() < 1e-12 && first.qd[j] == 0.0);
        assert!((last.q[j] - path.q(path.len() - 1)[j]).abs() < 1e-9 && last.qd[j].abs() < 1e-9);
    }
    // At the grid times the trajectory is on the path's samples.
    for i in (0..path.len()).step_by(7) {
        let at = profile.sample(&path, profile.time[i]);
        for j in 0..JOINTS {
            assert!(
                (at.q[j] - path.q(i)[j]).abs() < 1e-9,
                "grid point {i} joint {j}"
            );
            assert!((at.qd[j] - path.dq(i)[j] * profile.sd[i]).abs() < 1e-6);
        }
    }
    // q̇ is the derivative of q (central differences over ±1 µs: s̈ jumps between intervals,
    // so q̈ is only piecewise continuous).
    let h = 1e-6;
    for w in samples.iter().skip(1).take(samples.len() - 2) {
        let (m, p) = (
            profile.sample(&path, w.t - h),
            profile.sample(&path, w.t + h),
        );
        for j in 0..JOINTS {
            let fd = (p.q[j] - m.q[j]) / (2.0 * h);
            assert!(
                (fd - w.qd[j]).abs() < 1e-3,
                "t = {} joint {j}: {fd} vs {}",
                w.t,
                w.qd[j]
            );
        }
    }
    assert!(profile.sample_every(&path, 0.0).is_err());
}
