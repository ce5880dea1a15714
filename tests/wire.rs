//! The byte layout documented in `docs/wire.md` for clients in other languages is the one on
//! the wire: each per-period message is decoded here by hand from that table (varints,
//! little-endian f64, fixed arrays) and compared with the Rust decoder. The JSON Schemas
//! committed in `docs/schemas` are those generated from the Rust types.

use octotwin_testkit as common;

use octotwin_core::msg::{
    JointCommand, JointState, Setpoint, ShadowResidual, StateBatch, StateFlags, StreamSetpoint,
};
use octotwin_core::{JOINTS, Message};

/// A reader of the documented primitives.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn varint(&mut self) -> u64 {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let (byte, rest) = self.0.split_first().expect("a varint byte");
            self.0 = rest;
            value |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return value;
            }
        }
        panic!("varint longer than 10 bytes")
    }

    fn f64(&mut self) -> f64 {
        let (bytes, rest) = self.0.split_at(8);
        self.0 = rest;
        f64::from_le_bytes(bytes.try_into().expect("8 bytes"))
    }

    fn joints(&mut self) -> [f64; JOINTS] {
        std::array::from_fn(|_| self.f64())
    }

    /// A `JointState`, field by field as docs/wire.md lays it out.
    fn state(&mut self) -> JointState {
        JointState {
            schema: self.varint() as u16,
            step: self.varint(),
            sim_time: self.f64(),
            q: self.joints(),
            qd: self.joints(),
            current: self.joints(),
            torque: self.joints(),
            flags: StateFlags(self.varint() as u32),
        }
    }

    fn bool(&mut self) -> bool {
        let (byte, rest) = self.0.split_first().expect("a bool byte");
        self.0 = rest;
        assert!(*byte <= 1, "bool byte {byte}");
        *byte == 1
    }
}

/// Distinct values per joint, so a swapped field or joint shows.
fn vector(base: f64) -> [f64; JOINTS] {
    std::array::from_fn(|j| base + 0.125 * j as f64 - 1.0)
}

#[test]
fn a_state_has_the_documented_layout() {
    let state = JointState {
        schema: JointState::VERSION,
        step: 300, // two varint bytes: AC 02
        sim_time: 0.3,
        q: vector(1.0),
        qd: vector(2.0),
        current: vector(3.0),
        torque: vector(4.0),
        flags: StateFlags(StateFlags::ENABLED.0 | StateFlags::REALTIME.0),
    };
    let wire = state.encode();
    assert_eq!(&wire[1..3], &[0xAC, 0x02]);
    let mut b = Bytes(&wire);
    let decoded = b.state();
    assert!(b.0.is_empty(), "{} bytes left", b.0.len());
    assert_eq!(decoded, state);
    assert_eq!(JointState::decode(&wire).unwrap(), state);
    assert_eq!(wire.len(), 1 + 2 + 8 + 4 * 64 + 1);
}

#[test]
fn a_state_batch_is_a_count_then_the_states() {
    let state = |k: u64| JointState {
        schema: JointState::VERSION,
        step: k,
        sim_time: k as f64 * 1e-3,
        q: vector(k as f64),
        qd: vector(2.0),
        current: vector(3.0),
        torque: vector(4.0),
        flags: StateFlags::ENABLED,
    };
    let batch = StateBatch {
        schema: StateBatch::VERSION,
        states: (140..143).map(state).collect(),
    };
    let wire = batch.encode();
    let mut b = Bytes(&wire);
    assert_eq!(b.varint(), 1, "the batch's schema");
    let count = b.varint();
    let states: Vec<JointState> = (0..count).map(|_| b.state()).collect();
    assert!(b.0.is_empty(), "{} bytes left", b.0.len());
    assert_eq!(states, batch.states);
    assert_eq!(StateBatch::decode(&wire).unwrap(), batch);
}

#[test]
fn a_command_a_setpoint_and_a_residual_have_the_documented_layout() {
    let command = JointCommand {
        schema: JointCommand::VERSION,
        step: 1 << 40,
        current: vector(0.5),
        enable: true,
    };
    let wire = command.encode();
    let mut b = Bytes(&wire);
    let decoded = JointCommand {
        schema: b.varint() as u16,
        step: b.varint(),
        current: b.joints(),
        enable: b.bool(),
    };
    assert!(b.0.is_empty());
    assert_eq!(decoded, command);

    let setpoint = Setpoint {
        schema: Setpoint::VERSION,
        step: 7,
        run_id: 123_456,
        time: 1.5,
        segment: 4,
        q: vector(1.0),
        qd: vector(2.0),
        qdd: vector(3.0),
        current: vector(4.0),
    };
    let wire = setpoint.encode();
    let mut b = Bytes(&wire);
    let decoded = Setpoint {
        schema: b.varint() as u16,
        step: b.varint(),
        run_id: b.varint(),
        time: b.f64(),
        segment: b.varint() as u32,
        q: b.joints(),
        qd: b.joints(),
        qdd: b.joints(),
        current: b.joints(),
    };
    assert!(b.0.is_empty());
    assert_eq!(decoded, setpoint);

    let residual = ShadowResidual {
        schema: ShadowResidual::VERSION,
        step: 99,
        sim_time: 0.099,
        q: vector(1.0),
        qd: vector(2.0),
        current: vector(3.0),
        external_torque: vector(4.0),
    };
    let wire = residual.encode();
    let mut b = Bytes(&wire);
    let decoded = ShadowResidual {
        schema: b.varint() as u16,
        step: b.varint(),
        sim_time: b.f64(),
        q: b.joints(),
        qd: b.joints(),
        current: b.joints(),
        external_torque: b.joints(),
    };
    assert!(b.0.is_empty());
    assert_eq!(decoded, residual);

    let streamed = StreamSetpoint {
        schema: StreamSetpoint::VERSION,
        run_id: 300,
        seq: 12,
        q: vector(1.0),
        end: true,
    };
    let wire = streamed.encode();
    let mut b = Bytes(&wire);
    let decoded = StreamSetpoint {
        schema: b.varint() as u16,
        run_id: b.varint(),
        seq: b.varint(),
        q: b.joints(),
        end: b.bool(),
    };
    assert!(b.0.is_empty());
    assert_eq!(decoded, streamed);
}

/// `docs/schemas/{kind}.json` holds the schema generated from each JSON message type and
/// each component's info `config`, and nothing else; `OCTOTWIN_BLESS=1` rewrites them.
#[test]
fn the_committed_json_schemas_are_those_of_the_rust_types() {
    let dir = common::repo_path("docs/schemas");
    let bless = std::env::var_os("OCTOTWIN_BLESS").is_some_and(|v| v == "1");
    if bless {
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
    }
    let messages = octotwin_core::msg::json_schemas();
    let schemas = [messages.clone(), octotwin_core::msg::info_config_schemas()].concat();
    let mut stale = Vec::new();
    for (kind, schema) in &schemas {
        let path = dir.join(format!("{kind}.json"));
        if bless {
            let text = serde_json::to_string_pretty(schema).unwrap() + "\n";
            std::fs::write(&path, text).unwrap();
            continue;
        }
        // Compared as JSON values: the key order of the file does not matter.
        let committed = std::fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok());
        if committed.as_ref() != Some(schema) {
            stale.push(path.display().to_string());
        }
    }
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        if !schemas
            .iter()
            .any(|(kind, _)| name == format!("{kind}.json"))
        {
            stale.push(format!("{} (no such message)", dir.join(name).display()));
        }
    }
    assert!(
        stale.is_empty(),
        "these JSON Schemas differ from the types in core/src/msg/: {stale:?}; regenerate them \
         by running this test with OCTOTWIN_BLESS=1 \
         (`OCTOTWIN_BLESS=1 cargo test --workspace --test wire`) and commit docs/schemas"
    );
    // What a client relies on: every message names its schema version and its fields.
    for (kind, schema) in &messages {
        let required = schema["required"].as_array().unwrap();
        assert!(required.contains(&"schema".into()), "{kind}: {schema}");
    }
}
