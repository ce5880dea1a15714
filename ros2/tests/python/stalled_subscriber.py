#!/usr/bin/env python3
"""A ROS 2 subscriber that stops reading: it subscribes to every key of the ROS domain
(`<domain>/**`: /joint_states, /tf, /robot_joint_states …), prints `{"stalled": key}` when
its first sample comes, and from then on blocks in its callback, so its Zenoh session reads
nothing more from the bridge (the bridge's sends to it back up). Runs until killed."""

import argparse
import json
import sys
import threading

import zenoh


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("-e", "--connect", action="append", default=[])
    ap.add_argument("--domain", type=int, default=0)
    args = ap.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    never = threading.Event()

    def stall(sample):
        print(json.dumps({"stalled": str(sample.key_expr)}), flush=True)
        never.wait()

    with zenoh.open(conf) as session:
        session.declare_subscriber(f"{args.domain}/**", stall)
        print(json.dumps({"subscribed": True}), flush=True)
        never.wait()


if __name__ == "__main__":
    sys.exit(main())
