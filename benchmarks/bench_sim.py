"""Simulator benchmarks as a script: `python benchmarks/bench_sim.py [--json FILE]` (same as
`reefmap bench --only sim`)."""

import sys

from reefmap.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--only", "sim", *sys.argv[1:]]))
