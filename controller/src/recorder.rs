//! The run recorder: writes each finished run's record (JSON) and samples (CSV) to the
//! runs directory, then publishes the record and the controller's status.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Sender};

use octotwin_core::msg::{ControllerEvent, ControllerStatus, RunOutcome, RunRecord};
use octotwin_core::{Keys, Message};
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use crate::lifecycle::Finished;

/// File stem of the record and samples of run `id` in `dir`: `run-000042`, or when that
/// record exists (the optimiser runs an aborted plan again under its id) `run-000042.2`,
/// `.3`, …, so that no record on disk is ever overwritten.
fn record_stem(dir: &Path, id: u64) -> String {
    let base = format!("run-{id:06}");
    std::iter::once(base.clone())
        .chain((2..).map(|k| format!("{base}.{k}")))
        .find(|stem| {
            !dir.join(format!("{stem}.json")).exists() && !dir.join(format!("{stem}.csv")).exists()
        })
        .unwrap_or(base) // unreachable: the candidates never end
}

/// Writes finished runs' records (JSON) and samples (CSV), then publishes the record and the
/// controller status. It runs on a thread of its own under the normal scheduling policy: a
/// run's files take tens of milliseconds, which on the thread that ends the run (Zenoh's
/// callback in lockstep, the loop thread in real time, perhaps under SCHED_FIFO and pinned
/// to the twin's CPU) would stall the cell.
pub(crate) struct RecordWriter {
    pub(crate) session: Session,
    pub(crate) keys: Keys,
    pub(crate) runs_dir: PathBuf,
}

impl RecordWriter {
    /// Starts the recorder thread; it ends when the sender is dropped and every run sent
    /// before is written.
    pub(crate) fn spawn(self) -> std::io::Result<(Sender<Finished>, std::thread::JoinHandle<()>)> {
        let (tx, rx) = mpsc::channel::<Finished>();
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                octotwin_core::realtime::leave_realtime();
                for finished in rx {
                    self.write(finished);
                }
            })?;
        Ok((tx, handle))
    }

    pub(crate) fn write(&self, f: Finished) {
        let mut record = f.record();
        let dir = &self.runs_dir;
        let stem = record_stem(dir, record.run_id);
        let csv = dir.join(format!("{stem}.csv"));
        match f.run.write_samples(&csv) {
            Ok(()) => record.samples_file = Some(csv.display().to_string()),
            Err(e) => tracing::error!("writing samples of run {}: {e}", record.run_id),
        }
        let bytes = record.encode();
        let json = dir.join(format!("{stem}.json"));
        if let Err(e) = std::fs::write(&json, &bytes) {
            tracing::error!("writing {}: {e}", json.display());
        }
        tracing::info!(
            run = record.run_id,
            outcome = ?record.outcome,
            p_tot = record.planned_p_tot,
            current_ratio = record.worst_current_ratio,
            velocity_ratio = record.worst_velocity_ratio,
            "run finished"
        );
        let put = self
            .session
            .put(self.keys.run_record(record.run_id), bytes)
            .encoding(RunRecord::encoding())
            // A record spans many batches: wait for room rather than drop one of them.
            .congestion_control(CongestionControl::Block)
            .wait();
        if let Err(e) = put {
            tracing::error!("publishing record: {e}");
        }
        let event = match f.outcome {
            RunOutcome::Completed => ControllerEvent::Completed,
            RunOutcome::Tripped => ControllerEvent::Tripped,
            RunOutcome::Aborted => ControllerEvent::Aborted,
        };
        let detail = f
            .reason
            .or_else(|| record.trip.as_ref().map(|t| format!("{t:?}")));
        let status = ControllerStatus {
            schema: ControllerStatus::VERSION,
            run_id: record.run_id,
            event,
            detail,
        };
        octotwin_core::session::publish(&self.session, &self.keys.controller_status(), &status);
    }
}
