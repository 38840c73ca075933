"""An experiment over several terrains of a scenario, summarised: per variant and score, every seed's value
with their median, minimum and maximum (`reefmap experiment sim1|sim2 --seeds`)."""

from __future__ import annotations

import numpy as np

__all__ = ["SEED_SUMMARY_KEYS", "spread", "summarise_seeds"]

SEED_SUMMARY_KEYS = (
    "transect_max_abs_error_m",
    "transect_bounds_containment",
    "transect_relief_gain",
    "cross_section_max_abs_error_m",
    "rmse_m",
    "mae_m",
    "bounds_containment",
    "mean_bound_width_m",
    "coverage",
    "useful_coverage",
)
"""The scores summarised; `cross_section_max_abs_error_m` is the worst of a run's cross sections."""


def summarise_seeds(per_seed: list[dict]) -> dict[str, dict]:
    """{variant: {key: spread}} over the runs' metrics (`run_experiment`'s, one per seed, the variants under
    "variants"), each spread the per-seed values and their median, min and max over the seeds that scored.

    Raises:
        ValueError: no runs. KeyError: a run without a variant the first one has.
    """
    if not per_seed:
        raise ValueError("summarise_seeds: no runs")
    summary = {}
    for variant in per_seed[0]["variants"]:
        rows = [_seed_scores(m["variants"][variant]) for m in per_seed]
        summary[variant] = {key: spread([row[key] for row in rows]) for key in SEED_SUMMARY_KEYS}
    return summary


def _scored(value) -> float | None:
    """A score as a float; None where the run left it unscored (None, or NaN: a line without observed cells)."""
    return float(value) if value is not None and np.isfinite(value) else None


def _seed_scores(variant_metrics: dict) -> dict[str, float | None]:
    """SEED_SUMMARY_KEYS of one seed's variant metrics; the worst cross section is the largest scored one."""
    sections = [_scored(c["max_abs_error_m"]) for c in variant_metrics["cross_sections"].values()]
    scores = {key: _scored(variant_metrics[key]) for key in SEED_SUMMARY_KEYS if key in variant_metrics}
    scores["cross_section_max_abs_error_m"] = max((v for v in sections if v is not None), default=None)
    return scores


def spread(values: list[float | None]) -> dict:
    """Per-seed values with their median, min and max over the seeds that scored; None where none did."""
    finite = [v for v in values if v is not None]
    stats = (float(np.median(finite)), min(finite), max(finite)) if finite else (None, None, None)
    return {"per_seed": values, **dict(zip(("median", "min", "max"), stats, strict=True)), "seeds_scored": len(finite)}
