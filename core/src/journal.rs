//! The optimiser's journal format (JSON lines: a header, then one line per iteration), shared
//! by the optimiser, which writes and resumes it, and by `octotwin report`, which reads it.
//! The header's settings are the optimiser's own type; a reader that does not know it takes
//! them as `serde_json::Value`.

use std::io::BufRead as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::msg::{Plan, RunRecord};

/// One line of the journal; `S` is the optimiser's settings type.
#[allow(clippy::large_enum_variant)] // one value per line read or written, never stored en masse
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Line<S> {
    /// First line: what is being optimised and how.
    Header {
        /// Search settings.
        settings: S,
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

/// A journal read leniently: the lines that parsed, and one message per line that did not.
#[derive(Clone, Debug)]
pub struct ReadJournal<S> {
    /// The lines that parsed, in file order.
    pub lines: Vec<Line<S>>,
    /// `FILE:LINE: …` for every line that did not parse (a crash mid-write leaves at most a
    /// torn last line).
    pub problems: Vec<String>,
}

/// Reads the journal at `path`, skipping (and reporting) lines that do not parse. Only a
/// file that cannot be opened or read is an error.
pub fn read<S: serde::de::DeserializeOwned>(path: &Path) -> std::io::Result<ReadJournal<S>> {
    let reader = std::io::BufReader::new(std::fs::File::open(path)?);
    let mut read = ReadJournal {
        lines: Vec::new(),
        problems: Vec::new(),
    };
    // Bytes, not text: a garbled line need not even be UTF-8.
    for (n, line) in reader.split(b'\n').enumerate() {
        let line = line?;
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        match serde_json::from_slice::<Line<S>>(&line) {
            Ok(l) => read.lines.push(l),
            Err(e) => read.problems.push(format!(
                "{}:{}: line does not parse ({e})",
                path.display(),
                n + 1
            )),
        }
    }
    Ok(read)
}
