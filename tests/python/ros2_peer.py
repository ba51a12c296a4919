"""An independent ROS 2 peer for dmloc's bridge: PyPI ``cyclonedds`` (Eclipse Cyclone DDS,
not the bridge's RustDDS), with ROS 2's DDS type and topic names declared here from the
``.msg`` definitions. Run by ``tests/tests/ros2.rs`` against a running graph:

1. reads ``/amcl_pose`` (and ``/tf``, the belief grid, the status) while the graph runs and
   prints the first pose as it arrived;
2. measures the bridge's added latency: each pose's arrival on iceoryx2 (dmloc's Python
   binding, in this process) against the same pose's arrival on DDS;
3. publishes an ``/initialpose`` and waits for ``/amcl_pose`` to move there;
4. calls the ``std_srvs/srv/Empty`` re-localisation service (rmw_cyclonedds' request
   header) and waits for its reply and for the status to say the pose is gone.

Prints one ``key value`` line per result; exits non-zero on the first failure.
"""

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int8, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "shared", "msgs", "bindings", "python"))
import dmloc_msgs  # noqa: E402


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class PoseWithCovarianceStamped(
    IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovarianceStamped_"
):
    header: Header
    pose: PoseWithCovariance


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3
    rotation: Quaternion


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header
    child_frame_id: str
    transform: Transform


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped]


@dataclass
class MapMetaData(IdlStruct, typename="nav_msgs::msg::dds_::MapMetaData_"):
    map_load_time: Time
    resolution: float32
    width: uint32
    height: uint32
    origin: Pose


@dataclass
class OccupancyGrid(IdlStruct, typename="nav_msgs::msg::dds_::OccupancyGrid_"):
    header: Header
    info: MapMetaData
    data: sequence[int8]


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: sequence[DiagnosticStatus]


@dataclass
class Empty(IdlStruct, typename="std_msgs::msg::dds_::Empty_"):
    structure_needs_at_least_one_member: uint8


@dataclass
class EmptyRequest(IdlStruct, typename="std_srvs::srv::dds_::Empty_Request_"):
    # rmw_cyclonedds' request header: the client's GUID (last 8 bytes) and a sequence
    # number, before the message's own (placeholder) member.
    guid: array[uint8, 8]
    seq_high: int32
    seq_low: uint32
    structure_needs_at_least_one_member: uint8


@dataclass
class EmptyResponse(IdlStruct, typename="std_srvs::srv::dds_::Empty_Response_"):
    guid: array[uint8, 8]
    seq_high: int32
    seq_low: uint32
    structure_needs_at_least_one_member: uint8


def yaw(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def stamp_ns(t):
    return t.sec * 1_000_000_000 + t.nanosec


def fail(why):
    print(f"FAIL {why}", flush=True)
    sys.exit(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--poses", type=int, default=60, help="poses to time")
    ap.add_argument("--initial-pose", type=float, nargs=3, metavar=("X", "Y", "YAW"), required=True)
    ap.add_argument("--timeout-s", type=float, default=60.0)
    ap.add_argument("--only-poses", action="store_true", help="stop after timing the poses")
    args = ap.parse_args()

    dp = DomainParticipant(args.domain)
    reliable = Policy.Reliability.Reliable(duration(seconds=1))
    latched = Qos(reliable, Policy.Durability.TransientLocal, Policy.History.KeepLast(1))
    volatile = Qos(reliable, Policy.Durability.Volatile, Policy.History.KeepLast(100))
    pose_reader = DataReader(dp, Topic(dp, "rt/amcl_pose", PoseWithCovarianceStamped), qos=latched)
    tf_reader = DataReader(dp, Topic(dp, "rt/tf", TFMessage), qos=volatile)
    grid_reader = DataReader(dp, Topic(dp, "rt/dmloc/belief", OccupancyGrid), qos=latched)
    status_reader = DataReader(dp, Topic(dp, "rt/dmloc/status", DiagnosticArray), qos=volatile)
    initial = DataWriter(
        dp, Topic(dp, "rt/initialpose", PoseWithCovarianceStamped), qos=Qos(reliable, Policy.History.KeepLast(10))
    )
    service_qos = Qos(reliable, Policy.Durability.Volatile, Policy.History.KeepLast(10))
    requests = DataWriter(
        dp, Topic(dp, "rq/reinitialize_global_localizationRequest", EmptyRequest), qos=service_qos
    )
    replies = DataReader(
        dp, Topic(dp, "rr/reinitialize_global_localizationReply", EmptyResponse), qos=service_qos
    )

    # dmloc's own pose stream, for the latency: the same pose on both sides.
    import iceoryx2 as iox2

    me = dmloc_msgs.node(f"py-ros2-peer-{os.getpid()}")
    iox_sub = (
        me.service_builder(dmloc_msgs.service_name("pose"))
        .publish_subscribe(dmloc_msgs.PoseEstimate)
        .open()
        .subscriber_builder()
        .create()
    )

    deadline = time.monotonic() + args.timeout_s
    on_iox, on_dds = {}, {}
    first = None
    tf_seen = grid_seen = status_seen = 0
    last_status = None
    last_pose = None

    def poll():
        nonlocal first, tf_seen, grid_seen, status_seen, last_status, last_pose
        now = time.monotonic_ns()
        while True:
            s = iox_sub.receive()
            if s is None:
                break
            p = dmloc_msgs.PoseEstimate.from_buffer_copy(s.payload().contents)
            s.delete()
            on_iox.setdefault(p.header.stamp_ns, now)
        for m in pose_reader.take(50):
            on_dds.setdefault(stamp_ns(m.header.stamp), now)
            last_pose = m
            if first is None:
                first = m
        for m in tf_reader.take(100):
            tf_seen += 1
            if tf_seen == 1:
                t = m.transforms[0]
                print(f"tf {t.header.frame_id} -> {t.child_frame_id} stamp_ns {stamp_ns(t.header.stamp)}"
                      f" x {t.transform.translation.x:.3f} y {t.transform.translation.y:.3f}"
                      f" yaw {yaw(t.transform.rotation):.4f}", flush=True)
        for m in grid_reader.take(10):
            grid_seen += 1
            if grid_seen == 1:
                peak = max(m.data) if len(m.data) else None
                print(f"grid {m.header.frame_id} {m.info.width} x {m.info.height} cell_m {m.info.resolution:.3f}"
                      f" cells {len(m.data)} peak {peak}", flush=True)
        for m in status_reader.take(100):
            status_seen += 1
            last_status = m.status[0]

    # 1 + 2: poses on both sides.
    while len(set(on_iox) & set(on_dds)) < args.poses:
        if time.monotonic() > deadline:
            fail(f"only {len(set(on_iox) & set(on_dds))} of {args.poses} poses seen on both sides "
                 f"(iceoryx2 {len(on_iox)}, DDS {len(on_dds)})")
        poll()
        time.sleep(0.0005)
    m = first
    q = m.pose.pose.orientation
    print(f"amcl_pose_type geometry_msgs::msg::dds_::PoseWithCovarianceStamped_", flush=True)
    print(f"amcl_pose {m!r}", flush=True)
    c = m.pose.covariance
    print(f"amcl_pose_summary frame {m.header.frame_id} stamp_ns {stamp_ns(m.header.stamp)}"
          f" x {m.pose.pose.position.x:.3f} y {m.pose.pose.position.y:.3f} yaw {yaw(q):.4f}"
          f" var_x {c[0]:.5f} var_y {c[7]:.5f} var_yaw {c[35]:.6f} cov_xy {c[1]:.6f} cov_x_yaw {c[5]:.6f}",
          flush=True)
    both = sorted(set(on_iox) & set(on_dds))
    lat_ms = sorted((on_dds[k] - on_iox[k]) / 1e6 for k in both)
    pct = lambda q: lat_ms[min(len(lat_ms) - 1, int(q * len(lat_ms)))]
    print(f"latency_ms n {len(lat_ms)} p50 {pct(0.5):.3f} p99 {pct(0.99):.3f} max {lat_ms[-1]:.3f}", flush=True)
    if args.only_poses:
        print("OK", flush=True)
        return
    while (tf_seen == 0 or grid_seen == 0 or status_seen == 0) and time.monotonic() < deadline:
        poll()
        time.sleep(0.001)
    print(f"seen tf {tf_seen} grid {grid_seen} status {status_seen}", flush=True)
    if last_status is not None:
        print(f"status level {last_status.level} message {last_status.message} "
              + " ".join(f"{kv.key}={kv.value}" for kv in last_status.values), flush=True)

    # 3: an initial pose moves the estimate.
    def set_pose(x, y, th):
        cov = [0.0] * 36
        cov[0], cov[7], cov[35] = 0.25, 0.25, 0.0685  # RViz's "2D Pose Estimate"
        msg = PoseWithCovarianceStamped(
            Header(Time(0, 0), "map"),
            PoseWithCovariance(
                Pose(Point(x, y, 0.0), Quaternion(0.0, 0.0, math.sin(th / 2), math.cos(th / 2))), cov
            ),
        )
        # Until the bridge's subscription has matched, a sample would be lost.
        while initial.get_matched_subscriptions() == [] and time.monotonic() < deadline:
            time.sleep(0.01)
        initial.write(msg)
        sent = time.monotonic()
        while True:
            if time.monotonic() > deadline:
                p = last_pose.pose.pose.position if last_pose else None
                fail(f"/amcl_pose did not move to ({x}, {y}) after /initialpose: last {p}")
            poll()
            if last_pose is not None and last_status is not None and last_status.message != "unknown":
                p = last_pose.pose.pose.position
                if math.hypot(p.x - x, p.y - y) < 5.0:
                    print(f"initialpose_moved x {p.x:.3f} y {p.y:.3f} after_s {time.monotonic() - sent:.3f}",
                          flush=True)
                    return
            time.sleep(0.001)

    def wait_status(words, what):
        while last_status is None or last_status.message not in words:
            if time.monotonic() > deadline:
                fail(f"the status did not show {what}: {last_status}")
            poll()
            time.sleep(0.001)
        print(f"{what}_status {last_status.message}", flush=True)

    x, y, th = args.initial_pose
    set_pose(x, y, th)

    # 4: re-localisation, by the topic and by the service (as rmw_cyclonedds calls it).
    relocalise = DataWriter(dp, Topic(dp, "rt/dmloc/relocalise", Empty), qos=Qos(reliable, Policy.History.KeepLast(10)))
    while relocalise.get_matched_subscriptions() == [] and time.monotonic() < deadline:
        time.sleep(0.01)
    relocalise.write(Empty(0))
    wait_status(("unknown",), "relocalise_topic")
    set_pose(x + 10.0, y - 10.0, th)
    while requests.get_matched_subscriptions() == [] and time.monotonic() < deadline:
        time.sleep(0.01)
    guid = list(os.urandom(8))
    requests.write(EmptyRequest(guid, 0, 7, 0))
    answered = False
    while not answered:
        if time.monotonic() > deadline:
            fail("no reply from the re-localisation service")
        for r in replies.take(10):
            if list(r.guid) == guid and r.seq_low == 7:
                answered = True
        poll()
        time.sleep(0.001)
    print("relocalise_service replied", flush=True)
    wait_status(("unknown",), "relocalise_service")
    print("OK", flush=True)


if __name__ == "__main__":
    main()
