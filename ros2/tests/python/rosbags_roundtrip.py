#!/usr/bin/env python3
"""Serialises and deserialises ROS 2 messages with `rosbags` (pure Python, no ROS install),
for comparison with octotwin-ros2's own CDR.

Reads JSON on stdin: a list of cases {"name", "type" ("pkg/msg/Name"), "value" (the message
as nested objects, field names as in the .msg), "cdr" (octotwin's payload, hex)}. Prints one
JSON line per case: {"name", "rosbags_cdr" (rosbags' payload of "value", hex), "decoded"
(octotwin's payload as rosbags reads it, in the same nested form)}.
"""

import json
import sys

import numpy as np
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.base import Nodetype

STORE = get_typestore(Stores.ROS2_JAZZY)
NUMPY = {"float64": np.float64, "float32": np.float32, "uint8": np.uint8, "int32": np.int32,
         "uint32": np.uint32, "uint16": np.uint16, "int8": np.int8, "int16": np.int16,
         "int64": np.int64, "uint64": np.uint64}


def build(typename, value):
    """The rosbags message of type `typename` with the content of `value`."""
    _, fields = STORE.fielddefs[typename]
    args = {name: convert(desc, value[name]) for name, desc in fields}
    return STORE.types[typename](**args)


def convert(desc, value):
    kind, detail = desc
    if kind == Nodetype.NAME:
        return build(detail, value)
    if kind == Nodetype.BASE:
        return value
    element, _ = detail  # ARRAY or SEQUENCE: (element description, length)
    if element[0] == Nodetype.BASE and element[1][0] in NUMPY:
        return np.array(value, dtype=NUMPY[element[1][0]])
    return [convert(element, v) for v in value]


def plain(msg):
    """A rosbags message as nested dicts and lists."""
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, list):
        return [plain(m) for m in msg]
    if hasattr(msg, "__dataclass_fields__"):
        return {k: plain(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(msg, np.generic):
        return msg.item()
    return msg


def main():
    for case in json.load(sys.stdin):
        typename = case["type"]
        ours = STORE.serialize_cdr(build(typename, case["value"]), typename)
        decoded = STORE.deserialize_cdr(bytes.fromhex(case["cdr"]), typename)
        print(json.dumps({"name": case["name"], "rosbags_cdr": bytes(ours).hex(),
                          "decoded": plain(decoded)}))


if __name__ == "__main__":
    main()
