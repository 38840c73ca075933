"""`reefmap bench`: run the benchmark groups and write one flat JSON object of figures."""

from __future__ import annotations

import logging
from pathlib import Path

from reefmap.bench.mapping import run_mapping_bench
from reefmap.bench.pipeline import run_pipeline_bench
from reefmap.bench.ranging import run_ranging_bench
from reefmap.bench.sim import run_sim_bench
from reefmap.bench.timing import environment_record
from reefmap.io.atomic import write_json

logger = logging.getLogger(__name__)

GROUPS = {
    "mapping": run_mapping_bench,
    "sim": run_sim_bench,
    "ranging": run_ranging_bench,
    "pipeline": run_pipeline_bench,
}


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
        figures.update(GROUPS[name](repeats=repeats))
    record = {**{k: round(v, 4) for k, v in figures.items()}, **environment_record(), "repeats": repeats}
    width = max(len(k) for k in figures)
    print("reefmap bench (medians)")
    for key, value in figures.items():
        print(f"  {key:<{width}}  {value:,.3f}")
    if json_path:
        write_json(Path(json_path), record)
        print(f"wrote {json_path}")
    return record
