#!/usr/bin/env python3
"""An independent ROS 2 client on Zenoh (eclipse-zenoh + rosbags, no ROS install), written
from rmw_zenoh's rules rather than from octotwin-ros2's code: it builds the data keys from
the type names and rosbags' own RIHS01 hashes, subscribes to /joint_states and /tf, reads
every sample's attachment, decodes the CDR with rosbags, lists the graph's liveliness tokens
and parses them, and joins /robot_description late, as an rmw_zenoh transient-local
subscription does (a zenoh-ext advanced subscriber with history and late-publisher
detection). With --send-trajectory it instead publishes one trajectory_msgs/JointTrajectory
(given as JSON, serialised by rosbags) on /octotwin/joint_trajectory, with an attachment and
a publisher token of its own, as `ros2 topic pub` would. With --goal it is a
FollowJointTrajectory action client: it sends each goal, asks for its result (held by the
server until the run ends), counts the feedback and prints the results; --cancel asks to
cancel the first goal once its feedback shows it moving. With --stream it is ros2_control's
topic hardware seen from the controller manager: it reads /robot_joint_states, then streams
sensor_msgs/JointState position commands on /robot_joint_commands (a ramp of one joint) and
stops. Prints one JSON object per line;
the Rust test checks them.
"""

import argparse
import json
import os
import secrets
import sys
import threading
import time

import numpy as np
import zenoh
import zenoh.ext

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
# The same JSON → rosbags message builder, on the same type store.
from rosbags_roundtrip import STORE, build  # noqa: E402
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"
OUT_LOCK = threading.Lock()


def emit(obj):
    with OUT_LOCK:
        print(json.dumps(obj), flush=True)


NAMESPACE = "/"


def qualified(topic):
    """A root topic name moved into the namespace of the bridge (--namespace)."""
    return topic if NAMESPACE == "/" else NAMESPACE + topic


def data_key(domain, topic, typename):
    """rmw_zenoh: <domain>/<topic without outer '/'>/<pkg>::msg::dds_::<Name>_/<RIHS01 hash>."""
    pkg, sub, name = typename.split("/")
    topic = qualified(topic)
    return f"{domain}/{topic.strip('/')}/{pkg}::{sub}::dds_::{name}_/{STORE.hash_rihs01(typename)}"


def attachment(sample):
    """(sequence number, source timestamp ns, gid hex) of an rmw_zenoh attachment, or the
    reason it is not one."""
    if sample.attachment is None:
        return None, "missing"
    raw = sample.attachment.to_bytes()
    if len(raw) != 33 or raw[16] != 16:
        return None, f"{len(raw)} bytes, length byte {raw[16] if len(raw) > 16 else None}"
    seq = int.from_bytes(raw[0:8], "little", signed=True)
    stamp = int.from_bytes(raw[8:16], "little", signed=True)
    return (seq, stamp, raw[17:].hex()), None


def plain(msg):
    if hasattr(msg, "tolist"):
        return msg.tolist()
    if isinstance(msg, list):
        return [plain(m) for m in msg]
    if hasattr(msg, "__dataclass_fields__"):
        return {k: plain(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != "__msgtype__"}
    return msg


QOS_DEFAULTS = {"reliability": 1, "durability": 2, "history": 1, "depth": 42}


def parse_qos(text):
    """rmw_zenoh's keyexpr_to_qos: 6 ':' slots; history, deadline, lifespan, liveliness split
    by ',' into 2, 2, 2, 3 parts; an empty part is the default."""
    slots = text.split(":")
    if len(slots) != 6:
        raise ValueError(f"QoS {text!r}: {len(slots)} slots")
    sizes = [1, 1, 2, 2, 2, 3]
    parts = [s.split(",") for s in slots]
    for p, n in zip(parts, sizes):
        if len(p) != n:
            raise ValueError(f"QoS {text!r}: slot {p} needs {n} parts")
        for v in p:
            if v and not v.isdigit():
                raise ValueError(f"QoS {text!r}: {v!r}")
    num = lambda v, d: int(v) if v else d
    return {
        "reliability": num(parts[0][0], 1),
        "durability": num(parts[1][0], 2),
        "history": num(parts[2][0], 1),
        "depth": num(parts[2][1], 42),
        "deadline": [num(v, 0) for v in parts[3]],
        "lifespan": [num(v, 0) for v in parts[4]],
        "liveliness": [num(v, 0) for v in parts[5]],
    }


def parse_token(key):
    """rmw_zenoh's Entity::make: @ros2_lv, 9 chunks for a node (kind NN), 13 for a topic
    entity, no empty chunk, '%' demangled to '/'."""
    parts = key.split("/")
    if parts[0] != "@ros2_lv" or any(p == "" for p in parts):
        raise ValueError(f"{key}: not a token")
    kind = parts[5]
    want = 9 if kind == "NN" else 13
    if kind not in ("NN", "MP", "MS", "SS", "SC") or len(parts) != want:
        raise ValueError(f"{key}: kind {kind} with {len(parts)} chunks")
    demangle = lambda s: s.replace("%", "/")
    token = {"key": key, "domain": int(parts[1]), "zid": parts[2], "nid": int(parts[3]),
             "eid": int(parts[4]), "kind": kind, "enclave": demangle(parts[6]),
             "namespace": demangle(parts[7]), "node": demangle(parts[8])}
    if kind != "NN":
        token.update({"topic": demangle(parts[9]), "type": parts[10], "hash": parts[11],
                      "qos": parse_qos(parts[12])})
    return token


def collect(session, domain, count, timeout):
    """Subscribes to /joint_states and /tf until `count` samples of each arrived."""
    got = {JOINT_STATE: [], TF: []}
    done = threading.Event()

    def on_sample(typename, label):
        def callback(sample):
            att, why = attachment(sample)
            if att is None:
                emit({"bad_attachment": label, "why": why})
                return
            msg = STORE.deserialize_cdr(sample.payload.to_bytes(), typename)
            if len(got[typename]) < count:
                got[typename].append(1)
                emit({label: plain(msg), "seq": att[0], "stamp_ns": att[1], "gid": att[2],
                      "key": str(sample.key_expr)})
            if all(len(v) >= count for v in got.values()):
                done.set()
        return callback

    subs = [session.declare_subscriber(data_key(domain, "/joint_states", JOINT_STATE),
                                       on_sample(JOINT_STATE, "joint_state")),
            session.declare_subscriber(data_key(domain, "/tf", TF), on_sample(TF, "tf"))]
    ok = done.wait(timeout)
    for s in subs:
        s.undeclare()
    return ok


def tokens(session, domain):
    for reply in session.liveliness().get(f"@ros2_lv/{domain}/**", timeout=5.0):
        if reply.ok is not None:
            key = str(reply.ok.key_expr)
            try:
                emit({"token": parse_token(key)})
            except ValueError as e:
                emit({"bad_token": key, "why": str(e)})


def late_description(session, domain, timeout):
    """Joins /robot_description as rmw_zenoh's transient-local subscription does."""
    got = threading.Event()

    def callback(sample):
        att, why = attachment(sample)
        if att is None:
            emit({"bad_attachment": "robot_description", "why": why})
            return
        msg = STORE.deserialize_cdr(sample.payload.to_bytes(), STRING)
        emit({"robot_description": msg.data, "seq": att[0], "gid": att[2]})
        got.set()

    history = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1)
    sub = zenoh.ext.declare_advanced_subscriber(
        session, data_key(domain, "/robot_description", STRING), callback,
        history=history, subscriber_detection=True)
    ok = got.wait(timeout)
    sub.undeclare()
    return ok


def send_trajectory(session, domain, value):
    """Publishes one trajectory as an rmw_zenoh publisher of a node `ros2_client` would."""
    key = data_key(domain, "/octotwin/joint_trajectory", TRAJECTORY)
    zid = str(session.zid())
    token = (f"@ros2_lv/{domain}/{zid}/0/1/MP/%/%/ros2_client/%octotwin%joint_trajectory/"
             + "/".join(key.split("/")[-2:]) + "/::,10:,:,:,,")
    live = session.liveliness().declare_token(token)
    time.sleep(1.0)  # let the bridge's subscription be known before the put
    payload = bytes(STORE.serialize_cdr(build(TRAJECTORY, value), TRAJECTORY))
    gid = secrets.token_bytes(16)
    attachment = (1).to_bytes(8, "little") + time.time_ns().to_bytes(8, "little") + bytes([16]) + gid
    session.put(key, payload, attachment=attachment)
    emit({"sent": key, "bytes": len(payload)})
    time.sleep(0.2)
    live.undeclare()


ACTION = "control_msgs/action/FollowJointTrajectory"
ACTION_DEFS = {
    "control_msgs/msg/JointTolerance":
        "string name\nfloat64 position\nfloat64 velocity\nfloat64 acceleration",
    "control_msgs/msg/JointComponentTolerance":
        "uint16 X_AXIS=1\nuint16 Y_AXIS=2\nuint16 Z_AXIS=3\nuint16 TRANSLATION=4\n"
        "uint16 ROTATION=5\nstring joint_name\nuint16 component\nfloat64 position\n"
        "float64 velocity\nfloat64 acceleration",
    ACTION + "_Goal":
        "trajectory_msgs/JointTrajectory trajectory\n"
        "trajectory_msgs/MultiDOFJointTrajectory multi_dof_trajectory\n"
        "control_msgs/JointTolerance[] path_tolerance\n"
        "control_msgs/JointComponentTolerance[] component_path_tolerance\n"
        "control_msgs/JointTolerance[] goal_tolerance\n"
        "control_msgs/JointComponentTolerance[] component_goal_tolerance\n"
        "builtin_interfaces/Duration goal_time_tolerance",
    ACTION + "_Result":
        "int32 SUCCESSFUL=0\nint32 INVALID_GOAL=-1\nint32 INVALID_JOINTS=-2\n"
        "int32 OLD_HEADER_TIMESTAMP=-3\nint32 PATH_TOLERANCE_VIOLATED=-4\n"
        "int32 GOAL_TOLERANCE_VIOLATED=-5\nint32 error_code\nstring error_string",
    ACTION + "_Feedback":
        "std_msgs/Header header\nstring[] joint_names\n"
        "trajectory_msgs/JointTrajectoryPoint desired\ntrajectory_msgs/JointTrajectoryPoint actual\n"
        "trajectory_msgs/JointTrajectoryPoint error\nstring[] multi_dof_joint_names\n"
        "trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_desired\n"
        "trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_actual\n"
        "trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_error",
    ACTION + "_SendGoal_Request":
        "unique_identifier_msgs/UUID goal_id\ncontrol_msgs/action/FollowJointTrajectory_Goal goal",
    ACTION + "_SendGoal_Response": "bool accepted\nbuiltin_interfaces/Time stamp",
    ACTION + "_GetResult_Request": "unique_identifier_msgs/UUID goal_id",
    ACTION + "_GetResult_Response":
        "int8 status\ncontrol_msgs/action/FollowJointTrajectory_Result result",
    ACTION + "_FeedbackMessage":
        "unique_identifier_msgs/UUID goal_id\ncontrol_msgs/action/FollowJointTrajectory_Feedback feedback",
    # rosbags keeps a service's halves as messages (it would spell srv/ ones srv/msg/).
    "action_msgs/msg/CancelGoal_Request": "action_msgs/GoalInfo goal_info",
    "action_msgs/msg/CancelGoal_Response":
        "int8 ERROR_NONE=0\nint8 ERROR_REJECTED=1\nint8 ERROR_UNKNOWN_GOAL_ID=2\n"
        "int8 ERROR_GOAL_TERMINATED=3\nint8 return_code\naction_msgs/GoalInfo[] goals_canceling",
}
# Service type hashes (the service, not its request): computed from the Jazzy definitions
# by REP 2016 (rosbags computes message hashes only); the status hash comes from rosbags.
SERVICE_HASHES = {
    "send_goal": "RIHS01_b13789dddc325a7a962825c45e28c77d37237ec129dd0c34dc5994562938c57f",
    "get_result": "RIHS01_e3ceb38e3e1867c8dc0f46014df26e90eb93422f27e9e97f936e07f94be4bc8b",
    "cancel_goal": "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a",
}
FEEDBACK_HASH = "RIHS01_80398fcb9674a79081a9906e2ccf0c804dd7cb15e22e362e606ee87186beab71"


def register_action_types():
    from rosbags.typesys import get_types_from_msg
    types = {}
    for name, text in ACTION_DEFS.items():
        types.update(get_types_from_msg(text, name))
    STORE.register(types)


def action_key(domain, leaf, dds_type, hash_):
    return f"{domain}/" + qualified("/octotwin/follow_joint_trajectory").strip("/") + \
        f"/_action/{leaf}/{dds_type}/{hash_}"


class ServiceClient:
    """Calls services as an rmw_zenoh client does: a get with the request's CDR and an
    attachment (sequence number, time, the client's GID); checks the reply's attachment."""

    def __init__(self, session):
        self.session, self.seq, self.gid = session, 0, secrets.token_bytes(16)

    def call(self, key, typename, request, timeout):
        self.seq += 1
        attachment = (self.seq.to_bytes(8, "little") + time.time_ns().to_bytes(8, "little")
                      + bytes([16]) + self.gid)
        payload = bytes(STORE.serialize_cdr(request, typename + "_Request"))
        for reply in self.session.get(key, payload=payload, attachment=attachment, timeout=timeout):
            if reply.ok is None:
                return None, f"error reply: {reply.err.payload.to_bytes()!r}"
            att, why = attachment_of(reply.ok)
            if att is None or att[0] != self.seq or att[2] != self.gid.hex():
                return None, f"reply attachment {att} {why}: not the request's seq and GID"
            return STORE.deserialize_cdr(reply.ok.payload.to_bytes(), typename + "_Response"), None
        return None, "no reply"


def attachment_of(sample):
    return attachment(sample)


def feedback_errors(fb):
    """Of the feedback: how many have a point whose position, velocity (or desired
    acceleration) list is not one per joint; of those with a desired point: how many, the
    largest |error| (position, rad) and the largest difference between error and
    desired - actual (positions, velocities)."""
    full = [f for f in fb if f["desired"]["positions"]]
    lists = [(p, k) for p in ("desired", "actual", "error") for k in ("positions", "velocities")]
    lists.append(("desired", "accelerations"))
    bad_lengths = sum(1 for f in fb if any(len(f[p][k]) != len(f["joint_names"]) for p, k in lists))
    mismatch, largest = 0.0, 0.0
    for f in full:
        for field in ("positions", "velocities"):
            for d, a, e in zip(f["desired"][field], f["actual"][field], f["error"][field]):
                mismatch = max(mismatch, abs(e - (d - a)))
        largest = max([largest] + [abs(e) for e in f["error"]["positions"]])
    return {"feedback_desired": len(full), "feedback_largest_error": largest,
            "feedback_error_mismatch": mismatch, "feedback_bad_lengths": bad_lengths}


def run_goals(session, domain, goals, cancel):
    register_action_types()
    T = STORE.types
    feedback, statuses = {}, []

    def on_feedback(sample):
        msg = STORE.deserialize_cdr(sample.payload.to_bytes(), ACTION + "_FeedbackMessage")
        feedback.setdefault(bytes(msg.goal_id.uuid).hex(), []).append(plain(msg.feedback))

    def on_status(sample):
        msg = STORE.deserialize_cdr(sample.payload.to_bytes(), "action_msgs/msg/GoalStatusArray")
        statuses.append([(bytes(s.goal_info.goal_id.uuid).hex(), int(s.status))
                         for s in msg.status_list])

    subs = [session.declare_subscriber(action_key(domain, "feedback",
            "control_msgs::action::dds_::FollowJointTrajectory_FeedbackMessage_", FEEDBACK_HASH),
            on_feedback),
            session.declare_subscriber(action_key(domain, "status",
            "action_msgs::msg::dds_::GoalStatusArray_",
            STORE.hash_rihs01("action_msgs/msg/GoalStatusArray")), on_status)]
    client = ServiceClient(session)
    time.sleep(1.0)  # let the routes settle
    dds = "control_msgs::action::dds_::FollowJointTrajectory_"
    for i, goal in enumerate(goals):
        uuid = T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(secrets.token_bytes(16), dtype=np.uint8))
        request = T[ACTION + "_SendGoal_Request"](goal_id=uuid, goal=build(ACTION + "_Goal", goal))
        key = action_key(domain, "send_goal", dds + "SendGoal_", SERVICE_HASHES["send_goal"])
        response, why = client.call(key, ACTION + "_SendGoal", request, 30.0)
        emit({"goal": i, "accepted": None if response is None else bool(response.accepted),
              "why": why})
        if response is None:
            continue
        if cancel and i == 0:
            # Mid-run: once the goal's feedback shows a joint 0.02 rad from where it started.
            until, gid = time.time() + 60.0, bytes(uuid.uuid).hex()

            def moved():
                fb = feedback.get(gid, [])
                return fb and max(abs(a - b) for a, b in zip(
                    fb[-1]["actual"]["positions"], fb[0]["actual"]["positions"])) >= 0.02
            while not moved() and time.time() < until:
                time.sleep(0.005)
            info = T["action_msgs/msg/GoalInfo"](goal_id=uuid, stamp=response.stamp)
            key = action_key(domain, "cancel_goal", "action_msgs::srv::dds_::CancelGoal_",
                             SERVICE_HASHES["cancel_goal"])
            got, why = client.call(key, "action_msgs/msg/CancelGoal",
                                   T["action_msgs/msg/CancelGoal_Request"](goal_info=info), 30.0)
            emit({"cancel": None if got is None else int(got.return_code), "why": why})
        key = action_key(domain, "get_result", dds + "GetResult_", SERVICE_HASHES["get_result"])
        request = T[ACTION + "_GetResult_Request"](goal_id=uuid)
        got, why = client.call(key, ACTION + "_GetResult", request, 600.0)
        time.sleep(0.3)  # the status update published just before the result
        gid = bytes(uuid.uuid).hex()
        fb = feedback.get(gid, [])
        emit({"result": None if got is None else plain(got.result), "goal": i, "why": why,
              "status": None if got is None else int(got.status), "feedback": len(fb),
              "last_feedback": fb[-1] if fb else None, **feedback_errors(fb),
              "statuses": sorted({st for array in statuses for (g, st) in array if g == gid})})
    for s in subs:
        s.undeclare()


def stream(session, domain, spec, timeout):
    """Reads /robot_joint_states, then streams a ramp of one joint on /robot_joint_commands
    from its present angle by spec["delta"] over spec["seconds"] at spec["rate"] Hz (as
    joint_state_topic_hardware_interface publishes its commands), holds the end until the
    state is within spec["reach"] rad of it (at most spec["hold"] s), then stops and keeps
    reading the states for spec["after"] s. With spec["quiet"] the states are not read
    during the ramp."""
    # Kept raw with their arrival, decoded afterwards: decoding thousands of lockstep states
    # a second would take the CPU the cell runs on.
    states, first = [], threading.Event()

    def on_state(sample):
        states.append((time.time_ns(), sample.payload.to_bytes(), sample.attachment is not None))
        first.set()

    def decoded(raw):
        return plain(STORE.deserialize_cdr(raw, JOINT_STATE))

    sub = session.declare_subscriber(data_key(domain, "/robot_joint_states", JOINT_STATE),
                                     on_state)
    if not first.wait(timeout):
        emit({"error": "no /robot_joint_states"})
        sys.exit(1)
    latest = decoded(states[-1][1])
    if spec.get("quiet"):
        sub.undeclare()
    names = latest["name"]
    joint = names.index(spec["joint"])
    start = latest["position"][joint]
    key = data_key(domain, "/robot_joint_commands", JOINT_STATE)
    zid = str(session.zid())
    token = (f"@ros2_lv/{domain}/{zid}/0/2/MP/%/%/controller_manager/%robot_joint_commands/"
             + "/".join(key.split("/")[-2:]) + "/::,1:,:,:,,")
    live = session.liveliness().declare_token(token)
    publisher = session.declare_publisher(key)
    time.sleep(1.0)  # let the bridge's subscription be known before the first command
    gid, n = secrets.token_bytes(16), int(spec["seconds"] * spec["rate"])
    end = start + spec["delta"]

    def send(k, position):
        value = {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
                 "name": [spec["joint"]], "position": [position], "velocity": [], "effort": []}
        payload = bytes(STORE.serialize_cdr(build(JOINT_STATE, value), JOINT_STATE))
        sent = time.time_ns()
        att = (k + 1).to_bytes(8, "little") + sent.to_bytes(8, "little") + bytes([16]) + gid
        publisher.put(payload, attachment=att)
        time.sleep(1.0 / spec["rate"])
        return sent

    for k in range(n + 1):
        sent = send(k, start + spec["delta"] * k / n)
    # Then the end is held, as a trajectory controller holds its goal, until the state is
    # within spec["reach"] of it (a lockstep twin may run slower than the wall clock).
    if spec.get("quiet"):
        sub = session.declare_subscriber(
            data_key(domain, "/robot_joint_states", JOINT_STATE), on_state)
    k, until = n + 1, time.time() + spec["hold"]
    while time.time() < until:
        if abs(decoded(states[-1][1])["position"][joint] - end) < spec["reach"]:
            break
        sent, k = send(k, end), k + 1
    emit({"streamed": k, "joint": spec["joint"], "start": start, "end": end,
          "last_sent_ns": sent})
    time.sleep(spec["after"])
    sub.undeclare()
    live.undeclare()
    if not all(attached for _, _, attached in states):
        emit({"bad_attachment": "robot_joint_states", "why": "missing"})
    messages = [(t, decoded(raw)) for t, raw, _ in states]
    full = all(len(m["name"]) == 8 and len(m["position"]) == 8 and len(m["velocity"]) == 8
               and len(m["effort"]) == 8 for _, m in messages)
    # The drives went off (every effort, a joint torque from the drive currents, zero) at
    # the first such state after the last command: how long after it, s.
    off = [t for t, m in messages
           if t > sent and len(m["effort"]) == 8 and all(abs(e) < 1e-3 for e in m["effort"])]
    emit({"robot_joint_states": len(states), "full": full, "names": names,
          "stopped_after_s": (off[0] - sent) * 1e-9 if off else None})


def alarm(session, domain, timeout):
    """Waits for one /octotwin/alarms sample: the alarm's JSON in a std_msgs/String."""
    got = threading.Event()

    def callback(sample):
        att, why = attachment(sample)
        if att is None:
            emit({"bad_attachment": "alarms", "why": why})
            return
        msg = STORE.deserialize_cdr(sample.payload.to_bytes(), STRING)
        if not got.is_set():
            emit({"alarm": json.loads(msg.data), "seq": att[0], "gid": att[2]})
        got.set()

    sub = session.declare_subscriber(data_key(domain, "/octotwin/alarms", STRING), callback)
    ok = got.wait(timeout)
    sub.undeclare()
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-e", "--connect", action="append", default=[])
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--namespace", default="/", help="the bridge's ROS namespace")
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--send-trajectory", metavar="JSON")
    ap.add_argument("--goal", metavar="JSON", action="append", default=[],
                    help="a FollowJointTrajectory goal (repeatable)")
    ap.add_argument("--cancel", action="store_true", help="ask to cancel the first goal")
    ap.add_argument("--alarm", action="store_true", help="also wait for one /octotwin/alarms")
    ap.add_argument("--stream", metavar="JSON",
                    help='stream a ramp: {"joint", "delta", "seconds", "rate", "after"}')
    args = ap.parse_args()
    global NAMESPACE
    NAMESPACE = args.namespace
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    with zenoh.open(conf) as session:
        if args.stream:
            stream(session, args.domain, json.loads(args.stream), args.timeout)
            return
        if args.goal:
            run_goals(session, args.domain, [json.loads(g) for g in args.goal], args.cancel)
            return
        if args.send_trajectory:
            send_trajectory(session, args.domain, json.loads(args.send_trajectory))
            return
        time.sleep(0.5)  # let the routes to the cell settle
        if not collect(session, args.domain, args.count, args.timeout):
            emit({"error": "timeout waiting for /joint_states and /tf"})
            sys.exit(1)
        tokens(session, args.domain)
        if not late_description(session, args.domain, args.timeout):
            emit({"error": "no /robot_description as a late joiner"})
            sys.exit(1)
        if args.alarm and not alarm(session, args.domain, args.timeout):
            emit({"error": "no /octotwin/alarms sample"})
            sys.exit(1)
    emit({"ok": True})


if __name__ == "__main__":
    main()
