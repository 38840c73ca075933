"""`reefmap evaluate map` and `reefmap experiment sim1|sim2|reef`, and the map figures every map command writes
(`reefmap map` itself: `reefmap.cli.map_command`)."""

from __future__ import annotations

import argparse
import importlib.util
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from reefmap import __version__
from reefmap.cli.commands import (
    CommandGroups,
    add_nav_option,
    add_progress_option,
    add_ray_option,
    check_seeds,
    int_list,
    spread_text,
)
from reefmap.cli.simulate import resolve_config
from reefmap.eval.against_truth import TrueTerrain, score_against_truth
from reefmap.eval.experiment import experiment_map_config, experiment_variants, run_experiment
from reefmap.eval.seed_summary import summarise_seeds
from reefmap.eval.truth import TruthGrid
from reefmap.io.atomic import write_json
from reefmap.io.config import load_config, save_config
from reefmap.io.dataset import DatasetReader
from reefmap.io.map_archive import load_map_npz
from reefmap.io.map_tiles import MapTiles, is_tiled_archive
from reefmap.io.output_folder import check_separate, staged_output
from reefmap.mapping.grid import GridMap
from reefmap.mapping.memory import available_memory_bytes, check_dive_memory
from reefmap.pipeline.config import PipelineConfig
from reefmap.ranging.network.infer import RangeEstimator
from reefmap.sim.config import SimConfig
from reefmap.sim.scenarios import scenario_with_frames
from reefmap.viz.map_figures import write_map_figures

__all__ = [
    "run_evaluate_map",
    "run_experiment_command",
    "scenario_with_frames",
    "summary_table",
    "write_map_figures",
]

logger = logging.getLogger(__name__)

METRIC_ROWS = (
    ("transect_max_abs_error_m", "transect max |error| [m]"),
    ("transect_bounds_containment", "transect containment"),
    ("transect_relief_gain", "transect relief gain"),
    ("max_abs_error_m", "max |error| [m]"),
    ("rmse_m", "RMSE [m]"),
    ("mae_m", "MAE [m]"),
    ("coverage", "coverage"),
    ("useful_coverage", "useful coverage"),
    ("bounds_containment", "bounds containment"),
    ("mean_bound_width_m", "mean bound width [m]"),
)


def summary_table(metrics: dict) -> str:
    """The metrics of one map as aligned text lines."""
    lines = []
    width = max(len(label) for _, label in METRIC_ROWS)
    for key, label in METRIC_ROWS:
        if key in metrics:
            lines.append(f"  {label:<{width}}  {metrics[key]:.3f}")
    for name, section in metrics.get("cross_sections", {}).items():
        lines.append(
            f"  {'cross section ' + name:<{width}}  max |error| {section['max_abs_error_m']:.3f} m, "
            f"containment {section['bounds_containment']:.3f}"
        )
    return "\n".join(lines)


def _pipeline_config(config_path: str | None) -> PipelineConfig:
    return load_config(PipelineConfig, config_path) if config_path else PipelineConfig()


@dataclass(frozen=True)
class DatasetTruth:
    """A simulated dataset's truth: the terrain and the poses of its frames (true and estimated)."""

    terrain: TrueTerrain
    poses: list


def load_dataset_truth(truth_dir: str) -> DatasetTruth:
    """Read a dataset folder's truth.npz and poses.csv.

    Raises:
        ValueError: a folder without truth or poses, or corrupt files, naming the folder.
    """
    reader = DatasetReader(truth_dir)
    truth = reader.truth()
    poses = reader.poses()
    if not poses:
        raise ValueError(f"{truth_dir}: no poses")
    terrain = TrueTerrain(truth["heights_m"], float(truth["resolution_m"]), truth["origin_m"], truth.get("seen"))
    return DatasetTruth(terrain, poses)


def score_dataset_truth(fused: GridMap, truth: DatasetTruth, first_frame: int | None) -> tuple[dict, TruthGrid]:
    """Score a fused map against a dataset's truth (`score_against_truth`), anchored at the frame the map began
    with (`first_frame`, else the dataset's first); the transect is the flown part of the line in the map frame
    (the estimated path, which starts at the anchor).

    Raises:
        ValueError: a truth heightfield the map cannot be scored on.
    """
    poses = truth.poses
    first = next((p for p in poses if p.frame == first_frame), poses[0])
    path_x = [p.estimate.transform.translation_m[0] for p in poses]
    return score_against_truth(
        fused, truth.terrain, first.map_from_base, first.estimate.transform, (min(path_x), max(path_x))
    )


def load_fused_map(map_dir: str) -> tuple[Path, GridMap, dict]:
    """(the path of map.npz, its fused map, its metadata) of a map folder; a tiled dive's map.npz
    (`reefmap.io.map_tiles`) as one grid over its tiles' box.

    Raises:
        ValueError: no map.npz, a corrupt one, one without a fused map, or a tiled one whose box would not fit
            in the available memory, naming the file.
    """
    map_path = Path(map_dir) / "map.npz"
    if not map_path.exists():
        raise ValueError(f"{map_path}: not found (make it with `reefmap map`)")
    if is_tiled_archive(map_path):
        with MapTiles(map_path) as tiles:
            return map_path, whole_tiled_map(tiles), tiles.metadata
    grids, metadata = load_map_npz(map_path)
    if "fused" not in grids:
        raise ValueError(f"{map_path}: holds no fused map")
    return map_path, grids["fused"], metadata


def whole_tiled_map(tiles: MapTiles) -> GridMap:
    """A tiled dive's fused layers as one grid over its tiles' box.

    Raises:
        ValueError: a box that would not fit in the available memory (naming the file), or a corrupt tile.
    """
    r0, c0, rows, cols = tiles.extent_cells()
    try:
        check_dive_memory(rows, cols, available_memory_bytes())
    except ValueError as exc:
        raise ValueError(f"{tiles.path}: a tiled dive too large to read as one grid ({exc})") from None
    return tiles.block("fused", r0, c0, rows, cols)


def run_evaluate_map(map_dir: str, truth_dir: str, out_dir: str) -> dict:
    """Score a map folder's map.npz against a dataset's truth (docs/architecture.md §8 keys); writes
    metrics.json and figures.

    The truth is anchored at the dataset's first pose (true vs estimated), as the map was built from it.

    Raises:
        ValueError: missing or corrupt map or truth files.
    """
    check_separate(out_dir, map_dir, truth_dir)
    map_path, fused, metadata = load_fused_map(map_dir)
    metrics, grid_truth = score_dataset_truth(fused, load_dataset_truth(truth_dir), metadata.get("first_frame"))
    metrics.update({"map": str(map_path), "truth": str(truth_dir), "frames": metadata.get("summary", {}).get("frames")})
    out = Path(out_dir)
    with staged_output(out) as work:
        write_json(work / "metrics.json", metrics)
        write_map_figures(fused, grid_truth.height_m, work, f"{map_path} vs {truth_dir}")
    print(f"reefmap evaluate map: {map_path} against {truth_dir}\n{summary_table(metrics)}\n-> {out}/metrics.json")
    return metrics


@dataclass
class SeedRun:
    """What mapping one scenario seed with some variants gives: each variant's metrics, the timings, the vehicle's
    (x, y) track, and the default variant's map and truth for the figures (None when it was not among them)."""

    metrics: dict[str, dict]
    timings_s: dict[str, float]
    wall_s: float
    model_dir: str
    trajectory_xy_m: np.ndarray
    fused: GridMap | None = None
    truth_m: np.ndarray | None = None


@dataclass(frozen=True)
class ExperimentSetup:
    """An experiment command's settings, resolved: the pipeline and simulator configs, the variants chosen."""

    name: str
    config: PipelineConfig
    sim_config: SimConfig
    variants: list[str]
    model: str | None
    frames: int | None
    progress: bool


def experiment_setup(
    name: str,
    *,
    model: str | None = None,
    config_path: str | None = None,
    frames: int | None = None,
    variants: list[str] | None = None,
    progress: bool = True,
    nav: str | None = None,
) -> ExperimentSetup:
    """Resolve an experiment's options (the variants always include the default).

    Raises:
        ValueError: unknown variant names, a bad config.
    """
    config = _pipeline_config(config_path)
    chosen = [
        v.name for v in experiment_variants(config.sensor, config.motion, config.map.visibility_cleanup, variants)
    ]
    if variants is None and "stereo_sgbm" in chosen and not has_opencv():
        logger.warning(
            "the stereo_sgbm variant needs OpenCV, which the base install leaves out (pip install 'reefmap[opencv]');"
            " the other variants run"
        )
        chosen.remove("stereo_sgbm")
    sim_config = resolve_config(None, None, nav)
    return ExperimentSetup(name, config, sim_config, chosen, model, frames, progress)


def has_opencv() -> bool:
    """Whether OpenCV (the `opencv` extra) is installed."""
    return importlib.util.find_spec("cv2") is not None


def run_seed(setup: ExperimentSetup, seed: int, variant_names: list[str] | None = None) -> SeedRun:
    """Simulate the scenario of `seed` and map it with the setup's variants (or `variant_names` of them)."""
    names = variant_names or setup.variants
    config = setup.config
    chosen = [
        v for v in experiment_variants(config.sensor, config.motion, config.map.visibility_cleanup) if v.name in names
    ]
    scenario = scenario_with_frames(setup.name, seed, setup.sim_config, setup.frames)
    estimator = RangeEstimator(setup.model)
    stereo = None
    if any(v.labels == "stereo" for v in chosen):
        from reefmap.peers.stereo import SgbmStereo

        camera = setup.sim_config.camera
        stereo = SgbmStereo(camera.camera(), camera.stereo_baseline_m)
    started = time.perf_counter()
    result = run_experiment(
        scenario,
        setup.sim_config,
        estimator,
        chosen,
        experiment_map_config(config.map),
        stereo_ranges=stereo,
        progress=setup.progress,
    )
    trajectory = np.array([p.map_from_base.translation_m[:2] for p in scenario.path])
    run = SeedRun(
        result.metrics(), result.timings_s, time.perf_counter() - started, str(estimator.model_dir), trajectory
    )
    default = next((r for r in result.variants if r.variant.name == "default"), None)
    if default is not None:
        run.fused, run.truth_m = default.fused, default.truth.height_m
    return run


def experiment_variant_task(task: tuple[ExperimentSetup, int, str]) -> SeedRun:
    """`run_seed` of one (setup, seed, variant): a task of `reefmap experiment ... --ray`."""
    setup, seed, variant = task
    return run_seed(setup, seed, [variant])


def merge_seed_runs(runs: list[SeedRun], order: list[str]) -> SeedRun:
    """One seed's runs of single variants as one run of them all (metrics in `order`, timings and wall summed)."""
    metrics = {name: m for run in runs for name, m in run.metrics.items()}
    timings: dict[str, float] = {}
    for run in runs:
        for key, value in run.timings_s.items():
            timings[key] = round(timings.get(key, 0.0) + value, 3)
    wall_s = sum(r.wall_s for r in runs)
    merged = SeedRun({n: metrics[n] for n in order}, timings, wall_s, runs[0].model_dir, runs[0].trajectory_xy_m)
    default = next(r for r in runs if r.fused is not None)
    merged.fused, merged.truth_m = default.fused, default.truth_m
    return merged


def write_seed_outputs(setup: ExperimentSetup, seed: int, run: SeedRun, out_dir: str) -> dict:
    """A seed's folder as `reefmap experiment` writes it: metrics.json (the default variant's metrics at the
    top level, every variant's under "variants"), config.yaml, sim_config.yaml and the default's figures."""
    out = Path(out_dir)
    metrics = {
        **run.metrics["default"],
        "experiment": setup.name,
        "seed": seed,
        "wall_s": round(run.wall_s, 2),
        "timings_s": run.timings_s,
        "model": run.model_dir,
        "reefmap_version": __version__,
        "variants": run.metrics,
    }
    with staged_output(out) as work:
        save_config(replace(setup.config, map=experiment_map_config(setup.config.map)), work / "config.yaml")
        save_config(setup.sim_config, work / "sim_config.yaml")
        write_json(work / "metrics.json", metrics)
        write_map_figures(run.fused, run.truth_m, work, f"{setup.name}: default mode", run.trajectory_xy_m)
    _print_experiment(setup.name, metrics, out)
    return metrics


def run_experiment_command(name: str, out_dir: str, *, seed: int = 0, **options) -> dict:
    """`reefmap experiment sim1|sim2|reef`: every variant of docs/results.md on the scenario; metrics and figures.
    Options as `experiment_setup` (`nav`: the estimated poses dead-reckoned with this navigation preset,
    `reefmap.sim.navigation`).

    metrics.json holds the default variant's metrics at the top level (docs/architecture.md §8 keys) and every variant's
    under "variants". Figures (truth, fused, error, cross sections) are drawn for the default variant.

    Raises:
        ValueError: unknown scenario or variant names, a bad model or config.
        OSError: if the output folder is not writable.
    """
    check_separate(out_dir, options.get("config_path"), options.get("model"))
    setup = experiment_setup(name, **options)
    return write_seed_outputs(setup, seed, run_seed(setup, seed), out_dir)


def run_experiment_seeds(name: str, out_dir: str, seeds: list[int], ray_address: str | None = None, **options) -> dict:
    """`reefmap experiment sim1|sim2 --seeds ...`: the experiment on several terrains of the scenario (one per
    seed, each into OUT/seed_N as `run_experiment_command` writes it) and OUT/summary.json: per variant and
    key (`reefmap.eval.seed_summary.SEED_SUMMARY_KEYS`) the value of every seed, their median, minimum and
    maximum. With `ray_address`, each (seed, variant) is a Ray task (`reefmap.cluster`) and this process writes
    the folders: the same metrics (the timings aside).

    Raises:
        ValueError: no seeds or a repeated seed, or as `run_experiment_command`.
        OSError: if the output folder is not writable.
    """
    check_seeds(seeds)
    out = Path(out_dir)
    if ray_address is None:
        per_seed = [run_experiment_command(name, str(out / f"seed_{seed}"), seed=seed, **options) for seed in seeds]
    else:
        per_seed = _experiment_seeds_on_ray(name, out, seeds, ray_address, options)
    summary = {"experiment": name, "seeds": list(seeds), "variants": summarise_seeds(per_seed)}
    write_json(out / "summary.json", summary)
    print(f"reefmap experiment {name}: seeds {', '.join(map(str, seeds))} (median [min, max])")
    print(f"  {'variant':<22} {'transect max':>22} {'worst cross section':>22} {'RMSE':>22}")
    for variant, scores in summary["variants"].items():
        cells = [
            spread_text(scores[k]) for k in ("transect_max_abs_error_m", "cross_section_max_abs_error_m", "rmse_m")
        ]
        print(f"  {variant:<22} " + " ".join(f"{c:>22}" for c in cells))
    print(f"-> {out}/summary.json")
    return summary


def _experiment_seeds_on_ray(name: str, out: Path, seeds: list[int], address: str, options: dict) -> list[dict]:
    from reefmap.cluster import ray_session, run_tasks

    check_separate(str(out), options.get("config_path"), options.get("model"))
    setup = experiment_setup(name, **{**options, "progress": False})
    tasks = [(setup, seed, variant) for seed in seeds for variant in setup.variants]
    runs: dict[int, list[SeedRun]] = {seed: [] for seed in seeds}
    with ray_session(address):
        for index, run in run_tasks(experiment_variant_task, tasks):
            runs[tasks[index][1]].append(run)
    return [
        write_seed_outputs(setup, seed, merge_seed_runs(runs[seed], setup.variants), str(out / f"seed_{seed}"))
        for seed in seeds
    ]


def _print_experiment(name: str, metrics: dict, out: Path) -> None:
    print(f"reefmap experiment {name}: {metrics['frames']} frames, {metrics['wall_s']:.1f} s")
    header = (
        f"  {'variant':<22} {'transect max':>12} {'transect in':>11} {'max':>7} {'RMSE':>7} {'cover':>6} "
        f"{'useful':>6} {'in':>6} {'width':>6}"
    )
    print(header)
    for variant, m in metrics["variants"].items():
        print(
            f"  {variant:<22} {m['transect_max_abs_error_m']:>12.3f} {m['transect_bounds_containment']:>11.3f} "
            f"{m['max_abs_error_m']:>7.3f} {m['rmse_m']:>7.3f} {m['coverage']:>6.3f} {m['useful_coverage']:>6.3f} "
            f"{m['bounds_containment']:>6.3f} {m['mean_bound_width_m']:>6.3f}"
        )
    print(f"default mode:\n{summary_table(metrics)}\n-> {out}/metrics.json")


def register(groups: CommandGroups) -> None:
    """`reefmap evaluate map` and `reefmap experiment sim1|sim2|reef`."""
    evmap = groups.evaluate.add_parser("map", help="the metrics and figures of a map against a dataset's truth")
    evmap.add_argument("map_dir", help="folder with map.npz (from `reefmap map`)")
    evmap.add_argument("--truth", required=True, help="dataset folder with truth.npz and poses.csv")
    evmap.add_argument("--out", required=True, help="output folder for metrics.json and figures")
    evmap.set_defaults(handler=lambda a: run_evaluate_map(a.map_dir, a.truth, a.out))
    scenarios = {
        "sim1": "the paper's simulation 1",
        "sim2": "the paper's simulation 2",
        "reef": "the demo's reef scenario",
    }
    for scenario, what in scenarios.items():
        sim = groups.experiment.add_parser(
            scenario,
            help=f"{what}: map the transect every way of docs/results.md",
            description="Simulate the scenario once and map it with the paper's mode, each alternative, oracle "
            "labels, the true pose and stereo; metrics.json (docs/architecture.md §8) and figures of the default mode.",
        )
        sim.add_argument("--out", required=True, help="output folder")
        sim.add_argument("--model", help="model folder (default: the shipped model)")
        sim.add_argument("--config", help="YAML pipeline config (map / sensor sections)")
        seeds = sim.add_mutually_exclusive_group()
        seeds.add_argument("--seed", type=int, default=0, help="scenario seed (default 0: the paper's runs)")
        seeds.add_argument(
            "--seeds",
            help="comma-separated seeds: one terrain of the scenario each, into OUT/seed_N, summarised "
            "(median, min, max per variant) in OUT/summary.json",
        )
        sim.add_argument("--frames", type=int, help="only the first N frames")
        sim.add_argument("--variants", help="comma-separated variants to run (default: all)")
        add_nav_option(sim)
        add_ray_option(sim, "with --seeds, one task a seed and variant")
        add_progress_option(sim)
        sim.set_defaults(handler=_handle_experiment)


def _handle_experiment(args: argparse.Namespace) -> None:
    options = dict(
        model=args.model,
        config_path=args.config,
        frames=args.frames,
        variants=args.variants.split(",") if args.variants else None,
        progress=not args.no_progress,
        nav=args.nav,
    )
    if args.seeds:
        run_experiment_seeds(args.what, args.out, int_list(args.seeds, "--seeds"), ray_address=args.ray, **options)
    elif args.ray:
        raise ValueError("--ray: needs --seeds (one task a seed and variant)")
    else:
        run_experiment_command(args.what, args.out, seed=args.seed, **options)
