//! Key expressions of the octotwin key space, built from the cell name.
//! Every component gets its keys from here; no key string is written anywhere else.

use anyhow::ensure;

/// The components of a cell, as they appear in `info` and liveliness keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Component {
    /// The plant twin (`octotwin-twin`).
    Twin,
    /// Trajectory generator and joint controllers (`octotwin-controller`).
    Controller,
    /// Minimum-time optimiser (`octotwin-optimizer`).
    Optimizer,
    /// Rerun bridge (`octotwin-viewer`).
    Viewer,
    /// The launcher and its one-shot commands (`octotwin`).
    Launcher,
    /// The shadow twin that follows a live robot (`octotwin-twin --shadow`).
    Shadow,
    /// The ROS 2 bridge (`octotwin-ros2`): the cell on rmw_zenoh.
    Ros2,
    /// An evaluation worker (`octotwin-optimizer worker`): plans run on embedded cells for
    /// the optimisers of the cell; a cell may have many, each with its own id.
    Worker,
}

impl Component {
    /// Every component, in a fixed order (used for default loopback ports).
    pub const ALL: [Component; 8] = [
        Component::Twin,
        Component::Controller,
        Component::Optimizer,
        Component::Viewer,
        Component::Launcher,
        Component::Shadow,
        Component::Ros2,
        Component::Worker,
    ];

    /// Lower-case name: `twin`, `controller`, …
    pub fn name(self) -> &'static str {
        match self {
            Component::Twin => "twin",
            Component::Controller => "controller",
            Component::Optimizer => "optimizer",
            Component::Viewer => "viewer",
            Component::Launcher => "launcher",
            Component::Shadow => "shadow",
            Component::Ros2 => "ros2",
            Component::Worker => "worker",
        }
    }
}

/// Whether `name` is a single, non-wildcard key chunk (cell names, worker ids).
pub fn valid_chunk(name: &str) -> bool {
    !name.is_empty()
        && !name.contains(['/', '*', '$', '?', '#', ' '])
        && name.chars().all(|c| c.is_ascii_graphic())
}

/// Default cell name.
pub const DEFAULT_CELL: &str = "cell1";

/// The keys of one cell: `octotwin/{cell}/…`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    /// Keys of cell `cell`; the name must be a single, non-wildcard key chunk.
    pub fn new(cell: &str) -> anyhow::Result<Keys> {
        ensure!(
            valid_chunk(cell),
            "cell name `{cell}` must be a non-empty key chunk without / * $ ? # or spaces"
        );
        Ok(Keys {
            prefix: format!("octotwin/{cell}"),
        })
    }

    /// `octotwin/{cell}`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn key(&self, suffix: &str) -> String {
        format!("{}/{suffix}", self.prefix)
    }

    /// Twin → controller, viewer: [`crate::msg::JointState`] every control period.
    pub fn twin_state(&self) -> String {
        self.key("twin/state")
    }

    /// Twin → observers (viewer, recorders): [`crate::msg::StateBatch`], the states of
    /// [`Keys::twin_state`] gathered.
    pub fn twin_states(&self) -> String {
        self.key("twin/states")
    }

    /// Controller → twin: [`crate::msg::JointCommand`] every control period.
    pub fn command(&self) -> String {
        self.key("controller/command")
    }

    /// Controller → viewer: [`crate::msg::Setpoint`] every control period.
    pub fn setpoint(&self) -> String {
        self.key("controller/setpoint")
    }

    /// Controller → observers: [`crate::msg::SetpointBatch`], the setpoints of
    /// [`Keys::setpoint`] gathered.
    pub fn setpoints(&self) -> String {
        self.key("controller/setpoints")
    }

    /// Optimiser/user → controller: plans.
    pub fn plan(&self) -> String {
        self.key("plan")
    }

    /// Controller → optimiser, viewer: the record of run `id`.
    pub fn run_record(&self, id: u64) -> String {
        self.key(&format!("run/{id}/record"))
    }

    /// All run records of the cell.
    pub fn run_records(&self) -> String {
        self.key("run/*/record")
    }

    /// Controller → viewer: the plan it is executing (plans arrive as queries, which only
    /// the controller sees).
    pub fn active_plan(&self) -> String {
        self.key("controller/active_plan")
    }

    /// Controller → anyone: plan accepted/rejected, run started/ended.
    pub fn controller_status(&self) -> String {
        self.key("controller/status")
    }

    /// Queryable of the controller: [`crate::msg::StopRequest`] → [`crate::msg::StopReply`],
    /// stops the run in progress.
    pub fn controller_stop(&self) -> String {
        self.key("controller/stop")
    }

    /// Anyone → controller: [`crate::msg::StreamSetpoint`], streamed position targets.
    pub fn controller_stream(&self) -> String {
        self.key("controller/stream")
    }

    /// Optimiser → viewer: progress per iteration.
    pub fn optimizer_status(&self) -> String {
        self.key("optimizer/status")
    }

    /// Shadow → viewer, anyone: [`crate::msg::ShadowResidual`] every period it follows.
    pub fn shadow_residual(&self) -> String {
        self.key("shadow/residual")
    }

    /// Shadow → controller, viewer, anyone: [`crate::msg::ShadowAlarm`] when the robot
    /// diverges from its model.
    pub fn shadow_alarm(&self) -> String {
        self.key("shadow/alarm")
    }

    /// Queryable of the twin (simulation only): reset to a rest state.
    pub fn twin_reset(&self) -> String {
        self.key("twin/reset")
    }

    /// Queryable of one component: version, config, robot description.
    pub fn info(&self, component: Component) -> String {
        self.key(&format!("{}/info", component.name()))
    }

    /// Liveliness token of one component.
    pub fn alive(&self, component: Component) -> String {
        self.key(&format!("alive/{}", component.name()))
    }

    /// Liveliness token of the evaluation worker `id` (a cell has any number of workers,
    /// so each token has its own key below `alive/worker`).
    pub fn worker_alive(&self, id: &str) -> String {
        self.key(&format!("alive/worker/{id}"))
    }

    /// The liveliness tokens of every worker of the cell.
    pub fn workers_alive(&self) -> String {
        self.key("alive/worker/*")
    }

    /// The worker id a worker token's key names (the inverse of [`Keys::worker_alive`]).
    pub fn worker_of_token<'k>(&self, key: &'k str) -> Option<&'k str> {
        let id = key.strip_prefix(&self.key("alive/worker/"))?;
        valid_chunk(id).then_some(id)
    }

    /// Queryable of the evaluation worker `id`: [`crate::msg::EvalRequest`] →
    /// [`crate::msg::EvalReply`].
    pub fn worker_eval(&self, id: &str) -> String {
        self.key(&format!("worker/{id}/eval"))
    }

    /// `octotwin bench`: ping and pong of the bare Zenoh round trip.
    pub fn bench(&self, leg: &str) -> String {
        self.key(&format!("bench/{leg}"))
    }

    /// Every key of the cell (for the viewer).
    pub fn all(&self) -> String {
        self.key("**")
    }

    /// Liveliness tokens of every component of the cell.
    pub fn alive_all(&self) -> String {
        self.key("alive/*")
    }

    /// The keys of every cell at once (`octotwin/*/…`), for watching a whole fleet: each of
    /// its keys is a key expression to subscribe to or query, never one to publish on.
    pub fn every_cell() -> Keys {
        Keys {
            prefix: "octotwin/*".into(),
        }
    }

    /// The cell a concrete key belongs to (`octotwin/{cell}/…`), and that cell's keys; `None`
    /// for a key outside the key space or naming no valid cell.
    pub fn of_key(key: &str) -> Option<(&str, Keys)> {
        let cell = key.strip_prefix("octotwin/")?.split('/').next()?;
        Keys::new(cell).ok().map(|keys| (cell, keys))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_design_table() {
        let k = Keys::new("cell7").unwrap();
        assert_eq!(k.twin_state(), "octotwin/cell7/twin/state");
        assert_eq!(k.twin_states(), "octotwin/cell7/twin/states");
        assert_eq!(k.setpoints(), "octotwin/cell7/controller/setpoints");
        assert_eq!(k.command(), "octotwin/cell7/controller/command");
        assert_eq!(k.run_record(12), "octotwin/cell7/run/12/record");
        assert_eq!(k.info(Component::Twin), "octotwin/cell7/twin/info");
        assert_eq!(
            k.alive(Component::Optimizer),
            "octotwin/cell7/alive/optimizer"
        );
        for bad in ["", "a/b", "*", "c d", "x$"] {
            assert!(Keys::new(bad).is_err(), "{bad:?} accepted");
        }
        assert_eq!(k.worker_alive("w1"), "octotwin/cell7/alive/worker/w1");
        assert_eq!(k.worker_of_token(&k.worker_alive("w1")), Some("w1"));
        assert_eq!(k.worker_of_token("octotwin/cell8/alive/worker/w1"), None);
        assert_eq!(k.worker_eval("w1"), "octotwin/cell7/worker/w1/eval");
        let every = Keys::every_cell();
        assert_eq!(every.alive_all(), "octotwin/*/alive/*");
        assert_eq!(every.run_records(), "octotwin/*/run/*/record");
        let (cell, keys) = Keys::of_key("octotwin/cell7/alive/twin").unwrap();
        assert_eq!((cell, keys), ("cell7", k));
        for bad in [
            "octotwin/*/alive/twin",
            "other/cell7/twin/state",
            "octotwin",
        ] {
            assert!(Keys::of_key(bad).is_none(), "{bad:?} accepted");
        }
    }
}
