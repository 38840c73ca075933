import numpy as np
import pytest
import torch
from scipy.special import softmax

from reefmap.ranging.network.calibration import LogitCalibration, _nll_and_gradient, fit_logit_calibration, mean_nll
from reefmap.ranging.network.infer import RangeEstimator, load_checkpoint
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from reefmap.ranging.network.train import normalise, pixel_logits
from tests.ranging.network.model_folder import write_model_folder


def _sampled(scale, bias, n=40000, seed=0):
    rng = np.random.default_rng(seed)
    logits = rng.normal(0, 1.5, (n, len(bias)))
    p = softmax(scale * logits + np.asarray(bias), axis=1)
    labels = (rng.random(n)[:, None] > np.cumsum(p, axis=1)).sum(axis=1)
    return logits, labels


def test_fit_recovers_the_generating_temperature_and_bias():
    logits, labels = _sampled(1.8, [0.0, -0.5, -1.2, 0.4])
    cal = fit_logit_calibration(logits, labels)
    assert cal.inverse_temperature == pytest.approx(1.8, rel=0.05)
    np.testing.assert_allclose(cal.class_bias, [0.0, -0.5, -1.2, 0.4], atol=0.06)
    only_t = fit_logit_calibration(*_sampled(0.6, [0.0, 0.0, 0.0]), with_bias=False)
    assert only_t.class_bias is None and only_t.inverse_temperature == pytest.approx(0.6, rel=0.05)


def test_calibration_lowers_the_nll_and_already_calibrated_logits_stay_put():
    logits, labels = _sampled(1.0, [0.0, 0.0, 0.0, 0.0])
    cal = fit_logit_calibration(logits, labels)
    assert cal.inverse_temperature == pytest.approx(1.0, abs=0.05)
    np.testing.assert_allclose(cal.class_bias, 0.0, atol=0.05)
    skewed = 0.5 * logits + np.array([0.0, 1.0, 0.0, -1.0])  # under-confident and tilted
    fitted = fit_logit_calibration(skewed, labels)

    def nll(z):
        return _nll_and_gradient(np.r_[1.0, 0, 0, 0], z, np.eye(4)[labels])[0]

    assert nll(fitted.apply(skewed)) < nll(skewed) - 0.05
    assert mean_nll(skewed, labels) == pytest.approx(nll(skewed))


def test_gradient_matches_finite_differences():
    logits, labels = _sampled(1.3, [0.0, 0.3, -0.2], n=500)
    onehot = np.eye(3)[labels]
    params = np.array([0.9, 0.2, -0.4])
    _, grad = _nll_and_gradient(params, logits, onehot)
    h = 1e-6
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        numeric = (
            _nll_and_gradient(params + step, logits, onehot)[0] - _nll_and_gradient(params - step, logits, onehot)[0]
        ) / (2 * h)
        assert grad[k] == pytest.approx(numeric, rel=1e-5, abs=1e-8)


def test_apply_on_image_shaped_logits_and_round_trip():
    cal = LogitCalibration(2.0, (0.0, 1.0, -1.0))
    z = np.arange(2 * 3 * 2 * 2, dtype=float).reshape(2, 3, 2, 2)
    out = cal.apply(z, axis=1)
    np.testing.assert_allclose(out[:, 1], 2 * z[:, 1] + 1.0)
    assert LogitCalibration.from_dict(cal.to_dict()) == cal
    assert LogitCalibration.from_dict(None) == LogitCalibration()
    with pytest.raises(ValueError, match="classes"):
        cal.apply(np.zeros((1, 4)))


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: fit_logit_calibration(np.full((3, 4), np.nan), np.zeros(3, int)), "finite"),
        (lambda: fit_logit_calibration(np.zeros((3, 4)), np.array([0, 1, 4])), r"\[0, 4\)"),
        (lambda: fit_logit_calibration(np.zeros((3, 4)), np.zeros(2, int)), "expected"),
        (lambda: LogitCalibration(0.0), "inverse_temperature"),
        (lambda: LogitCalibration(1.0, (0.0, np.inf)), "class_bias"),
        (lambda: LogitCalibration.from_dict({"temperature": 2.0}), "unknown keys"),
    ],
)
def test_bad_input_is_a_clear_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_exported_model_carries_its_calibration(tmp_path):
    torch.manual_seed(0)
    net = RangeNet(ERFNetConfig(frame_size_px=(64, 48))).eval()
    cal = LogitCalibration(1.7, (0.0, -0.4, 0.8, -1.1))
    write_model_folder(net, tmp_path, 64, 48, calibration=cal)
    images = np.random.default_rng(1).integers(0, 256, (2, 48, 64, 3), dtype=np.uint8)
    with torch.no_grad():
        raw = net(torch.from_numpy(normalise(images))).numpy()
    expected = softmax(cal.apply(raw, axis=1), axis=1)
    np.testing.assert_allclose(RangeEstimator(tmp_path).probabilities(images), expected, atol=1e-4)
    np.testing.assert_allclose(RangeEstimator(tmp_path, backend="torch").probabilities(images), expected, atol=1e-5)
    assert load_checkpoint(tmp_path / "range_net.pt")[1] == cal
    # the samples a calibration is fitted on: every k-th pixel, logits as the network gives them
    labels = np.zeros((2, 48, 64), np.uint8)
    z, y = pixel_logits(net, images, labels, stride_px=4)
    assert z.shape == (2 * 12 * 16, 4) and y.shape == (2 * 12 * 16,)
    np.testing.assert_allclose(z[:16], np.moveaxis(raw[0, :, 0, ::4], 0, -1), atol=1e-5)
