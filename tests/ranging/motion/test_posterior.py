"""The range posterior per block: class prior, score likelihood with outliers, moments, and the kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from reefmap.ranging.motion.posterior import (
    RangePosteriorConfig,
    class_log_prior,
    posterior_moments,
    range_posterior,
    score_log_likelihood,
    sources_log_likelihood,
    sources_log_likelihood_reference,
)

BAND_LOW = np.array([0.45, 2.0, 3.0, 4.0])
BAND_HIGH = np.array([2.0, 3.0, 4.0, np.inf])


def _hypotheses(count: int = 40, near: float = 0.5, far: float = 6.0) -> np.ndarray:
    return 1.0 / np.linspace(1.0 / near, 1.0 / far, count)


def test_three_hypotheses_by_hand():
    """Prior, likelihood and posterior of one block with three range hypotheses, computed by hand."""
    hyp = np.array([1.0, 1.25, 1.0 / 0.6])  # inverse ranges 1.0, 0.8, 0.6: evenly spaced
    cfg = RangePosteriorConfig(score_temperature=0.5, outlier_share=0.25, prior_floor=0.2, free_beyond_share=0.5)
    # two classes: near [0.45, 1.1) holds hypothesis 0, free [1.1, inf) holds 1, 2 and the beyond state
    low, high = np.array([0.45, 1.1]), np.array([1.1, np.inf])
    probs = np.array([0.3, 0.7]).reshape(2, 1, 1)
    lp = class_log_prior(probs, low, high, hyp, cfg)[:, 0, 0]
    # near: all of its 0.3 on hypothesis 0; free: half on beyond, half over hypotheses 1 and 2
    informed = np.array([0.3, 0.175, 0.175, 0.35])
    np.testing.assert_allclose(np.exp(lp), 0.8 * informed + 0.2 / 4, rtol=1e-12)

    scores = np.array([0.2, 0.9, 0.4]).reshape(3, 1, 1)
    ll = score_log_likelihood(scores, np.full((1, 1), 0.5), cfg)[:, 0, 0]
    a = np.exp(0.5 * np.array([0.2, 0.9, 0.4]) / 0.5)  # texture weight 0.5
    expected = [*(0.75 * a / a.sum() + 0.25 / 3), 1 / 3]
    np.testing.assert_allclose(np.exp(ll), expected, rtol=1e-12)

    post = np.exp(lp + ll)
    post /= post.sum()
    moments = posterior_moments(lp[:, None, None], ll[:, None, None], hyp)
    assert moments.beyond[0, 0] == pytest.approx(post[3], rel=1e-12)
    # the parabola through the log posterior's three values (in inverse range) gives the peak
    left, mid, right = np.log(post[:3])
    offset = float(np.clip(0.5 * (left - right) / (left - 2 * mid + right), -1, 1))
    peak = 1.0 / (0.8 - offset * 0.2)
    assert moments.peak_range_m[0, 0] == pytest.approx(peak, rel=1e-12)
    assert moments.peak_var_m2[0, 0] == pytest.approx(peak**4 * -(0.2**2) / (left - 2 * mid + right), rel=1e-9)
    # all three hypotheses lie within the peak's half width
    assert moments.peak_mass[0, 0] == pytest.approx(1.0)
    evidence = np.exp(ll) / np.exp(ll).sum()
    assert moments.evidence_mass[0, 0] == pytest.approx(evidence[:3].sum(), rel=1e-12)
    # the mean and variance over the hypotheses, each the stretch of half a step either side of it
    inside = post[:3] / post[:3].sum()
    mean = float(inside @ hyp)
    widths = hyp**2 * 0.2
    assert moments.range_m[0, 0] == pytest.approx(mean, rel=1e-12)
    assert moments.range_var_m2[0, 0] == pytest.approx(float(inside @ (hyp**2 + widths**2 / 12)) - mean**2, rel=1e-9)


def test_a_blank_window_keeps_the_prior():
    hyp = _hypotheses()
    cfg = RangePosteriorConfig()
    rng = np.random.default_rng(3)
    probs = rng.dirichlet(np.ones(4), size=(6, 5)).transpose(2, 0, 1)
    prior = class_log_prior(probs, BAND_LOW, BAND_HIGH, hyp, cfg)
    scores = rng.uniform(-1, 1, size=(2, len(hyp), 6, 5))
    evidence = sources_log_likelihood(scores, np.zeros((6, 5)), cfg)  # no texture: w = 0
    with_scores = range_posterior(prior, evidence, hyp)
    alone = posterior_moments(prior, np.zeros_like(prior), hyp)
    np.testing.assert_allclose(with_scores.range_m, alone.range_m, rtol=1e-12)
    np.testing.assert_allclose(with_scores.beyond, alone.beyond, rtol=1e-12)


def test_one_wrong_match_does_not_make_the_posterior_confident_but_agreeing_sources_do():
    hyp = _hypotheses()
    cfg = RangePosteriorConfig()
    prior = class_log_prior(np.full((4, 1, 1), 0.25), BAND_LOW, BAND_HIGH, hyp, cfg)
    curve = np.full((len(hyp), 1, 1), 0.3)
    curve[25] = 1.0  # one perfect, sharp match
    one = range_posterior(prior, sources_log_likelihood(curve[None], np.ones((1, 1)), cfg), hyp)
    assert one.peak_mass[0, 0] < 0.5
    three = range_posterior(prior, sources_log_likelihood(np.stack([curve] * 3), np.ones((1, 1)), cfg), hyp)
    assert three.peak_mass[0, 0] > 0.9
    assert three.peak_range_m[0, 0] == pytest.approx(hyp[25], rel=0.02)


def test_a_confident_wrong_class_is_overruled_by_agreeing_sources():
    hyp = _hypotheses()
    cfg = RangePosteriorConfig()
    far = np.array([0.0, 0.01, 0.98, 0.01]).reshape(4, 1, 1)  # "3-4 m", the surface at 1.2 m
    prior = class_log_prior(far, BAND_LOW, BAND_HIGH, hyp, cfg)
    k = int(np.argmin(np.abs(hyp - 1.2)))
    inverse = 1.0 / hyp
    curve = np.clip(1.0 - 40.0 * (inverse - inverse[k]) ** 2, -0.9, 1.0)  # a smooth NCC peak at 1.2 m
    scores = np.stack([curve[:, None, None]] * 4)
    post = range_posterior(prior, sources_log_likelihood(scores, np.ones((1, 1)), cfg), hyp, far_m=3.0)
    assert post.far[0, 0] < 0.01  # the class's band and beyond: ruled out
    assert post.peak_range_m[0, 0] == pytest.approx(hyp[k], rel=0.03)
    assert post.range_m[0, 0] < 2.0
    # the prior alone puts the block in its band
    assert 3.0 <= posterior_moments(prior, np.zeros_like(prior), hyp).range_m[0, 0] < 4.2


def test_unseen_hypotheses_carry_no_preference():
    cfg = RangePosteriorConfig()
    scores = np.full((10, 1, 1), -1.0)
    ll = score_log_likelihood(scores, np.ones((1, 1)), cfg)
    np.testing.assert_allclose(ll, math.log(1 / 10))
    # seen hypotheses share the seen part of the mass; the unseen ones keep the even 1 / K
    scores[:4] = np.array([0.1, 0.9, 0.2, 0.3])[:, None, None]
    ll = score_log_likelihood(scores, np.ones((1, 1)), cfg)[:, 0, 0]
    a = np.exp(np.array([0.1, 0.9, 0.2, 0.3]) / cfg.score_temperature)
    eps = cfg.outlier_share
    np.testing.assert_allclose(np.exp(ll[:4]), (1 - eps) * a / a.sum() * 0.4 + eps / 10, rtol=1e-12)
    np.testing.assert_allclose(np.exp(ll[4:]), 1 / 10, rtol=1e-12)


def test_non_finite_probabilities_give_the_even_prior():
    hyp = _hypotheses(12)
    probs = np.full((4, 1, 2), 0.25)
    probs[1, 0, 1] = np.nan
    lp = class_log_prior(probs, BAND_LOW, BAND_HIGH, hyp, RangePosteriorConfig())
    np.testing.assert_allclose(np.exp(lp[:, 0, 1]), 1 / 13)
    assert np.exp(lp[:, 0, 0]).sum() == pytest.approx(1.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_compiled_kernels_match_the_plain_ones(seed):
    rng = np.random.default_rng(seed)
    hyp = _hypotheses(24)
    cfg = RangePosteriorConfig(score_temperature=0.03 + 0.05 * seed)
    scores = rng.uniform(-1, 1, size=(3, 24, 7, 9))
    scores[0, :5, :2] = -1.0  # partly unseen
    scores[1, :, 3, 4] = -1.0  # wholly unseen
    texture = rng.uniform(0, 1e-3, size=(7, 9))
    compiled = sources_log_likelihood(scores, texture, cfg)
    plain = sources_log_likelihood_reference(scores, texture, cfg)
    np.testing.assert_allclose(compiled, plain, rtol=1e-12, atol=1e-12)
    prior = class_log_prior(rng.dirichlet(np.ones(4), size=(7, 9)).transpose(2, 0, 1), BAND_LOW, BAND_HIGH, hyp, cfg)
    fast = range_posterior(prior, compiled, hyp, far_m=2.5)
    slow = posterior_moments(prior, plain, hyp, far_m=2.5)
    for name in (
        "range_m",
        "range_var_m2",
        "peak_range_m",
        "peak_var_m2",
        "peak_mass",
        "evidence_mass",
        "beyond",
        "far",
    ):
        np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), rtol=1e-9, atol=1e-12, err_msg=name)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"score_temperature": 0.0}, "score_temperature"),
        ({"outlier_share": 1.5}, "outlier_share"),
        ({"outlier_share": 0.0}, "must be > 0"),
        ({"prior_floor": float("nan")}, "prior_floor"),
        ({"texture_variance": -1.0}, "texture_variance"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RangePosteriorConfig(**kwargs)


def test_bad_shapes_are_one_clear_line():
    hyp = _hypotheses(8)
    cfg = RangePosteriorConfig()
    with pytest.raises(ValueError, match="hypotheses_m"):
        class_log_prior(np.full((4, 2, 2), 0.25), BAND_LOW, BAND_HIGH, hyp[::-1], cfg)
    with pytest.raises(ValueError, match="range_posterior"):
        range_posterior(np.zeros((9, 2, 2)), np.zeros((9, 2, 3)), hyp)
    with pytest.raises(ValueError, match="sources"):
        sources_log_likelihood(np.zeros((8, 2, 2)), np.zeros((2, 2)), cfg)
