//! Plan evaluations spread over workers (optimiser → `octotwin-optimizer worker` and back):
//! one plan on one plant, run by an embedded cell, answered with its run record.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{Plan, RunRecord};
use crate::codec::Message;

/// A plan to run on one plant, to a worker's `worker/{id}/eval` queryable. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EvalRequest {
    /// Schema version.
    pub schema: u16,
    /// The asker's number of this evaluation, echoed in the reply.
    pub job: u64,
    /// The plan, as sent to a controller.
    pub plan: Plan,
    /// The plant the plan runs on: how it differs from the robot's description, in the
    /// fields of the twin's perturbation file (`octotwin-twin --perturb`), as a JSON object;
    /// `{}` is the nominal plant. Its scales are final: a `random` draw in it only records
    /// how they were drawn. The worker refuses a plant that does not read, naming the field.
    pub plant: serde_json::Value,
}

wire_message!(EvalRequest, Json, version 1, oldest 1, check);

impl EvalRequest {
    fn check(&self) -> Result<(), String> {
        if !self.plant.is_object() {
            return Err(format!(
                "the plant must be a JSON object, got {}",
                self.plant
            ));
        }
        self.plan.check()
    }
}

/// A worker's answer to an [`EvalRequest`]: the run's record, or why nothing ran. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EvalReply {
    /// Schema version.
    pub schema: u16,
    /// The request's `job`.
    pub job: u64,
    /// The record of the run, as the embedded cell's controller wrote it.
    #[serde(default)]
    pub record: Option<RunRecord>,
    /// Why nothing ran: the controller refused the plan, or the plant does not read (the
    /// same request is refused by every worker, so it is not sent again).
    #[serde(default)]
    pub refused: Option<String>,
}

wire_message!(EvalReply, Json, version 1, oldest 1, check);

impl EvalReply {
    fn check(&self) -> Result<(), String> {
        match (&self.record, &self.refused) {
            (Some(record), None)
                if (RunRecord::OLDEST..=RunRecord::VERSION).contains(&record.schema) =>
            {
                Ok(())
            }
            (Some(record), None) => Err(format!(
                "the record has schema version {}, outside this build's {}..={}",
                record.schema,
                RunRecord::OLDEST,
                RunRecord::VERSION
            )),
            (None, Some(_)) => Ok(()),
            _ => Err("an evaluation reply carries either a record or a refusal".into()),
        }
    }
}
