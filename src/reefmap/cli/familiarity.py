"""`reefmap fit-familiarity`: give a model folder the flattening of images far from its training frames
(`reefmap.ranging.network.familiarity`), fitted on simulated datasets only."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from reefmap.cli.commands import CommandGroups
from reefmap.cli.export_model import markdown_card, read_metrics
from reefmap.io.atomic import write_atomic, write_json
from reefmap.io.output_folder import check_separate, staged_output
from reefmap.io.training_data import load_split, split_fov_deg


def run_fit_familiarity(
    model_dir: str,
    out: str,
    *,
    reference: str,
    wide: str,
    metrics: list[str] | None = None,
    seed: int = 0,
    onset_quantile: float = 1.0,
) -> dict:
    """Fit the familiarity of the model in `model_dir` and write the folder again to `out` (which may be
    `model_dir`): range_net.pt and range_net.onnx with it, the card with its record and `metrics`.

    `reference` is a dataset of the training distribution (its train split gives the feature statistics and the
    training lens, its validation and test splits the held-out frames), `wide` one of other lenses and poses
    (all its frames).

    Raises:
        ValueError: a missing or corrupt model folder or dataset, an output that would replace a dataset, or
            an unreadable metrics file.
    """
    import torch  # the `train` extra, as export-model

    from reefmap.ranging.network.familiarity_fit import fit_familiarity
    from reefmap.ranging.network.infer import export_onnx, network_from_checkpoint, read_checkpoint

    source = Path(model_dir)
    check_separate(out, reference, wide)
    weights = source / "range_net.pt"
    state = read_checkpoint(weights)
    net, calibration = network_from_checkpoint(state, str(weights))
    card_path = source / "model_card.json"
    try:
        card = json.loads(card_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{card_path}: cannot read the model card ({exc})") from exc
    reference_frames = load_split([reference], "train").images
    held = [load_split([reference], split) for split in ("val", "test")]
    held_fov = np.concatenate([split_fov_deg(reference, split) for split in ("val", "test")])
    wide_frames = load_split([wide], "all")
    familiarity, record = fit_familiarity(
        net,
        calibration,
        reference_frames,
        (np.concatenate([h.images for h in held]), np.concatenate([h.labels for h in held]), held_fov),
        (wide_frames.images, wide_frames.labels, split_fov_deg(wide, "all")),
        float(np.median(split_fov_deg(reference, "train"))),
        seed=seed,
        onset_quantile=onset_quantile,
    )
    calibration = replace(calibration, familiarity=familiarity)
    card["familiarity"] = {
        **record,
        "fitted_on": f"reference {_made(reference, len(reference_frames) + sum(len(h.images) for h in held))}, "
        f"wide {_made(wide, len(wide_frames.images))}",
        "seed": seed,
    }
    card.setdefault("metrics", {}).update(read_metrics(metrics or []))
    width_px, height_px = card.get("input_size", [512, 384])
    out_dir = Path(out)
    with staged_output(out_dir) as work:
        torch.save({**state, "calibration": calibration.to_dict()}, work / "range_net.pt")
        export_onnx(net, work / "range_net.onnx", width_px=width_px, height_px=height_px, calibration=calibration)
        write_json(work / "model_card.json", card)
        write_atomic(work / "MODEL_CARD.md", lambda h: h.write(markdown_card(card).encode()))
    sets = record["sets"]
    print(
        f"reefmap fit-familiarity: onset {record['onset']:.2f}, rate {record['rate']:.4f}, lens rate "
        f"{record['lens_rate']:.3f}; ECE "
        + ", ".join(f"{name} {s['ece_before']:.3f} -> {s['ece_after']:.3f}" for name, s in sets.items())
        + f" -> {out_dir}"
    )
    return card


def _made(dataset: str, frames: int) -> str:
    """The dataset's folder name with the seed its generation.json records and its frame count."""
    try:
        generation = json.loads((Path(dataset) / "generation.json").read_text())
    except (OSError, json.JSONDecodeError):
        return Path(dataset).name
    return f"{Path(dataset).name} (simulate dataset seed {generation.get('seed')}, {frames} frames)"


def register(groups: CommandGroups) -> None:
    """`reefmap fit-familiarity`."""
    fam = groups.top.add_parser(
        "fit-familiarity",
        help="flatten a model's probabilities on images far from its training frames (fitted on simulated data)",
    )
    fam.add_argument("model_dir", help="model folder (range_net.pt, model_card.json)")
    fam.add_argument("--reference", required=True, help="dataset of the training distribution (new terrains)")
    fam.add_argument("--wide", required=True, help="dataset of other lenses and camera poses")
    fam.add_argument("--out", required=True, help="model folder to write (may be MODEL_DIR: replaced as a whole)")
    fam.add_argument("--metrics", action="append", default=[], help="NAME=metrics.json to add to the card")
    fam.add_argument("--seed", type=int, default=0, help="seed of the colour casts and the pixel draws")
    fam.add_argument(
        "--onset-quantile",
        type=float,
        default=1.0,
        help="the onset: this quantile of the held-out frames' distances (default 1: no frame of the training "
        "distribution is flattened)",
    )
    fam.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    run_fit_familiarity(
        args.model_dir,
        args.out,
        reference=args.reference,
        wide=args.wide,
        metrics=args.metrics,
        seed=args.seed,
        onset_quantile=args.onset_quantile,
    )
