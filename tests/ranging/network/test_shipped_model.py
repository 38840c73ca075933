"""The shipped model on scenes with known answers."""

import math
import subprocess
import sys

import numpy as np

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.ranging.bins import labels_from_range
from reefmap.ranging.network.infer import RangeEstimator
from reefmap.sim.config import CameraConfig
from reefmap.sim.frames import frame_rng
from reefmap.sim.optics import OpticsConfig, form_image
from reefmap.sim.render import TerrainRenderer
from reefmap.sim.terrain import make_terrain


def test_flat_floor_ahead_is_mostly_near():
    """A sandy floor 1.5 m ahead along the optical axis (camera 0.75 m up, pitched 30 deg down)."""
    terrain = make_terrain("fractal_seabed", 5, (-2, 12, -6, 6), 0.02)
    terrain.heights_m[...] = 0.0  # flat, textured sand
    cam_cfg = CameraConfig(pitch_down_deg=30.0, mount_forward_m=0.0)
    camera: PinholeCamera = cam_cfg.camera()
    base = Transform.from_ypr(0.0, 0.0, 0.0, [0.0, 0.0, 1.5 * math.sin(math.radians(30.0))])
    geometry = TerrainRenderer(terrain).render(camera, base @ cam_cfg.base_from_sensor())
    centre = geometry.range_m[camera.height_px // 2, camera.width_px // 2]
    assert abs(centre - 1.5) < 0.01
    image, _ = form_image(geometry, camera, OpticsConfig(fish=False, marine_snow=False), frame_rng(0, 0))
    truth = labels_from_range(geometry.range_m)
    predicted = RangeEstimator().probabilities(image).argmax(axis=1)[0]
    floor = truth == 0
    assert floor.sum() > 0.3 * floor.size
    assert (predicted[floor] == 0).mean() > 0.8


def test_both_backends_agree_on_the_shipped_model():
    image = np.random.default_rng(1).integers(0, 256, (384, 512, 3), dtype=np.uint8)
    a = RangeEstimator().probabilities(image)
    b = RangeEstimator(backend="torch").probabilities(image)
    np.testing.assert_allclose(a, b, atol=1e-4)
    card = RangeEstimator().card
    assert card["input_size"] == [512, 384] and card["parameters"] < 1_000_000


def test_onnx_inference_path_needs_no_torch():
    """Mapping a log with the shipped ONNX model imports no PyTorch (a vehicle's computer may not have it, and
    importing it costs seconds): the estimator, the demo and the map command, then an inference."""
    code = (
        "import sys, numpy as np\n"
        "import reefmap.cli.demo, reefmap.cli.map_command\n"
        "from reefmap.ranging.network.infer import RangeEstimator\n"
        "est = RangeEstimator()\n"
        "est.probabilities(np.zeros((est.height_px, est.width_px, 3), np.uint8))\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)
