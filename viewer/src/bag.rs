//! The viewer's MCAP recorder (`--save-mcap FILE`): the cell as a ROS 2 bag that Foxglove,
//! PlotJuggler, `ros2 bag` and rerun open.
//!
//! The ROS 2 bridge's topics and messages, CDR with `ros2msg` schemas:
//! - `/joint_states` (`sensor_msgs/JointState`): every twin state, positions, velocities and
//!   joint torques as efforts, stamped with the twin's time;
//! - `/tf` (`tf2_msgs/TFMessage`): every link frame and both TCPs, at [`TF_RATE`] of the
//!   twin's time (the frames follow from `/joint_states`; at 1 kHz they would be most of
//!   the file);
//! - `/robot_description` (`std_msgs/String`, transient local): the URDF, once at the start;
//! - `/octotwin/setpoint` (`sensor_msgs/JointState`): the controller's desired positions and
//!   velocities, and as efforts the commanded joint torques N·Kt·i* (the current setpoints
//!   through the drive table), stamped with the time of the state they answer;
//! - `/octotwin/alarms` (`std_msgs/String`): each shadow alarm as its octotwin JSON, as the
//!   bridge publishes it.
//!
//! And octotwin's own messages where no ROS type fits, as JSON with the JSON Schemas of
//! docs/schemas: `/octotwin/active_plan` (`Plan`), `/octotwin/run_record` (`RunRecord`),
//! `/octotwin/optimizer_status` (`OptimizerStatus`).

use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use octotwin_core::msg::{JointState, OptimizerStatus, Plan, RunRecord, Setpoint, ShadowAlarm};
use octotwin_core::robot::joint_name;
use octotwin_core::{JOINTS, Message, Robot};
/// What each topic of a recording holds (the bench's size row reads it).
pub use octotwin_rosmsg::bag::topic_sizes;
use octotwin_rosmsg::bag::{BagWriter, Channel, TopicQos};
use octotwin_rosmsg::convert::{Converter, Decimator};
use octotwin_rosmsg::msgs::{self, Header, StringMsg, TfMessage, Time};
use octotwin_rosmsg::topics;

/// Rate of `/tf` in the recording, Hz of the twin's time.
pub const TF_RATE: f64 = 50.0;

/// The MCAP file being recorded.
pub struct McapRecorder {
    bag: BagWriter,
    converter: Converter,
    tf_rate: Decimator,
    /// N·Kt per joint: current setpoint → commanded joint torque.
    torque_per_amp: [f64; JOINTS],
    names: Vec<String>,
    last_step: Option<u64>,
    channels: Channels,
    /// `/joint_states` messages written.
    pub joint_states: u64,
}

struct Channels {
    joint_states: Channel,
    tf: Channel,
    setpoint: Channel,
    alarms: Channel,
    plan: Channel,
    record: Channel,
    optimizer: Channel,
}

/// The recorder's receive time: ns since the UNIX epoch.
fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// The JSON Schema of message kind `T` (the one docs/schemas commits).
fn schema_of<T: Message>() -> anyhow::Result<serde_json::Value> {
    octotwin_core::msg::json_schemas()
        .into_iter()
        .find(|(kind, _)| *kind == T::KIND)
        .map(|(_, schema)| schema)
        .ok_or_else(|| anyhow::anyhow!("no JSON Schema for {}", T::KIND))
}

impl McapRecorder {
    /// Creates `path` for `robot`, described by the URDF text `urdf`, and writes its
    /// channels and `/robot_description`.
    pub fn create(path: &Path, robot: &Robot, urdf: &str) -> anyhow::Result<McapRecorder> {
        let converter = Converter::new(robot.clone(), urdf)?;
        let mut bag = BagWriter::create(path)?;
        let qos = |depth| TopicQos {
            depth,
            transient_local: false,
        };
        let description = bag.ros_channel::<StringMsg>(
            topics::ROBOT_DESCRIPTION,
            TopicQos {
                depth: 1,
                transient_local: true,
            },
        )?;
        let channels = Channels {
            joint_states: bag.ros_channel::<msgs::JointState>(topics::JOINT_STATES, qos(10))?,
            tf: bag.ros_channel::<TfMessage>(topics::TF, qos(100))?,
            setpoint: bag.ros_channel::<msgs::JointState>(topics::SETPOINT, qos(10))?,
            alarms: bag.ros_channel::<StringMsg>(topics::ALARMS, qos(10))?,
            plan: bag.json_channel(topics::ACTIVE_PLAN, Plan::KIND, &schema_of::<Plan>()?)?,
            record: bag.json_channel(
                topics::RUN_RECORD,
                RunRecord::KIND,
                &schema_of::<RunRecord>()?,
            )?,
            optimizer: bag.json_channel(
                topics::OPTIMIZER_STATUS,
                OptimizerStatus::KIND,
                &schema_of::<OptimizerStatus>()?,
            )?,
        };
        let urdf = StringMsg { data: urdf.into() };
        bag.write_ros(description, now_ns(), &urdf)?;
        Ok(McapRecorder {
            bag,
            converter,
            tf_rate: Decimator::new(Some(TF_RATE)),
            torque_per_amp: std::array::from_fn(|j| robot.drives[j].torque_per_amp()),
            names: (0..JOINTS).map(joint_name).collect(),
            last_step: None,
            channels,
            joint_states: 0,
        })
    }

    /// A twin state: `/joint_states`, and `/tf` at [`TF_RATE`]. A republished state (the same
    /// step) is written once; one whose time ROS cannot stamp is skipped.
    pub fn state(&mut self, s: &JointState) -> anyhow::Result<()> {
        if self.last_step == Some(s.step) {
            return Ok(());
        }
        self.last_step = Some(s.step);
        let Some(js) = self.converter.joint_state(s) else {
            return Ok(());
        };
        let now = now_ns();
        self.bag.write_ros(self.channels.joint_states, now, &js)?;
        self.joint_states += 1;
        if self.tf_rate.admit(s.sim_time)
            && let Some(tf) = self.converter.tf(s)
        {
            self.bag.write_ros(self.channels.tf, now, &tf)?;
        }
        Ok(())
    }

    /// A setpoint as `sensor_msgs/JointState` on `/octotwin/setpoint`, stamped `step·period`
    /// (the time of the state it answers).
    pub fn setpoint(&mut self, sp: &Setpoint, period: f64) -> anyhow::Result<()> {
        let Some(stamp) = Time::from_secs(sp.step as f64 * period) else {
            return Ok(());
        };
        let js = msgs::JointState {
            header: Header {
                stamp,
                frame_id: String::new(),
            },
            name: self.names.clone(),
            position: sp.q.to_vec(),
            velocity: sp.qd.to_vec(),
            effort: (0..JOINTS)
                .map(|j| self.torque_per_amp[j] * sp.current[j])
                .collect(),
        };
        self.bag.write_ros(self.channels.setpoint, now_ns(), &js)
    }

    /// A shadow alarm on `/octotwin/alarms`, its JSON in a `std_msgs/String`.
    pub fn alarm(&mut self, a: &ShadowAlarm) -> anyhow::Result<()> {
        let data = String::from_utf8_lossy(&a.encode()).into_owned();
        self.bag
            .write_ros(self.channels.alarms, now_ns(), &StringMsg { data })
    }

    /// The plan being executed, as JSON.
    pub fn plan(&mut self, p: &Plan) -> anyhow::Result<()> {
        self.bag.write(self.channels.plan, now_ns(), &p.encode())
    }

    /// A run record, as JSON.
    pub fn record(&mut self, r: &RunRecord) -> anyhow::Result<()> {
        self.bag.write(self.channels.record, now_ns(), &r.encode())
    }

    /// An optimiser status, as JSON.
    pub fn optimizer(&mut self, s: &OptimizerStatus) -> anyhow::Result<()> {
        self.bag
            .write(self.channels.optimizer, now_ns(), &s.encode())
    }

    /// Finishes the file: last chunk, summary, footer, synced to disk.
    pub fn finish(self) -> anyhow::Result<()> {
        self.bag.finish()
    }
}
