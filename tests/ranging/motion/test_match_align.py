"""Each block match aligned on the full-resolution detail: a known sub-pixel shift under a gain recovered, the
window's affine shape from its block prediction, and the matches that must fail (blank, one-directional, off
the image, too far)."""

from __future__ import annotations

import numpy as np
import pytest

from reefmap.ranging.motion.match_align import align_matches, detail_image, window_shapes

_WAVES = np.random.default_rng(3).uniform([0.35, 0.0, 0.0], [0.9, np.pi, 2 * np.pi], size=(12, 3))


def _pattern(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A smooth non-repeating pattern of plane waves 7-18 px long, in about [-1, 1]."""
    value = np.zeros_like(u, dtype=np.float64)
    for wavenumber, heading, phase in _WAVES:
        value += np.sin(wavenumber * (np.cos(heading) * u + np.sin(heading) * v) + phase)
    return value / 4.0


def _images(shift_uv, gain=1.0, offset=0.0, shape=(60, 80)):
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    source = _pattern(u, v)
    # the reference sees the source's point (u, v) at (u, v) + shift
    reference = gain * _pattern(u - shift_uv[0], v - shift_uv[1]) + offset
    return reference, source


IDENTITY = np.eye(2)[None]


def _aligned(*args):
    return align_matches(*args)[1]


@pytest.mark.parametrize("shift", [(0.3, -0.45), (1.7, 0.2), (-0.05, 2.6)])
def test_a_known_sub_pixel_shift_is_recovered_under_a_gain(shift):
    reference, source = _images(shift, gain=0.6, offset=0.2)
    source_uv = np.array([[30.0, 25.0], [45.5, 30.0], [50.0, 38.25]])
    start = np.rint(source_uv + shift)  # a block match to the nearest pixel
    pixel, aligned = align_matches(reference, source, source_uv, start, np.repeat(IDENTITY, 3, 0), 5, 0.8, 4.0)
    np.testing.assert_array_equal(pixel, np.rint(source_uv))
    # bilinear samples of the reference lean the alignment by up to about 0.03 px on waves this short
    np.testing.assert_allclose(aligned, pixel + np.array(shift), atol=0.04)


def test_the_window_follows_an_affine_shape():
    # the reference sees the source scaled by 1.08 and sheared about the cell: the shape the block prediction gives
    shape = np.array([[1.08, 0.05], [-0.03, 1.08]])
    v, u = np.mgrid[0:60, 0:80].astype(np.float64)
    centre_source, centre_reference = np.array([40.0, 30.0]), np.array([41.3, 29.4])
    source = _pattern(u, v)
    back = np.linalg.solve(shape, np.stack([u - centre_reference[0], v - centre_reference[1]]).reshape(2, -1))
    reference = _pattern(back[0] + centre_source[0], back[1] + centre_source[1]).reshape(u.shape)
    steps = np.arange(-2, 3, dtype=np.float64)
    offsets = np.stack(np.meshgrid(steps, steps, indexing="xy"), axis=-1).reshape(-1, 2)
    predicted = (centre_reference / 4 + offsets @ shape.T)[None]
    fitted = window_shapes(predicted, 2)
    np.testing.assert_allclose(fitted[0], shape, atol=1e-12)
    start = np.rint(centre_reference)[None]
    _, with_shape = align_matches(reference, source, centre_source[None], start, fitted, 5, 0.8, 4.0)
    np.testing.assert_allclose(with_shape[0], centre_reference, atol=0.04)


def test_matches_that_cannot_be_aligned_fail():
    reference, source = _images((0.4, 0.3))
    uv = np.array([[40.0, 30.0]])
    shapes = IDENTITY
    blank = np.zeros_like(source)
    assert np.isnan(_aligned(blank, blank, uv, uv, shapes, 5, 0.8, 4.0)).all()
    # stripes: the position along them is not fixed by the window (a singular Hessian)
    v, u = np.mgrid[0:60, 0:80].astype(np.float64)
    stripes = np.sin(0.7 * u)
    assert np.isnan(_aligned(stripes, stripes, uv, uv + 0.3, shapes, 5, 0.8, 4.0)).all()
    # a window that leaves the source or the reference
    assert np.isnan(_aligned(reference, source, np.array([[2.0, 30.0]]), uv, shapes, 5, 0.8, 4.0)).all()
    assert np.isnan(_aligned(reference, source, uv, np.array([[77.0, 30.0]]), shapes, 5, 0.8, 4.0)).all()
    # the true match 2.5 px from the start: found when allowed to move 4 px, refused at 2
    far, source = _images((2.5, 0.0))
    assert np.isfinite(_aligned(far, source, uv, uv, shapes, 5, 0.8, 4.0)).all()
    assert np.isnan(_aligned(far, source, uv, uv, shapes, 5, 0.8, 2.0)).all()
    # the reference of another pattern does not reach the score
    other = _pattern(v * 1.3 + 5.0, u * 0.8 - 3.0)
    assert np.isnan(_aligned(other, source, uv, uv, shapes, 5, 0.8, 4.0)).all()


def test_bad_inputs_are_one_clear_line():
    grey = np.zeros((20, 30))
    with pytest.raises(ValueError, match="need two images of one shape"):
        align_matches(grey, grey[:10], np.zeros((1, 2)), np.zeros((1, 2)), IDENTITY, 5, 0.8, 4.0)
    with pytest.raises(ValueError, match="2 cells, 1 matches and 1 shapes"):
        align_matches(grey, grey, np.zeros((2, 2)), np.zeros((1, 2)), IDENTITY, 5, 0.8, 4.0)
    with pytest.raises(ValueError, match="must be finite"):
        align_matches(grey, grey, np.full((1, 2), np.nan), np.zeros((1, 2)), IDENTITY, 5, 0.8, 4.0)
    with pytest.raises(ValueError, match=r"expected \(N, 25, 2\) predictions"):
        window_shapes(np.zeros((3, 9, 2)), 2)


@pytest.mark.parametrize("sd_px", [0.7, 2.0, 3.3])
def test_the_detail_image_is_the_grey_less_scipys_gaussian_blur(sd_px):
    from scipy.ndimage import gaussian_filter

    image = np.random.default_rng(int(10 * sd_px)).integers(0, 256, (37, 53, 3), dtype=np.uint8)
    grey = image.astype(np.float64).mean(axis=2) / 255.0
    expected = grey - gaussian_filter(grey, sd_px, mode="nearest", truncate=3.0)
    np.testing.assert_allclose(detail_image(image, sd_px), expected, atol=2e-6)


def test_the_detail_image_of_a_ramp_is_flat_and_bad_images_are_refused():
    rows, cols = np.mgrid[0:40, 0:50]
    ramp = np.repeat((60 + 2 * rows + cols)[..., None], 3, axis=2).astype(np.uint8)
    detail = detail_image(ramp, 2.0)
    np.testing.assert_allclose(detail[8:-8, 8:-8], 0.0, atol=1e-6)
    assert detail.dtype == np.float32
    flat = np.full((10, 12, 3), 90, dtype=np.uint8)
    np.testing.assert_allclose(detail_image(flat, 1.0), 0.0, atol=1e-6)
    with pytest.raises(ValueError, match=r"expected \(H, W, 3\) uint8"):
        detail_image(ramp.astype(np.float64), 2.0)
    with pytest.raises(ValueError, match="sd_px must be > 0"):
        detail_image(ramp, 0.0)


def _align_reference(reference, source, source_uv, start, shapes, half, min_score, max_move):
    """A plain NumPy version of the compiled alignment (the same inverse-compositional steps), one match at a
    time."""
    from scipy.ndimage import map_coordinates

    from reefmap.ranging.motion.match_align import ALIGN_STEPS

    ref, src = np.asarray(reference, np.float64), np.asarray(source, np.float64)
    pixel = np.rint(source_uv)
    start = start + np.einsum("nij,nj->ni", shapes, pixel - source_uv)
    steps = np.arange(-half, half + 1)
    y, x = np.meshgrid(steps, steps, indexing="ij")
    x, y = x.ravel(), y.ravel()
    out = np.full((len(pixel), 2), np.nan)
    for i, ((c, r), a) in enumerate(zip(pixel.astype(int), shapes, strict=True)):
        patch = src[r + y, c + x]
        grad = np.stack([src[r + y, c + x + 1] - src[r + y, c + x - 1], src[r + y + 1, c + x] - src[r + y - 1, c + x]])
        jac = np.linalg.inv(a).T @ (0.5 * grad)
        jac -= jac.mean(axis=1, keepdims=True)
        patch = patch - patch.mean()
        hessian = jac @ jac.T
        offsets = a @ np.stack([x, y]).astype(np.float64)
        position = start[i].copy()
        for taken in range(ALIGN_STEPS + 1):
            at = position[:, None] + offsets
            values = map_coordinates(ref, [at[1], at[0]], order=1)
            values -= values.mean()
            score = patch @ values / np.sqrt((patch @ patch) * (values @ values))
            if taken == ALIGN_STEPS:
                break
            gain = patch @ values / (values @ values)
            step = np.clip(-np.linalg.solve(hessian, jac @ (gain * values - patch)), -1, 1)
            if np.all(np.abs(step) < 0.01):
                break
            position += step
        if score >= min_score and np.linalg.norm(position - start[i]) <= max_move:
            out[i] = position
    return pixel, out


def test_the_compiled_alignment_matches_the_plain_reference():
    rng = np.random.default_rng(5)
    reference, source = _images((0.8, -0.6), gain=0.8)
    source_uv = np.column_stack([rng.uniform(12, 68, 40), rng.uniform(12, 48, 40)])
    start = source_uv + np.array([0.8, -0.6]) + rng.normal(0, 0.6, (40, 2))
    shapes = np.eye(2) + rng.normal(0, 0.03, (40, 2, 2))
    pixel, aligned = align_matches(reference, source, source_uv, start, shapes, 5, 0.5, 4.0)
    plain_pixel, plain = _align_reference(
        reference.astype(np.float32), source.astype(np.float32), source_uv, start, shapes, 5, 0.5, 4.0
    )
    np.testing.assert_array_equal(pixel, plain_pixel)
    assert np.array_equal(np.isnan(aligned), np.isnan(plain)) and np.isfinite(aligned).sum() > 60
    np.testing.assert_allclose(aligned, plain, atol=1e-5)
