"""`reefmap evaluate real`: the range model on real frames with measured depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reefmap.cli.commands import CommandGroups
from reefmap.io.atomic import write_json
from reefmap.io.model_input import fit_image
from reefmap.io.real_frames import open_real_frames
from reefmap.ranging.measured import labels_with_holes
from reefmap.ranging.network.infer import RangeEstimator
from reefmap.ranging.network.labelled_scores import LabelledScores
from reefmap.ranging.white_balance import grey_world

__all__ = ["run_evaluate_real"]


def run_evaluate_real(
    data: str,
    out: str,
    *,
    model: str | None = None,
    backend: str = "onnxruntime",
    figures: bool = True,
    frames: str | None = None,
) -> dict:
    """Score a model on a real-frame folder (`reefmap.io.real_frames`): metrics.json with the pooled scores,
    the per-frame scores, the scores of each frame's grey-world white-balanced twin (`grey_world`) and the
    skipped frames by reason; a figure per frame in OUT/frames/ (image | predicted | true classes, holes grey).
    `frames` scores only those frames ("FIRST-LAST" or "A,B,C", `open_real_frames`).

    Raises:
        ValueError: bad model or folder, or no frame with a valid pixel.
    """
    estimator = RangeEstimator(model, backend=backend)
    size = (estimator.width_px, estimator.height_px)
    source = open_real_frames(data, size, frames)
    plain = LabelledScores(estimator.num_classes)
    twins = LabelledScores(estimator.num_classes)
    out_dir = Path(out)
    if figures:
        from reefmap.viz.frames import plot_frames  # matplotlib: loaded only to draw
    for frame in source.frames():
        labels = labels_with_holes(frame.range_m, estimator.bins)[None]
        probs, distance = estimator.probabilities_and_distance(frame.image, frame.camera)
        scored = plain.add(probs, labels, [frame.frame])[0]
        if distance is not None:  # how far the frame lies from the training frames (docs/ranging.md, "Familiarity")
            scored["feature_distance"] = float(distance[0])
        twin = fit_image(grey_world(frame.image_full), size)
        twins.add(estimator.probabilities(twin, frame.camera), labels, [frame.frame])
        if figures:
            accuracy = "-" if scored["pixel_accuracy"] is None else f"{scored['pixel_accuracy']:.2f}"
            caption = f"{frame.frame}: pixel accuracy {accuracy} ({scored['valid_pixels']} valid pixels)"
            plot_frames([(frame.image, probs[0], labels[0], caption)], out_dir / "frames" / f"{frame.frame}.png")
    if not plain.frames:
        raise ValueError(f"{data}: no usable frame ({_listed(source.skipped)})")
    scores = plain.result()
    twin_scores = twins.result()
    gaps = [
        abs(a["pixel_accuracy"] - b["pixel_accuracy"])
        for a, b in zip(scores["frames"], twin_scores["frames"], strict=True)
        if a["pixel_accuracy"] is not None
    ]
    scores["grey_world"] = {
        "pixel_accuracy": twin_scores["pixel_accuracy"],
        "mean_iou": twin_scores["mean_iou"],
        "ece": twin_scores["ece"],
        "mean_abs_accuracy_gap": float(np.mean(gaps)),
        "frames": twin_scores["frames"],
    }
    scores.update(
        {
            "data": str(data),
            "selection": frames,
            "frames_listed": len(source),
            "frames_scored": len(plain.frames),
            "skipped_by_reason": dict(source.skipped),
            "model": str(estimator.model_dir),
            "backend": backend,
        }
    )
    write_json(out_dir / "metrics.json", scores)
    iou = ", ".join("-" if v is None else f"{v:.3f}" for v in scores["per_class_iou"])
    print(
        f"reefmap evaluate real: {len(plain.frames)} frames: pixel accuracy {scores['pixel_accuracy']:.3f}, "
        f"mean IoU {scores['mean_iou']:.3f} (per class {iou}), NLL {scores['nll']:.3f}, ECE {scores['ece']:.3f}"
    )
    print(
        f"  grey-world twins: pixel accuracy {twin_scores['pixel_accuracy']:.3f}, mean |accuracy gap| "
        f"{scores['grey_world']['mean_abs_accuracy_gap']:.3f}"
        + (f"; skipped: {_listed(source.skipped)}" if source.skipped else "")
        + f" -> {out_dir}/metrics.json"
    )
    return scores


def _listed(skipped) -> str:
    return ", ".join(f"{n} {reason}" for reason, n in skipped.items()) or "none listed"


def register(groups: CommandGroups) -> None:
    """`reefmap evaluate real`."""
    real = groups.evaluate.add_parser(
        "real",
        help="the range model on real frames with measured depth (the real-water validation set)",
        description="Score a range model on real frames (layout of ../shared/realdata/flsea: images/, depth_m.npz, "
        "frames.csv): pooled and per-frame pixel accuracy, IoU, NLL, ECE, and each frame's grey-world twin.",
    )
    real.add_argument("data", help="real-frame folder (images/, depth_m.npz, frames.csv)")
    real.add_argument("--out", required=True, help="output folder for metrics.json and frames/")
    real.add_argument("--model", help="model folder (default: the shipped model)")
    real.add_argument("--backend", default="onnxruntime", choices=["onnxruntime", "torch"])
    real.add_argument("--frames", help="score these frames only (FIRST-LAST or A,B,C; default all)")
    real.add_argument("--no-figures", action="store_true", help="skip the per-frame figures")
    real.set_defaults(
        handler=lambda a: run_evaluate_real(
            a.data, a.out, model=a.model, backend=a.backend, figures=not a.no_figures, frames=a.frames
        )
    )
