//! The optimiser's journal: JSON lines, a header then one line per iteration (plan and
//! record), each flushed to disk before the next plan is sent. `--resume` replays it through
//! the same [`Tuner`](crate::tuner::Tuner), so it continues without losing or repeating an
//! iteration.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::Path;

use anyhow::{Context, ensure};
use octotwin::msg::{Plan, RunRecord};
use serde::{Deserialize, Serialize};

use crate::tuner::Settings;

/// One line of the journal.
#[allow(clippy::large_enum_variant)] // one value per line read or written, never stored en masse
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Line {
    /// First line: what is being optimised and how.
    Header {
        /// Search settings.
        settings: Settings,
        /// The safe starting plan.
        start: Plan,
    },
    /// A finished run.
    Iteration {
        /// 1-based run count.
        run: u32,
        /// The plan that ran.
        plan: Plan,
        /// Its record.
        record: RunRecord,
    },
}

/// A journal read back for `--resume`.
pub struct Resumed {
    /// The journal, open for appending.
    pub journal: Journal,
    /// The settings of its header.
    pub settings: Settings,
    /// The starting plan of its header.
    pub start: Plan,
    /// The iterations done: plan and record.
    pub done: Vec<(Plan, RunRecord)>,
}

/// An open journal.
pub struct Journal {
    file: File,
}

impl Journal {
    /// Starts a new journal at `path` (replacing any old one) with its header.
    pub fn create(path: &Path, settings: &Settings, start: &Plan) -> anyhow::Result<Journal> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut journal = Journal { file };
        journal.append(&Line::Header {
            settings: settings.clone(),
            start: start.clone(),
        })?;
        Ok(journal)
    }

    /// Reads an existing journal: its header and iterations; opens it for appending.
    pub fn resume(path: &Path) -> anyhow::Result<Resumed> {
        let reader = BufReader::new(
            File::open(path).with_context(|| format!("opening {}", path.display()))?,
        );
        let mut lines = Vec::new();
        for (n, line) in reader.lines().enumerate() {
            let line = line?;
            if line.trim().is_empty() {
                continue;
            }
            match serde_json::from_str::<Line>(&line) {
                Ok(l) => lines.push(l),
                // A crash mid-write leaves at most a torn last line: drop it.
                Err(e) => tracing::warn!(
                    "{}:{}: ignoring unreadable line ({e})",
                    path.display(),
                    n + 1
                ),
            }
        }
        let mut lines = lines.into_iter();
        let Some(Line::Header { settings, start }) = lines.next() else {
            anyhow::bail!("{} does not start with a header", path.display());
        };
        let mut done = Vec::new();
        for line in lines {
            let Line::Iteration { run, plan, record } = line else {
                anyhow::bail!("{}: a second header", path.display());
            };
            ensure!(
                run as usize == done.len() + 1,
                "{}: iteration {run} out of order",
                path.display()
            );
            done.push((plan, record));
        }
        let file = OpenOptions::new().append(true).open(path)?;
        Ok(Resumed {
            journal: Journal { file },
            settings,
            start,
            done,
        })
    }

    /// Appends one line and forces it to disk.
    pub fn append(&mut self, line: &Line) -> anyhow::Result<()> {
        let mut text = serde_json::to_string(line)?;
        text.push('\n');
        self.file.write_all(text.as_bytes())?;
        self.file.sync_data()?;
        Ok(())
    }
}
