"""dmloc's topic payloads for Python clients (ctypes, for PyPI ``iceoryx2`` 0.10).

The structures mirror ``dmloc-msgs`` (``#[repr(C)]``) field for field and carry the same
iceoryx2 type names, so a Python process opens the same services as the Rust ones. A test
of the Rust crate checks every size and field offset here against Rust's.

Run as a script::

    python3 dmloc_msgs.py poses [-n COUNT]        # follow the pose, one line each
    python3 dmloc_msgs.py set-pose X_M Y_M YAW_RAD [--floor N]  # nav2's initial pose
    python3 dmloc_msgs.py belief [--out FILE.pgm]  # draw the belief's xy marginal

The topic prefix comes from ``DMLOC_PREFIX`` (default ``dmloc``).
"""

import argparse
import ctypes
import os
import sys
import time

LAYOUT_VERSION = 5
MAX_MODES = 4
SERVICE_NAME_BYTES = 32
LAST_ERROR_BYTES = 128
MAX_SERVICES = 8
CONTROL_MESSAGE_BYTES = 128
DEFAULT_PREFIX = "dmloc"
PREFIX_ENV = "DMLOC_PREFIX"

POSE_STATUS = {0: "unknown", 1: "ok", 2: "ambiguous", 3: "lost"}
SERVICE_STATE = {0: "unknown", 1: "starting", 2: "running", 3: "restarting", 4: "failed", 5: "stopped"}
CONTROL_SET_POSE, CONTROL_RELOCALISE, CONTROL_STATUS = 1, 2, 3
ANY_FLOOR = 0xFFFF_FFFF  # ControlRequest.floor: not known
PIXEL_RGB8, PIXEL_GRAY8 = 1, 2
ODOMETRY_LINEAR_VELOCITY_VALID, ODOMETRY_ANGULAR_VELOCITY_VALID = 1, 2


def _named(name):
    """Class decorator: the iceoryx2 type name the Rust type declares."""

    def deco(cls):
        cls.type_name = staticmethod(lambda: name)
        return cls

    return deco


@_named("DmlocHeader")
class Header(ctypes.Structure):
    _fields_ = [
        ("layout_version", ctypes.c_uint32),
        ("_pad", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("source_seq", ctypes.c_uint64),
        ("source_stamp_ns", ctypes.c_uint64),
    ]


@_named("DmlocPose2")
class Pose2(ctypes.Structure):
    _fields_ = [("x_m", ctypes.c_double), ("y_m", ctypes.c_double), ("yaw_rad", ctypes.c_double)]


@_named("DmlocMode")
class Mode(ctypes.Structure):
    _fields_ = [
        ("x_m", ctypes.c_double),
        ("y_m", ctypes.c_double),
        ("yaw_rad", ctypes.c_double),
        ("mass", ctypes.c_double),
        ("floor", ctypes.c_uint32),
        ("_pad", ctypes.c_uint32),
    ]


Covariance3 = ctypes.c_double * 9


# The header and grid of a plane (the `likelihood` and `belief` topics' user headers).
_PLANE_FIELDS = [
    ("header", Header),
    ("width", ctypes.c_uint32),
    ("height", ctypes.c_uint32),
    ("origin_x_m", ctypes.c_double),
    ("origin_y_m", ctypes.c_double),
    ("cell_m", ctypes.c_double),
]


@_named("DmlocLikelihoodHeader")
class LikelihoodHeader(ctypes.Structure):
    _fields_ = _PLANE_FIELDS + [
        ("frames_dropped", ctypes.c_uint64),
        ("frames_rejected", ctypes.c_uint64),
        ("plane_count", ctypes.c_uint32),
        ("_pad", ctypes.c_uint32),
    ]


@_named("DmlocBeliefHeader")
class BeliefHeader(ctypes.Structure):
    _fields_ = list(_PLANE_FIELDS)


@_named("DmlocPoseEstimate")
class PoseEstimate(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("pose_in_map", Pose2),
        ("covariance", Covariance3),
        ("status", ctypes.c_uint32),
        ("mode_count", ctypes.c_uint32),
        ("entropy_nats", ctypes.c_double),
        ("modes", Mode * MAX_MODES),
        ("map_to_odom", Pose2),
        ("odom_age_ns", ctypes.c_uint64),
        ("inputs_dropped", ctypes.c_uint64),
        ("inputs_rejected", ctypes.c_uint64),
        ("floor", ctypes.c_uint32),
        ("floor_count", ctypes.c_uint32),
        ("floor_probability", ctypes.c_double),
    ]


@_named("DmlocFrameHeader")
class FrameHeader(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("stride_bytes", ctypes.c_uint32),
        ("pixel_format", ctypes.c_uint32),
        ("camera_id", ctypes.c_uint32),
        ("camera_count", ctypes.c_uint32),
    ]


@_named("DmlocOdometry")
class Odometry(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("pose_in_odom", Pose2),
        ("linear_velocity_mps", ctypes.c_double),
        ("angular_velocity_radps", ctypes.c_double),
        ("flags", ctypes.c_uint32),
        ("_pad", ctypes.c_uint32),
    ]


@_named("DmlocGroundTruth")
class GroundTruth(ctypes.Structure):
    _fields_ = [("header", Header), ("pose_in_map", Pose2)]


@_named("DmlocServiceHealth")
class ServiceHealth(ctypes.Structure):
    _fields_ = [
        ("name", ctypes.c_uint8 * SERVICE_NAME_BYTES),
        ("state", ctypes.c_uint32),
        ("restarts", ctypes.c_uint32),
        ("drops", ctypes.c_uint64),
        ("rejected", ctypes.c_uint64),
        ("last_error", ctypes.c_uint8 * LAST_ERROR_BYTES),
        ("pid", ctypes.c_uint32),
        ("_pad", ctypes.c_uint32),
    ]


@_named("DmlocHealth")
class Health(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("count", ctypes.c_uint32),
        ("_pad", ctypes.c_uint32),
        ("services", ServiceHealth * MAX_SERVICES),
    ]


@_named("DmlocControlRequest")
class ControlRequest(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("kind", ctypes.c_uint32),
        ("floor", ctypes.c_uint32),
        ("pose_in_map", Pose2),
        ("covariance", Covariance3),
    ]


@_named("DmlocControlResponse")
class ControlResponse(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("ok", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("pose_in_map", Pose2),
        ("covariance", Covariance3),
        ("entropy_nats", ctypes.c_double),
        ("message", ctypes.c_uint8 * CONTROL_MESSAGE_BYTES),
    ]


# Every payload type, for the layout check.
PAYLOADS = [
    Header, Pose2, Mode, LikelihoodHeader, BeliefHeader, PoseEstimate, FrameHeader,
    Odometry, GroundTruth, ServiceHealth, Health, ControlRequest, ControlResponse,
]


def text(raw):
    """A NUL-padded UTF-8 field (names, errors, messages) as str."""
    return bytes(raw).split(b"\0", 1)[0].decode("utf-8", "replace")


def check_version(header):
    """Refuses a value written with another layout than this module's."""
    if header.layout_version != LAYOUT_VERSION:
        raise ValueError(
            f"layout version {header.layout_version}, this module reads {LAYOUT_VERSION}"
        )


def service_name(topic, prefix=None):
    """``{prefix}/{topic}``: prefix from DMLOC_PREFIX unless given."""
    import iceoryx2 as iox2

    prefix = prefix or os.environ.get(PREFIX_ENV, DEFAULT_PREFIX)
    return iox2.ServiceName.new(f"{prefix}/{topic}")


def node(name):
    import iceoryx2 as iox2

    return iox2.NodeBuilder.new().name(iox2.NodeName.new(name)).create(iox2.ServiceType.Ipc)


def poses(n, prefix=None):
    """Yields each PoseEstimate (a copy) as the grid publishes it."""
    import iceoryx2 as iox2

    me = node(f"py-pose-{os.getpid()}")
    sub = (
        me.service_builder(service_name("pose", prefix))
        .publish_subscribe(PoseEstimate)
        .open()
        .subscriber_builder()
        .create()
    )
    wake = (
        me.service_builder(service_name("pose", prefix)).event().open().listener_builder().create()
    )
    while True:
        sample = sub.receive()
        if sample is None:
            wake.timed_wait(iox2.Duration.from_millis(500))
            continue
        p = PoseEstimate.from_buffer_copy(sample.payload().contents)
        sample.delete()
        check_version(p.header)
        yield p
        n -= 1
        if n == 0:
            return


def set_pose(x_m, y_m, yaw_rad, sigma_m=1.0, sigma_yaw_rad=0.2, prefix=None, timeout_s=5.0, floor=None):
    """Sends nav2's initial pose to the grid (on ``floor``, or every floor when None);
    returns its ControlResponse."""
    import iceoryx2 as iox2

    me = node(f"py-set-pose-{os.getpid()}")
    name = service_name("control", prefix)
    client = (
        me.service_builder(name)
        .request_response(ControlRequest, ControlResponse)
        .open()
        .client_builder()
        .create()
    )
    notifier = me.service_builder(name).event().open().notifier_builder().create()
    req = ControlRequest()
    req.header.layout_version = LAYOUT_VERSION
    req.header.seq = os.getpid()
    req.header.stamp_ns = time.time_ns()
    req.kind = CONTROL_SET_POSE
    req.floor = ANY_FLOOR if floor is None else floor
    req.pose_in_map = Pose2(x_m, y_m, yaw_rad)
    cov = [0.0] * 9
    cov[0] = cov[4] = sigma_m**2
    cov[8] = sigma_yaw_rad**2
    req.covariance = Covariance3(*cov)
    pending = client.send_copy(req)
    notifier.notify()
    until = time.monotonic() + timeout_s
    while time.monotonic() < until:
        r = pending.receive()
        if r is not None:
            out = ControlResponse.from_buffer_copy(r.payload().contents)
            r.delete()
            check_version(out.header)
            return out
        time.sleep(0.005)
    raise TimeoutError(f"no answer on {name} within {timeout_s} s: is dmloc running?")


def belief(prefix=None, timeout_s=10.0):
    """The next belief marginal: (BeliefHeader, rows of floats, y up)."""
    import iceoryx2 as iox2

    me = node(f"py-belief-{os.getpid()}")
    sub = (
        me.service_builder(service_name("belief", prefix))
        .publish_subscribe(iox2.Slice[ctypes.c_float])
        .user_header(BeliefHeader)
        .open()
        .subscriber_builder()
        .create()
    )
    until = time.monotonic() + timeout_s
    while time.monotonic() < until:
        sample = sub.receive()
        if sample is not None:
            h = BeliefHeader.from_buffer_copy(sample.user_header().contents)
            check_version(h.header)
            data = sample.payload()
            values = [data[i] for i in range(h.width * h.height)]
            sample.delete()
            rows = [values[y * h.width : (y + 1) * h.width] for y in range(h.height)]
            return h, rows
        time.sleep(0.01)
    raise TimeoutError("no belief within the timeout: is dmloc running?")


def _pose_line(p):
    return (
        f"seq {p.header.seq} x_m {p.pose_in_map.x_m:.3f} y_m {p.pose_in_map.y_m:.3f} "
        f"yaw_rad {p.pose_in_map.yaw_rad:.3f} status {POSE_STATUS.get(p.status, p.status)} "
        f"modes {p.mode_count} entropy_nats {p.entropy_nats:.2f} "
        f"floor {p.floor} floor_probability {p.floor_probability:.3f}"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description="dmloc clients in Python")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("poses")
    p.add_argument("-n", "--count", type=int, default=0)
    s = sub.add_parser("set-pose")
    for a in ("x_m", "y_m", "yaw_rad"):
        s.add_argument(a, type=float)
    s.add_argument("--floor", type=int, default=None, help="the floor (default: not known)")
    b = sub.add_parser("belief")
    b.add_argument("--out", default="belief.pgm")
    args = ap.parse_args(argv)
    if args.cmd == "poses":
        for pose in poses(args.count):
            print(_pose_line(pose), flush=True)
    elif args.cmd == "set-pose":
        r = set_pose(args.x_m, args.y_m, args.yaw_rad, floor=args.floor)
        print(
            f"ok {bool(r.ok)} x_m {r.pose_in_map.x_m:.3f} y_m {r.pose_in_map.y_m:.3f} "
            f"status {POSE_STATUS.get(r.status, r.status)}: {text(r.message)}"
        )
        return 0 if r.ok else 1
    else:
        h, rows = belief()
        peak = max(max(r) for r in rows) or 1.0
        # PGM, top row first: the map's y axis points up.
        with open(args.out, "wb") as f:
            f.write(f"P5 {h.width} {h.height} 255\n".encode())
            for r in reversed(rows):
                f.write(bytes(min(255, int(255 * v / peak)) for v in r))
        shades = " .:-=+*#%@"
        for r in reversed(rows[:: max(1, h.height // 20)]):
            print("".join(shades[min(9, int(9 * v / peak))] for v in r[:: max(1, h.width // 40)]))
        print(f"belief {h.width} x {h.height} cells of {h.cell_m} m -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
