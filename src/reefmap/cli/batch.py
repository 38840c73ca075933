"""`reefmap batch DIVE [DIVE ...] --out DIR`: many recordings mapped as `reefmap map` maps one, each into
DIR/<its name>/, and DIR/batch.json with a row a dive.

A dive that fails (a corrupt bag, no frame that could be mapped, ...) is reported with its one-line error and
the others go on; the command ends with status 2 when any failed. Locally the dives run one after another in
this process; with `--ray ADDRESS` each is a Ray task (`reefmap.cluster`), whose worker reads the input and
writes the output folder itself, so on a cluster both paths must be the same on every machine (a shared
filesystem).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

from reefmap.cli.commands import CommandGroups, add_ray_option
from reefmap.cli.map_command import EXPORTS
from reefmap.io.atomic import write_json

__all__ = ["DiveJob", "map_dive", "register", "run_batch"]


@dataclass(frozen=True)
class DiveJob:
    """One dive of a batch: its input, its output folder and the options every dive shares."""

    input: str
    out: str
    model: str | None
    config: str | None
    exports: tuple[str, ...]


def map_dive(job: DiveJob) -> dict:
    """Map one dive (`run_map`); its row of batch.json, with `status` "ok" or "failed" and the error's line."""
    from reefmap.cli.map_command import run_map

    started = time.perf_counter()
    row: dict = {"input": job.input, "out": job.out}
    try:
        summary = run_map(
            job.input, job.out, model=job.model, config_path=job.config, exports=job.exports, progress=False
        )
    except Exception as exc:
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}".splitlines()[0])
    else:
        row.update(
            status="ok",
            frames=summary["frames"],
            frames_skipped=summary["frames_skipped"],
            observed_cells=summary["observed_cells"],
        )
        if "metrics" in summary:
            row["rmse_m"] = summary["metrics"].get("rmse_m")
    row["wall_s"] = round(time.perf_counter() - started, 2)
    return row


def dive_names(inputs: list[str]) -> list[str]:
    """Each input's output folder name: its file or folder name without a bag's suffix.

    Raises:
        ValueError: no inputs, or two with the same name (their maps would land in one folder).
    """
    if not inputs:
        raise ValueError("batch: no dives given")
    names = [Path(p.rstrip("/")).name.removesuffix(".bag").removesuffix(".mcap").removesuffix(".db3") for p in inputs]
    seen: dict[str, str] = {}
    for name, path in zip(names, inputs, strict=True):
        if name in seen:
            raise ValueError(f"batch: {seen[name]} and {path} would both map into {name}/; rename one")
        seen[name] = path
    return names


def run_batch(
    inputs: list[str],
    out_dir: str,
    *,
    model: str | None = None,
    config_path: str | None = None,
    exports: tuple[str, ...] = EXPORTS,
    ray_address: str | None = None,
) -> dict:
    """Map every dive into `out_dir`/<name>/ and write `out_dir`/batch.json; see the module.

    Raises:
        ValueError: bad arguments, or when any dive failed (after every other was mapped and batch.json written).
        OSError: the output folder is not writable.
    """
    names = dive_names(inputs)
    unknown = sorted(set(exports) - set(EXPORTS))
    if unknown:
        raise ValueError(f"--formats: unknown {unknown}; choose from {', '.join(EXPORTS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [DiveJob(p, str(out / n), model, config_path, exports) for p, n in zip(inputs, names, strict=True)]
    started = time.perf_counter()
    rows: list[dict | None] = [None] * len(jobs)
    if ray_address:
        from reefmap.cluster import ray_session, run_tasks

        with ray_session(ray_address):
            for index, row in run_tasks(map_dive, jobs):
                rows[index] = _report(row)
    else:
        for index, job in enumerate(jobs):
            rows[index] = _report(map_dive(job))
    failed = sum(r["status"] != "ok" for r in rows)
    wall_s = round(time.perf_counter() - started, 2)
    batch = {"dives": rows, "ok": len(rows) - failed, "failed": failed, "wall_s": wall_s}
    write_json(out / "batch.json", batch)
    print(f"reefmap batch: {batch['ok']} of {len(rows)} dives mapped in {batch['wall_s']:.1f} s -> {out}/batch.json")
    if failed:
        raise ValueError(f"{failed} of {len(rows)} dives failed (their errors are in {out}/batch.json)")
    return batch


def _report(row: dict) -> dict:
    if row["status"] == "ok":
        print(f"  {row['input']}: {row['frames']} frames, {row['observed_cells']} cells -> {row['out']}/")
    else:
        print(f"  {row['input']}: FAILED: {row['error']}")
    return row


def register(groups: CommandGroups) -> None:
    """`reefmap batch`."""
    parser = groups.top.add_parser(
        "batch",
        help="map many recordings, each as `reefmap map` does, into OUT/<name>/",
        description="Map every DIVE (dataset folder or ROS bag, as `reefmap map` takes them) into OUT/<name>/ "
        "and write OUT/batch.json. A dive that fails is reported and the others go on (exit status 2 if any "
        "failed). docs/scale.md.",
    )
    parser.add_argument("dives", nargs="+", help="dataset folders or bags")
    parser.add_argument("--out", required=True, help="output folder (one folder a dive inside)")
    parser.add_argument("--model", help="model folder (default: the shipped model)")
    parser.add_argument("--config", help="YAML pipeline config for every dive")
    parser.add_argument("--formats", default="npz,tif,ply,gridmap", help="outputs of each dive (as reefmap map)")
    add_ray_option(parser, "one task a dive (inputs and OUT on a filesystem every machine shares)")
    parser.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    run_batch(
        args.dives,
        args.out,
        model=args.model,
        config_path=args.config,
        exports=tuple(f.strip() for f in args.formats.split(",") if f.strip()),
        ray_address=args.ray,
    )
