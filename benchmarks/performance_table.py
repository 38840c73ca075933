"""Regenerate the performance table of docs/performance.md from a `reefmap bench --json` file.

    python benchmarks/performance_table.py out/bench.json [docs/performance.md]

Replaces the lines between `<!-- bench-table:start -->` and `<!-- bench-table:end -->` with a table of the
JSON's figures (value, target, note) and a line naming the machine, versions and commit it came from.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

START, END = "<!-- bench-table:start -->", "<!-- bench-table:end -->"

# key, what it measures, unit, target, note
ROWS = [
    ("end_to_end_fps", "inference + posterior sensor + map update per frame, fusion at 5 Hz", "fps", "≥ 10", ""),
    ("frame_inference_ms", "of which range inference", "ms", "", ""),
    ("frame_sensor_map_ms", "of which sensor model + map update", "ms", "", ""),
    ("pose_refine_ms", "of which the sources' relative poses refined from the images", "ms", "≤ 15", ""),
    ("fuse_ms", "fusion of the live 5 x 5 m map at 2 cm", "ms", "", ""),
    ("end_to_end_fps_no_dive", "the same with the dive map off (`map: {dive_map: false}`), same run", "fps", "", ""),
    ("end_to_end_fps_gated", "the same with the gated motion sensor (`mode: gated`), same run", "fps", "", ""),
    ("end_to_end_fps_classes", "the same with the class edges measuring (no motion sensor)", "fps", "", ""),
    ("stereo_sgbm_ratio", "our inference time / OpenCV StereoSGBM on the same frame's pair", "", "", ""),
    ("map_update_hz", "2,000 points into 250 x 250 at 2 cm", "Hz", "≥ 1,000", "`ElevationMap.add`"),
    ("mapper_frame_hz", "motion update of all cells + move + add", "Hz", "", "`ElevationMapper.process`"),
    ("fuse_hz_std_1cm", "fusion, 250 x 250, 1 cm horizontal std", "Hz", "≥ 100", "paper: ~50 Hz on a TX2"),
    ("fuse_hz_std_2cm", "fusion, 250 x 250, 2 cm horizontal std", "Hz", "≥ 50", ""),
    ("dive_fold_ms", "cells a frame leaves (4 rows) folded into the dive map", "ms", "", "`DiveMap.fold`"),
    ("octomap_insert_ratio", "our update / OctoMap insertPointCloud, same points", "", "", "OctoMap also ray-casts"),
    ("render_fps", "512x384 reef frame, ray casting + default optics", "fps", "≥ 15", ""),
    ("raycast_fps", "geometry only: range, normal, albedo, points", "fps", "", ""),
    ("open3d_raycast_ratio", "our ray casting / Open3D RaycastingScene", "", "", "ours also returns normals"),
    ("inference_hz", "shipped model, 512x384, ONNX Runtime, 2 threads", "Hz", "≥ 20", "paper: 8 Hz on a TX2"),
    ("inference_spinning_hz", "same, ONNX Runtime threads spinning between calls", "Hz", "", ""),
    ("inference_torch_hz", "same model, PyTorch backend", "Hz", "", ""),
    ("erfnet_full_ratio", "our inference / full ERFNet (2.06 M parameters), same runtime", "", "", ""),
]


def table(record: dict) -> str:
    """The markdown table and its provenance line for one bench record."""
    lines = ["| figure | value | target | note |", "| --- | --- | --- | --- |"]
    for key, what, unit, target, note in ROWS:
        if key not in record:
            continue
        value = record[key]
        text = f"{value:,.0f}" if value >= 100 else f"{value:,.3g}" if value < 1 else f"{value:,.1f}"
        lines.append(f"| `{key}` ({what}) | {text} {unit} | {target} {unit if target else ''} | {note} |")
    versions = record.get("versions", {})
    machine = record.get("machine", {})
    lines.append("")
    lines.append(
        f"From `reefmap bench` at commit {str(record.get('commit'))[:10]}, {record.get('repeats')} repeats, "
        f"{machine.get('cpu_count', '?')} cores "
        f"({machine.get('cpu_model') or machine.get('processor') or machine.get('platform', '?')}), "
        + ", ".join(f"{k} {v}" for k, v in sorted(versions.items()))
        + "."
    )
    return "\n".join(line.replace("  |", " |") for line in lines)


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    record = json.loads(Path(argv[0]).read_text())
    readme = Path(argv[1] if len(argv) > 1 else "docs/performance.md")
    text = readme.read_text()
    if START not in text or END not in text:
        print(f"{readme}: markers {START} / {END} not found", file=sys.stderr)
        return 2
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(f"{head}{START}\n{table(record)}\n{END}{tail}")
    print(f"updated {readme} from {argv[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
