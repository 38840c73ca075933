"""ROS message types and builders (through `rosbags`, no ROS install): the standard messages reefmap reads
and writes, and grid_map_msgs/GridMap (not in rosbags' stores; registered from its ROS 2 definition).

Conventions (REP-103 / REP-105): the map / odom frame is ENU (z up), the vehicle's base frame FLU
(x forward, y left, z up), the camera's optical frame x right, y down, z forward. A ROS pose covariance is
(x, y, z, rotation about x, y, z) row-major; reefmap reads it as (x, y, z, roll, pitch, yaw), the same to
first order for the small angular errors a navigation filter reports (robot_localization's state is RPY).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import PoseWithCovariance, Transform

__all__ = [
    "GRID_MAP_MSG",
    "GRID_MAP_TYPE",
    "camera_info_message",
    "header",
    "image_message",
    "odometry_message",
    "pose_message",
    "ros2_typestore",
    "stamp_ns_of",
    "tf_static_message",
    "transform_of",
]

GRID_MAP_TYPE = "grid_map_msgs/msg/GridMap"
GRID_MAP_INFO_TYPE = "grid_map_msgs/msg/GridMapInfo"
# The ROS 2 definitions of ANYbotics grid_map (branch ros2), the layout elevation_mapping publishes.
GRID_MAP_MSG = """std_msgs/Header header
grid_map_msgs/GridMapInfo info
string[] layers
string[] basic_layers
std_msgs/Float32MultiArray[] data
uint16 outer_start_index
uint16 inner_start_index
"""
GRID_MAP_INFO_MSG = """float64 resolution
float64 length_x
float64 length_y
geometry_msgs/Pose pose
"""


@lru_cache(maxsize=1)
def ros2_typestore() -> Typestore:
    """ROS 2 Humble's standard types plus grid_map_msgs."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(GRID_MAP_INFO_MSG, GRID_MAP_INFO_TYPE))
    types.update(get_types_from_msg(GRID_MAP_MSG, GRID_MAP_TYPE))
    store.register(types)
    return store


def header(store: Typestore, stamp_ns: int, frame_id: str):
    """std_msgs/Header at `stamp_ns` (ns since the epoch)."""
    time = store.types["builtin_interfaces/msg/Time"](sec=int(stamp_ns) // 10**9, nanosec=int(stamp_ns) % 10**9)
    return store.types["std_msgs/msg/Header"](stamp=time, frame_id=frame_id)


def stamp_ns_of(message) -> int:
    """Nanoseconds of a message's header stamp (ROS 1 and 2 alike in rosbags)."""
    stamp = message.header.stamp
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def _pose(store: Typestore, transform: Transform):
    t = transform.translation_m
    q = transform.quaternion_xyzw
    point = store.types["geometry_msgs/msg/Point"](x=float(t[0]), y=float(t[1]), z=float(t[2]))
    quat = store.types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    return store.types["geometry_msgs/msg/Pose"](position=point, orientation=quat)


def transform_of(pose_or_transform) -> Transform:
    """A `Transform` from a geometry_msgs/Pose (position, orientation) or Transform (translation, rotation).

    Raises:
        ValueError: non-finite values or a zero quaternion.
    """
    if hasattr(pose_or_transform, "position"):
        p, q = pose_or_transform.position, pose_or_transform.orientation
    else:
        p, q = pose_or_transform.translation, pose_or_transform.rotation
    return Transform.from_quaternion([q.x, q.y, q.z, q.w], [p.x, p.y, p.z])


def camera_info_message(store: Typestore, camera: PinholeCamera, stamp_ns: int, frame_id: str):
    """sensor_msgs/CameraInfo of a plumb_bob camera (P = [K | 0], R = I)."""
    k = camera.intrinsic_matrix
    roi = store.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return store.types["sensor_msgs/msg/CameraInfo"](
        header=header(store, stamp_ns, frame_id),
        height=camera.height_px,
        width=camera.width_px,
        distortion_model="plumb_bob",
        d=np.asarray(camera.distortion, dtype=np.float64),
        k=k.ravel().astype(np.float64),
        r=np.eye(3).ravel(),
        p=np.hstack([k, np.zeros((3, 1))]).ravel(),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def image_message(store: Typestore, image_rgb: NDArray[np.uint8], stamp_ns: int, frame_id: str, encoding="rgb8"):
    """sensor_msgs/Image of an (H, W, 3) RGB uint8 image as rgb8, bgr8 or (its luminance) mono8."""
    if encoding == "rgb8":
        data = image_rgb
    elif encoding == "bgr8":
        data = image_rgb[..., ::-1]
    elif encoding == "mono8":
        data = np.round(image_rgb @ np.array([0.299, 0.587, 0.114])).astype(np.uint8)
    else:
        raise ValueError(f"image_message: encoding {encoding!r} not one of rgb8, bgr8, mono8")
    data = np.ascontiguousarray(data)
    h, w = data.shape[:2]
    channels = 1 if data.ndim == 2 else data.shape[2]
    return store.types["sensor_msgs/msg/Image"](
        header=header(store, stamp_ns, frame_id),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * channels,
        data=data.reshape(-1),
    )


def compressed_image_message(store: Typestore, encoded: bytes, fmt: str, stamp_ns: int, frame_id: str):
    """sensor_msgs/CompressedImage of already encoded bytes (`fmt` e.g. 'png', 'jpeg', 'rgb8; jpeg ...')."""
    return store.types["sensor_msgs/msg/CompressedImage"](
        header=header(store, stamp_ns, frame_id), format=fmt, data=np.frombuffer(encoded, dtype=np.uint8)
    )


def _pose_with_covariance(store: Typestore, pose: PoseWithCovariance):
    return store.types["geometry_msgs/msg/PoseWithCovariance"](
        pose=_pose(store, pose.transform), covariance=pose.covariance.ravel().astype(np.float64)
    )


def pose_message(store: Typestore, pose: PoseWithCovariance, stamp_ns: int, frame_id: str):
    """geometry_msgs/PoseWithCovarianceStamped."""
    return store.types["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=header(store, stamp_ns, frame_id), pose=_pose_with_covariance(store, pose)
    )


def odometry_message(store: Typestore, pose: PoseWithCovariance, stamp_ns: int, frame_id: str, child_frame_id: str):
    """nav_msgs/Odometry with the pose and its covariance (twist zero, with zero covariance: unknown)."""
    vector = store.types["geometry_msgs/msg/Vector3"]
    twist = store.types["geometry_msgs/msg/Twist"](
        linear=vector(x=0.0, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=0.0)
    )
    return store.types["nav_msgs/msg/Odometry"](
        header=header(store, stamp_ns, frame_id),
        child_frame_id=child_frame_id,
        pose=_pose_with_covariance(store, pose),
        twist=store.types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


def tf_static_message(store: Typestore, parent_from_child: Transform, stamp_ns: int, parent: str, child: str):
    """tf2_msgs/TFMessage with one geometry_msgs/TransformStamped `parent` <- `child`."""
    t = parent_from_child.translation_m
    q = parent_from_child.quaternion_xyzw
    transform = store.types["geometry_msgs/msg/Transform"](
        translation=store.types["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
        rotation=store.types["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        ),
    )
    stamped = store.types["geometry_msgs/msg/TransformStamped"](
        header=header(store, stamp_ns, parent), child_frame_id=child, transform=transform
    )
    return store.types["tf2_msgs/msg/TFMessage"](transforms=[stamped])
