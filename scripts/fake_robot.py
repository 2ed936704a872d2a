#!/usr/bin/env python3
"""A fake ROS 2 robot on Eclipse Cyclone DDS (its Python binding), independent of uvs's Rust
DDS stack: the ROS 2 message types uvs speaks, declared here from their .msg definitions with
ROS 2's DDS type names, and a differential-drive base that drives by them.

    fake_robot.py encode    print the CDR bytes (hex, one line each) of the known Twist and
                            Odometry that crates/uvs-ros/tests/cdr_interop.rs builds in Rust
    fake_robot.py drive [options]
                            a differential-drive base: integrates the newest Twist on rt/cmd_vel
                            each period within its limits (mid-point, as uvs's unicycle), and
                            publishes nav_msgs/Odometry on rt/odom (odometry that drifts) and
                            the exact pose on rt/ground_truth; logs every Twist as it arrives,
                            a JSON line (its arrival on CLOCK_MONOTONIC); stops by itself
                            when no Twist came within --watchdog-ms, as a real base's driver
                            does; ends on SIGTERM/SIGINT or after --seconds
    fake_robot.py echo [--domain N] [--seconds S]
                            the DDS round trip's far end (uvs-robot-ros2-bench): answers each
                            Twist on rt/cmd_vel at once with an Odometry on rt/odom whose twist
                            is that Twist, and prints its arrival (CLOCK_MONOTONIC) as a JSON
                            line on stdout

Needs `pip install cyclonedds` (scripts/test installs it when missing).
"""

import argparse
import json
import math
import random
import signal
import sys
import time
from dataclasses import dataclass

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, uint32
import cyclonedds.idl.annotations as annotate


@dataclass
@annotate.final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
@annotate.final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
@annotate.final
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
@annotate.final
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
@annotate.final
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
@annotate.final
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
@annotate.final
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
@annotate.final
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
@annotate.final
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
@annotate.final
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


def known_twist():
    """The Twist of the byte-for-byte test: a distinct value in every field."""
    return Twist(Vector3(0.25, -0.5, 0.125), Vector3(1.0, -2.0, 1.5))


def known_odometry():
    """The Odometry of the byte-for-byte test."""
    return Odometry(
        Header(Time(1234, 567890123), "odom"),
        "base_link",
        PoseWithCovariance(
            Pose(Point(1.5, -2.25, 0.0), Quaternion(0.0, 0.0, 0.6, 0.8)),
            [i * 0.5 for i in range(36)],
        ),
        TwistWithCovariance(
            Twist(Vector3(0.3, 0.0, 0.0), Vector3(0.0, 0.0, -0.2)),
            [i * 0.25 for i in range(36)],
        ),
    )


def yaw_quaternion(yaw):
    """The quaternion of a rotation by yaw about z."""
    return Quaternion(0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def stamp(ns):
    """builtin_interfaces/Time of a CLOCK_REALTIME in nanoseconds."""
    return Time(ns // 1_000_000_000, ns % 1_000_000_000)


def odometry(ns, frame, child, x, y, yaw, v, w, sigma):
    """An Odometry of the pose (x, y, yaw) and body twist (v, w), with its covariance."""
    cov = [0.0] * 36
    cov[0] = cov[7] = sigma * sigma
    cov[35] = (sigma * 10.0) ** 2
    twist_cov = [0.0] * 36
    return Odometry(
        Header(stamp(ns), frame),
        child,
        PoseWithCovariance(Pose(Point(x, y, 0.0), yaw_quaternion(yaw)), cov),
        TwistWithCovariance(Twist(Vector3(v, 0.0, 0.0), Vector3(0.0, 0.0, w)), twist_cov),
    )


def endpoints(domain, cmd_vel, odom):
    """A participant on `domain` with ROS 2's default QoS (reliable, keep last 10): a reader
    of Twists on rt`cmd_vel` with a wait set that wakes on their arrival, a writer of
    Odometry on rt`odom`, and what makes more writers like it."""
    from cyclonedds.core import InstanceState, Policy, Qos, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    participant = DomainParticipant(domain)
    qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10))
    twists = DataReader(participant, Topic(participant, "rt" + cmd_vel, Twist), qos=qos)
    waitset = WaitSet(participant)
    waitset.attach(ReadCondition(twists, SampleState.Any | ViewState.Any | InstanceState.Any))

    def odometry_writer(name):
        return DataWriter(participant, Topic(participant, "rt" + name, Odometry), qos=qos)

    return twists, waitset, odometry_writer(odom), odometry_writer


def drive(args):
    """The differential-drive base (see the module's doc)."""
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    twists, waitset, odom, odometry_writer = endpoints(args.domain, args.cmd_vel, args.odom)
    truth = odometry_writer(args.truth)
    rng = random.Random(args.seed)
    dt = args.period_ms / 1000.0
    # The exact pose and odometry's (which drifts), integrated up to `until`.
    pose = list(args.start)
    odo = list(args.start)
    v = w = 0.0
    last_twist = None
    log = open(args.log, "w", buffering=1) if args.log else None

    def advance(to):
        """Drives (v, w) from `until` to `to` (mid-point, as uvs's unicycle); returns the
        distance travelled."""
        nonlocal until
        span = max(0.0, to - until)
        until = to
        for p in (pose, odo):
            mid = p[2] + 0.5 * w * span
            p[0] += v * math.cos(mid) * span
            p[1] += v * math.sin(mid) * span
            p[2] += w * span
        return abs(v) * span

    # Twists are taken as they arrive (the wait set) and drive the base from then on, as a
    # real base's controller does; each is logged at its arrival. Odometry and the exact pose
    # are published at each period.
    began = time.monotonic()
    until = began
    next_tick = began
    moved = 0.0
    while not stop and (args.seconds is None or time.monotonic() - began < args.seconds):
        while not stop:
            left = next_tick - time.monotonic()
            if left <= 0:
                break
            if waitset.wait(int(left * 1e9)) <= 0:
                continue
            for t in twists.take(N=1000):
                if not isinstance(t, Twist):
                    continue  # a writer gone (Cyclone's InvalidSample): no command in it
                now = time.monotonic()
                moved += advance(now)
                last_twist = now
                v = max(-args.max_speed, min(args.max_speed, t.linear.x))
                w = max(-args.max_turn, min(args.max_turn, t.angular.z))
                if log:
                    log.write(json.dumps({"t": now, "vx": t.linear.x, "vy": t.linear.y, "wz": t.angular.z}) + "\n")
        now = time.monotonic()
        if last_twist is not None and now - last_twist > args.watchdog_ms / 1000.0:
            moved += advance(last_twist + args.watchdog_ms / 1000.0)
            v = w = 0.0
        moved += advance(now)
        # Odometry's drift over the period: per axis, sigma = noise_m + noise_frac × distance.
        sigma = args.noise_m + args.noise_frac * moved
        moved = 0.0
        if sigma > 0:
            odo[0] += rng.gauss(0.0, sigma)
            odo[1] += rng.gauss(0.0, sigma)
        x, y, yaw = pose
        ox, oy, oyaw = odo
        ns = time.time_ns()
        truth.write(odometry(ns, "odom", "base_link", x, y, yaw, v, w, 0.0))
        odom.write(odometry(ns, "odom", "base_link", ox, oy, oyaw, v, w, max(sigma, 1e-6)))
        next_tick += dt
    if log:
        log.close()
    return 0


def echo(args):
    """The round trip's far end (see the module's doc)."""
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    twists, waitset, odom, _ = endpoints(args.domain, "/cmd_vel", "/odom")
    print(json.dumps({"ready": True}), flush=True)
    began = time.monotonic()
    while not stop and time.monotonic() - began < args.seconds:
        if waitset.wait(int(0.1 * 1e9)) <= 0:
            continue
        for t in twists.take(N=1000):
            if not isinstance(t, Twist):
                continue
            now = time.monotonic()
            odom.write(odometry(time.time_ns(), "odom", "base_link", 0.0, 0.0, 0.0, t.linear.x, t.angular.z, 0.0))
            print(json.dumps({"t": now, "vx": t.linear.x}), flush=True)
    return 0


def main(argv):
    if argv[1:] == ["encode"]:
        print(known_twist().serialize().hex())
        print(known_odometry().serialize().hex())
        return 0
    if argv[1:2] == ["drive"]:
        p = argparse.ArgumentParser(prog="fake_robot.py drive")
        p.add_argument("--domain", type=int, default=0)
        p.add_argument("--cmd-vel", default="/cmd_vel")
        p.add_argument("--odom", default="/odom")
        p.add_argument("--truth", default="/ground_truth")
        p.add_argument("--period-ms", type=float, default=20.0)
        p.add_argument("--max-speed", type=float, default=4.0, help="m/s")
        p.add_argument("--max-turn", type=float, default=39.27, help="rad/s")
        p.add_argument("--start", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("X", "Y", "YAW"))
        p.add_argument("--noise-m", type=float, default=0.0, help="odometry sigma per axis and period, m")
        p.add_argument("--noise-frac", type=float, default=0.0, help="odometry sigma per m travelled")
        p.add_argument("--watchdog-ms", type=float, default=500.0)
        p.add_argument("--seconds", type=float, default=None)
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--log", default=None, help="a JSON line per Twist received")
        return drive(p.parse_args(argv[2:]))
    if argv[1:2] == ["echo"]:
        p = argparse.ArgumentParser(prog="fake_robot.py echo")
        p.add_argument("--domain", type=int, default=0)
        p.add_argument("--seconds", type=float, default=60.0)
        return echo(p.parse_args(argv[2:]))
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
