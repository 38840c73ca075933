"""Markdown table of `reefmap experiment sim1|sim2|reef` results: one row per variant, every DESIGN §8 metric.

python benchmarks/results_table.py out/sim1/metrics.json out/sim2/metrics.json out/reef/metrics.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

COLUMNS = [
    ("transect_max_abs_error_m", "transect max [m]"),
    ("transect_bounds_containment", "transect in bounds"),
    ("transect_relief_gain", "transect relief gain"),
    ("max_abs_error_m", "max [m]"),
    ("rmse_m", "RMSE [m]"),
    ("mae_m", "MAE [m]"),
    ("coverage", "coverage"),
    ("useful_coverage", "useful coverage"),
    ("bounds_containment", "in bounds"),
    ("mean_bound_width_m", "bound width [m]"),
]
SECTIONS = ("y=0.0", "y=0.5", "y=1.0")


def rows(metrics: dict) -> list[str]:
    """Table lines of one experiment's metrics.json."""
    name = metrics["experiment"]
    head = ["variant", *(label for _, label in COLUMNS), *(f"section {s} max [m]" for s in SECTIONS), "map time [s]"]
    lines = [f"### {name} ({metrics['frames']} frames)", "", "| " + " | ".join(head) + " |"]
    lines.append("|" + " --- |" * len(head))
    for variant, m in metrics["variants"].items():
        cells = [f"`{variant}`", *(f"{m[key]:.3f}" if key in m else "—" for key, _ in COLUMNS)]
        cells += [f"{m['cross_sections'][s]['max_abs_error_m']:.3f}" for s in SECTIONS]
        cells.append(f"{m['wall_s']:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        f"Shared per-frame work: rendering {metrics['timings_s']['render_s']:.1f} s, inference "
        f"{metrics['timings_s']['inference_s']:.1f} s, stereo matching {metrics['timings_s']['stereo_s']:.1f} s."
    )
    return lines


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    out = []
    for path in argv:
        out += rows(json.loads(Path(path).read_text())) + [""]
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
