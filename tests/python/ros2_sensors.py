"""A ROS 2 robot's sensors for dmloc (``source.kind = "ros2"``), on PyPI ``cyclonedds``:
publishes a dataset's odometry as ``nav_msgs/msg/Odometry`` on ``/odom`` and its frames as
``sensor_msgs/msg/Image`` (``bgr8``, so the bridge's conversion is exercised) on
``/camera/image_raw``, at sensor rate with ROS (epoch) stamps, and prints each
``/amcl_pose`` the graph answers with. Run by ``tests/tests/ros2.rs``.

Inputs: the dataset's ``odometry.tum`` and ``frames.csv``, and the frames decoded to one
raw file of packed RGB8 (the test decodes the PNGs, so this needs no image library).
"""

import argparse
import math
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl.types import array, float64, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.idl import IdlStruct
from cyclonedds.util import duration

from ros2_peer import (
    Header, Point, Pose, PoseWithCovariance, PoseWithCovarianceStamped, Quaternion, Time,
    Vector3, stamp_ns, yaw,
)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


def ros_time(ns):
    return Time(ns // 1_000_000_000, ns % 1_000_000_000)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--frames-rgb", required=True)
    ap.add_argument("--width", type=int, required=True)
    ap.add_argument("--height", type=int, required=True)
    ap.add_argument("--timeout-s", type=float, default=120.0)
    args = ap.parse_args()

    odom = []
    for line in open(f"{args.dataset}/odometry.tum"):
        if line.startswith("#") or not line.strip():
            continue
        t, x, y, _z, qx, qy, qz, qw = map(float, line.split()[:8])
        odom.append((int(round(t * 1e9)), x, y, qz, qw))
    frames = []
    for line in open(f"{args.dataset}/frames.csv"):
        parts = line.strip().split(",")
        if len(parts) < 2 or not parts[1].isdigit():
            continue
        frames.append(int(parts[1]))
    size = args.width * args.height * 3
    raw = open(args.frames_rgb, "rb").read()
    assert len(raw) == size * len(frames), (len(raw), size, len(frames))

    dp = DomainParticipant(args.domain)
    reliable = Policy.Reliability.Reliable(duration(seconds=1))
    odom_w = DataWriter(dp, Topic(dp, "rt/odom", Odometry), qos=Qos(reliable, Policy.History.KeepLast(50)))
    image_w = DataWriter(dp, Topic(dp, "rt/camera/image_raw", Image), qos=Qos(reliable, Policy.History.KeepLast(10)))
    poses = DataReader(
        dp, Topic(dp, "rt/amcl_pose", PoseWithCovarianceStamped),
        qos=Qos(reliable, Policy.Durability.TransientLocal, Policy.History.KeepLast(200)),
    )
    deadline = time.monotonic() + args.timeout_s
    # camera-ingest subscribes once the graph's consumers are up.
    while not (image_w.get_matched_subscriptions() and odom_w.get_matched_subscriptions()):
        if time.monotonic() > deadline:
            print("FAIL camera-ingest never subscribed", flush=True)
            sys.exit(1)
        time.sleep(0.05)

    base_ns = time.time_ns() // 1_000_000_000 * 1_000_000_000  # ROS time: seconds since the epoch
    print(f"base_ns {base_ns}", flush=True)
    events = [(t, "o", k) for k, (t, *_r) in enumerate(odom)] + [(t, "f", k) for k, t in enumerate(frames)]
    events.sort()
    start = time.monotonic()
    t0 = events[0][0]
    got = {}

    def take():
        for m in poses.take(50):
            p = m.pose.pose
            got[stamp_ns(m.header.stamp)] = (p.position.x, p.position.y, yaw(p.orientation))

    for t, kind, k in events:
        wait = (t - t0) * 1e-9 - (time.monotonic() - start)
        if wait > 0:
            time.sleep(wait)
        header = Header(ros_time(base_ns + t), "odom" if kind == "o" else "camera")
        if kind == "o":
            _, x, y, qz, qw = odom[k]
            cov = [0.0] * 36
            odom_w.write(Odometry(
                header, "base_link",
                PoseWithCovariance(Pose(Point(x, y, 0.0), Quaternion(0.0, 0.0, qz, qw)), cov),
                TwistWithCovariance(Twist(Vector3(0.0, 0.0, 0.0), Vector3(0.0, 0.0, 0.0)), cov),
            ))
        else:
            rgb = raw[k * size:(k + 1) * size]
            bgr = bytearray(size)
            bgr[0::3], bgr[1::3], bgr[2::3] = rgb[2::3], rgb[1::3], rgb[0::3]
            image_w.write(Image(header, args.height, args.width, "bgr8", 0, args.width * 3, bytes(bgr)))
        take()
    print(f"published frames {len(frames)} odometry {len(odom)}", flush=True)
    want = {base_ns + t for t in frames}
    until = time.monotonic() + 10.0
    while time.monotonic() < until and not want.issubset(got):
        take()
        time.sleep(0.01)
    for s in sorted(got):
        x, y, th = got[s]
        print(f"pose {s - base_ns} {x:.4f} {y:.4f} {th:.5f}", flush=True)
    print("OK", flush=True)


if __name__ == "__main__":
    main()
