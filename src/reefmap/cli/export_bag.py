"""`reefmap export-bag DATASET --out BAG`: a dataset folder as a ROS 2 bag of standard messages."""

from __future__ import annotations

import argparse

from reefmap.cli.commands import CommandGroups

__all__ = ["register"]


def register(groups: CommandGroups) -> None:
    """`reefmap export-bag`."""
    exb = groups.top.add_parser(
        "export-bag",
        help="write a dataset folder as a ROS 2 bag of standard messages",
        description="Write a dataset folder's images, CameraInfo, estimated poses (nav_msgs/Odometry with "
        "covariance) and camera mounting (/tf_static) into a new ROS 2 bag folder (docs/usage.md).",
    )
    exb.add_argument("dataset", help="dataset folder")
    exb.add_argument("--out", required=True, help="bag folder to create")
    exb.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"], help="bag storage (default mcap)")
    exb.add_argument(
        "--image-format",
        default="rgb8",
        choices=["rgb8", "bgr8", "mono8", "png", "jpeg"],
        help="sensor_msgs/Image encoding, or png / jpeg CompressedImage (default rgb8)",
    )
    exb.add_argument("--every", type=int, default=1, help="every N-th frame (default 1)")
    exb.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    from reefmap.io.bag_writer import write_dataset_bag

    path = write_dataset_bag(
        args.dataset, args.out, storage=args.storage, image_format=args.image_format, every=args.every
    )
    print(f"reefmap export-bag: {args.dataset} -> {path} ({args.storage}, images {args.image_format})")
