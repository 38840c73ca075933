"""`reefmap demo`: the whole chain on the built-in `reef` scenario with the shipped range model.

Simulate the 12 m transect over a coral reef (ray-traced frames through water, drifting pose estimate with
covariance), estimate per-pixel range classes with the shipped network, turn them into height measurements,
build and fuse the elevation map, and score it against the true terrain. The paper's measurement mode and
oracle labels run beside the default mode on the same frames, for comparison.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from reefmap import __version__
from reefmap.cli.commands import CommandGroups, add_progress_option
from reefmap.cli.mapping import summary_table
from reefmap.config import config_to_dict
from reefmap.eval.experiment import Variant, experiment_map_config, run_experiment
from reefmap.io.atomic import write_json
from reefmap.io.config import load_config, save_config
from reefmap.io.map_archive import save_map_npz
from reefmap.io.output_folder import check_separate, staged_output
from reefmap.pipeline.config import PipelineConfig
from reefmap.pipeline.sensor_model import SensorModelConfig
from reefmap.ranging.network.infer import RangeEstimator
from reefmap.sim.config import SimConfig
from reefmap.sim.scenarios import scenario_with_frames
from reefmap.viz.map_figures import write_map_figures

logger = logging.getLogger(__name__)

SCENARIO = "reef"


def run_demo(
    out_dir: str,
    *,
    config_path: str | None = None,
    model: str | None = None,
    seed: int = 0,
    frames: int | None = None,
    progress: bool = True,
) -> dict:
    """Run the demo and write its outputs; returns the metrics of the default mode.

    Raises:
        ValueError: a bad config, model or frame count.
        OSError: if the output folder is not writable.
    """
    started = time.perf_counter()
    check_separate(out_dir, config_path, model)
    out = Path(out_dir)
    config = load_config(PipelineConfig, config_path) if config_path else PipelineConfig()
    sim_config = SimConfig()
    scenario = scenario_with_frames(SCENARIO, seed, sim_config, frames)
    map_config = experiment_map_config(config.map)
    saved = replace(config, map=map_config)
    with staged_output(out) as work:
        save_config(saved, work / "config.yaml")
        save_config(sim_config, work / "sim_config.yaml")
        estimator = RangeEstimator(model)
        variants = [
            Variant(
                "default", sensor=config.sensor, motion=config.motion, visibility_cleanup=config.map.visibility_cleanup
            ),
            Variant("paper", sensor=SensorModelConfig(range_source="mean", skip_occlusion_edges=False)),
            Variant("oracle", labels="oracle", sensor=config.sensor, visibility_cleanup=config.map.visibility_cleanup),
        ]
        n = len(scenario.path)
        samples = sorted({n // 6, n // 2, (5 * n) // 6})
        result = run_experiment(
            scenario, sim_config, estimator, variants, map_config, sample_frame_indices=samples, progress=progress
        )
        default = result.variants[0]
        metrics = {
            **default.metrics,
            "scenario": SCENARIO,
            "seed": seed,
            "model": str(estimator.model_dir),
            "timings_s": result.timings_s,
            "wall_s": round(time.perf_counter() - started, 2),
            "reefmap_version": __version__,
            "comparison": {r.variant.name: r.metrics for r in result.variants[1:]},
        }
        save_map_npz(
            {"raw": default.pipeline.mapper.map.grid, "fused": default.fused},
            work / "map.npz",
            metadata={
                "frame": "map (x forward, y left, z up): the frame of the estimated poses",
                "scenario": SCENARIO,
                "last_stamp_ns": default.pipeline.mapper.last_stamp_ns,
                "config": config_to_dict(saved),
            },
        )
        np.savez_compressed(work / "truth_on_map.npz", height_m=default.truth.height_m, visible=default.truth.visible)
        write_json(work / "metrics.json", metrics)
        figures = _figures(result, default, scenario, work, estimator)
    _print_summary(metrics, out, figures)
    return metrics


def _figures(result, default, scenario, out: Path, estimator) -> list[str]:
    from reefmap.viz.frames import plot_frames

    trajectory = np.array([p.map_from_base.translation_m[:2] for p in scenario.path])
    title = f"reefmap demo: {SCENARIO} scenario, {result.frames} frames, shipped model"
    names = write_map_figures(default.fused, default.truth.height_m, out, title, trajectory)
    frames = [
        (f.image, probs, f.labels, f"frame {f.index} (t = {f.stamp_ns * 1e-9:.1f} s)")
        for f, probs in result.sample_frames
    ]
    if frames:
        plot_frames(frames, out / "frames.png", estimator.bins)
        names.append("frames.png")
    return names


def _print_summary(metrics: dict, out: Path, figures: list[str]) -> None:
    print(f"reefmap demo: {metrics['frames']} frames of the {SCENARIO} scenario in {metrics['wall_s']:.1f} s")
    print(summary_table(metrics))
    for name, other in metrics["comparison"].items():
        print(
            f"  {name + ' (comparison)':<26}  transect max |error| {other['transect_max_abs_error_m']:.3f} m, "
            f"RMSE {other['rmse_m']:.3f} m, containment {other['bounds_containment']:.3f}"
        )
    print(f"outputs in {out}/: map.npz, metrics.json, config.yaml, sim_config.yaml, {', '.join(figures)}")


def register(groups: CommandGroups) -> None:
    """`reefmap demo`."""
    demo = groups.top.add_parser(
        "demo",
        help="the whole pipeline on the built-in reef scenario, scored against the truth",
        description=(
            "Simulate a 12 m transect over a coral reef, estimate range classes with the shipped network, map "
            "with pose uncertainty, fuse, score against the ray-traced truth, and write map.npz, metrics.json, "
            "the resolved configs and figures (frames with class overlay and variance, map, bounds, error, "
            "cross sections)."
        ),
    )
    demo.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    demo.add_argument("--config", help="YAML pipeline config (sections map, sensor); default: the built-in defaults")
    demo.add_argument("--model", help="model folder (default: the shipped model)")
    demo.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    demo.add_argument("--frames", type=int, help="only the first N frames (default: the whole transect, 150)")
    add_progress_option(demo)
    demo.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    run_demo(
        args.out,
        config_path=args.config,
        model=args.model,
        seed=args.seed,
        frames=args.frames,
        progress=not args.no_progress,
    )
