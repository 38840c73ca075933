"""Mapping benchmarks as a script: `python benchmarks/bench_mapping.py [--json FILE]` (same as
`reefmap bench --only mapping`)."""

import sys

from reefmap.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--only", "mapping", *sys.argv[1:]]))
