"""Write a dataset folder as a ROS 2 bag of standard messages (`reefmap export bag`), e.g. to try
`reefmap map` on a bag or to replay a simulated dive in RViz / Foxglove.

Topics: `/camera/image_raw` (sensor_msgs/Image rgb8, bgr8 or mono8) or `/camera/image_raw/compressed`
(sensor_msgs/CompressedImage png / jpeg), `/camera/camera_info` (CameraInfo), `/odometry` (nav_msgs/Odometry,
the estimated pose and covariance, frame `odom`, child `base_link`), `/tf_static` (base_link <- camera
optical frame, the mounting).
"""

from __future__ import annotations

import io
import os
from pathlib import Path

from PIL import Image
from rosbags.rosbag2 import StoragePlugin, Writer

from reefmap.io.atomic import atomic_folder
from reefmap.io.dataset import DatasetReader
from reefmap.io.ros_messages import (
    camera_info_message,
    compressed_image_message,
    image_message,
    odometry_message,
    ros2_typestore,
    tf_static_message,
)

__all__ = ["BAG_TOPICS", "write_dataset_bag"]

BAG_TOPICS = {
    "image": "/camera/image_raw",
    "compressed": "/camera/image_raw/compressed",
    "camera_info": "/camera/camera_info",
    "odometry": "/odometry",
    "tf_static": "/tf_static",
}
CAMERA_FRAME = "camera_optical"
BASE_FRAME = "base_link"
ODOM_FRAME = "odom"


def write_dataset_bag(
    dataset_dir: str | os.PathLike,
    out: str | os.PathLike,
    *,
    storage: str = "mcap",
    image_format: str = "rgb8",
    every: int = 1,
) -> Path:
    """Write the dataset's frames, camera, estimated poses and mounting into a new ROS 2 bag folder `out`.

    Args:
        dataset_dir: a dataset folder (the simulator's format).
        out: the bag folder to create (must not exist).
        storage: "mcap" or "sqlite3".
        image_format: "rgb8", "bgr8", "mono8" (sensor_msgs/Image) or "png", "jpeg" (CompressedImage).
        every: every N-th frame.

    Raises:
        ValueError: bad dataset, options, or an existing output.
        OSError: not writable.
    """
    plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
    if storage not in plugins:
        raise ValueError(f"--storage: expected one of {sorted(plugins)}, got {storage!r}")
    if image_format not in ("rgb8", "bgr8", "mono8", "png", "jpeg"):
        raise ValueError(f"--image-format: expected rgb8, bgr8, mono8, png or jpeg, got {image_format!r}")
    if every < 1:
        raise ValueError(f"--every: must be >= 1, got {every}")
    out_path = Path(out)
    if out_path.exists():
        raise ValueError(f"{out_path}: exists already; choose a new bag folder")
    reader = DatasetReader(dataset_dir)
    camera = reader.camera()
    poses = reader.poses()[::every]
    if not poses:
        raise ValueError(f"{dataset_dir}: no frames")
    store = ros2_typestore()
    compressed = image_format in ("png", "jpeg")
    image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    with atomic_folder(out_path) as partial, Writer(partial, version=9, storage_plugin=plugins[storage]) as writer:
        image_conn = writer.add_connection(
            BAG_TOPICS["compressed" if compressed else "image"], image_type, typestore=store
        )
        info_conn = writer.add_connection(BAG_TOPICS["camera_info"], "sensor_msgs/msg/CameraInfo", typestore=store)
        odom_conn = writer.add_connection(BAG_TOPICS["odometry"], "nav_msgs/msg/Odometry", typestore=store)
        tf_conn = writer.add_connection(BAG_TOPICS["tf_static"], "tf2_msgs/msg/TFMessage", typestore=store)
        first = poses[0].stamp_ns
        tf = tf_static_message(store, reader.base_from_sensor(), first, BASE_FRAME, CAMERA_FRAME)
        writer.write(tf_conn, first, store.serialize_cdr(tf, "tf2_msgs/msg/TFMessage"))
        for record in poses:
            stamp = record.stamp_ns
            odom = odometry_message(store, record.estimate, stamp, ODOM_FRAME, BASE_FRAME)
            writer.write(odom_conn, stamp, store.serialize_cdr(odom, "nav_msgs/msg/Odometry"))
            info = camera_info_message(store, camera, stamp, CAMERA_FRAME)
            writer.write(info_conn, stamp, store.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
            image = reader.image(record.frame)
            if compressed:
                buffer = io.BytesIO()
                Image.fromarray(image).save(buffer, format="PNG" if image_format == "png" else "JPEG", quality=95)
                msg = compressed_image_message(store, buffer.getvalue(), image_format, stamp, CAMERA_FRAME)
            else:
                msg = image_message(store, image, stamp, CAMERA_FRAME, image_format)
            writer.write(image_conn, stamp, store.serialize_cdr(msg, image_type))
    return out_path
