"""`reefmap train`: train the range network on simulator datasets."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from reefmap.io.config import load_config, save_config
from reefmap.io.training_data import load_split
from reefmap.ranging.network.train import TrainConfig, train
from reefmap.viz.training import plot_training_curve


def run_train(data: list[str], out: str, *, config_path: str | None, epochs: int | None, progress: bool) -> dict:
    """Load the splits, train, write checkpoints, history, curve and the resolved config.

    Raises:
        ValueError / ConfigError: bad data or config.
    """
    cfg = load_config(TrainConfig, config_path) if config_path else TrainConfig()
    if epochs is not None:
        cfg = replace(cfg, epochs=epochs)
    out_dir = Path(out)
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
