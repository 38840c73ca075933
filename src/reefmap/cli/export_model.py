"""`reefmap export-model`: turn a training checkpoint into the model folder RangeEstimator loads
(range_net.onnx, range_net.pt, model_card.json and MODEL_CARD.md)."""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import asdict, replace
from pathlib import Path

from reefmap import __version__
from reefmap.cli.commands import CommandGroups
from reefmap.io.atomic import write_atomic, write_json
from reefmap.io.output_folder import check_separate, staged_output
from reefmap.io.training_data import load_split
from reefmap.ranging.network.calibration import LogitCalibration
from reefmap.sim.dataset_plan import ALTITUDE_RANGE_M, PITCH_DOWN_RANGE_DEG

logger = logging.getLogger(__name__)


def run_export_model(
    checkpoint: str,
    out: str,
    *,
    metrics: list[str],
    recipe: str | None,
    calibration_data: list[str] | None = None,
    flip_average: bool = False,
) -> dict:
    """Export and write the model card (training summary from training.json beside the checkpoint, metrics
    from `NAME=metrics.json` pairs). With `calibration_data`, the probabilities are calibrated
    (`fit_calibration`) and the calibration is part of both exported files. With `flip_average`, both files
    average each image's logits with its mirror image's (`ERFNetConfig.flip_average`; calibrated so).

    Raises:
        ValueError: a missing or corrupt checkpoint, metrics file or calibration data.
    """
    # PyTorch (the `train` extra) is imported here, so that the command line loads without it.
    import torch

    from reefmap.ranging.network.calibration import fit_calibration
    from reefmap.ranging.network.infer import export_onnx, network_from_checkpoint, read_checkpoint
    from reefmap.ranging.network.model import count_parameters

    ckpt = Path(checkpoint)
    check_separate(out, ckpt, *(calibration_data or []), *(item.partition("=")[2] for item in metrics))
    state = read_checkpoint(ckpt)
    model = network_from_checkpoint(state, str(ckpt))[0]
    if flip_average:
        model.config = replace(model.config, flip_average=True)
    # Weights are rounded to float16 precision and stored so (half the size of range_net.pt, keeping the
    # model folder under 5 MB); the ONNX graph is exported from the same rounded weights, so the two
    # backends still compute the same network.
    half_state = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in half_state.items()})
    calibration, calibration_record = LogitCalibration(), None
    if calibration_data:
        frames = load_split(calibration_data, "val")
        calibration, calibration_record = fit_calibration(
            model, frames, f"validation split of {', '.join(calibration_data)}"
        )
    out_dir = Path(out)
    with staged_output(out_dir) as work:
        torch.save(
            {"model": half_state, "config": asdict(model.config), "calibration": calibration.to_dict()},
            work / "range_net.pt",
        )
        # A position-input network is tied to its frame size; the ONNX file takes exactly what the card says.
        width_px, height_px = model.config.frame_size_px if model.config.position_input else (512, 384)
        export_onnx(model, work / "range_net.onnx", width_px=width_px, height_px=height_px, calibration=calibration)
        card = _card(model, ckpt, state, width_px, height_px, calibration_record, recipe, count_parameters(model))
        card["metrics"].update(read_metrics(metrics))
        write_json(work / "model_card.json", card)
        write_atomic(work / "MODEL_CARD.md", lambda h: h.write(markdown_card(card).encode()))
    size = sum((out_dir / n).stat().st_size for n in ("range_net.onnx", "range_net.pt"))
    print(f"reefmap export-model: {card['parameters']} parameters, {size / 1e6:.2f} MB -> {out_dir}")
    print("  no familiarity: its probabilities stay as sharp on unfamiliar images; `reefmap fit-familiarity` adds one")
    return card


def read_metrics(items: list[str]) -> dict:
    """NAME -> the metrics read from each `NAME=metrics.json` of `items`.

    Raises:
        ValueError: naming the item, where its file cannot be read or is not JSON.
    """
    found = {}
    for item in items:
        name, _, path = item.partition("=")
        try:
            found[name] = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"--metrics {item}: cannot read ({exc})") from exc
    return found


def _envelope(summary: dict) -> dict:
    """The camera poses (and lenses) of the training frames, as the run recorded them (`reefmap train`); the
    dataset planner's defaults for a run without the record."""
    recorded = summary.get("camera_envelope")
    envelope = (
        {k: list(recorded[k]) for k in ("altitude_m", "camera_pitch_down_deg", "horizontal_fov_deg")}
        if isinstance(recorded, dict)
        else {"altitude_m": list(ALTITUDE_RANGE_M), "camera_pitch_down_deg": list(PITCH_DOWN_RANGE_DEG)}
    )
    return {**envelope, "note": "poses of the training frames; outside them the position cue misleads"}


def _lens(envelope: dict) -> str:
    fov = envelope.get("horizontal_fov_deg")
    return f", horizontal field of view {fov} deg" if fov else ""


def _card(
    model, ckpt: Path, state: dict, width_px: int, height_px: int, calibration_record, recipe, parameters
) -> dict:
    """The model card: what the network takes and gives, its training record beside the checkpoint, the
    calibration and the recipe (metrics are added by the caller)."""
    training_path = ckpt.parent / "training.json"
    training = json.loads(training_path.read_text()) if training_path.exists() else {}
    train_cfg_path = ckpt.parent / "train_config.yaml"
    return {
        "name": "reefmap range_net",
        "reefmap_version": __version__,
        "input_size": [width_px, height_px],
        "input": "RGB uint8 -> float [0, 1] -> (x - 0.5) / 0.25, NCHW"
        + (" (the network adds the pixel-position channels itself)" if model.config.position_input else ""),
        "training_envelope": _envelope(training.get("summary", {})),
        "output": "softmax probabilities of near [0.45, 2), mid [2, 3), far [3, 4), free (>= 4 m) per pixel",
        "calibration": calibration_record,
        "architecture": asdict(model.config),
        "parameters": parameters,
        "checkpoint_epoch": state.get("epoch"),
        "validation": {k: v for k, v in state.get("val", {}).items() if k != "confusion_matrix"},
        "training": training.get("summary", {}),
        "training_history": training.get("history", []),
        "training_config": train_cfg_path.read_text() if train_cfg_path.exists() else None,
        "recipe": recipe,
        "metrics": {},
    }


def markdown_card(card: dict) -> str:
    """MODEL_CARD.md of a model card."""
    lines = [
        f"# {card['name']}",
        "",
        f"- input: {card['input']} ({card['input_size'][0]}x{card['input_size'][1]})",
        f"- output: {card['output']}",
        f"- parameters: {card['parameters']:,}",
        f"- trained for: altitude {card['training_envelope']['altitude_m']} m above the terrain, camera pitched "
        f"down {card['training_envelope']['camera_pitch_down_deg']} deg{_lens(card['training_envelope'])}",
        f"- checkpoint epoch: {card['checkpoint_epoch']}",
        "",
    ]
    cal = card.get("calibration")
    if cal:
        bias = ", ".join(f"{b:+.3f}" for b in cal["class_bias"] or [])
        lines += [
            "## Calibration",
            "",
            f"- softmax({cal['inverse_temperature']:.3f} * logits + ({bias})), fitted on the {cal['fitted_on']} "
            f"({cal['frames']} frames, {cal['terrains']} terrains, {cal['pixels']:,} pixels): validation NLL "
            f"{cal['nll_before']:.3f} -> {cal['nll_after']:.3f}",
            "",
        ]
    lines += _familiarity_lines(card.get("familiarity"))
    if card.get("recipe"):
        lines += ["## Recipe", "", "```", card["recipe"], "```", ""]
    t = card.get("training", {})
    if t:
        lines += [
            "## Training",
            "",
            f"- frames: {t.get('train_frames')} train ({t.get('train_terrains')} terrains), "
            f"{t.get('val_frames')} validation ({t.get('val_terrains')} terrains)",
            f"- epochs: {t.get('epochs_run')}, wall time {t.get('wall_min', 0):.1f} min",
            f"- best validation mean IoU: {t.get('best_val_mean_iou', float('nan')):.3f}",
            "",
        ]
    if card["metrics"]:
        lines += [
            "## Metrics",
            "",
            "| set | frames | pixel accuracy | mean IoU | per-class IoU (near, mid, far, free) | NLL | ECE |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        for name, m in card["metrics"].items():
            iou = ", ".join("-" if v is None else f"{v:.3f}" for v in m.get("per_class_iou", []))
            # `reefmap evaluate real` lists its frames' scores under "frames" and counts them in "frames_scored".
            frames = m.get("frames_scored", m.get("frames"))
            lines.append(
                f"| {name} | {frames} | {m.get('pixel_accuracy', float('nan')):.3f} | "
                f"{m.get('mean_iou', float('nan')):.3f} | {iou} | {m.get('nll', float('nan')):.3f} | "
                f"{m.get('ece', float('nan')):.3f} |"
            )
        lines.append("")
    return "\n".join(lines)


def _familiarity_lines(record: dict | None) -> list[str]:
    if not record:
        return [
            "## Familiarity",
            "",
            "- none: the probabilities are not flattened on images unlike the training frames "
            "(`reefmap fit-familiarity` fits one)",
            "",
        ]
    lines = [
        "## Familiarity",
        "",
        f"- logits times 1 / (1 + {record['rate']:.4f} max(0, d - {record['onset']:.2f}) + {record['lens_rate']:.3f} "
        f"|ln(f / {record['training_focal_px']:.1f} px)|), d the Mahalanobis distance of an image's mean deepest "
        f"features from {record['reference_frames']} reference frames, f the camera's horizontal focal length at "
        f"the input size (`reefmap fit-familiarity`; {record['fitted_on']}); the ONNX graph applies the d term and "
        "gives d as its second output, RangeEstimator the lens term where it is given the camera",
        "",
        "| fitting set | frames | median d | pixel accuracy | NLL | ECE |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, s in record["sets"].items():
        lines.append(
            f"| {name} | {s['frames']} | {s['median_distance']:.1f} | {s['pixel_accuracy']:.3f} | "
            f"{s['nll_before']:.3f} -> {s['nll_after']:.3f} | {s['ece_before']:.3f} -> {s['ece_after']:.3f} |"
        )
    return [*lines, ""]


def register(groups: CommandGroups) -> None:
    """`reefmap export-model`."""
    exm = groups.top.add_parser("export-model", help="make a model folder (ONNX + weights + card) from a checkpoint")
    exm.add_argument("checkpoint", help="training checkpoint (best.pt)")
    exm.add_argument("--out", required=True, help="model folder to write")
    exm.add_argument("--metrics", action="append", default=[], help="NAME=metrics.json to include in the card")
    exm.add_argument("--recipe", help="the commands that produced the model (for the card)")
    exm.add_argument(
        "--calibrate",
        action="append",
        default=[],
        metavar="DATASET",
        help="calibrate the probabilities (temperature + class bias) on the validation split of these datasets",
    )
    exm.add_argument(
        "--flip-average",
        action="store_true",
        help="average the logits of each image and of its mirror image (twice the inference cost)",
    )
    exm.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    run_export_model(
        args.checkpoint,
        args.out,
        metrics=args.metrics,
        recipe=args.recipe,
        calibration_data=args.calibrate,
        flip_average=args.flip_average,
    )
