"""`reefmap train`: train the range network on simulator datasets."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from reefmap.cli.commands import CommandGroups, add_progress_option
from reefmap.io.atomic import remove_stale_temporaries
from reefmap.io.config import load_config, save_config
from reefmap.io.training_data import load_split


def run_train(data: list[str], out: str, *, config_path: str | None, epochs: int | None, progress: bool) -> dict:
    """Load the splits, train, write checkpoints, history, curve and the resolved config.

    Raises:
        ValueError / ConfigError: bad data or config.
    """
    # PyTorch (the `train` extra) is imported here, so that the command line loads without it.
    from reefmap.ranging.network.train import TrainConfig, train
    from reefmap.viz.training import plot_training_curve

    cfg = load_config(TrainConfig, config_path) if config_path else TrainConfig()
    if epochs is not None:
        cfg = replace(cfg, epochs=epochs)
    out_dir = Path(out)
    remove_stale_temporaries(out_dir)  # a killed run's half-written checkpoint
    save_config(cfg, out_dir / "train_config.yaml")
    train_split = load_split(data, "train", cfg.validation_share, cfg.test_share, ranges=cfg.range_loss_weight > 0)
    val_split = load_split(data, "val", cfg.validation_share, cfg.test_share)
    summary = train(
        train_split,
        val_split,
        out_dir,
        cfg,
        progress=progress,
        on_epoch=lambda history: plot_training_curve(history, out_dir / "training_curve.png"),
    )
    print(
        f"reefmap train: {summary['epochs_run']} epochs, best validation mIoU {summary['best_val_mean_iou']:.3f}, "
        f"{summary['wall_min']:.1f} min -> {out_dir}"
    )
    return summary


def register(groups: CommandGroups) -> None:
    """`reefmap train`."""
    tr = groups.top.add_parser(
        "train",
        help="train the range network on simulator datasets",
        description="Train the ERFNet-style range classifier (split by terrain seed; best-validation-mIoU "
        "checkpoint; resumable: rerun the same command to continue).",
    )
    tr.add_argument("--data", action="append", required=True, help="dataset folder (repeat for several)")
    tr.add_argument("--out", required=True, help="output folder for checkpoints and history")
    tr.add_argument("--config", help="YAML training config (TrainConfig fields)")
    tr.add_argument("--epochs", type=int, help="override the number of epochs")
    add_progress_option(tr)
    tr.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    run_train(args.data, args.out, config_path=args.config, epochs=args.epochs, progress=not args.no_progress)
