#!/usr/bin/env python3
"""Writes a ROS 2 dump with Python's mcap + mcap-ros2-support, as a lab's own
tools would (zstd chunks, the writer's defaults), for `handover replay`.

Two trials on the default topics: a pull (the receiver grasps and pulls:
release expected) and a push (grasps and pushes: hold expected). Torques
follow the same per-joint baseline and action directions as the built-in
scripted source (src/sources/scripted.rs), so the fixture torque model
classifies them; 300x300 rgb8 colour and 16UC1 depth images ride along.

Usage: write_dump.py OUT.mcap
"""

import json
import math
import random
import sys

from mcap_ros2.writer import Writer

SEP = "=" * 80 + "\n"
TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
HEADER_DEPS = SEP + "MSG: std_msgs/Header\n" + HEADER + SEP + "MSG: builtin_interfaces/Time\n" + TIME
JOINT_STATE = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n" + HEADER_DEPS
IMAGE = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
         "uint32 step\nuint8[] data\n" + HEADER_DEPS)
STRING = "string data\n"

JOINTS = [f"joint_{i}" for i in range(1, 8)]
BASELINE = [0.0, -12.0, 0.5, 6.0, 0.1, 1.5, 0.0]
SCALE = [1.0, 1.5, 0.8, 1.2, 0.5, 0.5, 0.3]
TEMPLATES = {"pull": [0.0, 2.0, 0.0, -1.0, 0.0, 1.0, 0.0], "push": [0.0, -2.0, 0.0, 1.0, 0.0, -1.0, 0.0]}
START = 1_700_000_000_000_000_000
APPROACH, ACTION, REST = 1.2, 1.5, 0.3  # seconds


def stamp(ns):
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def main(out):
    rng = random.Random(3)
    side = 300
    rgb = bytes((x + y) % 256 for y in range(side) for x in range(side) for _ in range(3))
    depth = b"".join((300 if 100 <= x < 200 and 100 <= y < 200 else 400).to_bytes(2, "little")
                     for y in range(side) for x in range(side))
    with open(out, "wb") as f:
        w = Writer(f)
        js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        img = w.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        st = w.register_msgdef("std_msgs/msg/String", STRING)
        trial_len = APPROACH + ACTION + REST
        events = []
        for k, action in enumerate(["pull", "push"]):
            t0 = START + int(k * trial_len * 1e9)
            ann = {"trial": k, "subject": "python", "action": action, "start_ns": t0,
                   "action_start_ns": t0 + int(APPROACH * 1e9), "end_ns": t0 + int(trial_len * 1e9),
                   "expected": "release" if action == "pull" else "hold"}
            events.append((t0, 0, "/handover/trial", st, {"data": json.dumps(ann)}))
            for i in range(int(trial_len * 40)):
                t = i / 40.0
                into = t - APPROACH
                env = 0.0 if into < 0 or into > ACTION else min(into / 0.15, 1.0)
                eff = [BASELINE[j] + SCALE[j] * env * TEMPLATES[action][j] + rng.gauss(0, 0.05) for j in range(7)]
                ns = t0 + int(t * 1e9)
                events.append((ns, 1, "/joint_states", js, {"header": {"stamp": stamp(ns), "frame_id": ""},
                                                           "name": JOINTS, "position": [], "velocity": [],
                                                           "effort": eff}))
            for i in range(int(trial_len * 30)):
                t = i / 30.0
                into = t - APPROACH
                grasped = 0.2 <= into <= ACTION
                ns = t0 + int(t * 1e9)
                rec = {"frame_ns": ns, "grasped": grasped, "object_seen": True}
                events.append((ns, 2, "/handover/vision", st, {"data": json.dumps(rec)}))
                if i % 6 == 0:  # a few frames: the element-wise uint8 conversion is slow in Python
                    for topic, enc, data, bpp in (("/camera/color/image_raw", "rgb8", rgb, 3),
                                                  ("/camera/depth/image_raw", "16UC1", depth, 2)):
                        events.append((ns, 3, topic, img, {"header": {"stamp": stamp(ns), "frame_id": "camera"},
                                                           "height": side, "width": side, "encoding": enc,
                                                           "is_bigendian": 0, "step": side * bpp, "data": data}))
        for ns, _, topic, schema, msg in sorted(events, key=lambda e: (e[0], e[1])):
            w.write_message(topic, schema, msg, log_time=ns, publish_time=ns)
        w.finish()
    print(f"wrote {out}: {len(events)} messages")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
