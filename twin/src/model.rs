//! `octotwin-twin model`: the rigid-body model as a JSON-lines filter, so anyone can check it
//! against another dynamics library.
//!
//! Input line: `{"q":[8],"qd":[8],"qdd":[8],"payload":[m_left,m_right]}` (qd, qdd and payload
//! default to zero). Output line: `{"mass_matrix":[[8]×8],"gravity":[8],"inverse_dynamics":[8]}`
//! — rigid bodies + reflected rotor inertia + payload, friction excluded. A line that is not a
//! valid request is answered with `{"error":"…"}` and the filter goes on.

use std::io::{BufRead, Write};

use octotwin_core::JointVec;
use octotwin_core::codec::all_finite;
use serde::{Deserialize, Serialize};

use octotwin_core::dynamics::RobotModel;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Request {
    q: JointVec,
    #[serde(default)]
    qd: JointVec,
    #[serde(default)]
    qdd: JointVec,
    #[serde(default)]
    payload: [f64; 2],
}

#[derive(Serialize)]
struct Response {
    mass_matrix: Vec<JointVec>,
    gravity: JointVec,
    inverse_dynamics: JointVec,
}

/// Answers one request line.
pub fn answer(model: &RobotModel, line: &str) -> Result<String, String> {
    let req: Request = serde_json::from_str(line).map_err(|e| e.to_string())?;
    let numbers = req
        .q
        .iter()
        .chain(&req.qd)
        .chain(&req.qdd)
        .chain(&req.payload);
    if !all_finite(numbers) {
        return Err("non-finite number".into());
    }
    octotwin_core::msg::check_payload(&req.payload)?;
    let t = model.terms(&req.q, &req.qd, &req.qdd, req.payload);
    let mass_matrix = (0..t.mass_matrix.nrows())
        .map(|r| std::array::from_fn(|c| t.mass_matrix[(r, c)]))
        .collect();
    let response = Response {
        mass_matrix,
        gravity: t.gravity,
        inverse_dynamics: t.inverse_dynamics,
    };
    serde_json::to_string(&response).map_err(|e| e.to_string())
}

/// Runs the filter from `input` to `output` until end of input.
pub fn filter(
    model: &RobotModel,
    input: impl BufRead,
    mut output: impl Write,
) -> anyhow::Result<()> {
    for line in input.lines() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let out =
            answer(model, &line).unwrap_or_else(|e| serde_json::json!({ "error": e }).to_string());
        writeln!(output, "{out}")?;
    }
    output.flush()?;
    Ok(())
}
