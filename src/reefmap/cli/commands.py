"""What every command module shares: the parser groups it registers into and the options several declare."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from reefmap.sim.navigation import NAV_PRESETS

__all__ = [
    "CommandGroups",
    "add_nav_option",
    "add_progress_option",
    "add_ray_option",
    "check_seeds",
    "int_list",
    "spread_text",
]


@dataclass(frozen=True)
class CommandGroups:
    """The sub-parser collections a command module adds its commands to."""

    top: argparse._SubParsersAction
    """`reefmap COMMAND`."""
    simulate: argparse._SubParsersAction
    """`reefmap simulate WHAT`."""
    evaluate: argparse._SubParsersAction
    """`reefmap evaluate WHAT`."""
    experiment: argparse._SubParsersAction
    """`reefmap experiment NAME`."""


def add_progress_option(parser: argparse.ArgumentParser) -> None:
    """The `--no-progress` flag (read as `args.no_progress`)."""
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def int_list(text: str, option: str) -> list[int]:
    """Comma-separated integers of a command-line option.

    Raises:
        ValueError: naming the option, for anything else.
    """
    try:
        return [int(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"{option}: comma-separated integers, got {text!r}") from None


def check_seeds(seeds: list[int]) -> None:
    """Refuse an empty or repeated `--seeds` list (each seed is an output folder of its own).

    Raises:
        ValueError: naming the option and the list.
    """
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: need distinct seeds, got {seeds}")


def spread_text(scores: dict) -> str:
    """A seed summary's `spread` (`reefmap.eval.seed_summary.spread`) as "median [min, max]", "-" where no seed
    scored."""
    if scores["median"] is None:
        return "-"
    return f"{scores['median']:.3f} [{scores['min']:.3f}, {scores['max']:.3f}]"


def add_nav_option(parser: argparse.ArgumentParser) -> None:
    """`--nav PRESET`: the estimated pose dead-reckoned as a vehicle's DVL and AHRS give it."""
    parser.add_argument(
        "--nav",
        choices=list(NAV_PRESETS),
        help="estimated pose dead-reckoned from a DVL, an AHRS and a depth sensor of this quality "
        "(docs/dataset.md; default: the drifting visual-inertial estimate)",
    )


def add_ray_option(parser: argparse.ArgumentParser, what: str) -> None:
    """`--ray ADDRESS`: run the command's independent tasks on a Ray cluster (`reefmap.cluster`)."""
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        help=f"run on Ray: local (a Ray on this machine), auto or HOST:PORT of a cluster's head; {what} "
        '(needs pip install "reefmap[ray]")',
    )
