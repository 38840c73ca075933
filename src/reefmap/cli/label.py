"""`reefmap label stereo`: range labels of a user's own water from rectified stereo pairs (OpenCV SGBM), as a
real-frame folder that `reefmap train --init` fine-tunes on and `reefmap evaluate real` scores."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from reefmap.cli.commands import CommandGroups
from reefmap.io.calibration import load_calibration
from reefmap.io.frame_source import IMAGE_SUFFIXES, read_image_rgb
from reefmap.io.real_frames import RealFolderWriter

__all__ = ["run_label_stereo"]


def run_label_stereo(
    left: str,
    right: str,
    out: str,
    *,
    calib: str,
    baseline_m: float,
    num_disparities: int = 128,
    block_size: int = 5,
) -> dict:
    """Depth of each rectified pair (the left image's, OpenCV StereoSGBM: z = fx B / d, unmatched pixels 0)
    into a real-frame folder OUT with the left images. Pairs are matched by file name; a left image without
    its right one, an unreadable image or a pair of other sizes than the calibration's is skipped and counted.

    Args:
        left, right: folders of the left and right images (PNG or JPEG, rectified, undistorted).
        out: the real-frame folder to write.
        calib: the (rectified) left camera's calibration file (ROS camera_info, OpenCV or Kalibr YAML).
        baseline_m: distance between the optical centres, metres.
        num_disparities, block_size: SGBM's search range (a multiple of 16) and window (odd).

    Raises:
        ValueError: a missing folder, bad calibration or settings, or no pair that could be labelled.
    """
    from reefmap.peers.stereo import SgbmStereo  # OpenCV: loaded when it runs

    left_dir, right_dir = Path(left), Path(right)
    for folder in (left_dir, right_dir):
        if not folder.is_dir():
            raise ValueError(f"{folder}: image folder not found")
    camera = load_calibration(calib)
    matcher = SgbmStereo(camera, baseline_m, num_disparities, block_size)
    ray_z = camera.pixel_rays[..., 2]
    writer = RealFolderWriter(out)
    skipped: Counter = Counter()
    names = sorted(p for p in left_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    labelled = 0
    for path in names:
        partner = right_dir / path.name
        if not partner.is_file():
            skipped["no right image"] += 1
            continue
        try:
            pair = read_image_rgb(path), read_image_rgb(partner)
        except ValueError:
            skipped["unreadable image"] += 1
            continue
        if any(image.shape[:2] != (camera.height_px, camera.width_px) for image in pair):
            skipped["not the calibration's size"] += 1
            continue
        writer.add(path.stem, pair[0], matcher(*pair) * ray_z, camera)  # NaN: unmatched, written as 0
        labelled += 1
    if not labelled:
        raise ValueError(f"{left_dir}: no stereo pair could be labelled ({dict(skipped) or 'no images'})")
    writer.close()
    summary = {"pairs": labelled, "skipped_by_reason": dict(skipped), "out": str(out)}
    reasons = ", ".join(f"{n} {r}" for r, n in skipped.items()) or "none"
    print(f"reefmap label stereo: {labelled} pairs labelled, skipped: {reasons} -> {out}")
    return summary


def register(groups: CommandGroups) -> None:
    """`reefmap label stereo`."""
    label = groups.top.add_parser("label", help="range labels of real frames (for fine-tuning)")
    what = label.add_subparsers(dest="what", required=True, metavar="WHAT")
    st = what.add_parser(
        "stereo",
        help="depth of rectified stereo pairs (OpenCV SGBM) as a real-frame folder",
        description="Label your own water from rectified stereo pairs (as the founding paper labelled its field "
        "frames): OUT gets images/, depth_m.npz and frames.csv, the layout `reefmap train --init` and "
        "`reefmap evaluate real` read.",
    )
    st.add_argument("left", help="folder of left images")
    st.add_argument("right", help="folder of right images (the same file names)")
    st.add_argument("--calib", required=True, help="the rectified left camera's calibration (YAML)")
    st.add_argument("--baseline-m", type=float, required=True, help="stereo baseline, metres")
    st.add_argument("--num-disparities", type=int, default=128, help="SGBM search range, pixels (default 128)")
    st.add_argument("--block-size", type=int, default=5, help="SGBM window, pixels (default 5)")
    st.add_argument("--out", required=True, help="real-frame folder to write")
    st.set_defaults(
        handler=lambda a: run_label_stereo(
            a.left,
            a.right,
            a.out,
            calib=a.calib,
            baseline_m=a.baseline_m,
            num_disparities=a.num_disparities,
            block_size=a.block_size,
        )
    )
