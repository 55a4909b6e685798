"""Publish a dump's sensor streams as ROS 2 topics with Eclipse Cyclone DDS.

A DDS implementation no one here wrote stands in for Kinova's drivers: the
joint states and camera images of a `handover sim session --frames` dump go
out at their recorded pace on ROS 2's DDS names (rt/joint_states,
sensor_msgs::msg::dds_::JointState_, ...) with reliable writers (Cyclone's
default, as ros2_kortex's), each header stamped with the time the sample
was due (ROS time: the Unix epoch), as a driver stamps its acquisition.

    python ros2_publish.py DUMP --domain 7 [--seconds S] [--skip S] [--only joints|images]

Joints and images are best published by two processes (--only): writing a
320x180 image takes Cyclone's Python binding about 5 ms, which would delay
the 40 Hz joint states by as much, far more than a driver's jitter.

Run it and the controller in one network namespace with loopback only; the
Cyclone configuration (interface lo, no multicast, peer 127.0.0.1) is set
here unless CYCLONEDDS_URI is given. Prints one line when done: messages
published per topic.
"""

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

CYCLONE_LOOPBACK = (
    "<CycloneDDS><Domain Id='any'><General><Interfaces><NetworkInterface name='lo'/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<Peers><Peer Address='127.0.0.1'/></Peers></Discovery></Domain></CycloneDDS>"
)
os.environ.setdefault("CYCLONEDDS_URI", CYCLONE_LOOPBACK)

from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
import cyclonedds.idl.types as t  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32
    nanosec: t.uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: t.sequence[str]
    position: t.sequence[t.float64]
    velocity: t.sequence[t.float64]
    effort: t.sequence[t.float64]


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: t.uint32
    width: t.uint32
    encoding: str
    is_bigendian: t.uint8
    step: t.uint32
    data: t.sequence[t.uint8]


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


def header_at(ns, frame_id):
    return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dump")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=1e9, help="stop after this much of the dump")
    ap.add_argument("--skip", type=float, default=0.0, help="start this far into the dump")
    ap.add_argument("--joints", default="/joint_states")
    ap.add_argument("--color", default="/camera/color/image_raw")
    ap.add_argument("--depth", default="/camera/depth/image_raw")
    ap.add_argument("--trial", default="/handover/trial")
    ap.add_argument("--repeat", type=int, default=1, help="publish the dump this many times in a row")
    ap.add_argument("--wait", type=float, default=10.0, help="longest wait for the readers to match (s)")
    ap.add_argument("--joint-rate", type=float, default=0.0,
                    help="publish joint states at this rate (Hz), interpolating between the dump's, "
                         "as ros2_control does at up to 1 kHz (0: the dump's own rate)")
    ap.add_argument("--only", choices=["joints", "images"], help="publish one kind of stream")
    ap.add_argument("--reverse-effort", action="store_true",
                    help="publish every joint torque with the other sign (a driver reporting the "
                         "opposite convention, the torque-calibration fault)")
    args = ap.parse_args()
    sign = -1.0 if args.reverse_effort else 1.0

    dp = DomainParticipant(args.domain)
    ros = lambda name: "rt" + name  # noqa: E731  ROS 2's DDS topic prefix
    writers = {}
    if args.only != "images":
        writers[args.joints] = DataWriter(dp, Topic(dp, ros(args.joints), JointState))
        writers[args.trial] = DataWriter(dp, Topic(dp, ros(args.trial), String))
    if args.only != "joints":
        writers[args.color] = DataWriter(dp, Topic(dp, ros(args.color), Image))
        writers[args.depth] = DataWriter(dp, Topic(dp, ros(args.depth), Image))
    counts = {k: 0 for k in writers}
    # Best-effort readers drop what precedes the match: wait until every
    # writer has its reader (at most --wait s), then a little for the other
    # side to have matched too.
    deadline = time.monotonic() + args.wait
    while time.monotonic() < deadline and not all(w.get_matched_subscriptions() for w in writers.values()):
        time.sleep(0.05)
    time.sleep(0.3)
    print("streaming", flush=True)

    for _ in range(args.repeat):
        with open(args.dump, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            start_wall = None
            previous = None
            # The dump's first message sets time zero for every process alike.
            first_log = next(reader.iter_messages())[2].log_time if args.skip or args.only else None
            for schema, channel, message, msg in reader.iter_decoded_messages(topics=list(writers)):
                if first_log is None:
                    first_log = message.log_time
                offset = (message.log_time - first_log) / 1e9 - args.skip
                if offset < 0:
                    continue
                if offset > args.seconds:
                    break
                if start_wall is None:
                    start_wall = time.monotonic() - offset
                    start_epoch_ns = time.time_ns() - int(offset * 1e9)
                if channel.topic == args.joints and args.joint_rate > 0 and previous is not None:
                    # The samples between the dump's two, at the faster rate.
                    p_off, p_msg = previous
                    n = int(round((offset - p_off) * args.joint_rate))
                    for k in range(1, n):
                        t_k = p_off + k / args.joint_rate
                        w = (t_k - p_off) / (offset - p_off)
                        effort = [sign * (a + (b - a) * w) for a, b in zip(p_msg.effort, msg.effort)]
                        delay = start_wall + t_k - time.monotonic()
                        if delay > 0:
                            time.sleep(delay)
                        writers[args.joints].write(JointState(
                            header=header_at(start_epoch_ns + int(t_k * 1e9), msg.header.frame_id),
                            name=list(msg.name), position=list(msg.position), velocity=list(msg.velocity),
                            effort=effort))
                        counts[args.joints] += 1
                if channel.topic == args.joints:
                    previous = (offset, msg)
                delay = start_wall + offset - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                if channel.topic == args.trial:
                    # Trial times move with the stream: dump log time -> now.
                    a = json.loads(msg.data)
                    shift = start_epoch_ns + int(offset * 1e9) - message.log_time
                    for k in ("start_ns", "action_start_ns", "end_ns", "contact_ns", "force_onset_ns"):
                        if k in a:  # contact_ns and force_onset_ns are optional
                            a[k] += shift
                    writers[channel.topic].write(String(data=json.dumps(a)))
                    counts[channel.topic] += 1
                    continue
                # Stamped when the sample was due, as a driver stamps its
                # acquisition: a late write shows as latency, not as jitter.
                header = header_at(start_epoch_ns + int(offset * 1e9), msg.header.frame_id)
                if channel.topic == args.joints:
                    out = JointState(header=header, name=list(msg.name), position=list(msg.position),
                                     velocity=list(msg.velocity), effort=[sign * e for e in msg.effort])
                else:
                    out = Image(header=header, height=msg.height, width=msg.width, encoding=msg.encoding,
                                is_bigendian=msg.is_bigendian, step=msg.step, data=bytes(msg.data))
                writers[channel.topic].write(out)
                counts[channel.topic] += 1
    print("published " + ", ".join(f"{k}: {v}" for k, v in counts.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
