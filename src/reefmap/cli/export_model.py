"""`reefmap export-model`: turn a training checkpoint into the model folder RangeEstimator loads
(range_net.onnx, range_net.pt, model_card.json and MODEL_CARD.md)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import torch

from reefmap import __version__
from reefmap.io.atomic import write_atomic
from reefmap.ranging.infer import export_onnx, load_torch_model
from reefmap.ranging.model import count_parameters
from reefmap.sim.dataset_plan import ALTITUDE_RANGE_M, PITCH_DOWN_RANGE_DEG


def run_export_model(checkpoint: str, out: str, *, metrics: list[str], recipe: str | None) -> dict:
    """Export and write the model card (training summary from training.json beside the checkpoint, metrics
    from `NAME=metrics.json` pairs).

    Raises:
        ValueError: a missing or corrupt checkpoint or metrics file.
    """
    ckpt = Path(checkpoint)
    model = load_torch_model(ckpt)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    torch.save({"model": model.state_dict(), "config": asdict(model.config)}, out_dir / "range_net.pt")
    export_onnx(model, out_dir / "range_net.onnx")
    training_path = ckpt.parent / "training.json"
    training = json.loads(training_path.read_text()) if training_path.exists() else {}
    train_cfg_path = ckpt.parent / "train_config.yaml"
    card = {
        "name": "reefmap range_net",
        "reefmap_version": __version__,
        "input_size": list(model.config.frame_size_px) if model.config.position_input else [512, 384],
        "input": "RGB uint8 -> float [0, 1] -> (x - 0.5) / 0.25, NCHW"
        + (" (the network adds the pixel-position channels itself)" if model.config.position_input else ""),
        "training_envelope": {
            "altitude_m": list(ALTITUDE_RANGE_M),
            "camera_pitch_down_deg": list(PITCH_DOWN_RANGE_DEG),
            "note": "poses of the training frames; outside them the position cue misleads",
        },
        "output": "softmax probabilities of near [0.45, 2), mid [2, 3), far [3, 4), free (>= 4 m) per pixel",
        "architecture": asdict(model.config),
        "parameters": count_parameters(model),
        "checkpoint_epoch": state.get("epoch"),
        "validation": {k: v for k, v in state.get("val", {}).items() if k != "confusion_matrix"},
        "training": training.get("summary", {}),
        "training_history": training.get("history", []),
        "training_config": train_cfg_path.read_text() if train_cfg_path.exists() else None,
        "recipe": recipe,
        "metrics": {},
    }
    for item in metrics:
        name, _, path = item.partition("=")
        try:
            card["metrics"][name] = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"--metrics {item}: cannot read ({exc})") from exc
    write_atomic(out_dir / "model_card.json", lambda h: h.write(json.dumps(card, indent=2).encode()))
    write_atomic(out_dir / "MODEL_CARD.md", lambda h: h.write(_markdown(card).encode()))
    size = sum((out_dir / n).stat().st_size for n in ("range_net.onnx", "range_net.pt"))
    print(f"reefmap export-model: {card['parameters']} parameters, {size / 1e6:.2f} MB -> {out_dir}")
    return card


def _markdown(card: dict) -> str:
    lines = [
        f"# {card['name']}",
        "",
        f"- input: {card['input']} ({card['input_size'][0]}x{card['input_size'][1]})",
        f"- output: {card['output']}",
        f"- parameters: {card['parameters']:,}",
        f"- trained for: altitude {card['training_envelope']['altitude_m']} m above the terrain, camera pitched "
        f"down {card['training_envelope']['camera_pitch_down_deg']} deg",
        f"- checkpoint epoch: {card['checkpoint_epoch']}",
        "",
    ]
    if card.get("recipe"):
        lines += ["## Recipe", "", "```", card["recipe"], "```", ""]
    t = card.get("training", {})
    if t:
        lines += [
            "## Training",
            "",
            f"- frames: {t.get('train_frames')} train ({t.get('train_terrains')} terrains), "
            f"{t.get('val_frames')} validation ({t.get('val_terrains')} terrains)",
            f"- epochs: {t.get('epochs_run')}, wall time {t.get('wall_min', 0):.1f} min on this 2-core machine",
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
            lines.append(
                f"| {name} | {m.get('frames')} | {m.get('pixel_accuracy', float('nan')):.3f} | "
                f"{m.get('mean_iou', float('nan')):.3f} | {iou} | {m.get('nll', float('nan')):.3f} | "
                f"{m.get('ece', float('nan')):.3f} |"
            )
        lines.append("")
    return "\n".join(lines)
