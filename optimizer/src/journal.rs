//! The optimiser's journal: JSON lines, a header then one line per iteration (plan and
//! record), each flushed to disk before the next plan is sent. `--resume` replays it through
//! the same [`Tuner`](crate::tuner::Tuner), so it continues without losing or repeating an
//! iteration.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::Path;

use anyhow::{Context, ensure};
use octotwin_core::msg::{Plan, RunRecord};

use crate::tuner::Settings;

/// One line of the journal (the shared format with this optimiser's settings).
pub type Line = octotwin_core::journal::Line<Settings>;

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
        let read = octotwin_core::journal::read::<Settings>(path)
            .with_context(|| format!("opening {}", path.display()))?;
        // A crash mid-write leaves at most a torn last line: drop it.
        for problem in &read.problems {
            tracing::warn!("ignoring {problem}");
        }
        let lines = read.lines;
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
