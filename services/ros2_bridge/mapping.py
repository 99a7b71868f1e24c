"""apfnav's messages ⇄ ROS 2 messages (docs/contract/ros2-mapping.md): pure functions over rosbags types.

| apfnav | ROS 2 | frames |
| --- | --- | --- |
| Odometry | nav_msgs/msg/Odometry | ``odom`` → child ``base_footprint``; yaw ⇄ quaternion (z, w) |
| LaserScan | sensor_msgs/msg/LaserScan | ``base_scan`` |
| Twist | geometry_msgs/msg/TwistStamped (or Twist) | ``base_link`` |
| DesiredPose | geometry_msgs/msg/PoseStamped | ``odom`` |
| RoutePlan | nav_msgs/msg/Path (topic ``plan``, as Nav2 names its global plan) | ``odom``; each pose faces the next |
| ObstacleMap | nav_msgs/msg/OccupancyGrid (topic ``map``, the route grid (P1)) | ``odom`` |
| Tracks | visualization_msgs/msg/MarkerArray (topic ``tracks``: a cylinder and a velocity arrow per mover) | ``odom`` |
| (sim time) | rosgraph_msgs/msg/Clock, tf2_msgs/msg/TFMessage | ``odom`` → ``base_footprint`` |
| map_pose (``apfnav localize``) | tf2_msgs/msg/TFMessage on ``tf`` | ``map`` → ``odom`` (the correction T) |

Sim time maps to ROS time as seconds + nanoseconds from 0. A real robot's
stamps are wall-clock (epoch) times: :class:`StampRebaser` turns them into
apfnav's small increasing stamps, the first one seen being 0.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from apfnav.common.messages import DesiredPose, LaserScan, Odometry, RoutePlan, Tracks, Twist
from apfnav.services.ros2_bridge.wire import typestore

ODOMETRY = "nav_msgs/msg/Odometry"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
TWIST = "geometry_msgs/msg/Twist"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"
CLOCK = "rosgraph_msgs/msg/Clock"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
MARKER = "visualization_msgs/msg/Marker"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
#: visualization_msgs/Marker's types and actions used here.
ARROW, CYLINDER = 0, 3
ADD, DELETEALL = 0, 3
#: A track's cylinder is drawn this tall, m (people), and lives this long without an update, s.
TRACK_HEIGHT_M = 1.7
TRACK_LIFETIME_S = 0.5


def _t(name: str) -> Any:
    return typestore().types[name]


def ros_time(seconds: float) -> Any:
    """builtin_interfaces/msg/Time of a non-negative time in seconds (nanoseconds rounded)."""
    return ros_time_ns(round(seconds * 1e9))


def ros_time_ns(total_ns: int) -> Any:
    """builtin_interfaces/msg/Time of a non-negative time in nanoseconds."""
    return _t("builtin_interfaces/msg/Time")(sec=total_ns // 1_000_000_000, nanosec=total_ns % 1_000_000_000)


def seconds_of(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _header(seconds: float, frame_id: str) -> Any:
    return _t("std_msgs/msg/Header")(stamp=ros_time(seconds), frame_id=frame_id)


def _vector(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return _t("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)


def _yaw_quaternion(theta: float) -> Any:
    return _t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def yaw_of(q: Any) -> float:
    """The heading of a quaternion (its rotation about z), in [−π, π]."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _pose(x: float, y: float, theta: float) -> Any:
    return _t("geometry_msgs/msg/Pose")(
        position=_t("geometry_msgs/msg/Point")(x=x, y=y, z=0.0), orientation=_yaw_quaternion(theta)
    )


def odometry_to_ros(odom: Odometry, header_time_s: float | None = None) -> Any:
    """nav_msgs/Odometry of apfnav's odometry (covariances zero: the sim's pose is ground truth).

    ``header_time_s`` stamps it with another clock (a robot's epoch time) instead of sim time.
    """
    return _t(ODOMETRY)(
        header=_header(odom.stamp if header_time_s is None else header_time_s, "odom"),
        child_frame_id="base_footprint",
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(
            pose=_pose(odom.x, odom.y, odom.theta), covariance=np.zeros(36)
        ),
        twist=_t("geometry_msgs/msg/TwistWithCovariance")(
            twist=_t(TWIST)(linear=_vector(x=odom.v), angular=_vector(z=odom.omega)), covariance=np.zeros(36)
        ),
    )


def odometry_from_ros(message: Any, stamp_s: float) -> Odometry:
    """apfnav's odometry of a nav_msgs/Odometry, at the (rebased) ``stamp_s``."""
    pose, twist = message.pose.pose, message.twist.twist
    return Odometry(
        stamp=stamp_s,
        x=pose.position.x,
        y=pose.position.y,
        theta=yaw_of(pose.orientation),
        v=twist.linear.x,
        omega=twist.angular.z,
    )


def scan_to_ros(scan: LaserScan) -> Any:
    return _t(LASER_SCAN)(
        header=_header(scan.stamp, "base_scan"),
        angle_min=scan.angle_min_rad,
        angle_max=scan.angle_max_rad,
        angle_increment=scan.angle_increment_rad,
        time_increment=0.0,
        scan_time=0.0,
        range_min=scan.range_min_m,
        range_max=scan.range_max_m,
        ranges=np.asarray(scan.ranges_m, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32),
    )


def scan_from_ros(message: Any, stamp_s: float, offset_x_m: float = 0.0) -> LaserScan:
    """apfnav's scan of a sensor_msgs/LaserScan; a NaN range (an erroneous measurement, REP 117) is no return."""
    ranges = np.asarray(message.ranges, dtype=float)
    ranges[np.isnan(ranges)] = np.inf
    return LaserScan(
        stamp=stamp_s,
        angle_min_rad=float(message.angle_min),
        angle_max_rad=float(message.angle_max),
        angle_increment_rad=float(message.angle_increment),
        range_min_m=float(message.range_min),
        range_max_m=float(message.range_max),
        ranges_m=ranges.tolist(),
        offset_x_m=offset_x_m,
    )


def twist_to_ros(command: Twist, stamped: bool = True, now: float | None = None) -> Any:
    """Twist or TwistStamped (frame base_link), stamped ``now`` (a real robot's clock) or the command's sim time."""
    twist = _t(TWIST)(linear=_vector(x=command.v), angular=_vector(z=command.omega))
    stamp = command.stamp if now is None else now
    return _t(TWIST_STAMPED)(header=_header(stamp, "base_link"), twist=twist) if stamped else twist


def twist_from_ros(message: Any, stamp_s: float) -> Twist:
    twist = message.twist if hasattr(message, "twist") else message
    return Twist(stamp=stamp_s, v=twist.linear.x, omega=twist.angular.z)


def pose_stamped(x: float, y: float, theta: float, stamp_s: float, frame_id: str) -> Any:
    return _t(POSE_STAMPED)(header=_header(stamp_s, frame_id), pose=_pose(x, y, theta))


def pose_to_ros(desired: DesiredPose) -> Any:
    return pose_stamped(desired.x, desired.y, desired.theta, desired.stamp, "odom")


def route_to_ros(plan: RoutePlan) -> Any:
    """The route as a Path in ``odom`` (empty when there is none); each pose's yaw points to the next point."""
    xs, ys = plan.xs, plan.ys
    poses = []
    for i in range(len(xs)):
        j = min(i + 1, len(xs) - 1)
        k = j - 1 if j == i else i  # the last pose keeps the heading of the last segment
        yaw = math.atan2(ys[j] - ys[k], xs[j] - xs[k]) if j != k else 0.0
        poses.append(_t(POSE_STAMPED)(header=_header(plan.stamp, "odom"), pose=_pose(xs[i], ys[i], yaw)))
    return _t(PATH)(header=_header(plan.stamp, "odom"), poses=poses)


def _marker(stamp_s: float, ns: str, ident: int, kind: int, action: int = ADD, **fields: Any) -> Any:
    """A visualization_msgs/Marker in ``odom`` with the fields not given at their zero value."""
    t = _t
    values: dict[str, Any] = {
        "header": _header(stamp_s, "odom"),
        "ns": ns,
        "id": ident,
        "type": kind,
        "action": action,
        "pose": _pose(0.0, 0.0, 0.0),
        "scale": _vector(),
        "color": t("std_msgs/msg/ColorRGBA")(r=0.08, g=0.67, b=0.67, a=0.8),
        "lifetime": t("builtin_interfaces/msg/Duration")(sec=0, nanosec=int(TRACK_LIFETIME_S * 1e9)),
        "frame_locked": False,
        "points": [],
        "colors": [],
        "texture_resource": "",
        "texture": t("sensor_msgs/msg/CompressedImage")(
            header=_header(stamp_s, "odom"), format="", data=np.zeros(0, dtype=np.uint8)
        ),
        "uv_coordinates": [],
        "text": "",
        "mesh_resource": "",
        "mesh_file": t("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, dtype=np.uint8)),
        "mesh_use_embedded_materials": False,
    }
    values.update(fields)
    return t(MARKER)(**values)


def tracks_to_ros(tracks: Tracks) -> Any:
    """The tracked movers as a MarkerArray in ``odom``: a DELETEALL (movers gone are gone), then per track a
    cylinder of its diameter (ns ``tracks``, id the track's) and an arrow to where it will be in a second
    (ns ``tracks/velocity``)."""
    t, stamp = _t, tracks.stamp
    markers = [_marker(stamp, "tracks", 0, CYLINDER, DELETEALL)]
    for m in tracks.tracks:
        size = 2.0 * m.radius
        markers.append(
            _marker(
                stamp,
                "tracks",
                m.id,
                CYLINDER,
                pose=_pose(m.x, m.y, math.atan2(m.vy, m.vx)),
                scale=_vector(size, size, TRACK_HEIGHT_M),
            )
        )
        ends = [
            t("geometry_msgs/msg/Point")(x=m.x, y=m.y, z=0.0),
            t("geometry_msgs/msg/Point")(x=m.x + m.vx, y=m.y + m.vy, z=0.0),
        ]
        markers.append(_marker(stamp, "tracks/velocity", m.id, ARROW, scale=_vector(0.03, 0.06, 0.0), points=ends))
    return t(MARKER_ARRAY)(markers=markers)


def occupancy_grid_to_ros(occupied: np.ndarray, x0: float, y0: float, resolution_m: float, stamp_s: float) -> Any:
    """nav_msgs/OccupancyGrid in ``odom`` of a boolean grid (row i along y from ``y0``, column j
    along x from ``x0``): 100 occupied, 0 free, row-major from the origin cell as map servers give it."""
    rows, cols = occupied.shape
    info = _t("nav_msgs/msg/MapMetaData")(
        map_load_time=ros_time(stamp_s),
        resolution=resolution_m,
        width=cols,
        height=rows,
        origin=_pose(x0, y0, 0.0),
    )
    data = np.where(occupied, 100, 0).astype(np.int8).ravel()
    return _t(OCCUPANCY_GRID)(header=_header(stamp_s, "odom"), info=info, data=data)


def clock_to_ros(stamp_s: float) -> Any:
    return _t(CLOCK)(clock=ros_time(stamp_s))


def tf_to_ros(odom: Odometry, parent: str = "odom", child: str = "base_footprint") -> Any:
    """tf ``parent`` → ``child`` at the pose of ``odom`` (by default odom → base_footprint, so RViz can place
    the robot; map → odom for a localizer's correction)."""
    transform = _t("geometry_msgs/msg/Transform")(
        translation=_vector(odom.x, odom.y, 0.0), rotation=_yaw_quaternion(odom.theta)
    )
    stamped = _t("geometry_msgs/msg/TransformStamped")(
        header=_header(odom.stamp, parent), child_frame_id=child, transform=transform
    )
    return _t(TF_MESSAGE)(transforms=[stamped])


def map_to_odom(map_pose: Odometry, odom: Odometry) -> Odometry:
    """(Z2)'s correction T = map_pose ∘ odom⁻¹ of one stamp, as a pose (for tf map → odom)."""
    from apfnav.common.localize import compose, inverse

    x, y, theta = compose((map_pose.x, map_pose.y, map_pose.theta), inverse((odom.x, odom.y, odom.theta)))
    return Odometry(stamp=odom.stamp, x=x, y=y, theta=theta)


class StampRebaser:
    """A robot's epoch stamps as apfnav stamps: seconds since the first one seen (never negative)."""

    def __init__(self) -> None:
        self.origin_s: float | None = None

    def __call__(self, stamp: Any) -> float:
        seconds = seconds_of(stamp)
        if self.origin_s is None:
            self.origin_s = seconds
        return max(0.0, seconds - self.origin_s)

    def of(self, stamp: Any) -> float | None:
        """The apfnav stamp of ``stamp`` without making it the origin (None before the first one)."""
        return None if self.origin_s is None else max(0.0, seconds_of(stamp) - self.origin_s)
