"""`reefmap evaluate model` and `reefmap experiment degradation`."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from reefmap.cli.commands import CommandGroups, int_list
from reefmap.io.atomic import write_json
from reefmap.io.training_data import load_split, split_fov_deg
from reefmap.ranging.network.infer import RangeEstimator


def run_evaluate_model(model: str | None, data: list[str], out: str, *, split: str, backend: str) -> dict:
    """Score a model on the frames of `split` ('test', 'val', 'train' or 'all') of the datasets, each frame
    through its own lens (its field of view in frames.csv, else its folder's camera; a folder without
    camera_info.yaml: none), as the pipeline gives the estimator its camera.

    Raises:
        ValueError: bad model, data or split.
    """
    from reefmap.ranging.network.evaluate import evaluate_estimator  # scipy.stats: loaded when it runs

    estimator = RangeEstimator(model, backend=backend)
    with_ranges = all((Path(d) / "ranges").is_dir() for d in data)
    frames = load_split(data, split, ranges=with_ranges)
    # The log-range targets are the true ranges clipped to [0.1, 6] m (the edge score caps them there anyway);
    # kept in float16 (2-4 mm steps at 2-6 m), which holds a whole dataset's ranges in a third of its images' memory.
    ranges_m = None if frames.log_ranges is None else np.exp(frames.log_ranges)
    # each frame through its own lens, as the pipeline gives the estimator its camera (NaN: a folder of no camera)
    fov_deg = np.concatenate([split_fov_deg(d, split, unknown_lens=True) for d in data])
    scores = evaluate_estimator(estimator, frames.images, frames.labels, ranges_m=ranges_m, fov_deg=fov_deg)
    scores.update(
        {
            "split": split,
            "datasets": data,
            "terrains": len(set(frames.terrain_seeds)),
            "model": str(estimator.model_dir),
            "backend": backend,
        }
    )
    write_json(Path(out) / "metrics.json", scores)
    iou = ", ".join("-" if v is None else f"{v:.3f}" for v in scores["per_class_iou"])
    print(
        f"reefmap evaluate model: {scores['frames']} frames ({scores['terrains']} terrains): pixel accuracy "
        f"{scores['pixel_accuracy']:.3f}, mean IoU {scores['mean_iou']:.3f} (per class {iou}), "
        f"NLL {scores['nll']:.3f}, ECE {scores['ece']:.3f} -> {out}/metrics.json"
    )
    edges = scores.get("edge_range_error")
    if edges and edges["count"]:
        print(
            f"  edge range error at the {edges['edges_per_frame']:.0f} predicted top edges per frame (truth: "
            f"{edges['true_edges_per_frame']:.0f}): median {edges['median_abs_m']:.3f} m, "
            f"90 % {edges['p90_abs_m']:.3f} m, bias {edges['bias_m']:+.3f} m"
        )
    gains = scores["edge_row_gain"]

    def listed(key: str) -> str:
        return " / ".join("-" if g[key] is None else f"{g[key]:.2f}" for g in gains.values())

    print(
        f"  edge row gain at the {' / '.join(gains)} m edges: within frames {listed('within_frame_gain')}, "
        f"across frames {listed('across_frame_gain')} (1: the true edges' shape in full, 0: straight bands)"
    )
    return scores


def run_degradation(model: str | None, data: list[str] | None, out: str, *, split: str, frames: int, seed: int) -> dict:
    """The image-degradation experiment on held-out frames; writes metrics.json and degradation.png.

    Without `data`, `frames` frames are simulated on new terrains (dataset seed 1000 + seed) into
    OUT/heldout and all of them are used.

    Raises:
        ValueError: bad model or data.
    """
    if not data:
        from reefmap.cli.simulate import run_simulate_dataset

        data = [str(Path(out) / "heldout")]
        run_simulate_dataset(
            data[0],
            images=frames,
            seed=1000 + seed,
            config_path=None,
            water=None,
            terrain_path=None,
            workers=2,
            preview=False,
            progress=False,
        )
        split = "all"
    from reefmap.ranging.network.evaluate import degradation_sweep  # scipy.stats: loaded when it runs

    estimator = RangeEstimator(model)
    split_data = load_split(data, split)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(split_data.images), size=min(frames, len(split_data.images)), replace=False)
    chosen = np.sort(pick)
    result = degradation_sweep(estimator, split_data.images[chosen], seed=seed, labels=split_data.labels[chosen])
    result.update({"frames": int(len(pick)), "split": split, "datasets": data, "model": str(estimator.model_dir)})
    out_dir = Path(out)
    write_json(out_dir / "metrics.json", result)
    from reefmap.viz.degradation import plot_degradation

    plot_degradation(result, out_dir / "degradation.png")
    print(
        f"reefmap experiment degradation: Spearman noise {result['noise']['spearman']:.3f}, "
        f"blur {result['blur']['spearman']:.3f} ({len(pick)} frames) -> {out_dir}"
    )
    return result


def run_evaluate_motion_stereo(
    data: str, out: str, *, lags: tuple[int, ...], every: int, model: str | None = None, refine: bool = True
) -> dict:
    """`reefmap evaluate motion-stereo`: plane-sweep ranges of a frame sequence against its true ranges, with
    the true relative poses, the estimated ones and the estimated ones refined from the images as the default
    pipeline refines them (`reefmap.eval.motion_stereo`).

    Args:
        data: a scenario folder (`reefmap simulate scenario`): consecutive frames with range images and poses.
        out: output folder for metrics.json.
        lags: source frames, in frames before each reference frame.
        every: use every n-th frame as a reference (from the first one with all its sources).
        model: the range model whose posterior the refinement matches (default: the shipped one).
        refine: also score the refined relative poses (`estimated_pose_refined`).

    Raises:
        ValueError: not a frame sequence with range images, too few frames for the lags, or a bad option.
    """
    from reefmap.eval.motion_stereo import (
        evaluate_motion_stereo,
        moves_from_poses,
        references_of,
        refined_source_moves,
    )
    from reefmap.io.dataset import DatasetReader
    from reefmap.ranging.motion.plane_sweep import MotionStereoConfig
    from reefmap.ranging.network.infer import RangeEstimator

    if every < 1:
        raise ValueError(f"--every: must be >= 1, got {every}")
    config = MotionStereoConfig(lags_frames=tuple(lags))
    reader = DatasetReader(data)
    if "scenario" not in reader.metadata:
        raise ValueError(
            f"{data}: not a frame sequence (a `reefmap simulate scenario` folder); a training set's "
            "frames are independent views"
        )
    if not (Path(data) / "ranges").is_dir():
        raise ValueError(f"{data}: has no ranges/ folder (true ranges are needed to score)")
    mount, poses, camera = reader.base_from_sensor(), reader.poses(), reader.camera()
    sensors = {
        "true_pose": moves_from_poses([p.map_from_base @ mount for p in poses]),
        "estimated_pose": moves_from_poses([p.estimate.transform @ mount for p in poses]),
    }
    references = references_of(len(reader), config, every)
    if refine and references:
        sensors["estimated_pose_refined"] = refined_source_moves(
            reader.image,
            [p.stamp_ns for p in poses],
            [p.estimate for p in poses],
            RangeEstimator(model),
            camera,
            mount,
            config.lags_frames,
            references,
        )
    scores, references = evaluate_motion_stereo(
        len(reader), reader.image, reader.range_m, camera, sensors, config, every, name=data
    )
    metrics = {
        **scores,
        "reference_frames": references,
        "lags_frames": list(config.lags_frames),
        "downsample": config.downsample,
        "dataset": data,
    }
    write_json(Path(out) / "metrics.json", metrics)
    for name, bands in scores.items():
        listed = ", ".join(
            f"{band} m: {'-' if s['median_abs_error_m'] is None else format(s['median_abs_error_m'], '.3f')} m "
            f"({0 if s['kept_share'] is None else s['kept_share']:.0%} kept)"
            for band, s in bands.items()
        )
        print(f"reefmap evaluate motion-stereo, {name.replace('_', ' ')}: median |range error| {listed}")
    print(f"  {references} reference frames, lags {list(config.lags_frames)} -> {out}/metrics.json")
    return metrics


def register(groups: CommandGroups) -> None:
    """`reefmap evaluate model`, `reefmap evaluate motion-stereo` and `reefmap experiment degradation`."""
    evm = groups.evaluate.add_parser("model", help="segmentation and calibration metrics of a range model")
    evm.add_argument("model", nargs="?", help="model folder (default: the shipped model)")
    evm.add_argument("--data", action="append", required=True, help="dataset folder (repeat for several)")
    evm.add_argument("--out", required=True, help="output folder for metrics.json")
    evm.add_argument(
        "--split",
        default="test",
        choices=["test", "val", "train", "all"],
        help="which terrains to score (default: the held-out test terrains)",
    )
    evm.add_argument("--backend", default="onnxruntime", choices=["onnxruntime", "torch"])
    evm.set_defaults(handler=lambda a: run_evaluate_model(a.model, a.data, a.out, split=a.split, backend=a.backend))
    evms = groups.evaluate.add_parser(
        "motion-stereo",
        help="ranges from the camera's motion (plane sweep) against a frame sequence's true ranges",
        description="Plane-sweep each reference frame against earlier frames with the true and with the "
        "estimated poses; median range errors per band of true range in metrics.json.",
    )
    evms.add_argument("data", help="scenario folder (`reefmap simulate scenario`) with ranges/ and poses.csv")
    evms.add_argument("--out", required=True, help="output folder for metrics.json")
    evms.add_argument("--lags", default="3,6", help="source frames, frames before each reference (default 3,6)")
    evms.add_argument("--every", type=int, default=5, help="every n-th frame is a reference (default 5)")
    evms.add_argument("--model", help="range model the refinement's pipeline runs (default: the shipped model)")
    evms.add_argument("--no-refine", action="store_true", help="leave out the relative poses refined from the images")
    evms.set_defaults(handler=_handle_motion_stereo)
    deg = groups.experiment.add_parser("degradation", help="range variance under image noise and blur")
    deg.add_argument("--out", required=True, help="output folder")
    deg.add_argument("--data", action="append", help="dataset folder(s) with held-out frames (default: simulate them)")
    deg.add_argument("--model", help="model folder (default: the shipped model)")
    deg.add_argument("--split", default="test", choices=["test", "val", "train", "all"])
    deg.add_argument("--frames", type=int, default=40, help="frames to degrade (default 40)")
    deg.add_argument("--seed", type=int, default=0)
    deg.set_defaults(
        handler=lambda a: run_degradation(a.model, a.data, a.out, split=a.split, frames=a.frames, seed=a.seed)
    )


def _handle_motion_stereo(args: argparse.Namespace) -> None:
    run_evaluate_motion_stereo(
        args.data,
        args.out,
        lags=int_list(args.lags, "--lags"),
        every=args.every,
        model=args.model,
        refine=not args.no_refine,
    )
