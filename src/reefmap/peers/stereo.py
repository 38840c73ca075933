"""Stereo ranging with OpenCV's semi-global block matching: the baseline the paper's field labels came from.

For a rectified pair (the simulator's: same intrinsics, right camera displaced by the baseline along the left
camera's x) the depth of a pixel with disparity d is z = f_x * B / d, and its range along the pixel ray is
z / ray_z. Pixels without a valid match (disparity <= 0 or flagged by the uniqueness check) get NaN.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.camera import PinholeCamera

__all__ = ["SgbmStereo"]


class SgbmStereo:
    """(left, right) RGB uint8 -> (H, W) float32 range, metres, NaN where unmatched.

    Args:
        camera: intrinsics of both (rectified, undistorted) cameras.
        baseline_m: distance between the optical centres, metres.
        num_disparities: search range in pixels (a multiple of 16); the nearest range seen is f B / this.
        block_size: matching window (odd).

    Raises:
        ValueError: a distorted camera, a non-positive baseline or bad matcher settings.
    """

    def __init__(
        self, camera: PinholeCamera, baseline_m: float, num_disparities: int = 128, block_size: int = 5
    ) -> None:
        import cv2

        if camera.is_distorted:
            raise ValueError("SgbmStereo: the camera must be undistorted (rectify the pair first)")
        if not baseline_m > 0:
            raise ValueError(f"baseline_m: must be positive, got {baseline_m}")
        if num_disparities <= 0 or num_disparities % 16 or block_size < 3 or block_size % 2 == 0:
            raise ValueError("num_disparities must be a positive multiple of 16 and block_size odd and >= 3")
        self.camera = camera
        self.baseline_m = float(baseline_m)
        channels = 3
        # P1, P2: the smoothness penalties OpenCV's documentation suggests (8 and 32 x channels x block^2).
        self._matcher = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=num_disparities,
            blockSize=block_size,
            P1=8 * channels * block_size**2,
            P2=32 * channels * block_size**2,
            uniquenessRatio=10,
            speckleWindowSize=100,
            speckleRange=2,
            disp12MaxDiff=1,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )
        self._ray_z = camera.pixel_rays[..., 2].astype(np.float32)

    def __call__(self, left: NDArray[np.uint8], right: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Range image of a stereo pair.

        Raises:
            ValueError: images of the wrong shape or dtype.
        """
        expected = (self.camera.height_px, self.camera.width_px, 3)
        for name, image in (("left", left), ("right", right)):
            if image is None or image.shape != expected or image.dtype != np.uint8:
                got = None if image is None else (image.shape, image.dtype)
                raise ValueError(f"{name} image: expected {expected} uint8, got {got}")
        disparity = self._matcher.compute(left, right).astype(np.float32) / 16.0  # fixed point, 4 fraction bits
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = self.camera.fx_px * self.baseline_m / disparity
        depth[disparity <= 0] = np.nan
        return depth / self._ray_z
