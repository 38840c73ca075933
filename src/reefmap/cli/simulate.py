"""`reefmap simulate scenario|dataset`: write dataset folders (docs/dataset.md)."""

from __future__ import annotations

import argparse
import csv
import io
import json
import logging
import time
from dataclasses import asdict, replace
from functools import partial
from pathlib import Path

import numpy as np
from tqdm import tqdm

from reefmap import __version__
from reefmap.cli.commands import CommandGroups, add_nav_option, add_progress_option, add_ray_option
from reefmap.config import config_from_dict, config_to_dict
from reefmap.io.atomic import write_atomic, write_json
from reefmap.io.config import load_config, save_config
from reefmap.io.dataset import DatasetWriter, write_encoded_files, write_frame_files
from reefmap.io.dataset_task import render_and_encode_task
from reefmap.io.output_folder import check_separate, staged_output
from reefmap.io.terrain_file import load_terrain
from reefmap.ranging.bins import RangeBins
from reefmap.sim.config import SimConfig
from reefmap.sim.dataset_plan import (
    FRAMES_PER_TERRAIN,
    TRAINING_WATER,
    UNRECORDED_TERRAIN_EXTENT_M,
    CameraEnvelope,
    check_backscatter_gain_range,
    check_envelope_range,
    check_terrain_extent,
    terrain_extent,
)
from reefmap.sim.dataset_render import DatasetSettings, render_dataset_jobs
from reefmap.sim.frames import CoverageAccumulator, simulate_scenario
from reefmap.sim.navigation import nav_preset
from reefmap.sim.render import TerrainRenderer
from reefmap.sim.scenarios import make_scenario

logger = logging.getLogger(__name__)


def resolve_config(config_path: str | None, water: str | None, nav: str | None = None) -> SimConfig:
    """The simulator config from a YAML file (or defaults), with `--water` and `--nav` applied.

    Raises:
        ConfigError / ValueError: bad file or values, an unknown navigation preset.
    """
    cfg = load_config(SimConfig, config_path) if config_path else SimConfig()
    if water is not None:
        cfg = replace(cfg, optics=replace(cfg.optics, water_type=water))
    if nav is not None:
        cfg = replace(cfg, nav=nav_preset(nav))
    return cfg


def _metadata(cfg: SimConfig, **extra) -> dict:
    return {
        "reefmap_version": __version__,
        "image_size": [cfg.camera.width_px, cfg.camera.height_px],
        "range_bins": asdict(RangeBins()),
        "base_from_sensor": cfg.camera.base_from_sensor().matrix.tolist(),
        "water_type": cfg.optics.water_type,
        **extra,
    }


def run_simulate_scenario(
    name: str,
    out: str,
    *,
    seed: int,
    config_path: str | None,
    water: str | None,
    terrain_path: str | None,
    frames: int | None,
    stereo: bool,
    progress: bool,
    nav: str | None = None,
) -> dict:
    """Simulate a scenario into a dataset folder; returns a summary. `nav`: a navigation preset
    (`reefmap.sim.navigation.NAV_PRESETS`) for the estimated poses.

    Raises:
        ValueError / ConfigError: bad scenario, config, terrain or frame count. OSError: not writable.
    """
    cfg = resolve_config(config_path, water, nav)
    terrain = load_terrain(terrain_path) if terrain_path else None
    scenario = make_scenario(
        name, seed, altitude_m=cfg.altitude_m, speed_m_s=cfg.speed_m_s, frame_rate_hz=cfg.frame_rate_hz, terrain=terrain
    )
    count = len(scenario.path) if frames is None else frames
    if not 1 <= count <= len(scenario.path):
        raise ValueError(f"--frames: must be in [1, {len(scenario.path)}], got {count}")
    root = Path(out)
    check_separate(root, config_path, terrain_path)
    _refuse_other_folder(root, "scenario")
    with staged_output(root) as work:
        writer = DatasetWriter(
            work,
            cfg.camera.camera(),
            _metadata(cfg, scenario=name, seed=seed, stereo=stereo, terrain_file=terrain_path),
        )
        save_config(cfg, work / "config.yaml")
        renderer = TerrainRenderer(scenario.terrain, cfg.max_range_m)
        coverage = CoverageAccumulator(renderer, cfg.coverage_range_m)
        started = time.perf_counter()
        for frame in tqdm(
            simulate_scenario(scenario, cfg, stereo=stereo, coverage=coverage, renderer=renderer, frames=range(count)),
            total=count,
            desc=f"simulate {name}",
            unit="frame",
            disable=not progress,
        ):
            writer.write_frame(frame.index, frame.image, frame.labels, frame.range_m, frame.right_image)
            writer.add_pose(frame.index, frame.stamp_ns, frame.map_from_base, frame.estimate)
        t = scenario.terrain
        writer.finish(
            count,
            truth={
                "heights_m": t.heights_m,
                "resolution_m": np.float64(t.resolution_m),
                "origin_m": np.asarray(t.origin_m),
                "seen": coverage.mask,
            },
        )
    summary = {"frames": count, "wall_s": round(time.perf_counter() - started, 2), "out": str(root)}
    print(f"reefmap simulate scenario {name}: {count} frames in {summary['wall_s']} s -> {root}")
    return summary


_REQUEST_NAME = "generation.json"


def _refuse_other_folder(root: Path, kind: str) -> None:
    """Refuse to write a dataset of `kind` ('scenario' or 'dataset') into a folder that holds something else:
    its files would be mixed with the new ones (a scenario folder is replaced whole, a training set resumed).

    Raises:
        ValueError: naming the folder and what it holds.
    """
    if not root.is_dir() or not any(root.iterdir()):
        return
    metadata_path = root / "metadata.json"
    try:
        metadata = json.loads(metadata_path.read_text()) if metadata_path.exists() else None
    except (OSError, ValueError):
        metadata = None
    holds = (
        "scenario"
        if isinstance(metadata, dict) and "scenario" in metadata
        else "dataset"
        if (root / _REQUEST_NAME).exists()
        else None
    )
    if holds != kind:
        what = {"scenario": "a scenario folder", "dataset": "a training dataset", None: "other files"}[holds]
        raise ValueError(f"--out {root}: holds {what}; write the {kind} into a new or empty folder")


def _check_resume(path: Path, request: dict) -> None:
    """Refuse to resume a dataset folder made with other settings: its frames on disk would be kept and
    mixed with frames of the new settings, and frames.csv would describe the new ones only."""
    if not path.exists():
        return
    try:
        earlier = json.loads(path.read_text())
    except (OSError, ValueError):
        earlier = None
    if not isinstance(earlier, dict):
        raise ValueError(f"{path}: unreadable record of the earlier run; remove the folder or use another --out")
    # Compared as JSON reads them back (tuples as lists), the form the earlier run's record has.
    requested = json.loads(json.dumps(request))
    # A config recorded before a field was added to SimConfig lacks it: read back with today's defaults it is
    # the same config if the new field is at its default (its frames were rendered exactly so).
    if isinstance(earlier.get("config"), dict):
        try:
            earlier["config"] = json.loads(json.dumps(config_to_dict(config_from_dict(SimConfig, earlier["config"]))))
        except (ValueError, TypeError):
            pass  # left as recorded (a key this version does not know), so that it compares as changed
    # A record without the extent is of terrains of the generator's first default extent.
    if "terrain_extent_m" not in earlier and not earlier.get("terrain_file"):
        earlier["terrain_extent_m"] = list(UNRECORDED_TERRAIN_EXTENT_M)
    # Over the keys of both records: a setting recorded only when used (the haze range) is a change when
    # either run used it.
    changed = [key for key in {**earlier, **requested} if earlier.get(key) != requested.get(key)]
    if changed:
        raise ValueError(
            f"--out {path.parent}: made earlier with other settings ({', '.join(changed)}); "
            "rerun with the same ones to resume, or use another --out"
        )


def run_simulate_dataset(
    out: str,
    *,
    images: int,
    seed: int,
    config_path: str | None,
    water: str | None,
    terrain_path: str | None,
    workers: int,
    preview: bool,
    progress: bool,
    sunless_fraction: float = 0.0,
    backscatter_gain_range: tuple[float, float] = (1.0, 1.0),
    terrain_extent_m: tuple[float, float, float, float] | None = None,
    ray_address: str | None = None,
    envelope: CameraEnvelope | None = None,
) -> dict:
    """Generate a diverse training set (resumable, deterministic per seed); returns a summary.

    With `ray_address` ("local", "auto" or a head's address) each terrain's frames are a Ray task
    (`reefmap.cluster.run_tasks`) and this process writes what they return, in the same files: the same bytes as
    the local processes make, and as resumable.

    `sunless_fraction` of the frames (drawn per frame) have no sunlight, only the vehicle's lamps; each
    frame's haze scale (`OpticsConfig.backscatter_gain`) is drawn log-uniformly from `backscatter_gain_range`.
    Each generated terrain spans `terrain_extent_m` (x0, x1, y0, y1), metres (default
    `dataset_plan.TERRAIN_EXTENT_M`); a `terrain_path` terrain is its file's. The frames' altitudes, camera
    pitches and fields of view are drawn from `envelope` (default: the shipped model's, the config's lens).

    Raises:
        ValueError / ConfigError: bad arguments or config (a terrain extent with a terrain file among them), or
            `out` holds a dataset begun with other settings (seed, water, sunless share, haze range, terrain,
            terrain extent, camera envelope, simulator config). OSError: not writable.
    """
    _check_dataset_options(images, sunless_fraction, workers, terrain_path, terrain_extent_m)
    backscatter_gain_range = check_backscatter_gain_range(backscatter_gain_range, "--backscatter-gain")
    cfg = resolve_config(config_path, water)
    root = Path(out)
    # A folder begun on terrains of another size must not be resumed with these. A user terrain is its file's.
    extent_m = None if terrain_path else check_terrain_extent(terrain_extent_m or terrain_extent(), "--terrain-extent")
    settings = DatasetSettings(
        config=config_to_dict(cfg),
        seed=seed,
        water=(water,) if water else TRAINING_WATER,
        sunless_fraction=sunless_fraction,
        backscatter_gain_range=backscatter_gain_range,
        terrain=load_terrain(terrain_path) if terrain_path else None,
        terrain_extent_m=extent_m,
        envelope=envelope or CameraEnvelope(),
    )
    request = _generation_request(settings, terrain_path)
    _refuse_other_folder(root, "dataset")
    _check_resume(root / _REQUEST_NAME, request)
    extra = {k: request[k] for k in ("terrain_file", "terrain_extent_m", "sunless_fraction")}
    for key in ("backscatter_gain_range", "camera_envelope"):
        if key in request:
            extra[key] = request[key]
    writer = DatasetWriter(root, cfg.camera.camera(), _metadata(cfg, generator="dataset", seed=seed, **extra))
    save_config(cfg, root / "config.yaml")
    write_json(root / _REQUEST_NAME, request)
    todo: dict[int, list[int]] = {}
    for index in range(images):
        if not writer.has_frame(index):
            todo.setdefault(index // FRAMES_PER_TERRAIN, []).append(index)
    skipped = images - sum(len(v) for v in todo.values())
    if skipped:
        logger.warning("resuming: %d of %d frames already on disk", skipped, images)
    started = time.perf_counter()
    bar = tqdm(total=images, initial=skipped, desc="simulate dataset", unit="image", disable=not progress)
    if ray_address:
        _render_on_ray(ray_address, sorted(todo.items()), settings, root, bar)
    else:
        write = partial(write_frame_files, str(root))
        for done in render_dataset_jobs(sorted(todo.items()), settings, write, workers):
            bar.update(done)
    bar.close()
    _write_frames_csv(root, [asdict(settings.plan(i)) for i in range(images)])
    writer.finish(images)
    if preview:
        from reefmap.viz.contact_sheet import write_contact_sheet

        write_contact_sheet(root, root / "preview.png", count=min(images, 16))
    summary = {"images": images, "rendered": images - skipped, "wall_s": round(time.perf_counter() - started, 2)}
    print(f"reefmap simulate dataset: {summary['rendered']} rendered, {skipped} kept, {summary['wall_s']} s -> {root}")
    return summary


def _render_on_ray(address: str, jobs: list, settings: DatasetSettings, root: Path, bar) -> None:
    """The jobs as Ray tasks, each frame's files written here as its task's results come back."""
    from reefmap.cluster import ray_session, run_tasks

    with ray_session(address):
        for _, frames in run_tasks(render_and_encode_task, [(settings, job) for job in jobs]):
            for files in frames:
                write_encoded_files(root, files)
            bar.update(len(frames))


def _check_dataset_options(images, sunless_fraction, workers, terrain_path, terrain_extent_m) -> None:
    if images < 1:
        raise ValueError(f"--images: must be >= 1, got {images}")
    if not 0.0 <= sunless_fraction <= 1.0:
        raise ValueError(f"--sunless-fraction: must be in [0, 1], got {sunless_fraction}")
    if workers < 1:
        raise ValueError(f"--workers: must be >= 1, got {workers}")
    if terrain_path and terrain_extent_m is not None:
        raise ValueError("--terrain-extent: not with --terrain (a terrain file has its own extent)")


def _generation_request(settings: DatasetSettings, terrain_path: str | None) -> dict:
    """What generation.json records of a run: the settings a resumed run must repeat."""
    request = {
        "seed": settings.seed,
        "water_types": list(settings.water),
        "sunless_fraction": settings.sunless_fraction,
        "terrain_file": terrain_path,
        "terrain_extent_m": settings.terrain_extent_m,
        "config": settings.config,
    }
    if settings.backscatter_gain_range != (1.0, 1.0):
        # recorded only when used, so that folders made without the option still resume
        request["backscatter_gain_range"] = list(settings.backscatter_gain_range)
    if not settings.envelope.is_default:
        # lists, as generation.json reads back
        request["camera_envelope"] = {k: None if v is None else list(v) for k, v in asdict(settings.envelope).items()}
    return request


def _write_frames_csv(root: Path, plans: list[dict]) -> None:
    buffer = io.StringIO()
    table = csv.DictWriter(buffer, fieldnames=list(plans[0]))
    table.writeheader()
    table.writerows(plans)
    write_atomic(root / "frames.csv", lambda h: h.write(buffer.getvalue().encode()))


def register(groups: CommandGroups) -> None:
    """`reefmap simulate scenario` and `reefmap simulate dataset`."""
    scen = groups.simulate.add_parser("scenario", help="one seeded scenario (sim1, sim2, reef) as a dataset folder")
    scen.add_argument("name", help="sim1, sim2 or reef")
    ds = groups.simulate.add_parser("dataset", help="diverse training images over many terrains (resumable)")
    ds.add_argument("--images", type=int, required=True, help="number of images")
    ds.add_argument("--workers", type=int, default=2, help="processes (default 2: both cores)")
    add_ray_option(ds, "each terrain's frames a task, written here (docs/scale.md)")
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
    _add_envelope_options(ds)
    for p in (scen, ds):
        p.add_argument("--out", required=True, help="output dataset folder")
        p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
        p.add_argument("--config", help="YAML simulator config (SimConfig fields)")
        p.add_argument("--water", help="Jerlov water type (I, IA, IB, II, III, 1C, 3C, 5C, 7C, 9C)")
        p.add_argument("--terrain", help="your heightmap (.npz or GeoTIFF) in place of the generated terrain")
        add_progress_option(p)
    scen.add_argument("--frames", type=int, help="only the first N frames")
    scen.add_argument("--stereo", action="store_true", help="also render the right image of the stereo pair")
    add_nav_option(scen)
    scen.set_defaults(handler=_handle_scenario)
    ds.set_defaults(handler=_handle_dataset)


# (option, CameraEnvelope field, help with the default's low and high as {0} and {1})
_ENVELOPE_OPTIONS = (
    (
        "--altitude",
        "altitude_m",
        "each frame's height above the terrain below the vehicle, metres, drawn uniformly (default {0:g} {1:g}: "
        "the shipped model's envelope)",
    ),
    (
        "--pitch-down",
        "pitch_down_deg",
        "each frame's downward camera tilt from the horizontal, degrees, drawn uniformly (default {0:g} {1:g}; 0 "
        "looks straight ahead)",
    ),
    (
        "--fov",
        "horizontal_fov_deg",
        "each frame's horizontal field of view, degrees, drawn uniformly (default: the config's camera, 80 deg; "
        "other frame parameters unchanged)",
    ),
)


def _add_envelope_options(ds: argparse.ArgumentParser) -> None:
    default = asdict(CameraEnvelope())
    for option, field, text in _ENVELOPE_OPTIONS:
        help_text = text.format(*(default[field] or ()))
        ds.add_argument(option, type=float, nargs=2, metavar=("LO", "HI"), help=help_text)


def _envelope(args: argparse.Namespace) -> CameraEnvelope:
    given = {}
    for option, field, _ in _ENVELOPE_OPTIONS:
        value = getattr(args, option.lstrip("-").replace("-", "_"))
        if value is not None:
            given[field] = check_envelope_range(field, value, option)
    return CameraEnvelope(**given)


def _common(args: argparse.Namespace) -> dict:
    return {
        "seed": args.seed,
        "config_path": args.config,
        "water": args.water,
        "terrain_path": args.terrain,
        "progress": not args.no_progress,
    }


def _handle_scenario(args: argparse.Namespace) -> None:
    run_simulate_scenario(args.name, args.out, frames=args.frames, stereo=args.stereo, nav=args.nav, **_common(args))


def _handle_dataset(args: argparse.Namespace) -> None:
    run_simulate_dataset(
        args.out,
        images=args.images,
        workers=args.workers,
        preview=args.preview,
        sunless_fraction=args.sunless_fraction,
        backscatter_gain_range=tuple(args.backscatter_gain),
        terrain_extent_m=None if args.terrain_extent is None else tuple(args.terrain_extent),
        ray_address=args.ray,
        envelope=_envelope(args),
        **_common(args),
    )
