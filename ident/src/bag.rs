//! A robot's MCAP bag as identification samples.
//!
//! `/joint_states` (`sensor_msgs/JointState`) gives, per message, the time (its stamp), the
//! positions, the velocities and the joint torques (efforts); the motor current is the
//! torque over the description's N·Kt. `/octotwin/setpoint` (`sensor_msgs/JointState`, as
//! the viewer records it), when present, gives the desired positions and velocities and as
//! efforts the commanded torques, so the current setpoints: a setpoint joins the state with
//! the same stamp (the state it answers), as a run's samples file pairs them, and each
//! stretch of states answered by setpoints is a run (a stretch shorter than the
//! identification's shortest run is left out and counted). Without setpoints the whole bag
//! is one run, the drive's response cannot be fitted and the measured current is fitted
//! itself ([`Bag::commands`]).
//!
//! A bag is refused, with the reason, when it is cut short or holds undecodable messages,
//! when its joint names are not the description's eight (in any order: they are put in the
//! description's), when a message lacks efforts or values, or when its stamps go back.

use std::path::Path;

use anyhow::{bail, ensure};
use octotwin_core::robot::joint_name;
use octotwin_core::samples::SampleRow;
use octotwin_core::{JOINTS, Robot};
use octotwin_rosmsg::bag::{TopicRead, read_topic};
use octotwin_rosmsg::msgs::JointState;
use octotwin_rosmsg::topics;

/// The runs of one bag.
#[derive(Clone, Debug, PartialEq)]
pub struct Bag {
    /// Each run's rows, one per `/joint_states` message, time from the run's first.
    pub runs: Vec<Vec<SampleRow>>,
    /// Whether the rows have their current setpoints (from `/octotwin/setpoint`).
    pub commands: bool,
    /// Stretches of commanded states left out as shorter than the shortest run.
    pub short_stretches: usize,
    /// Messages replaced by a later one with the same stamp (republished or reset states).
    pub repeated: usize,
}

/// Reads the bag at `path` for `robot`, with runs of at least `min_duration` s (see the
/// module docs).
pub fn read_bag(path: &Path, robot: &Robot, min_duration: f64) -> anyhow::Result<Bag> {
    let name = path.display();
    let states = checked(read_topic::<JointState>(path, topics::JOINT_STATES)?, path)?;
    // A bag of a robot alone has no setpoints: that is not an error.
    let setpoints = match read_topic::<JointState>(path, topics::SETPOINT) {
        Ok(read) => checked(read, path)?,
        Err(_) => Vec::new(),
    };
    let bag = samples(&states, &setpoints, robot, min_duration)
        .map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
    ensure!(
        !bag.runs.is_empty(),
        "{name}: no stretch of states with setpoints lasts {min_duration} s"
    );
    Ok(bag)
}

/// The messages of a whole, undamaged read.
fn checked(read: TopicRead<JointState>, path: &Path) -> anyhow::Result<Vec<JointState>> {
    if let Some(why) = read.truncated {
        bail!(
            "{}: cut short or damaged ({why}); a recorder that was killed leaves its last \
             chunks unfinished",
            path.display()
        );
    }
    ensure!(
        read.undecodable == 0,
        "{}: {} messages do not decode as sensor_msgs/JointState",
        path.display(),
        read.undecodable
    );
    Ok(read.messages.into_iter().map(|(_, m)| m).collect())
}

/// For each of the description's joints, its index in `names`.
fn joint_order(names: &[String]) -> Result<[usize; JOINTS], String> {
    if names.len() != JOINTS {
        return Err(format!(
            "{} joint names, the robot has {JOINTS} ({:?})",
            names.len(),
            names
        ));
    }
    let mut order = [0; JOINTS];
    for (j, slot) in order.iter_mut().enumerate() {
        let want = joint_name(j);
        *slot = names
            .iter()
            .position(|n| *n == want)
            .ok_or_else(|| format!("no joint `{want}` among {names:?}"))?;
    }
    Ok(order)
}

/// `field` of message `index` in the description's joint order.
fn ordered(
    values: &[f64],
    order: &[usize; JOINTS],
    field: &str,
    index: usize,
) -> Result<[f64; JOINTS], String> {
    if values.len() != JOINTS {
        return Err(format!(
            "message {index}: {} {field} values, {JOINTS} needed{}",
            values.len(),
            if field == "effort" {
                " (identification needs the joint torques)"
            } else {
                ""
            }
        ));
    }
    let v: [f64; JOINTS] = std::array::from_fn(|j| values[order[j]]);
    if v.iter().any(|x| !x.is_finite()) {
        return Err(format!("message {index}: a non-finite {field}"));
    }
    Ok(v)
}

/// The runs of joint states and (possibly no) setpoints, checked as the module docs say.
pub fn samples(
    states: &[JointState],
    setpoints: &[JointState],
    robot: &Robot,
    min_duration: f64,
) -> Result<Bag, String> {
    let first = states.first().ok_or("no /joint_states messages")?;
    let order = joint_order(&first.name)?;
    let per_amp: [f64; JOINTS] = std::array::from_fn(|j| robot.drives[j].torque_per_amp());
    let mut commands = std::collections::HashMap::new();
    for (i, sp) in setpoints.iter().enumerate() {
        let order = joint_order(&sp.name).map_err(|e| format!("setpoint {i}: {e}"))?;
        let at = |f: &[f64], name| ordered(f, &order, name, i);
        let row = (at(&sp.position, "position")?, at(&sp.velocity, "velocity")?);
        commands.insert(sp.header.stamp, (row, at(&sp.effort, "effort")?));
    }
    let mut rows = Vec::with_capacity(states.len());
    let mut repeated = 0;
    for (i, s) in states.iter().enumerate() {
        if i > 0 && s.header.stamp == states[i - 1].header.stamp {
            rows.pop(); // the later state of a step replaces the earlier
            repeated += 1;
        }
        if s.name != first.name {
            joint_order(&s.name).map_err(|e| format!("message {i}: {e}"))?;
            return Err(format!("message {i}: the joint names change order"));
        }
        if i > 0 && s.header.stamp < states[i - 1].header.stamp {
            return Err(format!(
                "message {i}: stamp {:.6} s does not follow {:.6} s (stamps must not go back)",
                s.header.stamp.as_secs(),
                states[i - 1].header.stamp.as_secs()
            ));
        }
        let torque = ordered(&s.effort, &order, "effort", i)?;
        let command = commands.get(&s.header.stamp);
        let ((q_des, qd_des), cmd) = command.copied().unwrap_or_default();
        let row = SampleRow {
            t: s.header.stamp.as_secs(),
            segment: 0,
            q_des,
            q: ordered(&s.position, &order, "position", i)?,
            qd_des,
            qd: ordered(&s.velocity, &order, "velocity", i)?,
            qdd_des: [0.0; JOINTS],
            current: std::array::from_fn(|j| torque[j] / per_amp[j]),
            current_cmd: std::array::from_fn(|j| cmd[j] / per_amp[j]),
            torque,
        };
        rows.push((row, command.is_some()));
    }
    if commands.is_empty() {
        let run = rows.into_iter().map(|(r, _)| r).collect();
        return Ok(Bag {
            runs: vec![from_zero(run)],
            commands: false,
            short_stretches: 0,
            repeated,
        });
    }
    let mut bag = Bag {
        runs: Vec::new(),
        commands: true,
        short_stretches: 0,
        repeated,
    };
    let stretches = rows.chunk_by(|a, b| a.1 == b.1).filter(|c| c[0].1);
    for stretch in stretches {
        let run: Vec<SampleRow> = stretch.iter().map(|(r, _)| *r).collect();
        if run[run.len() - 1].t - run[0].t >= min_duration {
            bag.runs.push(from_zero(run));
        } else {
            bag.short_stretches += 1;
        }
    }
    Ok(bag)
}

/// The rows with their time from the first one's.
fn from_zero(mut rows: Vec<SampleRow>) -> Vec<SampleRow> {
    let t0 = rows.first().map_or(0.0, |r| r.t);
    for r in &mut rows {
        r.t -= t0;
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use octotwin_rosmsg::bag::{BagWriter, TopicQos};
    use octotwin_rosmsg::msgs::{Header, Time};

    fn names() -> Vec<String> {
        (0..JOINTS).map(joint_name).collect()
    }

    fn state(k: u32) -> JointState {
        let x = f64::from(k) * 1e-3;
        JointState {
            header: Header {
                stamp: Time {
                    sec: 7,
                    nanosec: k * 1_000_000,
                },
                frame_id: String::new(),
            },
            name: names(),
            position: (0..JOINTS).map(|j| x * j as f64).collect(),
            velocity: vec![1.0; JOINTS],
            effort: (0..JOINTS).map(|j| j as f64 + x).collect(),
        }
    }

    fn states() -> Vec<JointState> {
        (0..100).map(state).collect()
    }

    fn refused(states: &[JointState], setpoints: &[JointState]) -> String {
        samples(states, setpoints, &Robot::reference(), 0.0).unwrap_err()
    }

    #[test]
    fn states_and_setpoints_become_rows_in_the_descriptions_joint_order() {
        let robot = Robot::reference();
        let mut shuffled = states();
        for s in &mut shuffled {
            s.name.swap(0, 5);
            s.position.swap(0, 5);
            s.velocity.swap(0, 5);
            s.effort.swap(0, 5);
        }
        // Setpoints answer states 10–59 and 70–74: one run, and a stretch too short.
        let setpoints: Vec<JointState> = (10..60).chain(70..75).map(state).collect();
        let bag = samples(&shuffled, &setpoints, &robot, 0.02).unwrap();
        assert!(bag.commands);
        assert_eq!((bag.runs.len(), bag.short_stretches), (1, 1));
        assert_eq!(bag.runs[0].len(), 50);
        let r = &bag.runs[0][30];
        assert!((r.t - 0.030).abs() < 1e-12);
        let want: [f64; 8] = state(40).position[..].try_into().unwrap();
        assert_eq!(r.q, want);
        let per_amp = robot.drives[5].torque_per_amp();
        assert!((r.current[5] - (5.0 + 0.040) / per_amp).abs() < 1e-15);
        assert_eq!(r.current_cmd, r.current);
        let alone = samples(&states(), &[], &robot, 0.0).unwrap();
        assert!(!alone.commands);
        assert_eq!(alone.runs[0].len(), 100);
        assert_eq!(alone.runs[0][0].current_cmd, [0.0; JOINTS]);
    }

    #[test]
    fn wrong_names_or_count_are_refused() {
        let mut bad = states();
        bad[0].name[3] = "left_9".into();
        assert!(refused(&bad, &[]).contains("no joint `left_4`"));
        let mut short = states();
        for s in &mut short {
            s.name.pop();
        }
        assert!(refused(&short, &[]).contains("7 joint names"));
        let mut changed = states();
        changed[50].name.swap(1, 2);
        assert!(refused(&changed, &[]).contains("message 50: the joint names change order"));
    }

    #[test]
    fn stamps_that_do_not_increase_are_refused() {
        let mut bad = states();
        bad.swap(10, 11);
        let why = refused(&bad, &[]);
        assert!(
            why.contains("message 11") && why.contains("must not go back"),
            "{why}"
        );
    }

    #[test]
    fn a_state_with_the_stamp_of_the_one_before_replaces_it() {
        let robot = Robot::reference();
        let once = samples(&states(), &[], &robot, 0.0).unwrap();
        let mut twice = states();
        twice.insert(20, twice[19].clone());
        let bag = samples(&twice, &[], &robot, 0.0).unwrap();
        assert_eq!(bag.repeated, 1);
        assert_eq!(bag.runs, once.runs);
        // A reset's new state at the same step replaces the one before it.
        let mut reset = states();
        let mut moved = reset[19].clone();
        moved.position[0] += 0.5;
        reset.insert(20, moved.clone());
        let bag = samples(&reset, &[], &robot, 0.0).unwrap();
        assert_eq!((bag.repeated, bag.runs[0].len()), (1, once.runs[0].len()));
        assert_eq!(bag.runs[0][19].q[0], moved.position[0]);
    }

    #[test]
    fn missing_efforts_or_non_finite_values_are_refused() {
        let mut bad = states();
        bad[30].effort.clear();
        let why = refused(&bad, &[]);
        assert!(
            why.contains("message 30: 0 effort values") && why.contains("torques"),
            "{why}"
        );
        let mut nan = states();
        nan[2].velocity[1] = f64::NAN;
        assert!(refused(&nan, &[]).contains("non-finite velocity"));
        assert!(refused(&[], &[]).contains("no /joint_states"));
    }

    #[test]
    fn a_truncated_bag_is_refused_with_the_reason() {
        let dir = std::env::temp_dir().join(format!("octotwin-ident-bag-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("whole.mcap");
        let mut bag = BagWriter::create(&path).unwrap();
        let qos = TopicQos {
            depth: 10,
            transient_local: false,
        };
        let js = bag
            .ros_channel::<JointState>(topics::JOINT_STATES, qos)
            .unwrap();
        for (k, s) in states().iter().enumerate() {
            bag.write_ros(js, k as u64, s).unwrap();
        }
        bag.finish().unwrap();
        let robot = Robot::reference();
        assert_eq!(read_bag(&path, &robot, 0.0).unwrap().runs[0].len(), 100);
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() - 30]).unwrap();
        let why = format!("{:#}", read_bag(&cut, &robot, 0.0).unwrap_err());
        assert!(why.contains("cut.mcap: cut short"), "{why}");
    }
}
