#!/usr/bin/env python3
"""Reads a handover dump and its decision log with tools no one here wrote
(rosbags and mcap + mcap-ros2-support) and checks the values.

Usage: check.py [--foreign-dump] DUMP DECISION_LOG
--foreign-dump: DUMP was written by another tool (no offered_qos_profiles
required). Exits non-zero with a message on the first check that fails.
"""

import json
import math
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

JOINTS = [f"joint_{i}" for i in range(1, 8)]
CLASSES = ["pull", "pull-up", "push", "bump", "hold", "no-action"]


def fail(msg):
    print(f"interop check FAILED: {msg}", file=sys.stderr)
    sys.exit(1)


def check(cond, msg):
    if not cond:
        fail(msg)


def read_rosbags(path):
    """All messages of a file, deserialised by rosbags."""
    out = []
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        for conn, t, raw in r.messages():
            out.append((conn.topic, conn.msgtype, t, r.deserialize(raw, conn.msgtype)))
    return out


def read_mcap(path, ours=True):
    """All messages of a file, decoded by mcap-ros2-support; checks the ROS 2 profile
    (and, for files handover wrote, the offered_qos_profiles the profile asks for)."""
    out = []
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        check(r.get_header().profile == "ros2", f"{path}: profile {r.get_header().profile!r}, expected 'ros2'")
        for schema, channel, message, decoded in r.iter_decoded_messages():
            check(channel.message_encoding == "cdr", f"{path}: {channel.topic} encoded {channel.message_encoding}")
            check(schema.encoding == "ros2msg", f"{path}: {channel.topic} schema encoding {schema.encoding}")
            if ours:
                qos = channel.metadata.get("offered_qos_profiles", "")
                check(qos.startswith("- history:"), f"{path}: {channel.topic} lacks offered_qos_profiles")
            out.append((channel.topic, schema.name, message.log_time, decoded))
    return out


def check_dump(path, ours):
    by_rosbags = read_rosbags(path)
    by_mcap = read_mcap(path, ours)
    check(len(by_rosbags) == len(by_mcap) > 0, f"{path}: rosbags read {len(by_rosbags)}, mcap {len(by_mcap)}")
    joint_states = [m for topic, _, _, m in by_rosbags if topic == "/joint_states"]
    check(len(joint_states) >= 40, f"{path}: only {len(joint_states)} joint states")
    # The readers may order messages of equal log time differently: pair them by topic and time.
    mcap_by_key = {}
    for topic, _, t, m in by_mcap:
        mcap_by_key.setdefault((topic, t), []).append(m)
    last = None
    for topic, _, t, m in by_rosbags:
        same = mcap_by_key.get((topic, t), [])
        check(len(same) > 0, f"{path}: mcap has no {topic} message at {t}")
        m2 = same.pop(0)
        if topic == "/joint_states":
            check(list(m.name) == JOINTS, f"{path}: joint names {list(m.name)}")
            check(len(m.effort) == 7 and all(math.isfinite(e) for e in m.effort), f"{path}: efforts {m.effort}")
            check(abs(m.effort[1] - m2.effort[1]) < 1e-12, f"{path}: readers disagree on effort")
            check(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t, f"{path}: header stamp != log time")
            check(last is None or t > last, f"{path}: joint state times not increasing")
            last = t
        elif topic == "/handover/trial":
            a = json.loads(m.data)
            check(a["action"] in CLASSES and a["expected"] in ("release", "hold"), f"{path}: trial {a}")
            check(a["start_ns"] <= a["action_start_ns"] <= a["end_ns"], f"{path}: trial times {a}")
        elif topic == "/handover/vision":
            v = json.loads(m.data)
            check(isinstance(v["grasped"], bool) and v["frame_ns"] == t, f"{path}: vision record {v}")
    print(f"{path}: {len(by_rosbags)} messages read alike by rosbags and mcap; {len(joint_states)} joint states ok")


def check_log(path):
    by_rosbags = read_rosbags(path)
    by_mcap = read_mcap(path)
    check(len(by_rosbags) == len(by_mcap) > 0, f"{path}: rosbags read {len(by_rosbags)}, mcap {len(by_mcap)}")
    trials, releases, states = {}, [], 0
    current = None
    for topic, msgtype, t, m in by_rosbags:
        if topic == "/handover/torque":
            total = float(sum(m.probabilities))
            check(abs(total - 1.0) < 1e-3, f"{path}: torque probabilities sum to {total}")
            check(m.torque_class in CLASSES, f"{path}: class {m.torque_class}")
        elif topic == "/handover/state":
            check(0 <= m.code <= 5, f"{path}: state code {m.code}")
            states += 1
        elif topic == "/handover/decision":
            check(msgtype == "handover_msgs/msg/Decision", f"{path}: {msgtype}")
            if m.kind == "trial":
                current = m.trial
                trials[m.trial] = m.action
            if m.kind == "command" and m.command == "RELEASE":
                check(m.grasped and m.has_vision, f"{path}: release without a grasp: {m}")
                check(m.torque_class in ("pull", "pull-up", "hold"), f"{path}: release on {m.torque_class}")
                releases.append((current, m.action))
    check(states > 0, f"{path}: no state records")
    for trial, action in releases:
        check(action in ("pull", "pull-up", "hold"), f"{path}: released in trial {trial} ({action})")
    print(f"{path}: {len(by_rosbags)} records read alike; {len(trials)} trials, releases in {releases}")
    return trials, releases


def main(args):
    foreign = "--foreign-dump" in args
    paths = [a for a in args if a != "--foreign-dump"]
    if len(paths) != 2:
        fail("usage: check.py [--foreign-dump] DUMP DECISION_LOG")
    check_dump(paths[0], ours=not foreign)
    check_log(paths[1])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
