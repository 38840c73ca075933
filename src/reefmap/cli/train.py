"""`reefmap train`: train the range network on simulator datasets, or fine-tune one on real frames."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from reefmap.cli.commands import CommandGroups, add_progress_option
from reefmap.io.atomic import remove_stale_temporaries
from reefmap.io.config import load_config, save_config
from reefmap.io.training_data import camera_envelope_of, is_real_folder, load_real_split, load_split


def run_train(
    data: list[str],
    out: str,
    *,
    config_path: str | None,
    epochs: int | None,
    progress: bool,
    init: str | None = None,
    frames: str | None = None,
) -> dict:
    """Load the splits, train, write checkpoints, history, curve and the resolved config.

    Simulator datasets are split by terrain seed. Real-frame folders (`reefmap.io.real_frames`: measured depth,
    holes ignored by the loss) are for fine-tuning: `init` gives the starting network, `frames` the frames to
    train on, and the same frames are the validation set (their scores are a fit, not a test), best.pt the
    last weights unless the config says otherwise.

    Args:
        data: dataset folders, all simulator datasets or all real-frame folders.
        out: output folder.
        config_path: YAML TrainConfig fields (default: `TrainConfig()`, with `init` `finetune_config()`).
        epochs: override the number of epochs.
        progress: show a progress bar.
        init: a model folder (its range_net.pt) or a checkpoint to start from; its architecture is kept.
        frames: real-frame folders only: the frames to use ("FIRST-LAST" or "A,B,C").

    Raises:
        ValueError / ConfigError: bad data, config, selection or initial model.
    """
    # PyTorch (the `train` extra) is imported here, so that the command line loads without it.
    from reefmap.ranging.network.infer import load_torch_model
    from reefmap.ranging.network.train import TrainConfig, finetune_config, train
    from reefmap.viz.training import plot_training_curve

    real = [is_real_folder(d) for d in data]
    if any(real) and not all(real):
        raise ValueError("--data: give simulator datasets or real-frame folders, not both")
    if frames is not None and not all(real):
        raise ValueError("--frames selects frames of real-frame folders (depth_m.npz, frames.csv) only")
    base = finetune_config() if init else TrainConfig()
    cfg = load_config(TrainConfig, config_path, defaults=base) if config_path else base
    if epochs is not None:
        cfg = replace(cfg, epochs=epochs)
    initial = None
    if init:
        path = Path(init)
        initial = load_torch_model(path / "range_net.pt" if path.is_dir() else path)
        # Exported models average each image with its mirror image at inference; training runs one pass.
        initial.config = replace(initial.config, flip_average=False)
    # read before training, so that a bad frames.csv stops the command now rather than after the run
    envelope = None if all(real) else camera_envelope_of(data)
    out_dir = Path(out)
    remove_stale_temporaries(out_dir)  # a killed run's half-written checkpoint
    save_config(cfg, out_dir / "train_config.yaml")
    if all(real):
        size = initial.config.frame_size_px if initial is not None else cfg.model.frame_size_px
        train_split = val_split = load_real_split(data, tuple(size), frames)
    else:
        ranges = cfg.range_loss_weight > 0
        train_split = load_split(data, "train", cfg.validation_share, cfg.test_share, ranges=ranges)
        val_split = load_split(data, "val", cfg.validation_share, cfg.test_share)
    summary = train(
        train_split,
        val_split,
        out_dir,
        cfg,
        progress=progress,
        on_epoch=lambda history: plot_training_curve(history, out_dir / "training_curve.png"),
        init=initial,
        data_record={"camera_envelope": envelope} if envelope is not None else None,
    )
    print(
        f"reefmap train: {summary['epochs_run']} epochs, kept weights' validation mIoU "
        f"{summary['best_val_mean_iou']:.3f}, {summary['wall_min']:.1f} min -> {out_dir}"
    )
    return summary


def register(groups: CommandGroups) -> None:
    """`reefmap train`."""
    tr = groups.top.add_parser(
        "train",
        help="train the range network on simulator datasets, or fine-tune it on real frames",
        description="Train the ERFNet-style range classifier (split by terrain seed; best-validation-mIoU "
        "checkpoint; resumable: rerun the same command to continue). With --init and real-frame folders "
        "(images/, depth_m.npz, frames.csv), fine-tune a trained model on your own water.",
    )
    tr.add_argument("--data", action="append", required=True, help="dataset folder (repeat for several)")
    tr.add_argument("--out", required=True, help="output folder for checkpoints and history")
    tr.add_argument("--config", help="YAML training config (TrainConfig fields)")
    tr.add_argument("--epochs", type=int, help="override the number of epochs")
    tr.add_argument("--init", help="model folder or checkpoint to start from (fine-tuning; its architecture is kept)")
    tr.add_argument("--frames", help="real-frame folders: train on these frames only (FIRST-LAST or A,B,C)")
    add_progress_option(tr)
    tr.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    run_train(
        args.data,
        args.out,
        config_path=args.config,
        epochs=args.epochs,
        progress=not args.no_progress,
        init=args.init,
        frames=args.frames,
    )
