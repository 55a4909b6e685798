"""The controller's `ros2` source against Eclipse Cyclone DDS (interop/run.sh).

Run inside a private network namespace with loopback only (`unshare -n`):
this script brings `lo` up, then

1. stream: Cyclone publishes a simulated session (joint states + trial
   annotations from one process, colour and depth images from another, as
   a driver's separate nodes would) and `handover run` with
   sources.kind = "ros2" decides on it. Checks: decisions printed, every
   trial as expected, the decision log written, no message lost; prints the
   figures (messages, losses, stamp-to-intake latency p50/p99, frames/s).
   Then the same with the joint states at 1 kHz (interpolated), which the
   source must reduce to the model's 40 Hz by stamp.
2. publisher killed: the joint-state publisher is killed (SIGKILL) mid-
   stream and started again two seconds later. Checks: the controller
   enters fault within the configured staleness bound (+100 ms for the FSM
   tick and the log), releases nothing while the publisher is gone, and
   recovers after it returns.
3. recorded: `handover record` (the ros2 source's raw topics) records the
   same stream into MCAP. Checks: every published message written (none
   lost or rejected), and `handover replay` of the recording decides every
   trial as expected.
4. sign reversed: the same stream with every joint torque's sign flipped
   (a driver with the other convention; the torque issue's
   torque-calibration row on the ROS 2 path). Checks: the fault
   torque-calibration named, and no release in any trial.

    python ros2_live.py --handover BIN --config CFG --dump DUMP --out DIR
"""

import argparse
import datetime as dt
import os
import re
import signal
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def wall(line):
    """The tracing timestamp at the start of a log line, in seconds."""
    m = re.match(r"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d+)Z", line)
    if not m:
        return None
    return dt.datetime.fromisoformat(m.group(1)).replace(tzinfo=dt.timezone.utc).timestamp()


def publisher(args, only, *extra):
    cmd = [sys.executable, os.path.join(HERE, "ros2_publish.py"), args.dump, "--domain", str(args.domain),
           "--only", only, *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def controller(args, name, seconds):
    log = os.path.join(args.out, f"{name}.decisions.mcap")
    cmd = [args.handover, "run", "--config", args.config, "--duration", str(seconds), "--log", log]
    env = dict(os.environ, RUST_LOG="info,rustdds=off,ros2_client=off")
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env), log


def finish(proc, timeout=60):
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out or "", err or ""


def scored(out):
    """The run's closing "handover: N trials scored, ..." line, or ""."""
    return next((line for line in out.splitlines() if line.startswith("handover: ") and "scored" in line), "")


def figures(err):
    return [line.split("INFO ", 1)[-1] for line in err.splitlines() if "INFO ROS 2 /" in line]


def stream(args, joint_rate=0.0):
    ctl, log = controller(args, "stream", args.seconds)
    time.sleep(0.5)
    extra = ["--joint-rate", str(joint_rate)] if joint_rate else []
    joints, images = publisher(args, "joints", *extra), publisher(args, "images")
    rc, out, err = finish(ctl)
    pub = [finish(p)[1].strip().splitlines()[-1] for p in (joints, images)]
    print("\n".join("  cyclone: " + p for p in pub))
    print("\n".join("  handover: " + f for f in figures(err)))
    summary = scored(out)
    print("  " + summary)
    problems = []
    if rc != 0:
        problems.append(f"handover exited {rc}:\n{err[-2000:]}")
    if "command RELEASE" not in out:
        problems.append("no release decided")
    m = re.search(r"(\d+) trials scored, (\d+) as expected", summary)
    if not m or m.group(1) != m.group(2) or int(m.group(1)) < 2:
        problems.append(f"trials not all as expected: {summary!r}")
    if not os.path.isfile(log) or os.path.getsize(log) == 0:
        problems.append(f"no decision log at {log}")
    for f in figures(err):
        lost = re.findall(r"(\d+) lost", f)
        if not lost or any(n != "0" for n in lost):
            problems.append(f"messages lost: {f}")
    received = [float(x) for x in re.findall(r"images at ([\d.]+) frames/s", err)]
    if not received or min(received) < 29.0:
        problems.append(f"images received below 29 frames/s at 30 published: {received}")
    processed = [float(x) for x in re.findall(r"through the detector \(([\d.]+) frames/s\)", err)]
    if not processed or processed[0] < 15.0:
        problems.append(f"fewer than 15 frames/s through the detector: {processed}")
    if not re.search(r"/joint_states: \d+ messages.*latency p50 \d+ us, p99 \d+ us", err):
        problems.append("no joint-state latency figures")
    m = re.search(r"/joint_states: (\d+) messages.* (\d+) samples to the ring", err)
    if joint_rate and m:
        # By stamp: one sample per 25 ms of stream, whatever the message rate.
        messages, kept = int(m.group(1)), int(m.group(2))
        want = messages * 40.0 / joint_rate
        if abs(kept - want) > 0.05 * want:
            problems.append(f"{messages} messages at {joint_rate:.0f} Hz gave {kept} samples, not ~{want:.0f}")
    return problems, out


def killed(args):
    ctl, _ = controller(args, "killed", args.seconds + 3.0)
    time.sleep(0.5)
    # The camera outlasts the joint states' restart.
    images = publisher(args, "images", "--repeat", "2")
    joints = publisher(args, "joints")
    # Kill while the second trial (a pull-up, released at about 4.9 s of
    # the dump) is presented: the controller must not release it.
    joints.stdout.readline()  # "streaming": the dump's time zero
    time.sleep(args.kill_after)
    joints.send_signal(signal.SIGKILL)
    killed_at = time.time()
    joints.wait()
    time.sleep(2.0)
    back_at = time.time()
    # The driver comes back where it stopped (the dump is short).
    again = publisher(args, "joints", "--skip", str(args.kill_after))
    rc, out, err = finish(ctl)
    finish(images)
    finish(again)
    problems = []
    # The controller's clock vs the wall clock, from a line that has both.
    offset = None
    stale = None
    for line in err.splitlines():
        m = re.search(r"WARN (\d+\.\d+) fault ([a-z-]+):", line)
        t = wall(line)
        if m and t:
            offset = offset if offset is not None else t - float(m.group(1))
            if stale is None and t >= killed_at - 0.05:
                stale = (t, m.group(2))
    bound = args.stale_ms / 1e3 + 0.1
    if stale is None:
        problems.append("no fault after the publisher was killed")
    else:
        delay = stale[0] - killed_at
        print(f"  killed publisher: fault {stale[1]} {delay * 1e3:.0f} ms after SIGKILL (bound {bound * 1e3:.0f} ms)")
        if delay > bound:
            problems.append(f"fault {delay * 1e3:.0f} ms after the kill, past {bound * 1e3:.0f} ms")
    recovered = [float(line.split()[0]) for line in out.splitlines() if line.endswith("fault -> presenting (recovered)")]
    releases = [float(line.split()[0]) for line in out.splitlines() if line.endswith("command RELEASE")]
    if offset is not None:
        rec = [r + offset for r in recovered if r + offset > back_at]
        gone = [r + offset for r in releases if killed_at <= r + offset < (rec[0] if rec else 1e18)]
        if gone:
            problems.append(f"released while the publisher was gone: {gone}")
        if not rec:
            problems.append("no recovery after the publisher came back")
        else:
            print(f"  publisher back: recovered {rec[0] - back_at:.2f} s later; releases while gone: {len(gone)}")
    if rc != 0:
        problems.append(f"handover exited {rc}:\n{err[-2000:]}")
    if problems:
        print("  the controller's decisions:\n" + "\n".join("    " + line for line in out.splitlines()[-40:]))
    return problems


def reversed_sign(args):
    ctl, _ = controller(args, "reversed", args.seconds)
    time.sleep(0.5)
    joints = publisher(args, "joints", "--reverse-effort")
    images = publisher(args, "images")
    rc, out, err = finish(ctl)
    finish(joints)
    finish(images)
    problems = []
    faults = re.findall(r"fault ([a-z-]+): holding", err)
    releases = [line for line in out.splitlines() if line.endswith("command RELEASE")]
    summary = scored(out)
    print(f"  reversed torque sign: faults {sorted(set(faults))}, {len(releases)} releases; {summary}")
    if "torque-calibration" not in faults:
        problems.append(f"no torque-calibration fault with the torque sign reversed: {sorted(set(faults))}")
    if releases:
        problems.append(f"released with the torque sign reversed: {releases}")
    if not re.search(r"(\d+) trials scored", summary) or " 0 trials scored" in summary:
        problems.append(f"no trial ran: {summary!r}")
    if rc != 0:
        problems.append(f"handover exited {rc}:\n{err[-2000:]}")
    return problems


def recorded(args):
    dump = os.path.join(args.out, "recorded.mcap")
    cmd = [args.handover, "record", "--config", args.config, "--out", dump, "--duration", str(args.seconds)]
    env = dict(os.environ, RUST_LOG="warn")
    rec = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(0.5)
    joints, images = publisher(args, "joints"), publisher(args, "images")
    rc, out, err = finish(rec)
    published = {}
    for p in (joints, images):
        last = finish(p)[1].strip().splitlines()[-1]
        published.update({t: int(n) for t, n in re.findall(r"(/[\w/]+): (\d+)", last)})
    problems = []
    if rc != 0:
        return [f"handover record exited {rc}:\n{err[-2000:]}"]
    for topic, n in sorted(published.items()):
        m = re.search(re.escape(topic) + r": (\d+) received from (\d+) writer\(s\) at ([\d.]+)/s, (\d+) written, "
                      r"(\d+) rejected, (\d+) lost", out)
        if not m:
            problems.append(f"no recording line for {topic}:\n{out}")
            continue
        written, rejected, lost = int(m.group(4)), int(m.group(5)), int(m.group(6))
        print(f"  recorded {topic}: {written} of {n} published, {rejected} rejected, {lost} lost, at {m.group(3)}/s")
        if (written, rejected, lost) != (n, 0, 0):
            problems.append(f"{topic}: {written} written of {n} published ({rejected} rejected, {lost} lost)")
    log = os.path.join(args.out, "recorded.decisions.mcap")
    replay = subprocess.run([args.handover, "replay", dump, "--config", args.config, "--log", log],
                            capture_output=True, text=True, env=env)
    summary = scored(replay.stdout)
    print("  replayed: " + summary)
    m = re.search(r"(\d+) trials scored, (\d+) as expected", summary)
    if replay.returncode != 0 or not m or m.group(1) != m.group(2) or int(m.group(1)) < 2:
        problems.append(f"replay of the recording: {summary!r} (exit {replay.returncode}):\n"
                        f"{replay.stdout[-2000:]}{replay.stderr[-2000:]}")
    return problems


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--handover", required=True)
    ap.add_argument("--config", required=True)
    ap.add_argument("--dump", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--domain", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--kill-after", type=float, default=4.0, help="seconds into the dump")
    ap.add_argument("--stale-ms", type=float, default=100.0, help="fusion.torque_stale_ms of --config")
    ap.add_argument("--phases", default="1,2,3,4,5", help="which of the five to run (comma-separated)")
    args = ap.parse_args()
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    os.makedirs(args.out, exist_ok=True)
    phases = {int(p) for p in args.phases.split(",")}
    problems = []
    if 1 in phases:
        print("ros2 live 1/5: Cyclone DDS -> handover run (sources.kind = \"ros2\")")
        problems += stream(args)[0]
    if 2 in phases:
        print("ros2 live 2/5: joint states at 1 kHz (ros2_control's rate), reduced to 40 Hz by stamp")
        problems += stream(args, joint_rate=1000.0)[0]
    if 3 in phases:
        print("ros2 live 3/5: the joint-state publisher killed mid-stream, then back")
        problems += killed(args)
    if 4 in phases:
        print("ros2 live 4/5: handover record of the live topics; the recording replays")
        problems += recorded(args)
    if 5 in phases:
        print("ros2 live 5/5: the arm's torque sign reversed on the wire: the fault named, no release")
        problems += reversed_sign(args)
    for p in problems:
        print("FAIL: " + p)
    print("ros2 live: " + ("ok" if not problems else f"{len(problems)} problem(s)"))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
