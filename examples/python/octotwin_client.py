#!/usr/bin/env python3
"""A client of an octotwin cell in Python, written from docs/wire.md alone.

It joins a running cell over Zenoh (eclipse-zenoh 1.10.2, the version of the Rust
components), then

1. decodes one ``JointState`` from ``twin/state`` by the documented postcard layout
   (unsigned varints, little-endian f64, fixed 8-joint arrays), checking the
   version of the kind, the length and that every number is finite;
2. asks the controller's ``info`` for the joint limits and builds a small, slow plan
   within them (both shoulders and elbows out and back, cruising at 30 % of the velocity
   limit), sends it as a query on ``plan`` and reads the ``PlanReply``: an ordinary reply
   when accepted, an error reply with the reason when refused (resent while the controller
   says it is only busy);
3. waits for the run's ``RunRecord`` on ``run/{id}/record`` and prints its outcome,
   p_tot and steps;
4. sends a plan with a via point outside a joint's range and prints why it was refused.

It exits 0 only if every step went as expected, 1 on any failure (with the reason on
stderr), 2 on a usage error. Payloads that do not decode or validate are refused with a
message, never a traceback.

``--decode FILE...`` decodes raw ``twin/state`` payloads from files instead (no network,
no Zenoh needed), one verdict per file.
"""

import argparse
import json
import math
import os
import queue
import struct
import sys
import time

# Versions of each message kind this client reads (oldest, newest) and writes: each kind has
# its own version (docs/wire.md, "Versions").
READS = {
    "JointState": (1, 3),
    "PlanReply": (1, 3),
    "RunRecord": (1, 4),
    "ComponentInfo": (1, 3),
}
PLAN_VERSION = 3
JOINTS = 8
# Bits of JointState.flags (docs/wire.md).
FLAG_NAMES = [
    "enabled",
    "brakes",
    "protective_stop",
    "watchdog",
    "realtime",
    "voltage_saturated",
]
# The safe timing of core/src/tasks.rs: cruise at this fraction of the velocity limit, blend
# over at least this long.
SAFE_SPEED = 0.3
SAFE_BLEND = 0.4


class WireError(Exception):
    """A payload that does not decode or validate."""


class Failure(Exception):
    """Something the cell did (or did not do) that makes this run a failure."""


# --- postcard ------------------------------------------------------------------------


class Reader:
    """The primitives of the postcard layout in docs/wire.md."""

    def __init__(self, data):
        self.data = bytes(data)
        self.pos = 0

    def varint(self, bits):
        """An unsigned varint of a `bits`-bit integer (u16, u32, u64)."""
        value, shift = 0, 0
        max_bytes = (bits + 6) // 7
        for _ in range(max_bytes):
            if self.pos >= len(self.data):
                raise WireError(f"truncated varint at byte {self.pos}")
            byte = self.data[self.pos]
            self.pos += 1
            value |= (byte & 0x7F) << shift
            shift += 7
            if byte & 0x80 == 0:
                if value >= 1 << bits:
                    raise WireError(f"varint {value} does not fit u{bits}")
                return value
        raise WireError(f"varint longer than {max_bytes} bytes for u{bits}")

    def f64(self):
        if self.pos + 8 > len(self.data):
            raise WireError(f"truncated f64 at byte {self.pos}")
        (value,) = struct.unpack_from("<d", self.data, self.pos)
        self.pos += 8
        return value

    def joints(self):
        return [self.f64() for _ in range(JOINTS)]

    def finish(self, kind):
        if self.pos != len(self.data):
            raise WireError(
                f"{kind}: {len(self.data) - self.pos} bytes left over after {self.pos}"
            )


def decode_joint_state(payload):
    """A JointState dict from a `twin/state` payload, or WireError."""
    r = Reader(payload)
    schema = check_version("JointState", r.varint(16))
    state = {
        "schema": schema,
        "step": r.varint(64),
        "sim_time": r.f64(),
        "q": r.joints(),
        "qd": r.joints(),
        "current": r.joints(),
        "torque": r.joints(),
        "flags": r.varint(32),
    }
    r.finish("JointState")
    numbers = [state["sim_time"]]
    for field in ("q", "qd", "current", "torque"):
        numbers += state[field]
    if not all(math.isfinite(x) for x in numbers):
        raise WireError("JointState with a non-finite value")
    return state


def flag_names(flags):
    names = [n for bit, n in enumerate(FLAG_NAMES) if flags & (1 << bit)]
    unknown = flags & ~((1 << len(FLAG_NAMES)) - 1)
    if unknown:
        names.append(f"unknown 0x{unknown:x}")
    return ", ".join(names) or "none"


# --- JSON ----------------------------------------------------------------------------


def _no_constant(name):
    raise WireError(f"JSON carries {name}, which is not a number")


def load_json(payload, kind):
    """A JSON object of message `kind` of a version this client reads, or WireError."""
    try:
        value = json.loads(bytes(payload).decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError) as e:
        raise WireError(f"{kind}: not JSON ({e})") from None
    if not isinstance(value, dict):
        raise WireError(f"{kind}: a JSON {type(value).__name__}, not an object")
    check_version(kind, value.get("schema"))
    return value


def check_version(kind, schema):
    """`schema` if this client reads that version of `kind`, else WireError."""
    oldest, newest = READS[kind]
    if not is_uint(schema) or not oldest <= schema <= newest:
        raise WireError(
            f"{kind} of schema version {schema!r}, this client reads {oldest} to {newest}"
        )
    return schema


def is_uint(x):
    return type(x) is int and x >= 0


def is_number(x):
    return type(x) in (int, float) and math.isfinite(x)


def require(message, kind, field, check, what):
    if field not in message or not check(message[field]):
        raise WireError(f"{kind}: `{field}` is {message.get(field)!r}, not {what}")
    return message[field]


def decode_plan_reply(payload):
    reply = load_json(payload, "PlanReply")
    require(reply, "PlanReply", "run_id", is_uint, "a run id")
    require(reply, "PlanReply", "accepted", lambda x: type(x) is bool, "a bool")
    reason = reply.setdefault("reason", None)  # optional: may be omitted
    if reason is not None and type(reason) is not str:
        raise WireError(f"PlanReply: `reason` is {reason!r}, not text")
    if type(reply.get("retry", False)) is not bool:
        raise WireError(f"PlanReply: `retry` is {reply['retry']!r}, not a bool")
    if not reply["accepted"] and not reply["reason"]:
        raise WireError("PlanReply refuses the plan without a reason")
    return reply


def decode_run_record(payload, plan):
    """A RunRecord dict that fits `plan` (one entry per transition and segment)."""
    record = load_json(payload, "RunRecord")
    kind = "RunRecord"
    require(record, kind, "run_id", is_uint, "a run id")
    require(
        record,
        kind,
        "outcome",
        lambda x: x in ("completed", "tripped", "aborted"),
        "completed, tripped or aborted",
    )
    for field in (
        "planned_p_tot",
        "achieved_p_tot",
        "worst_current_ratio",
        "worst_velocity_ratio",
    ):
        require(record, kind, field, is_number, "a finite number")
    require(record, kind, "steps", is_uint, "a count")
    n = len(plan["via"])
    for field, length in (("transitions", n), ("segments", n - 1)):
        require(
            record,
            kind,
            field,
            lambda x, m=length: isinstance(x, list) and len(x) == m,
            f"a list of {length}",
        )
    return record


def decode_component_info(payload):
    info = load_json(payload, "ComponentInfo")
    kind = "ComponentInfo"
    require(info, kind, "robot", lambda x: type(x) is str, "text")
    joints = require(
        info,
        kind,
        "joints",
        lambda x: isinstance(x, list) and len(x) == JOINTS,
        f"a list of {JOINTS} joints",
    )
    for j, joint in enumerate(joints):
        name = f"ComponentInfo.joints[{j}]"
        if not isinstance(joint, dict):
            raise WireError(f"{name} is not an object")
        for field in ("lower", "upper", "velocity_limit"):
            require(joint, name, field, is_number, "a finite number")
        if not joint["lower"] < joint["upper"] or joint["velocity_limit"] <= 0:
            raise WireError(f"{name}: empty range or no velocity: {joint}")
    return info


# --- plans ---------------------------------------------------------------------------


def safe_plan(run_id, joints, label):
    """Both arms' shoulders and elbows 0.3 rad out and back, at the safe timing.

    Starts from 0 rad (or the nearest point of each range), stays 0.1 rad inside every
    range, cruises at SAFE_SPEED of each joint's velocity limit."""
    start = [min(max(0.0, j["lower"]), j["upper"]) for j in joints]
    out = list(start)
    for idx in (1, 2, 5, 6):  # shoulder, elbow of each arm (left 1-4, right 1-4)
        lo, hi = joints[idx]["lower"] + 0.1, joints[idx]["upper"] - 0.1
        out[idx] = min(max(start[idx] + 0.3, lo), hi)
    via = [start, out, start]
    transitions = [SAFE_BLEND] * len(via)
    segments = []
    for i in range(1, len(via)):
        cruise = max(
            abs(via[i][j] - via[i - 1][j]) / (SAFE_SPEED * joints[j]["velocity_limit"])
            for j in range(JOINTS)
        )
        segments.append(round(max(cruise, transitions[i - 1] + transitions[i]), 3))
    return {
        "schema": PLAN_VERSION,
        "run_id": run_id,
        "via": via,
        "segment_times": segments,
        "transition_times": transitions,
        "payload": [0.0, 0.0],
        "tcp_path": None,
        "constraints": [],
        "label": label,
    }


def p_tot(plan):
    t = plan["transition_times"]
    return t[0] + sum(plan["segment_times"]) + t[-1]


# --- the cell ------------------------------------------------------------------------


class Cell:
    def __init__(self, zenoh, cell, endpoints):
        self.zenoh = zenoh
        self.prefix = f"octotwin/{cell}"
        config = zenoh.Config()
        # As the Rust components: no multicast scouting, so cells never meet by accident.
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("mode", '"peer"')
        if not endpoints:
            # The Rust no-flag set-up: every component on its well-known loopback port.
            endpoints = [f"tcp/127.0.0.1:{7451 + i}" for i in range(6)]
        config.insert_json5("connect/endpoints", json.dumps(endpoints))
        self.endpoints = endpoints
        self.session = zenoh.open(config)

    def key(self, suffix):
        return f"{self.prefix}/{suffix}"

    def close(self):
        self.session.close()

    def wait_alive(self, component, timeout):
        deadline = time.monotonic() + timeout
        key = self.key(f"alive/{component}")
        while True:
            replies = self.session.liveliness().get(key, timeout=0.5)
            if any(r.ok is not None for r in replies):
                return
            if time.monotonic() >= deadline:
                raise Failure(f"no {component} in {self.prefix} after {timeout:.0f} s")
            time.sleep(0.2)

    def query(self, suffix, payload=None, timeout=10.0):
        """The first reply to a query: (ok, payload bytes), ok False for an error reply."""
        kwargs = {"timeout": timeout}
        if payload is not None:
            kwargs["payload"] = payload
            kwargs["encoding"] = self.zenoh.Encoding.APPLICATION_JSON
        for reply in self.session.get(self.key(suffix), **kwargs):
            if reply.ok is not None:
                return True, reply.ok.payload.to_bytes()
            return False, reply.err.payload.to_bytes()
        raise Failure(f"nobody answered the query on {self.key(suffix)}")

    def subscribe(self, suffix):
        """A queue receiving every payload on `suffix`, and the subscriber."""
        q = queue.Queue()
        sub = self.session.declare_subscriber(
            self.key(suffix), lambda sample: q.put(sample.payload.to_bytes())
        )
        return q, sub


def first_state(cell, timeout):
    """The first valid JointState on twin/state; bad payloads are refused and counted."""
    states, sub = cell.subscribe("twin/state")
    refused = 0
    try:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                payload = states.get(timeout=max(left, 0.0))
            except queue.Empty:
                raise Failure(
                    f"no valid JointState on {cell.key('twin/state')} in {timeout:.0f} s"
                    f" ({refused} refused)"
                ) from None
            try:
                return decode_joint_state(payload), len(payload), refused
            except WireError as e:
                refused += 1
                print(f"refused a twin/state payload: {e}", file=sys.stderr)
    finally:
        sub.undeclare()


def submit(cell, plan, timeout):
    """Sends `plan` as a query until it is accepted or refused for good: the PlanReply."""
    deadline = time.monotonic() + timeout
    body = json.dumps(plan).encode()
    while True:
        ok, payload = cell.query("plan", body)
        try:
            reply = decode_plan_reply(payload)
        except WireError as e:
            raise Failure(f"unreadable answer to plan {plan['run_id']}: {e}") from None
        if reply["run_id"] != plan["run_id"]:
            raise Failure(f"plan {plan['run_id']} answered for run {reply['run_id']}")
        if ok != reply["accepted"]:
            raise Failure(
                f"plan {plan['run_id']}: an {'ordinary' if ok else 'error'} reply with"
                f" accepted = {reply['accepted']}"
            )
        if reply["accepted"] or not reply.get("retry", False):
            return reply
        if time.monotonic() >= deadline:
            raise Failure(f"controller still busy after {timeout:.0f} s: {reply['reason']}")
        print(f"plan {plan['run_id']}: controller busy ({reply['reason']}), sending again")
        time.sleep(0.5)


def wait_record(records, plan, timeout):
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        try:
            payload = records.get(timeout=max(left, 0.0))
        except queue.Empty:
            raise Failure(f"no record of run {plan['run_id']} in {timeout:.0f} s") from None
        try:
            record = decode_run_record(payload, plan)
        except WireError as e:
            print(f"refused a run record: {e}", file=sys.stderr)
            continue
        if record["run_id"] == plan["run_id"]:
            return record
        print(f"ignored the record of run {record['run_id']}", file=sys.stderr)


def run_client(args):
    try:
        import zenoh
    except ImportError as e:
        raise Failure(
            f"cannot import zenoh ({e}): python3 -m pip install eclipse-zenoh==1.10.2"
        ) from None
    try:
        cell = Cell(zenoh, args.cell, args.connect)
    except zenoh.ZError as e:
        raise Failure(f"opening the Zenoh session: {e}") from None
    try:
        exercise(cell, args)
    except zenoh.ZError as e:
        raise Failure(f"Zenoh: {e}") from None
    finally:
        cell.close()


def exercise(cell, args):
    """Steps (a) to (c) and the refused plan, on an open cell."""
    print(f"cell {cell.prefix}, connecting to {', '.join(cell.endpoints)}")
    for component in ("twin", "controller"):
        cell.wait_alive(component, args.timeout)
    print("twin and controller alive")

    # (a) one state, decoded by hand.
    state, size, refused = first_state(cell, args.timeout)
    print(
        f"JointState: step {state['step']}, sim_time {state['sim_time']:.6f} s, "
        f"flags 0x{state['flags']:x} ({flag_names(state['flags'])}), {size} bytes"
        + (f" ({refused} bad payloads refused before it)" if refused else "")
    )
    print("  q =", " ".join(f"{x:+.4f}" for x in state["q"]), "rad")
    print("  current =", " ".join(f"{x:+.4f}" for x in state["current"]), "A")
    print("JointState JSON:", json.dumps(state))

    # The robot's limits from the controller's info.
    ok, payload = cell.query("controller/info")
    if not ok:
        raise Failure(f"controller info refused: {payload!r}")
    info = decode_component_info(payload)
    joints = info["joints"]
    print(f"controller info: robot {info['robot']}, {len(joints)} joints")

    # (b) a plan within the limits, (c) its record.
    run_id = args.run_id if args.run_id is not None else int(time.time() * 1000)
    plan = safe_plan(run_id, joints, "python client")
    records, sub = cell.subscribe(f"run/{run_id}/record")  # before sending the plan
    try:
        reply = submit(cell, plan, args.timeout)
        if not reply["accepted"]:
            raise Failure(f"plan {run_id} refused: {reply['reason']}")
        print(f"plan {run_id}: accepted (p_tot {p_tot(plan):.3f} s)")
        record = wait_record(records, plan, 30.0 + 3.0 * p_tot(plan))
    finally:
        sub.undeclare()
    print(
        f"RunRecord {record['run_id']}: outcome {record['outcome']}, "
        f"planned_p_tot {record['planned_p_tot']!r} s, "
        f"achieved_p_tot {record['achieved_p_tot']!r} s, steps {record['steps']}, "
        f"worst current ratio {record['worst_current_ratio']:.3f}, "
        f"worst velocity ratio {record['worst_velocity_ratio']:.3f}"
    )
    if record["outcome"] != "completed":
        raise Failure(
            f"run {run_id} {record['outcome']}: "
            f"{record.get('reason') or record.get('trip')}"
        )

    # A plan outside the limits: refused with the reason, the robot does not move.
    bad = safe_plan(run_id + 1, joints, "python client, outside the limits")
    bad["via"][1][1] = joints[1]["upper"] + 0.3
    reply = submit(cell, bad, args.timeout)
    if reply["accepted"]:
        raise Failure(f"plan {run_id + 1} outside the limits was accepted")
    print(f"plan {run_id + 1} (outside the limits): refused: {reply['reason']}")


def decode_files(paths):
    failed = False
    for path in paths:
        try:
            with open(path, "rb") as f:
                state = decode_joint_state(f.read())
            print(f"{path}: JointState JSON: {json.dumps(state)}")
        except (WireError, OSError) as e:
            failed = True
            print(f"{path}: refused: {e}")
    return 1 if failed else 0


def main():
    parser = argparse.ArgumentParser(
        description="Join an octotwin cell: decode a state, run a plan, print its record."
    )
    parser.add_argument(
        "--cell",
        default=os.environ.get("OCTOTWIN_CELL", "cell1"),
        help="cell name: the keys are octotwin/{cell}/... (default $OCTOTWIN_CELL or cell1)",
    )
    parser.add_argument(
        "-e",
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7451 (repeatable; "
        "default: the well-known loopback ports of a one-host cell)",
    )
    parser.add_argument("--run-id", type=int, help="run id of the plan (default: now in ms)")
    parser.add_argument(
        "--timeout", type=float, default=20.0, help="seconds to wait for each component"
    )
    parser.add_argument(
        "--decode",
        nargs="+",
        metavar="FILE",
        help="decode raw twin/state payloads from files instead (no network)",
    )
    args = parser.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # lines arrive as they happen in a pipe
    if not args.cell or any(c in "/*$?# " or not (33 <= ord(c) <= 126) for c in args.cell):
        parser.error(f"cell name {args.cell!r} must be a key chunk without / * $ ? # or spaces")
    if args.run_id is not None and args.run_id < 0:
        parser.error("--run-id must be ≥ 0")
    if args.decode:
        return decode_files(args.decode)
    try:
        run_client(args)
    except (Failure, WireError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 1
    print("ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
