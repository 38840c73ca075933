"""A range posterior per block: the network's classes as the prior, the plane sweep's score curves as evidence.

The states of a block are the sweep's K range hypotheses (evenly spaced in inverse range, nearest first) and
one more, "beyond": a surface farther than the sweep reaches, or none.

Prior (`class_log_prior`): each class's probability spread evenly over the hypotheses of its range band; the
free class's over the hypotheses at or beyond its near edge and the beyond state, half to each. A share
`prior_floor` of the mass is spread evenly over every state, so that a confident wrong class can be overruled
by the geometry; a block whose probabilities are not finite gets the even prior.

Evidence (`score_log_likelihood`): for each source frame the sweep's whole curve of mean NCC scores s_k.
The likelihood is a mixture of a match and an outlier (Vogiatzis and Hernandez, "Video-based, real-time
multi-view stereo", IVC 2011, the Gaussian + uniform model of REMODE, Pizzoli et al., ICRA 2014), here over
the discrete hypotheses:

    L_k = (1 - outlier_share) softmax_k(w s_k / T) + outlier_share / K,

with T the `score_temperature` and w = var / (var + texture_variance) the texture weight of the reference
window (a blank window's NCC is noise: w -> 0 flattens its curve, and the block keeps its prior). Where the
point of hypothesis k falls outside the source frame, the source says nothing about k: L_k = 1 / K there, the
mass the softmax spreads over the seen hypotheses shrinks to their share, and the beyond state always gets
1 / K (a surface beyond the sweep matches no hypothesis in particular). One wrong match thus moves the odds
by at most a factor of about (1 - outlier_share) K / outlier_share; it takes several sources that agree to
make the posterior confident.

Moments (`posterior_moments`): the range mean and variance over the in-sweep states (each hypothesis standing
for the stretch of range half a step either side of it); the peak: the most likely hypothesis refined by a
parabola through it and its two neighbours (in inverse range), whose curvature gives the peak's own width,
and its mass, that of the states within `PEAK_HALF_WIDTH` of it (the inlier probability of a depth filter);
`beyond`, the beyond state's probability, and `far`, that of the surface lying at or beyond a given range.

`sources_log_likelihood` and `range_posterior` are the compiled kernels of the likelihood and the moments;
`sources_log_likelihood_reference` and `posterior_moments` are the same in NumPy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "PEAK_HALF_WIDTH",
    "RangePosterior",
    "RangePosteriorConfig",
    "class_log_prior",
    "posterior_moments",
    "range_posterior",
    "score_log_likelihood",
    "sources_log_likelihood",
    "sources_log_likelihood_reference",
]

# The peak of a posterior is its most likely hypothesis and this many on either side.
PEAK_HALF_WIDTH = 2
# The peak's standard deviation in inverse range is at most this many hypothesis steps (a barely curved peak).
MAX_PEAK_STEPS = 3.0
# Scores at or below this mark a hypothesis whose point a source does not see (the sweep writes -1 there).
_UNSEEN = -1.0 + 1e-9


@dataclass(frozen=True)
class RangePosteriorConfig:
    """How the class prior and the sweep's scores make a range posterior (module docstring)."""

    score_temperature: float = 0.05
    """T of the softmax over a source's NCC curve: a smaller T trusts a sharper peak more."""
    outlier_share: float = 0.6
    """Share of each source's likelihood spread evenly over the hypotheses: one source moves the odds of a
    hypothesis by at most about (1 - share) K / share (27 for 40 hypotheses), so that it takes two sources that
    agree to make a posterior confident, and one wrong match cannot."""
    prior_floor: float = 0.1
    """Share of the prior spread evenly over every state: the weight the network's classes do not get. With
    the default outlier share, two agreeing sources overrule a class that is certain (odds of about 27^2
    against the class's 1 / prior_floor x K / band size)."""
    texture_variance: float = 1e-4
    """Grey variance (images in [0, 1]) at which a window's curve counts half: w = var / (var + this)."""
    free_beyond_share: float = 0.5
    """Share of the free class's probability that goes to the beyond state (the rest to its in-sweep band)."""

    def __post_init__(self) -> None:
        for name in ("score_temperature", "texture_variance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"posterior.{name}: must be finite and > 0, got {value}")
        for name in ("outlier_share", "prior_floor", "free_beyond_share"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 1):
                raise ValueError(f"posterior.{name}: must lie in [0, 1], got {value}")
        if self.outlier_share == 0 or self.prior_floor == 0:
            raise ValueError(
                "posterior: outlier_share and prior_floor must be > 0 (a zero lets one source or the "
                "network rule out a range for good)"
            )


@dataclass(frozen=True)
class RangePosterior:
    """Per block: the posterior's range mean and variance over the in-sweep states, and P(beyond).

    Attributes:
        range_m: (h, w) float64 posterior mean range over the in-sweep states, metres (NaN where their mass is 0).
        range_var_m2: (h, w) float64 its variance, m^2.
        peak_range_m: (h, w) float64 the refined peak's range, metres.
        peak_var_m2: (h, w) float64 the peak's own variance (from the curvature), m^2.
        peak_mass: (h, w) float64 share of the in-sweep mass within `PEAK_HALF_WIDTH` states of the peak:
            the probability that the peak is the surface (the inlier probability of a depth filter).
        evidence_mass: (h, w) float64 share of the evidence alone (normalised over the states) within
            `PEAK_HALF_WIDTH` states of the peak: near 1 where the motion made the peak, small where the prior did.
        beyond: (h, w) float64 probability of the beyond state in [0, 1].
        far: (h, w) float64 probability that the surface lies at or beyond `far_m` (the beyond state
            included): where a sensor that measures nearer than `far_m` must not measure.
    """

    range_m: NDArray[np.float64]
    range_var_m2: NDArray[np.float64]
    peak_range_m: NDArray[np.float64]
    peak_var_m2: NDArray[np.float64]
    peak_mass: NDArray[np.float64]
    evidence_mass: NDArray[np.float64]
    beyond: NDArray[np.float64]
    far: NDArray[np.float64]


def _check_hypotheses(hypotheses_m: NDArray) -> NDArray[np.float64]:
    hyp = np.asarray(hypotheses_m, dtype=np.float64)
    if hyp.ndim != 1 or len(hyp) < 3 or not np.all(np.isfinite(hyp)) or np.any(hyp <= 0):
        raise ValueError(f"hypotheses_m: need 3 or more positive finite ranges, got shape {hyp.shape}")
    inverse = 1.0 / hyp
    steps = np.diff(inverse)
    if np.any(steps >= 0) or not np.allclose(steps, steps[0], rtol=1e-6, atol=0):
        raise ValueError("hypotheses_m: must be nearest first and evenly spaced in inverse range")
    return hyp


def class_log_prior(
    probabilities: NDArray,
    band_low_m: NDArray,
    band_high_m: NDArray,
    hypotheses_m: NDArray,
    config: RangePosteriorConfig,
) -> NDArray[np.float64]:
    """(K + 1, h, w) log prior over the hypotheses and the beyond state (last) from class probabilities.

    Args:
        probabilities: (C, h, w) class probabilities of the blocks, the last class free space.
        band_low_m, band_high_m: (C,) each class's range band [low, high), metres (the free class's high: inf).
        hypotheses_m: (K,) the sweep's ranges, nearest first, evenly spaced in inverse range.
        config: `prior_floor` and `free_beyond_share`.

    Raises:
        ValueError: shapes that do not agree, or hypotheses not as described.
    """
    hyp = _check_hypotheses(hypotheses_m)
    probs = np.asarray(probabilities, dtype=np.float64)
    low, high = np.asarray(band_low_m, dtype=np.float64), np.asarray(band_high_m, dtype=np.float64)
    if probs.ndim != 3 or low.shape != (probs.shape[0],) or high.shape != low.shape:
        raise ValueError(f"class_log_prior: probabilities (C, h, w) and C bands, got {probs.shape}, {low.shape}")
    k_count = len(hyp)
    spread = ((hyp[None, :] >= low[:, None]) & (hyp[None, :] < high[:, None])).astype(np.float64)  # (C, K)
    counts = spread.sum(axis=1)
    free = probs.shape[0] - 1
    beyond_share = np.zeros(probs.shape[0])
    beyond_share[free] = config.free_beyond_share if counts[free] else 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = np.where(counts[:, None] > 0, spread / counts[:, None], 0.0) * (1.0 - beyond_share[:, None])
    # a class whose band holds no hypothesis (nearer than the sweep) gives its mass to the nearest one
    for c in np.flatnonzero((counts == 0) & (np.arange(len(counts)) != free)):
        spread[c, 0 if high[c] <= hyp[0] else k_count - 1] = 1.0
    table = np.concatenate([spread, beyond_share[:, None]], axis=1)  # (C, K + 1), rows sum to 1
    finite = np.all(np.isfinite(probs), axis=0)
    weights = np.where(finite[None], np.clip(probs, 0.0, None), 0.0)
    total = weights.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        weights = np.where(total > 0, weights / total, 0.0)
    prior = (table.T @ weights.reshape(len(table), -1)).reshape(-1, *weights.shape[1:])
    even = 1.0 / (k_count + 1)
    informed = total > 0
    prior = np.where(informed[None], (1.0 - config.prior_floor) * prior + config.prior_floor * even, even)
    return np.log(prior)


def score_log_likelihood(scores: NDArray, texture_weight: NDArray, config: RangePosteriorConfig) -> NDArray[np.float64]:
    """(K + 1, h, w) log likelihood of one source's (K, h, w) score curves (the beyond state last).

    Args:
        scores: (K, h, w) NCC scores in [-1, 1]; -1 where the source does not see the hypothesis's point.
        texture_weight: (h, w) w in [0, 1] of each block (module docstring).
        config: `score_temperature` and `outlier_share`.

    Raises:
        ValueError: shapes that do not agree.
    """
    s = np.asarray(scores, dtype=np.float64)
    tex = np.asarray(texture_weight, dtype=np.float64)
    if s.ndim != 3 or tex.shape != s.shape[1:]:
        raise ValueError(f"score_log_likelihood: scores (K, h, w) and weights (h, w), got {s.shape}, {tex.shape}")
    k_count = s.shape[0]
    seen = s > _UNSEEN
    exponent = np.where(seen, s * tex[None] / config.score_temperature, -np.inf)
    peak = np.max(exponent, axis=0, keepdims=True)
    with np.errstate(invalid="ignore"):
        a = np.where(seen, np.exp(exponent - np.where(np.isfinite(peak), peak, 0.0)), 0.0)
    n_seen = seen.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(n_seen > 0, a / a.sum(axis=0, keepdims=True) * (n_seen / k_count), 0.0)
    eps = config.outlier_share
    likelihood = np.where(seen, (1.0 - eps) * share + eps / k_count, 1.0 / k_count)
    beyond = np.full((1, *s.shape[1:]), 1.0 / k_count)
    return np.log(np.concatenate([likelihood, beyond], axis=0))


def posterior_moments(
    log_prior: NDArray, log_evidence: NDArray, hypotheses_m: NDArray, far_m: float = np.inf
) -> RangePosterior:
    """The moments of the posterior of an unnormalised (K + 1, h, w) log prior and log evidence (module
    docstring), in plain NumPy; `far` is the probability of the hypotheses at or beyond `far_m` metres and of
    the beyond state.

    Raises:
        ValueError: shapes that do not agree, or hypotheses not as described.
    """
    hyp = _check_hypotheses(hypotheses_m)
    ev = np.asarray(log_evidence, dtype=np.float64)
    lp = np.asarray(log_prior, dtype=np.float64) + ev
    if lp.ndim != 3 or lp.shape[0] != len(hyp) + 1:
        raise ValueError(f"posterior_moments: log posterior (K + 1, h, w) for K = {len(hyp)}, got {lp.shape}")
    k_count = len(hyp)
    post = np.exp(lp - lp.max(axis=0, keepdims=True))
    post /= post.sum(axis=0, keepdims=True)
    inside = post[:k_count]
    inverse = 1.0 / hyp
    step = inverse[0] - inverse[1]
    lp_in = lp[:k_count]
    m = np.clip(np.argmax(lp_in, axis=0), 1, k_count - 2)
    left, mid, right = (np.take_along_axis(lp_in, (m + d)[None], axis=0)[0] for d in (-1, 0, 1))
    curvature = left - 2.0 * mid + right  # per step^2
    downward = curvature < 0
    safe = np.where(downward, curvature, -1.0)
    offset = np.where(downward, np.clip(0.5 * (left - right) / safe, -1.0, 1.0), 0.0)
    # a flat or upward curve: the peak is a step wide (the variance of an even spread over one step)
    peak_var_inv = np.where(downward, np.minimum(-(step**2) / safe, MAX_PEAK_STEPS**2 * step**2), step**2 / 12.0)
    peak_range = 1.0 / (inverse[m] - offset * step)
    peak_var = peak_range**4 * peak_var_inv
    index = np.arange(k_count)[:, None, None]
    in_peak = np.abs(index - m[None]) <= PEAK_HALF_WIDTH
    peak_mass = np.where(in_peak, inside, 0.0).sum(axis=0)
    evidence = np.exp(ev - ev.max(axis=0, keepdims=True))
    evidence_mass = np.where(in_peak, evidence[:k_count], 0.0).sum(axis=0) / evidence.sum(axis=0)
    mass = inside.sum(axis=0)
    # each hypothesis stands for the stretch of range half a step either side of it
    spread = (hyp**2 * step) ** 2 / 12.0
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.einsum("k,khw->hw", hyp, inside) / mass
        var = np.maximum(np.einsum("k,khw->hw", hyp**2 + spread, inside) / mass - mean**2, 0.0)
        peak_share = peak_mass / mass
    found = mass > 0
    return RangePosterior(
        range_m=np.where(found, mean, np.nan),
        range_var_m2=np.where(found, var, np.nan),
        peak_range_m=peak_range,
        peak_var_m2=peak_var,
        peak_mass=np.where(found, peak_share, 0.0),
        evidence_mass=evidence_mass,
        beyond=post[k_count],
        far=post[k_count] + inside[hyp >= far_m].sum(axis=0),
    )


def sources_log_likelihood_reference(
    scores: NDArray, texture_variance_blocks: NDArray, config: RangePosteriorConfig
) -> NDArray[np.float64]:
    """`sources_log_likelihood` in plain NumPy (the reference for its compiled kernel).

    Raises:
        ValueError: as `sources_log_likelihood`.
    """
    s, tex = _check_sources(scores, texture_variance_blocks, config)
    total = np.zeros((s.shape[1] + 1, *s.shape[2:]))
    for source_scores in s:
        total += score_log_likelihood(source_scores, tex, config)
    return total


def _check_sources(scores, texture_variance_blocks, config):
    s = np.asarray(scores, dtype=np.float64)
    var = np.asarray(texture_variance_blocks, dtype=np.float64)
    if s.ndim != 4 or var.shape != s.shape[2:]:
        raise ValueError(f"sources: need scores (S, K, h, w) and texture variances (h, w), got {s.shape}, {var.shape}")
    var = np.maximum(np.nan_to_num(var, nan=0.0), 0.0)
    return s, var / (var + config.texture_variance)


def sources_log_likelihood(
    scores: NDArray, texture_variance_blocks: NDArray, config: RangePosteriorConfig
) -> NDArray[np.float64]:
    """(K + 1, h, w) sum over the sources of `score_log_likelihood` (compiled).

    Args:
        scores: (S, K, h, w) each source's sweep scores (-1: the source does not see the point).
        texture_variance_blocks: (h, w) grey variance of each block's reference window (images in [0, 1]).
        config: the posterior's settings.

    Raises:
        ValueError: shapes that do not agree.
    """
    s, tex = _check_sources(scores, texture_variance_blocks, config)
    return _sources_kernel(
        np.ascontiguousarray(s), np.ascontiguousarray(tex), float(config.score_temperature), float(config.outlier_share)
    )


def range_posterior(
    log_prior: NDArray, log_evidence: NDArray, hypotheses_m: NDArray, far_m: float = np.inf
) -> RangePosterior:
    """`posterior_moments` of prior times evidence, compiled: one pass per block, no (K + 1, h, w) temporaries.

    Args:
        log_prior: (K + 1, h, w) `class_log_prior` (the beyond state last).
        log_evidence: (K + 1, h, w) log likelihoods (`sources_log_likelihood`, plus what `carry_evidence` carries).
        hypotheses_m: (K,) the sweep's ranges, nearest first, evenly spaced in inverse range.
        far_m: the range from which on the hypotheses count in `far`, metres.

    Returns:
        `RangePosterior` on the (h, w) grid; equal to `posterior_moments(log_prior, log_evidence, hypotheses_m,
        far_m)` to rounding.

    Raises:
        ValueError: shapes that do not agree, or hypotheses not as described.
    """
    hyp = _check_hypotheses(hypotheses_m)
    lp = np.asarray(log_prior, dtype=np.float64)
    ev = np.asarray(log_evidence, dtype=np.float64)
    if lp.ndim != 3 or lp.shape[0] != len(hyp) + 1 or ev.shape != lp.shape:
        raise ValueError(
            f"range_posterior: need log_prior and log_evidence (K + 1, h, w), K = {len(hyp)}; got "
            f"{lp.shape} and {ev.shape}"
        )
    out = _moments_kernel(np.ascontiguousarray(lp), np.ascontiguousarray(ev), hyp, float(far_m))
    return RangePosterior(*out)


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _sources_kernel(scores, tex, temperature, eps):  # pragma: no cover - compiled
    n_sources, k_count, h, w = scores.shape
    out = np.zeros((k_count + 1, h, w))
    even = 1.0 / k_count
    log_even = math.log(even)
    for r in numba.prange(h):
        peak = np.empty(w)
        total = np.empty(w)
        n_seen = np.empty(w)
        a = np.empty((k_count, w))
        for n in range(n_sources):
            curve = scores[n, :, r, :]
            for c in range(w):
                peak[c] = -np.inf
                total[c] = 0.0
                n_seen[c] = 0.0
            for k in range(k_count):
                for c in range(w):
                    if curve[k, c] > _UNSEEN:
                        n_seen[c] += 1.0
                        peak[c] = max(peak[c], curve[k, c] * tex[r, c] / temperature)
            for k in range(k_count):
                for c in range(w):
                    a[k, c] = (
                        math.exp(curve[k, c] * tex[r, c] / temperature - peak[c]) if curve[k, c] > _UNSEEN else 0.0
                    )
                    total[c] += a[k, c]
            for c in range(w):
                # the seen hypotheses share the seen part of the mass
                total[c] = (1.0 - eps) * n_seen[c] * even / total[c] if total[c] > 0 else 0.0
            for k in range(k_count):
                for c in range(w):
                    if curve[k, c] > _UNSEEN:
                        out[k, r, c] += math.log(a[k, c] * total[c] + eps * even)
                    else:
                        out[k, r, c] += log_even
            for c in range(w):
                out[k_count, r, c] += log_even
    return out


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _moments_kernel(log_prior, log_evidence, hyp, far_m):  # pragma: no cover - compiled
    n_states, h, w = log_prior.shape
    out = np.empty((8, h, w))
    for r in numba.prange(h):
        lp = np.empty(n_states)
        weights = np.empty(n_states)
        for c in range(w):
            for k in range(n_states):
                lp[k] = log_prior[k, r, c] + log_evidence[k, r, c]
            _moments(lp, hyp, far_m, weights, out[:, r, c])
            out[5, r, c] = _window_share(log_evidence[:, r, c], out[5, r, c])
    return out


@numba.njit(cache=True, error_model="numpy")
def _window_share(values, centre):  # pragma: no cover - compiled
    """Share of exp(values) (over all states) within PEAK_HALF_WIDTH of the hypothesis `centre`."""
    top = -np.inf
    for k in range(values.shape[0]):
        top = max(top, values[k])
    total = 0.0
    inside = 0.0
    m = int(centre)
    for k in range(values.shape[0]):
        e = math.exp(values[k] - top)
        total += e
        if k < values.shape[0] - 1 and abs(k - m) <= PEAK_HALF_WIDTH:
            inside += e
    return inside / total


@numba.njit(cache=True, error_model="numpy")
def _moments(lp, hyp, far_m, weights, out):  # pragma: no cover - compiled
    """posterior_moments of one block's (K + 1,) log posterior into out: mean, variance, peak range, peak
    variance, peak mass, the peak's hypothesis (replaced by the caller with the evidence mass), P(beyond),
    P(far). `weights` (K + 1,) is scratch space."""
    k_count = hyp.shape[0]
    top = lp[0]
    best = 0
    for k in range(1, k_count):
        if lp[k] > lp[best]:
            best = k
    top = max(lp[best], lp[k_count])
    total = 0.0
    for k in range(k_count + 1):
        weights[k] = math.exp(lp[k] - top)
        total += weights[k]
    step = 1.0 / hyp[0] - 1.0 / hyp[1]
    m = min(max(best, 1), k_count - 2)
    left, mid, right = lp[m - 1], lp[m], lp[m + 1]
    curvature = left - 2.0 * mid + right
    if curvature < 0:
        offset = min(max(0.5 * (left - right) / curvature, -1.0), 1.0)
        peak_var_inv = min(-(step * step) / curvature, MAX_PEAK_STEPS * MAX_PEAK_STEPS * step * step)
    else:
        offset = 0.0
        peak_var_inv = step * step / 12.0
    peak_range = 1.0 / (1.0 / hyp[m] - offset * step)
    peak_var = peak_range**4 * peak_var_inv
    mass = 0.0
    peak_mass = 0.0
    first = 0.0
    second = 0.0
    beyond = weights[k_count] / total
    far = beyond
    for k in range(k_count):
        p = weights[k] / total
        mass += p
        if hyp[k] >= far_m:
            far += p
        if abs(k - m) <= PEAK_HALF_WIDTH:
            peak_mass += p
        width = hyp[k] * hyp[k] * step
        first += p * hyp[k]
        second += p * (hyp[k] * hyp[k] + width * width / 12.0)
    out[2] = peak_range
    out[3] = peak_var
    out[5] = m
    out[6] = beyond
    out[7] = far
    if mass <= 0:
        out[0] = np.nan
        out[1] = np.nan
        out[4] = 0.0
        return
    mean = first / mass
    out[0] = mean
    out[1] = max(second / mass - mean * mean, 0.0)
    out[4] = peak_mass / mass
