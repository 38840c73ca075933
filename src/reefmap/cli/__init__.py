"""The `reefmap` command."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from reefmap import __version__
from reefmap.config import ConfigError

__all__ = ["main"]

logger = logging.getLogger("reefmap")


def _int_list(text: str, option: str) -> list[int]:
    """Comma-separated integers of a command-line option.

    Raises:
        ValueError: naming the option, for anything else.
    """
    try:
        return [int(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"{option}: comma-separated integers, got {text!r}") from None


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="reefmap",
        description=(
            "Close-proximity underwater terrain mapping from one camera: coarse range classes per pixel, "
            "a probabilistic elevation map with confidence bounds, and the simulator that scores it."
        ),
    )
    parser.add_argument("--version", action="version", version=f"reefmap {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demo = sub.add_parser(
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
    demo.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    simulate = sub.add_parser(
        "simulate",
        help="render scenario or training datasets with the underwater simulator",
        description="The underwater simulator: ray-traced terrain, water optics, vehicle motion (docs/dataset.md).",
    )
    sim_sub = simulate.add_subparsers(dest="what", required=True, metavar="WHAT")
    scen = sim_sub.add_parser("scenario", help="one seeded scenario (sim1, sim2, reef) as a dataset folder")
    scen.add_argument("name", help="sim1, sim2 or reef")
    ds = sim_sub.add_parser("dataset", help="diverse training images over many terrains (resumable)")
    ds.add_argument("--images", type=int, required=True, help="number of images")
    ds.add_argument("--workers", type=int, default=2, help="processes (default 2: both cores)")
    ds.add_argument("--preview", action="store_true", help="write preview.png, a contact sheet with label overlays")
    ds.add_argument(
        "--sunless-fraction",
        type=float,
        default=0.0,
        help="share of frames without sunlight, lit by the lamps alone (default 0; other frame parameters unchanged)",
    )
    ds.add_argument(
        "--backscatter-gain",
        type=float,
        nargs=2,
        metavar=("LO", "HI"),
        default=(1.0, 1.0),
        help="draw each frame's haze scale (B-infinity times this) log-uniformly in [LO, HI] (default 1 1: the "
        "water types' own haze; other frame parameters unchanged)",
    )
    ds.add_argument(
        "--terrain-extent",
        type=float,
        nargs=4,
        metavar=("X0", "X1", "Y0", "Y1"),
        help="size of each generated terrain, metres, the vehicle near the origin looking along +x (default "
        "-1 17 -8 8: the floor goes on beyond what the camera sees; the shipped model's recipe uses -1 9 -4 4)",
    )
    for p in (scen, ds):
        p.add_argument("--out", required=True, help="output dataset folder")
        p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
        p.add_argument("--config", help="YAML simulator config (SimConfig fields)")
        p.add_argument("--water", help="Jerlov water type (I, IA, IB, II, III, 1C, 3C, 5C, 7C, 9C)")
        p.add_argument("--terrain", help="your heightmap (.npz or GeoTIFF) in place of the generated terrain")
        p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    scen.add_argument("--frames", type=int, help="only the first N frames")
    scen.add_argument("--stereo", action="store_true", help="also render the right image of the stereo pair")

    tr = sub.add_parser(
        "train",
        help="train the range network on simulator datasets",
        description="Train the ERFNet-style range classifier (split by terrain seed; best-validation-mIoU "
        "checkpoint; resumable: rerun the same command to continue).",
    )
    tr.add_argument("--data", action="append", required=True, help="dataset folder (repeat for several)")
    tr.add_argument("--out", required=True, help="output folder for checkpoints and history")
    tr.add_argument("--config", help="YAML training config (TrainConfig fields)")
    tr.add_argument("--epochs", type=int, help="override the number of epochs")
    tr.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    exb = sub.add_parser(
        "export-bag",
        help="write a dataset folder as a ROS 2 bag of standard messages",
        description="Write a dataset folder's images, CameraInfo, estimated poses (nav_msgs/Odometry with "
        "covariance) and camera mounting (/tf_static) into a new ROS 2 bag folder (docs/usage.md).",
    )
    exb.add_argument("dataset", help="dataset folder")
    exb.add_argument("--out", required=True, help="bag folder to create")
    exb.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"], help="bag storage (default mcap)")
    exb.add_argument(
        "--image-format",
        default="rgb8",
        choices=["rgb8", "bgr8", "mono8", "png", "jpeg"],
        help="sensor_msgs/Image encoding, or png / jpeg CompressedImage (default rgb8)",
    )
    exb.add_argument("--every", type=int, default=1, help="every N-th frame (default 1)")

    exm = sub.add_parser("export-model", help="make a model folder (ONNX + weights + card) from a checkpoint")
    exm.add_argument("checkpoint", help="training checkpoint (best.pt)")
    exm.add_argument("--out", required=True, help="model folder to write")
    exm.add_argument("--metrics", action="append", default=[], help="NAME=metrics.json to include in the card")
    exm.add_argument("--recipe", help="the commands that produced the model (for the card)")
    exm.add_argument(
        "--calibrate",
        action="append",
        default=[],
        metavar="DATASET",
        help="calibrate the probabilities (temperature + class bias) on the validation split of these datasets",
    )
    exm.add_argument(
        "--flip-average",
        action="store_true",
        help="average the logits of each image and of its mirror image (twice the inference cost)",
    )

    mp = sub.add_parser(
        "map",
        help="map a recording: a dataset folder, an image folder + pose log, or a ROS bag",
        description="Map a recording with the range network, the sensor model and the elevation mapper. INPUT is "
        "a dataset folder (the simulator's format), a ROS 1 .bag / ROS 2 .db3 / .mcap bag (or its folder), or a "
        "folder of images named by their stamps with --poses and --calib. Writes map.npz, map.tif, map.ply, "
        "map_bag/ (grid_map_msgs/GridMap), figures, summary.json and config.yaml (docs/usage.md).",
    )
    mp.add_argument("input", help="dataset folder, bag, or image folder")
    mp.add_argument("--out", required=True, help="output folder")
    mp.add_argument("--model", help="model folder (default: the shipped model)")
    mp.add_argument(
        "--config", help="YAML pipeline config (sections map: MapConfig, sensor: SensorModelConfig, input: InputConfig)"
    )
    mp.add_argument("--calib", help="camera calibration: ROS camera_info, OpenCV FileStorage or Kalibr camchain YAML")
    mp.add_argument("--poses", help="CSV pose log for an image folder (columns: docs/usage.md)")
    mp.add_argument("--pose-frame", default="enu", choices=["enu", "ned"], help="the pose log's frames (default enu)")
    mp.add_argument("--image-topic", help="bag image topic (default: the only Image / CompressedImage topic)")
    mp.add_argument("--pose-topic", help="bag pose topic (default: the only Odometry / PoseWithCovarianceStamped)")
    mp.add_argument("--camera-info-topic", help="bag CameraInfo topic (default: the only one)")
    mp.add_argument("--every", type=int, default=1, help="use every N-th frame (default 1)")
    mp.add_argument("--start", type=float, help="first frame, seconds after the first image")
    mp.add_argument("--end", type=float, help="last frame, seconds after the first image")
    mp.add_argument("--formats", default="npz,tif,ply,gridmap", help="outputs to write (default npz,tif,ply,gridmap)")
    mp.add_argument("--origin", help="EASTING,NORTHING[,EPSG] of the map origin to georeference the GeoTIFF")
    mp.add_argument("--rerun", metavar="FILE.rrd", help='also write a rerun recording (pip install "reefmap[rerun]")')
    mp.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    ev = sub.add_parser("evaluate", help="score a model or a map", description="Score against truth.")
    ev_sub = ev.add_subparsers(dest="what", required=True, metavar="WHAT")
    evm = ev_sub.add_parser("model", help="segmentation and calibration metrics of a range model")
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
    evmap = ev_sub.add_parser("map", help="DESIGN §8 metrics and figures of a map against a dataset's truth")
    evmap.add_argument("map_dir", help="folder with map.npz (from `reefmap map`)")
    evmap.add_argument("--truth", required=True, help="dataset folder with truth.npz and poses.csv")
    evmap.add_argument("--out", required=True, help="output folder for metrics.json and figures")

    evms = ev_sub.add_parser(
        "motion-stereo",
        help="ranges from the camera's motion (plane sweep) against a frame sequence's true ranges",
        description="Plane-sweep each reference frame against earlier frames with the true and with the "
        "estimated poses; median range errors per band of true range in metrics.json.",
    )
    evms.add_argument("data", help="scenario folder (`reefmap simulate scenario`) with ranges/ and poses.csv")
    evms.add_argument("--out", required=True, help="output folder for metrics.json")
    evms.add_argument("--lags", default="3,6", help="source frames, frames before each reference (default 3,6)")
    evms.add_argument("--every", type=int, default=5, help="every n-th frame is a reference (default 5)")

    ex = sub.add_parser("experiment", help="run one of the paper's experiments")
    ex_sub = ex.add_subparsers(dest="what", required=True, metavar="NAME")
    deg = ex_sub.add_parser("degradation", help="range variance under image noise and blur")
    deg.add_argument("--out", required=True, help="output folder")
    deg.add_argument("--data", action="append", help="dataset folder(s) with held-out frames (default: simulate them)")
    deg.add_argument("--model", help="model folder (default: the shipped model)")
    deg.add_argument("--split", default="test", choices=["test", "val", "train", "all"])
    deg.add_argument("--frames", type=int, default=40, help="frames to degrade (default 40)")
    deg.add_argument("--seed", type=int, default=0)

    for scenario in ("sim1", "sim2"):
        sim = ex_sub.add_parser(
            scenario,
            help=f"the paper's simulation {scenario[-1]}: map the transect every way of docs/results.md",
            description="Simulate the scenario once and map it with the paper's mode, each alternative, oracle "
            "labels, the true pose and stereo; metrics.json (DESIGN §8 keys) and figures of the default mode.",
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
        sim.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    bench = sub.add_parser(
        "bench",
        help="measure speed (medians of repeated runs) and write JSON",
        description="Benchmarks of DESIGN §9: medians over repeated runs, peers measured in the same process.",
    )
    bench.add_argument("--json", dest="json_path", help="write the results to this JSON file")
    bench.add_argument(
        "--only", choices=["mapping", "sim", "ranging", "pipeline"], action="append", help="run only these groups"
    )
    bench.add_argument("--repeats", type=int, default=30, help="timed repetitions per figure (default 30)")
    return parser


# What the `train` extra adds: training, model export and the torch inference backend import these.
_TRAIN_EXTRA_MODULES = ("torch", "onnx")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `reefmap` console script; returns the exit status."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.command == "demo":
            from reefmap.cli.demo import run_demo

            run_demo(
                args.out,
                config_path=args.config,
                model=args.model,
                seed=args.seed,
                frames=args.frames,
                progress=not args.no_progress,
            )
        elif args.command == "simulate":
            from reefmap.cli import simulate

            common = {
                "seed": args.seed,
                "config_path": args.config,
                "water": args.water,
                "terrain_path": args.terrain,
                "progress": not args.no_progress,
            }
            if args.what == "scenario":
                simulate.run_simulate_scenario(args.name, args.out, frames=args.frames, stereo=args.stereo, **common)
            else:
                simulate.run_simulate_dataset(
                    args.out,
                    images=args.images,
                    workers=args.workers,
                    preview=args.preview,
                    sunless_fraction=args.sunless_fraction,
                    backscatter_gain_range=tuple(args.backscatter_gain),
                    terrain_extent_m=None if args.terrain_extent is None else tuple(args.terrain_extent),
                    **common,
                )
        elif args.command == "train":
            from reefmap.cli.train import run_train

            run_train(args.data, args.out, config_path=args.config, epochs=args.epochs, progress=not args.no_progress)
        elif args.command == "export-bag":
            from reefmap.io.bag_writer import write_dataset_bag

            path = write_dataset_bag(
                args.dataset, args.out, storage=args.storage, image_format=args.image_format, every=args.every
            )
            print(f"reefmap export-bag: {args.dataset} -> {path} ({args.storage}, images {args.image_format})")
        elif args.command == "export-model":
            from reefmap.cli.export_model import run_export_model

            run_export_model(
                args.checkpoint,
                args.out,
                metrics=args.metrics,
                recipe=args.recipe,
                calibration_data=args.calibrate,
                flip_average=args.flip_average,
            )
        elif args.command == "map":
            from reefmap.cli.map_command import SourceOptions, run_map

            run_map(
                args.input,
                args.out,
                model=args.model,
                config_path=args.config,
                options=SourceOptions(
                    args.calib, args.poses, args.pose_frame, args.image_topic, args.pose_topic, args.camera_info_topic
                ),
                every=args.every,
                start_s=args.start,
                end_s=args.end,
                exports=tuple(f.strip() for f in args.formats.split(",") if f.strip()),
                origin=args.origin,
                rerun_path=args.rerun,
                progress=not args.no_progress,
            )
        elif args.command == "evaluate" and args.what == "map":
            from reefmap.cli.mapping import run_evaluate_map

            run_evaluate_map(args.map_dir, args.truth, args.out)
        elif args.command == "evaluate" and args.what == "motion-stereo":
            from reefmap.cli.ranging import run_evaluate_motion_stereo

            run_evaluate_motion_stereo(args.data, args.out, lags=_int_list(args.lags, "--lags"), every=args.every)
        elif args.command == "evaluate":
            from reefmap.cli.ranging import run_evaluate_model

            run_evaluate_model(args.model, args.data, args.out, split=args.split, backend=args.backend)
        elif args.command == "experiment" and args.what in ("sim1", "sim2"):
            from reefmap.cli.mapping import run_experiment_command, run_experiment_seeds

            options = dict(
                model=args.model,
                config_path=args.config,
                frames=args.frames,
                variants=args.variants.split(",") if args.variants else None,
                progress=not args.no_progress,
            )
            if args.seeds:
                run_experiment_seeds(args.what, args.out, _int_list(args.seeds, "--seeds"), **options)
            else:
                run_experiment_command(args.what, args.out, seed=args.seed, **options)
        elif args.command == "experiment":
            from reefmap.cli.ranging import run_degradation

            run_degradation(args.model, args.data, args.out, split=args.split, frames=args.frames, seed=args.seed)
        elif args.command == "bench":
            from reefmap.cli.bench import run_bench_command

            run_bench_command(args.json_path, groups=args.only, repeats=args.repeats)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"reefmap {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        if exc.name not in _TRAIN_EXTRA_MODULES:
            raise
        print(
            f"reefmap {args.command}: error: this needs {exc.name}, which the base install leaves out "
            "(mapping and the demo run on ONNX Runtime): pip install 'reefmap[train]'",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print(f"reefmap {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0
