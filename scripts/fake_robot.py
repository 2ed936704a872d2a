#!/usr/bin/env python3
"""A fake ROS 2 robot on Eclipse Cyclone DDS (its Python binding), independent of uvs's Rust
DDS stack: the ROS 2 message types uvs speaks, declared here from their .msg definitions with
ROS 2's DDS type names.

    fake_robot.py encode    print the CDR bytes (hex, one line each) of the known Twist and
                            Odometry that crates/uvs-ros/tests/cdr_interop.rs builds in Rust

Needs `pip install cyclonedds` (scripts/test installs it when missing).
"""

import sys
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


def main(argv):
    if argv[1:] == ["encode"]:
        print(known_twist().serialize().hex())
        print(known_odometry().serialize().hex())
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
