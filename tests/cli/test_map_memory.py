"""`reefmap map` holds a bounded amount of memory however long the recording (it keeps no frame per N frames)."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from PIL import Image

from reefmap.geometry.camera import PinholeCamera
from reefmap.io.camera_info import write_camera_info_yaml
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from tests.ranging.network.model_folder import write_model_folder

WIDTH, HEIGHT = 512, 384


def _recording(root, frames):
    """An image folder of `frames` 512x384 frames (links to one textured image), a pose log flying 0.4 m/s at
    5 Hz, and the camera's calibration."""
    folder = root / f"images_{frames}"
    folder.mkdir()
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    image = np.stack([(rows * 0.5) % 256, (cols * 0.3) % 256, (rows + cols) % 256], axis=-1).astype(np.uint8)
    source = root / "frame.png"
    if not source.exists():
        Image.fromarray(image).save(source)
    lines = ["stamp_ns,x,y,z,roll_deg,pitch_deg,yaw_deg"]
    for k in range(frames):
        stamp = 1_700_000_000_000_000_000 + k * 200_000_000
        os.symlink(source, folder / f"{stamp}.png")
        lines.append(f"{stamp},{0.08 * k:.3f},0,1,0,0,0")
    poses = root / f"poses_{frames}.csv"
    poses.write_text("\n".join(lines) + "\n")
    return folder, poses


def _peak_rss_kb(args):
    code = (
        "import resource, sys\n"
        "from reefmap.cli import main\n"
        f"rc = main({args!r})\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
        "sys.exit(rc)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return int(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_peak_memory_is_flat_over_the_recording_length(tmp_path):
    torch.manual_seed(0)
    net = RangeNet(ERFNetConfig(widths=(4, 8), blocks_per_stage=(0, 1), frame_size_px=(WIDTH, HEIGHT)))
    model = write_model_folder(net, tmp_path / "model", WIDTH, HEIGHT)
    calib = write_camera_info_yaml(PinholeCamera.from_fov(WIDTH, HEIGHT, 80.0), tmp_path / "cam.yaml")
    config = tmp_path / "classes.yaml"
    config.write_text("motion: {enabled: false}\n")
    peaks = {}
    for frames in (60, 300):
        folder, poses = _recording(tmp_path, frames)
        args = ["map", str(folder), "--poses", str(poses), "--calib", str(calib), "--model", str(model)]
        args += ["--config", str(config), "--out", str(tmp_path / f"map_{frames}"), "--formats", "npz", "--no-progress"]
        peaks[frames] = _peak_rss_kb(args)
    # five times the frames, the same peak within 10 % (the frames figure keeps at most 8 sample frames)
    assert peaks[300] <= 1.10 * peaks[60], peaks
