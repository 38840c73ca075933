"""Familiarity: the feature distance against the Mahalanobis distance written out, the flattening, the rates'
fit on draws of known rates, the stored form, and the exported graphs against the numpy reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import softmax

from reefmap.geometry.camera import PinholeCamera
from reefmap.ranging.network.calibration import LogitCalibration
from reefmap.ranging.network.familiarity import (
    Familiarity,
    fit_rates,
    flattening,
    lens_distance,
    reference_statistics,
)
from reefmap.ranging.network.infer import RangeEstimator
from reefmap.ranging.network.inputs import normalise
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from tests.ranging.network.model_folder import write_model_folder


def test_the_distance_is_the_mahalanobis_distance_under_the_shrunk_covariance():
    rng = np.random.default_rng(0)
    features = rng.normal(0, 1, (200, 5)) @ rng.normal(0, 1, (5, 5)) + rng.normal(0, 3, 5)
    mean, whitening = reference_statistics(features, shrinkage=0.05)
    covariance = np.cov(features.T)
    covariance += 0.05 * np.trace(covariance) / 5 * np.eye(5)
    probe = rng.normal(0, 2, (7, 5))
    expected = np.sqrt(np.einsum("ij,jk,ik->i", probe - mean, np.linalg.inv(covariance), probe - mean))
    familiarity = Familiarity(mean, whitening, onset=1.0, rate=0.1)
    np.testing.assert_allclose(familiarity.distance(probe), expected, rtol=1e-10)
    np.testing.assert_allclose(familiarity.distance(mean[None]), [0.0], atol=1e-12)


def test_the_flattening_starts_at_the_onset_and_the_training_lens_adds_nothing():
    familiarity = Familiarity(np.zeros(2), np.eye(2), onset=10.0, rate=0.5, training_focal_px=300.0, lens_rate=2.0)
    np.testing.assert_allclose(familiarity.scale([0.0, 10.0, 12.0]), [1.0, 1.0, 0.5])
    np.testing.assert_allclose(familiarity.scale([12.0], 300.0), familiarity.scale([12.0]))
    # a lens of twice or half the focal length is as far from the training lens
    twice, half = familiarity.scale([0.0], 600.0), familiarity.scale([0.0], 150.0)
    np.testing.assert_allclose(twice, half)
    np.testing.assert_allclose(twice, 1 / (1 + 2.0 * math.log(2)))
    with pytest.raises(ValueError, match="focal lengths must be finite and > 0"):
        lens_distance([0.0], 300.0)


def test_the_rates_are_recovered_from_labels_drawn_at_known_rates():
    rng = np.random.default_rng(1)
    count = 60_000
    logits = rng.normal(0, 3, (count, 4))
    distance = rng.uniform(0, 40, count)
    lens = rng.choice([0.0, 0.3, 0.9], count)
    truth = (0.08, 1.5)
    p = softmax(logits * flattening(distance, 10.0, truth[0], lens, truth[1])[:, None], axis=1)
    labels = (rng.random(count)[:, None] > np.cumsum(p, axis=1)).sum(axis=1)
    rate, lens_rate = fit_rates(logits, labels, distance, lens, 10.0)
    assert rate == pytest.approx(truth[0], rel=0.15)
    assert lens_rate == pytest.approx(truth[1], rel=0.15)


def test_confident_logits_on_labels_they_get_right_are_not_flattened():
    rng = np.random.default_rng(2)
    labels = rng.integers(0, 4, 5000)
    logits = 8.0 * np.eye(4)[labels]
    rate, lens_rate = fit_rates(logits, labels, rng.uniform(0, 50, 5000), rng.uniform(0, 1, 5000), 5.0)
    assert rate < 1e-3 and lens_rate < 1e-2


def test_the_stored_form_round_trips_and_bad_values_are_refused():
    rng = np.random.default_rng(3)
    familiarity = Familiarity(rng.normal(size=3), np.triu(rng.normal(size=(3, 3))), 4.0, 0.2, 305.0, 1.1)
    calibration = LogitCalibration(2.0, (0.0, 0.1, -0.2, 0.3), familiarity)
    back = LogitCalibration.from_dict(calibration.to_dict()).familiarity
    np.testing.assert_array_equal(back.whitening, familiarity.whitening)
    assert (back.onset, back.rate, back.training_focal_px, back.lens_rate) == (4.0, 0.2, 305.0, 1.1)
    with pytest.raises(ValueError, match="expected the keys"):
        Familiarity.from_dict({"onset": 1.0})
    with pytest.raises(ValueError, match="rate must be finite and >= 0"):
        Familiarity(np.zeros(2), np.eye(2), 1.0, -0.1)
    with pytest.raises(ValueError, match=r"expected an \(F,\) mean and an \(F, F\) whitening"):
        Familiarity(np.zeros(2), np.eye(3), 1.0, 0.1)
    with pytest.raises(ValueError, match="must be finite"):
        Familiarity(np.array([0.0, np.nan]), np.eye(2), 1.0, 0.1)
    with pytest.raises(ValueError, match=r"expected \(N, 2\) features"):
        Familiarity(np.zeros(2), np.eye(2), 1.0, 0.1).distance(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="labels must lie in"):
        fit_rates(np.zeros((2, 4)), np.array([0, 4]), np.zeros(2), np.zeros(2), 1.0)


def _tiny_net(flip_average: bool) -> RangeNet:
    torch.manual_seed(0)
    config = ERFNetConfig(widths=(4, 8, 8, 16), position_input=True, frame_size_px=(64, 48), flip_average=flip_average)
    return RangeNet(config).eval()


@pytest.mark.parametrize("flip_average", [False, True])
def test_the_features_are_the_frame_mean_of_the_deepest_encoder_output(flip_average):
    net = _tiny_net(flip_average)
    assert net.config.input_stride == 1
    x = torch.from_numpy(normalise(np.random.default_rng(4).integers(0, 256, (2, 48, 64, 3), dtype=np.uint8)))
    with torch.no_grad():
        logits, features = net.forward_with_features(x)
        np.testing.assert_array_equal(logits.numpy(), net(x).numpy())
        positions = net._positions(x, None, 1)
        expected = net.encoder(torch.cat([x, positions], dim=1)).mean((2, 3))
        if flip_average:  # the mirrored frame keeps the full frame's positions
            expected = 0.5 * (expected + net.encoder(torch.cat([x.flip(3), positions], dim=1)).mean((2, 3)))
    np.testing.assert_allclose(features.numpy(), expected.numpy(), rtol=1e-5, atol=1e-6)


def _familiar_model(tmp_path, lens_rate=1.5):
    net = _tiny_net(True)
    rng = np.random.default_rng(5)
    reference = rng.integers(60, 200, (12, 48, 64, 3), dtype=np.uint8)
    with torch.no_grad():
        features = net.forward_with_features(torch.from_numpy(normalise(reference)))[1].numpy()
    mean, whitening = reference_statistics(features)
    onset = float(np.quantile(Familiarity(mean, whitening, 0.0, 0.0).distance(features), 0.9))
    familiarity = Familiarity(mean, whitening, onset, 0.3, 0.5 * 64 / math.tan(math.radians(40)), lens_rate)
    calibration = LogitCalibration(1.7, (0.0, 0.2, -0.1, 0.05), familiarity)
    return write_model_folder(net, tmp_path / "model", 64, 48, calibration), net, familiarity, reference


def test_both_backends_flatten_a_strange_image_as_the_numpy_reference(tmp_path):
    folder, net, familiarity, reference = _familiar_model(tmp_path)
    strange = (255 - reference[:2]) // 4  # dark and inverted: far from the reference frames
    images = np.concatenate([reference[:2], strange])
    onnx_p, onnx_d = RangeEstimator(folder).probabilities_and_distance(images)
    torch_p, torch_d = RangeEstimator(folder, backend="torch").probabilities_and_distance(images)
    with torch.no_grad():
        logits, features = net.forward_with_features(torch.from_numpy(normalise(images)))
    distance = familiarity.distance(features.numpy())
    z = LogitCalibration(1.7, (0.0, 0.2, -0.1, 0.05)).apply(logits.numpy())
    expected = softmax(z * familiarity.scale(distance)[:, None, None, None], axis=1)
    for p, d in ((onnx_p, onnx_d), (torch_p, torch_d)):
        np.testing.assert_allclose(d, distance, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(p, expected, atol=2e-5)
    assert np.all(distance[2:] > familiarity.onset)
    assert onnx_p[2:].max(axis=1).mean() < softmax(z[2:], axis=1).max(axis=1).mean()


def test_a_lens_other_than_the_training_lens_flattens_and_keeps_the_argmax(tmp_path):
    folder, _, familiarity, reference = _familiar_model(tmp_path)
    estimator = RangeEstimator(folder)
    image = reference[:1]
    training = PinholeCamera.from_fov(64, 48, 80.0)
    narrow = PinholeCamera.from_fov(64, 48, 40.0)
    plain, distance = estimator.probabilities_and_distance(image)
    np.testing.assert_array_equal(estimator.probabilities(image, training), plain)
    flat = estimator.probabilities(image, narrow)
    np.testing.assert_array_equal(flat.argmax(axis=1), plain.argmax(axis=1))
    # softmax(g(d, f) z) from the graph's softmax(g(d) z): the power g(d, f) / g(d) of its probabilities
    power = familiarity.scale(distance, narrow.fx_px) / familiarity.scale(distance)
    expected = plain ** power[0]
    np.testing.assert_allclose(flat, expected / expected.sum(axis=1, keepdims=True), rtol=1e-4)
    assert flat.max(axis=1).mean() < plain.max(axis=1).mean()
    with pytest.raises(ValueError, match="camera: 128x96 pixels, the model takes 64x48"):
        estimator.probabilities(image, PinholeCamera.from_fov(128, 96, 80.0))


def test_evaluation_gives_each_frame_its_own_lens(tmp_path):
    from reefmap.ranging.network.evaluate import evaluate_estimator

    folder, _, _, reference = _familiar_model(tmp_path)
    calls = []

    class Recording(RangeEstimator):
        def probabilities(self, images, camera=None):
            calls.append((len(images), None if camera is None else round(camera.horizontal_fov_deg, 6)))
            return super().probabilities(images, camera)

    estimator = Recording(folder)
    images, labels = reference[:6], np.zeros((6, 48, 64), np.uint8)
    plain = evaluate_estimator(estimator, images, labels)
    assert calls == [(4, None), (2, None)]
    calls.clear()
    # runs of one lens, at most a batch each; the training lens changes nothing, another lens flattens
    assert evaluate_estimator(estimator, images, labels, fov_deg=np.full(6, 80.0))["nll"] == pytest.approx(plain["nll"])
    calls.clear()
    mixed = evaluate_estimator(estimator, images, labels, fov_deg=[80, 80, 40, 40, 40, 80])
    assert calls == [(2, 80.0), (3, 40.0), (1, 80.0)]
    calls.clear()
    evaluate_estimator(estimator, images, labels, fov_deg=[np.nan, np.nan, 80, 80, 80, np.nan])  # NaN: no lens known
    assert calls == [(2, None), (3, 80.0), (1, None)]
    assert mixed["pixel_accuracy"] == plain["pixel_accuracy"] and mixed["nll"] != pytest.approx(plain["nll"])
    for bad in ([80.0] * 5, [80.0] * 5 + [float("inf")], [80.0] * 5 + [180.0]):
        with pytest.raises(ValueError, match="fov_deg"):
            evaluate_estimator(estimator, images, labels, fov_deg=bad)


def test_the_shipped_model_knows_its_lens():
    estimator = RangeEstimator()
    assert estimator.has_familiarity
    record = estimator.card["familiarity"]
    assert estimator._lens == {key: pytest.approx(record[key]) for key in estimator._lens}
    image = np.random.default_rng(6).integers(0, 256, (384, 512, 3), dtype=np.uint8)
    own = estimator.probabilities(image, PinholeCamera.from_fov(512, 384, 80.0))
    np.testing.assert_array_equal(own, estimator.probabilities(image))
    narrow = estimator.probabilities(image, PinholeCamera.from_fov(512, 384, 38.0))
    np.testing.assert_array_equal(narrow.argmax(axis=1), own.argmax(axis=1))
    assert narrow.max(axis=1).mean() < own.max(axis=1).mean() - 0.05


def test_a_model_with_bad_familiarity_metadata_is_one_clear_line(tmp_path):
    import onnx

    folder = _familiar_model(tmp_path)[0]
    graph = onnx.load(str(folder / "range_net.onnx"))
    entry = next(e for e in graph.metadata_props if e.key == "reefmap.familiarity")
    entry.value = '{"onset": 1.0}'
    onnx.save(graph, str(folder / "range_net.onnx"))
    with pytest.raises(ValueError, match=r"range_net.onnx: bad familiarity metadata \(KeyError"):
        RangeEstimator(folder)
