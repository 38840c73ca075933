"""Carrying range evidence from one frame into the next: the compiled kernel, the plain one, and the geometry."""

from __future__ import annotations

import numpy as np
import pytest

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.ranging.motion.carry import carry_evidence, carry_evidence_reference
from reefmap.ranging.motion.plane_sweep import block_rays

HYPOTHESES = 1.0 / np.linspace(1.0 / 0.5, 1.0 / 6.0, 20)


def _rotation_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize(
    ("distortion", "stride"), [((0.0, 0.0, 0.0, 0.0, 0.0), 1), ((-0.2, 0.05, 0.001, -0.001, 0.0), 1), ((0.0,) * 5, 2)]
)
def test_the_compiled_carry_matches_the_plain_one(distortion, stride):
    camera = PinholeCamera(64, 48, 50.0, 50.0, 31.5, 23.5, distortion)
    _, rays = block_rays(camera, 2)
    rays = rays[::stride, ::stride]  # every stride-th block: pitch 2 stride, offset 0.5
    rng = np.random.default_rng(5)
    evidence = rng.normal(size=(len(HYPOTHESES) + 1, *rays.shape[:2]))
    frames = rng.uniform(1, 4, size=rays.shape[:2])
    move = Transform(_rotation_z(0.02), np.array([0.01, -0.02, -0.08]))
    fast = carry_evidence(evidence, frames, move, rays, HYPOTHESES, camera, 2 * stride, 0.5, 0.8)
    plain = carry_evidence_reference(evidence, frames, move, rays, HYPOTHESES, camera, 2 * stride, 0.5, 0.8)
    np.testing.assert_allclose(fast[0], plain[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast[1], plain[1], rtol=1e-12, atol=1e-12)
    assert np.count_nonzero(fast[0]) > 0.5 * fast[0].size


def test_standing_still_carries_the_evidence_faded_and_shifted():
    camera = PinholeCamera(32, 24, 25.0, 25.0, 15.5, 11.5)
    _, rays = block_rays(camera, 2)
    rng = np.random.default_rng(1)
    evidence = rng.normal(size=(len(HYPOTHESES) + 1, *rays.shape[:2]))
    carried, frames = carry_evidence(
        evidence, np.full(rays.shape[:2], 3.0), Transform(np.eye(3), np.zeros(3)), rays, HYPOTHESES, camera, 2, 0.5, 0.5
    )
    np.testing.assert_allclose(carried, 0.5 * (evidence - evidence.max(axis=0)), atol=1e-9)
    np.testing.assert_allclose(frames, 1.5)


def test_moving_forward_moves_the_peak_to_the_nearer_range():
    """A block's evidence peaked at 2 m, the camera 0.25 m nearer along its axis: the new frame's central
    block finds the peak at 1.75 m."""
    camera = PinholeCamera(33, 33, 30.0, 30.0, 16.0, 16.0)
    _, rays = block_rays(camera, 1)
    fine_hypotheses = 1.0 / np.linspace(1.0 / 0.5, 1.0 / 6.0, 200)  # a peak is only as sharp as the steps
    inverse = 1.0 / fine_hypotheses
    evidence = np.zeros((len(fine_hypotheses) + 1, 33, 33))
    evidence[:-1] = -((inverse[:, None, None] - 0.5) ** 2) / 0.01  # peak at 1 / 0.5 = 2 m everywhere
    forward = Transform(np.eye(3), np.array([0.0, 0.0, 0.25]))  # previous_from_current: previous is 0.25 behind
    carried, _ = carry_evidence(evidence, np.ones((33, 33)), forward, rays, fine_hypotheses, camera, 1, 0.0, 0.9)
    assert fine_hypotheses[np.argmax(carried[:-1, 16, 16])] == pytest.approx(1.75, abs=0.02)


def test_bad_inputs_are_refused():
    camera = PinholeCamera(8, 6, 8.0, 8.0, 3.5, 2.5)
    _, rays = block_rays(camera, 2)
    evidence = np.zeros((len(HYPOTHESES) + 1, 3, 4))
    with pytest.raises(ValueError, match="decay"):
        carry_evidence(
            evidence, np.ones((3, 4)), Transform(np.eye(3), np.zeros(3)), rays, HYPOTHESES, camera, 2, 0.5, 1.0
        )
    with pytest.raises(ValueError, match="carry_evidence"):
        carry_evidence(
            evidence[:-1], np.ones((3, 4)), Transform(np.eye(3), np.zeros(3)), rays, HYPOTHESES, camera, 2, 0.5, 0.5
        )
