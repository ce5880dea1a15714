//! The per-period samples of a run as the controller writes them to `runs/run-N.csv`, and
//! read back: one typed row, one header, one writer and one reader, so no other place parses
//! the file by column name.

use std::io::{BufRead, Write};
use std::path::Path;

use crate::JOINTS;
use crate::robot::JointVec;

/// The eight-column groups after `t` and `segment`, in file order (each `name1..name8`).
pub const GROUPS: [&str; 8] = [
    "q_des",
    "q",
    "qd_des",
    "qd",
    "qdd_des",
    "current",
    "current_cmd",
    "torque",
];

/// Values per line: `t`, `segment`, then eight per group.
const COLUMNS: usize = 2 + GROUPS.len() * JOINTS;

/// One control period of a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleRow {
    /// Time since the start of the run, s.
    pub t: f64,
    /// Segment of the trajectory (see `Setpoint::segment`).
    pub segment: usize,
    /// Desired position, rad.
    pub q_des: JointVec,
    /// Measured position, rad.
    pub q: JointVec,
    /// Desired velocity, rad/s.
    pub qd_des: JointVec,
    /// Measured velocity, rad/s.
    pub qd: JointVec,
    /// Desired acceleration, rad/s².
    pub qdd_des: JointVec,
    /// Measured motor current, A.
    pub current: JointVec,
    /// Current setpoint sent to the drive, A.
    pub current_cmd: JointVec,
    /// Joint torque N·Kt·i, N·m.
    pub torque: JointVec,
}

impl SampleRow {
    /// The header line (without newline): `t,segment,q_des1,…,torque8`.
    pub fn header() -> String {
        let mut cols = vec!["t".to_string(), "segment".to_string()];
        for g in GROUPS {
            cols.extend((1..=JOINTS).map(|j| format!("{g}{j}")));
        }
        cols.join(",")
    }

    /// Whether every value of the row is finite (the parser reads `NaN` and `inf` as
    /// numbers; readers that compute with the rows refuse them).
    pub fn is_finite(&self) -> bool {
        self.t.is_finite()
            && self
                .groups()
                .iter()
                .all(|g| g.iter().all(|x| x.is_finite()))
    }

    fn groups(&self) -> [&JointVec; 8] {
        [
            &self.q_des,
            &self.q,
            &self.qd_des,
            &self.qd,
            &self.qdd_des,
            &self.current,
            &self.current_cmd,
            &self.torque,
        ]
    }

    /// Writes the row as one CSV line (shortest round-trip decimal for every value).
    pub fn write(&self, out: &mut impl Write) -> std::io::Result<()> {
        write!(out, "{},{}", self.t, self.segment)?;
        for group in self.groups() {
            for x in group {
                write!(out, ",{x}")?;
            }
        }
        writeln!(out)
    }

    /// Parses one CSV line written by [`SampleRow::write`].
    pub fn parse(line: &str) -> Result<SampleRow, String> {
        let fields: Vec<&str> = line.trim_end().split(',').collect();
        if fields.len() != COLUMNS {
            return Err(format!("{} values, expected {COLUMNS}", fields.len()));
        }
        let number = |k: usize| {
            fields[k]
                .parse::<f64>()
                .map_err(|e| format!("column {} ({:?}): {e}", k + 1, fields[k]))
        };
        let segment = fields[1]
            .parse::<usize>()
            .map_err(|e| format!("column 2 ({:?}): {e}", fields[1]))?;
        let mut groups = [[0.0; JOINTS]; 8];
        for (g, values) in groups.iter_mut().enumerate() {
            for (j, v) in values.iter_mut().enumerate() {
                *v = number(2 + g * JOINTS + j)?;
            }
        }
        let [q_des, q, qd_des, qd, qdd_des, current, current_cmd, torque] = groups;
        Ok(SampleRow {
            t: number(0)?,
            segment,
            q_des,
            q,
            qd_des,
            qd,
            qdd_des,
            current,
            current_cmd,
            torque,
        })
    }
}

/// Writes `rows` with their header to `path`.
pub fn write_csv(path: &Path, rows: impl IntoIterator<Item = SampleRow>) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(out, "{}", SampleRow::header())?;
    for row in rows {
        row.write(&mut out)?;
    }
    out.flush()
}

/// A samples file read back: the rows up to the first that does not parse, and why reading
/// stopped there, if it did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReadSamples {
    /// The rows read.
    pub rows: Vec<SampleRow>,
    /// What was wrong with the file, if anything (with its line number).
    pub problem: Option<String>,
}

/// Reads a samples file. A missing or unreadable file is an error; a wrong header or a bad
/// line ends the reading with a [`ReadSamples::problem`] and keeps the rows before it.
pub fn read_csv(path: &Path) -> std::io::Result<ReadSamples> {
    let reader = std::io::BufReader::new(std::fs::File::open(path)?);
    let mut read = ReadSamples::default();
    for (n, line) in reader.lines().enumerate() {
        let line = match line {
            Ok(l) => l,
            Err(e) => {
                read.problem = Some(format!("line {}: {e}", n + 1));
                break;
            }
        };
        if n == 0 {
            if line.trim_end() != SampleRow::header() {
                read.problem = Some("line 1: not the samples header".into());
                break;
            }
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        match SampleRow::parse(&line) {
            Ok(row) => read.rows.push(row),
            Err(e) => {
                read.problem = Some(format!("line {}: {e}", n + 1));
                break;
            }
        }
    }
    Ok(read)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_round_trips_and_bad_lines_say_why() {
        let row = SampleRow {
            t: 0.123,
            segment: 3,
            q_des: [0.1, -0.2, 1.0 / 3.0, 4.0, 5.0, 6.0, 7.0, 8.0],
            q: [1e-17; 8],
            qd_des: [2.5; 8],
            qd: [-2.5; 8],
            qdd_des: [0.0; 8],
            current: [1.25; 8],
            current_cmd: [f64::MAX; 8],
            torque: [-0.0; 8],
        };
        let mut text = Vec::new();
        row.write(&mut text).unwrap();
        let line = String::from_utf8(text).unwrap();
        assert_eq!(SampleRow::parse(&line).unwrap(), row);
        assert_eq!(SampleRow::header().split(',').count(), COLUMNS);
        assert!(SampleRow::parse("1,2,3").unwrap_err().contains("3 values"));
        let mut fields: Vec<&str> = line.trim_end().split(',').collect();
        fields[2] = "x";
        let bad = fields.join(",");
        assert!(SampleRow::parse(&bad).unwrap_err().contains("column 3"));
    }
}
