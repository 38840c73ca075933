"""`reefmap bench`: run the benchmark groups and write one flat JSON object of figures."""

from __future__ import annotations

import argparse
import importlib
import logging
from pathlib import Path

from reefmap.bench.timing import environment_record
from reefmap.cli.commands import CommandGroups
from reefmap.io.atomic import write_json

logger = logging.getLogger(__name__)

# Each group is `reefmap.bench.NAME.run_NAME_bench`, imported when it runs (the ranging group needs PyTorch).
GROUPS = ("mapping", "sim", "ranging", "pipeline")


def run_bench_command(json_path: str | None, groups: list[str] | None, repeats: int) -> dict:
    """Run the named groups (default all), print a table, optionally write JSON.

    Raises:
        ValueError: repeats < 1 or an unknown group.
        OSError: if the JSON cannot be written.
    """
    if repeats < 1:
        raise ValueError(f"--repeats: must be >= 1, got {repeats}")
    names = groups or list(GROUPS)
    figures: dict[str, float] = {}
    for name in names:
        if name not in GROUPS:
            raise ValueError(f"--only: unknown group {name!r}; groups: {', '.join(GROUPS)}")
        logger.info("benchmark group %s", name)
        run = getattr(importlib.import_module(f"reefmap.bench.{name}"), f"run_{name}_bench")
        figures.update(run(repeats=repeats))
    record = {**{k: round(v, 4) for k, v in figures.items()}, **environment_record(), "repeats": repeats}
    width = max(len(k) for k in figures)
    print("reefmap bench (medians)")
    for key, value in figures.items():
        print(f"  {key:<{width}}  {value:,.3f}")
    if json_path:
        write_json(Path(json_path), record)
        print(f"wrote {json_path}")
    return record


def register(groups: CommandGroups) -> None:
    """`reefmap bench`."""
    bench = groups.top.add_parser(
        "bench",
        help="measure speed (medians of repeated runs) and write JSON",
        description="Benchmarks (docs/performance.md): medians over repeated runs, peers timed in the same process.",
    )
    bench.add_argument("--json", dest="json_path", help="write the results to this JSON file")
    bench.add_argument("--only", choices=GROUPS, action="append", help="run only these groups")
    bench.add_argument("--repeats", type=int, default=30, help="timed repetitions per figure (default 30)")
    bench.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    run_bench_command(args.json_path, groups=args.only, repeats=args.repeats)
