"""Training of the range network on simulator datasets (`reefmap train`).

- split train / validation / test by terrain seed (no terrain leaks across): a terrain's split follows from
  its seed alone, so every tool agrees on it (`split_of_terrain`);
- loss: class weights by median frequency (w_c = median(f) / f_c) times a focal term (gamma = 2);
- Adam (lr 1e-3, eps 1e-8) with step decay, optionally fitted to the time budget
  (`fit_schedule_to_budget`); optionally an exponential moving average of the weights (`ema_decay`);
  random crops at native scale; augmentation: flips, gamma, blur, noise, colour cast;
- the best-validation-mIoU checkpoint is kept; training resumes from the last checkpoint; per-epoch metrics
  go to CSV and JSON and a training-curve figure.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import logging
import os
import tempfile
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import uniform_filter
from torch.nn import functional
from tqdm import tqdm

from reefmap.ranging.measured import IGNORE_LABEL
from reefmap.ranging.metrics import confusion_matrix, segmentation_scores
from reefmap.ranging.network.degradation import (
    ToneRanges,
    degradation_smoothing,
    draw_degradation,
    draw_tone,
    noise_generator,
    standard_normal,
)
from reefmap.ranging.network.inputs import INPUT_MEAN, INPUT_STD, normalise
from reefmap.ranging.network.losses import focal_loss
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from reefmap.ranging.network.pooled_augmentation import augment_pooled
from reefmap.ranging.network.training_split import SplitArrays, log_range_target, split_of_terrain
from reefmap.ranging.white_balance import balance_gains

__all__ = [
    "SplitArrays",
    "TrainConfig",
    "WeightAverage",
    "budget_epochs",
    "finetune_config",
    "focal_loss",
    "log_range_loss",
    "log_range_target",
    "median_frequency_weights",
    "normalise",
    "scheduled_learning_rate",
    "split_of_terrain",
    "train",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """Training parameters."""

    model: ERFNetConfig = field(default_factory=ERFNetConfig)
    """Network architecture."""
    epochs: int = 30
    """Passes over the training split."""
    batch_size: int = 12
    """Crops per step."""
    crop_width_px: int = 256
    """Random crop width at native scale."""
    crop_height_px: int = 192
    """Random crop height at native scale."""
    learning_rate: float = 1e-3
    """Adam learning rate."""
    adam_eps: float = 1e-8
    """Adam epsilon."""
    lr_step_epochs: int = 10
    """Multiply the learning rate by `lr_gamma` every this many epochs."""
    lr_gamma: float = 0.3
    """Step decay factor."""
    focal_gamma: float = 2.0
    """Focal loss exponent."""
    weight_decay: float = 1e-4
    """L2 regularisation (Adam's weight_decay)."""
    seed: int = 0
    """Seed of initialisation, crops and augmentation."""
    validation_share: float = 0.1
    """Share of terrains held out for validation."""
    test_share: float = 0.1
    """Share of terrains held out for the test set."""
    threads: int = 2
    """CPU threads for torch."""
    max_minutes: float = 85.0
    """Stop after the epoch that passes this wall-clock budget."""
    fit_schedule_to_budget: bool = False
    """Shorten the run to the epochs that fit in `max_minutes` at the mean epoch time so far, with the rate
    cuts at the same shares of the shortened run (every `lr_step_epochs` of `epochs`): a slower machine then
    runs the whole schedule in fewer epochs instead of stopping it before its last cuts (a budget-aware
    schedule, as Li, Yumer and Ramanan, "Budgeted Training", ICLR 2020, recommend). False: the fixed schedule,
    cut off by the budget."""
    ema_decay: float = 0.0
    """Keep an exponential moving average of the weights and BatchNorm statistics, updated after every step with
    decay min(ema_decay, (1 + t) / (10 + t)) at step t; it is what is validated and checkpointed in best.pt.
    0: off (the raw weights). Averaging the weights along the last epochs' path evens out the step-to-step noise
    of a small batch (Polyak averaging; Izmailov et al., "Averaging Weights Leads to Wider Optima", UAI 2018)."""
    range_loss_weight: float = 0.0
    """Weight of the auxiliary log-range regression loss (Huber on log metres, `log_range_loss`) beside the
    focal loss; > 0 needs `model.range_head` and training data with range images."""

    loss_stride_px: int = 1
    """Evaluate the training loss on every n-th pixel row and column (the logits are upsampled only that
    far): a divisor of `model.input_stride`. At input_stride 4 on full frames the full-resolution upsample
    and loss cost twice the network itself; range classes change little within 2 px (binning a label image
    to 2 px and back keeps 99.9 % of its pixels)."""

    pooled_augmentation: bool = False
    """Average-pool the frames by `model.input_stride` once per run and augment the pooled frames
    (`reefmap.ranging.network.pooled_augmentation`), which the network then takes without pooling them itself: the
    network sees what it would see of the augmented full-resolution frames (exactly for flips, colour cast and
    blur of block-constant images; gamma of each block's mean), for a sixteenth of the work at stride 4. Crop
    corners fall on the pooled grid. Needs input_stride > 1. Validation and inference always run on
    full-resolution frames."""

    tone: ToneRanges = field(default_factory=ToneRanges)
    """The photometric augmentation's ranges of gamma, colour cast and white balance."""
    keep: str = "best_validation"
    """What best.pt holds: "best_validation", the epoch with the best validation mean IoU, or "last", the last
    epoch's weights (fine-tuning on a few frames of a user's water has no held-out frames to choose by)."""

    def __post_init__(self) -> None:
        if self.keep not in ("best_validation", "last"):
            raise ValueError(f"keep must be 'best_validation' or 'last', got {self.keep!r}")
        if self.pooled_augmentation and self.model.input_stride == 1:
            raise ValueError("pooled_augmentation needs model.input_stride > 1")
        if self.loss_stride_px < 1 or self.model.input_stride % self.loss_stride_px:
            raise ValueError(
                f"loss_stride_px {self.loss_stride_px} must divide model.input_stride {self.model.input_stride}"
            )
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("epochs and batch_size must be >= 1")
        if not (0 < self.validation_share < 0.5 and 0 < self.test_share < 0.5):
            raise ValueError("validation_share and test_share must be in (0, 0.5)")
        if self.crop_width_px % 16 or self.crop_height_px % 16:
            raise ValueError("crop sizes must be multiples of 16 (the network's stride)")
        if not (self.range_loss_weight >= 0 and np.isfinite(self.range_loss_weight)):
            raise ValueError(f"range_loss_weight must be finite and >= 0, got {self.range_loss_weight}")
        if not (0.0 <= self.ema_decay < 1.0):
            raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        if not (np.isfinite(self.max_minutes) and self.max_minutes > 0):
            raise ValueError(f"max_minutes must be finite and > 0, got {self.max_minutes}")
        if self.range_loss_weight > 0 and not self.model.range_head:
            raise ValueError("range_loss_weight > 0 needs model.range_head: true")


def finetune_config() -> TrainConfig:
    """The defaults of fine-tuning a trained network on a few frames of a user's water (`reefmap train --init`):
    whole frames, a tenth of the training rate, 40 passes, the last weights kept (no held-out frames to
    choose by), no range loss (measured depth has holes), the photometric augmentation of training. The
    architecture is the initial network's."""
    return TrainConfig(
        model=ERFNetConfig(position_input=True, input_stride=4, range_head=True),
        epochs=40,
        batch_size=6,
        crop_width_px=512,
        crop_height_px=384,
        learning_rate=1e-4,
        lr_step_epochs=30,
        loss_stride_px=4,
        pooled_augmentation=True,
        max_minutes=30.0,
        keep="last",
    )


def median_frequency_weights(labels: np.ndarray, num_classes: int) -> np.ndarray:
    """w_c = median(f) / f_c with f_c the pixel share of class c (absent classes weigh 0); IGNORE_LABEL pixels
    (unmeasured) are not counted.

    Raises:
        ValueError: if no labels are given, or a label is neither below num_classes nor IGNORE_LABEL.
    """
    # counted a few million labels at a time: bincount casts its input to int64, which for the 1.6 G labels
    # of an 8,000-frame training set was a 12.6 GB temporary
    flat = np.asarray(labels).reshape(-1)
    counts = np.zeros(num_classes, dtype=np.float64)
    for start in range(0, flat.size, 1 << 22):
        part = flat[start : start + (1 << 22)]
        chunk = np.bincount(part[part != IGNORE_LABEL], minlength=num_classes)
        if len(chunk) > num_classes:
            raise ValueError(f"median_frequency_weights: label {len(chunk) - 1} outside the {num_classes} classes")
        counts += chunk
    if counts.sum() == 0:
        raise ValueError("median_frequency_weights: no labels")
    freq = counts / counts.sum()
    present = freq > 0
    weights = np.zeros(num_classes)
    weights[present] = np.median(freq[present]) / freq[present]
    return weights


def log_range_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean Huber loss (transition at 0.1, i.e. about 10 % of the range) between log ranges (N, H, W)."""
    return functional.smooth_l1_loss(predicted, target.to(predicted.dtype), beta=0.1)


def _augment(
    batch_u8: np.ndarray, rng: np.random.Generator, tone: ToneRanges | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Photometric augmentation of uint8 images (N, H, W, 3): gamma, colour cast (after a grey-world balance
    for `tone.white_balance_share` of them), blur, noise, in `tone`'s ranges (default `ToneRanges()`).

    Blur and noise reach the strengths of the degradation experiment (kernels to 21 px, sigma to 0.3, both
    mostly mild). Returns the images as network input in the frames' own (N, H, W, 3) float32 layout
    (`_input_tensor` views them as channels-last (N, 3, H, W) without a copy) and each one's target smoothing
    (`degradation_smoothing`).

    Gamma and colour cast of a uint8 image are a 256-entry table per channel, looked up instead of computed
    (the same float32 values as (u / 255) ** gamma * cast); with the input layout kept, cutting and augmenting
    a batch of 12 whole frames took 213 ms instead of 284 ms (`tests/ranging/network/test_augmentation.py` keeps the
    per-frame pipeline as the reference).
    """
    out = np.empty(batch_u8.shape, dtype=np.float32)
    smoothing = np.zeros(len(batch_u8), dtype=np.float32)
    noise = noise_generator(rng)
    levels = np.arange(256, dtype=np.float32) / np.float32(255.0)
    # Index of (pixel value, channel) into a channel-major table of 3 x 256 entries.
    channel_offset = np.array([0, 256, 512], dtype=np.uint16)
    for k, image in enumerate(batch_u8):
        gamma, cast, balance = draw_tone(rng, tone)
        if balance:
            cast = cast * balance_gains(image.reshape(-1, 3).mean(axis=0) / np.float32(255.0)).astype(np.float32)
        table = (levels[None, :] ** gamma * cast[:, None]).ravel()
        x = table[image + channel_offset]
        size, sigma = draw_degradation(rng)
        if size > 1:
            x = uniform_filter(x, size=(size, size, 1), mode="nearest")
        if sigma > 0:
            x += sigma * standard_normal(x.shape, noise)
        np.clip(x, 0.0, 1.0, out=out[k])
        smoothing[k] = degradation_smoothing(size, sigma)
    out -= INPUT_MEAN
    out /= INPUT_STD
    return out, smoothing


def _input_tensor(images: np.ndarray) -> torch.Tensor:
    """Network input (N, H, W, 3) float32 -> (N, 3, H, W) tensor: a channels-last view, no copy."""
    return torch.from_numpy(images).permute(0, 3, 1, 2)


def _pooled_frames(frames: np.ndarray, p: int, chunk: int = 64) -> np.ndarray:
    """Whole frames (uint8 (N, H, W, 3)) average-pooled by p as floats in [0, 1] (N, H / p, W / p, 3),
    computed once for a training run (pooling 12 frames took a fifth of a training step)."""
    n, h, w, c = frames.shape
    out = np.empty((n, h // p, w // p, c), dtype=np.float32)
    for start in range(0, n, chunk):
        block = frames[start : start + chunk]
        pooled = block.reshape(len(block), h // p, p, w // p, p, c).mean(axis=(2, 4), dtype=np.float32)
        out[start : start + chunk] = pooled / 255.0
    return out


def _crops(frames: np.ndarray, windows: list, size: tuple[int, int], flip: np.ndarray) -> np.ndarray:
    """Crops (N, h, w, ...) of `frames` at `windows` (frame index, top row, left column), size (h, w),
    mirrored left-right where `flip`; a new contiguous array."""
    h, w = size
    out = np.stack([frames[i, t : t + h, x0 : x0 + w] for i, t, x0 in windows])
    out[flip] = out[flip, :, ::-1]
    return out


def evaluate_arrays(model: RangeNet, images: np.ndarray, labels: np.ndarray, batch: int = 8) -> dict[str, object]:
    """Segmentation scores of a torch model on uint8 images (N, H, W, 3) and labels (N, H, W), IGNORE_LABEL
    pixels left out."""
    model.eval()
    num_classes = model.config.num_classes
    cm = np.zeros((num_classes, num_classes), dtype=np.int64)
    with torch.no_grad():
        for start in range(0, len(images), batch):
            logits = model(torch.from_numpy(normalise(images[start : start + batch])))
            pred = logits.argmax(dim=1).numpy()
            truth = labels[start : start + batch]
            valid = truth != IGNORE_LABEL
            cm += confusion_matrix(truth[valid], pred[valid], num_classes)
    return segmentation_scores(cm)


def pixel_logits(
    model: RangeNet,
    images: np.ndarray,
    labels: np.ndarray,
    *,
    stride_px: int = 2,
    batch: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Logits (M, C) float32 and true classes (M,) of every `stride_px`-th pixel (rows and columns) of full
    frames (N, H, W, 3) uint8 with labels (N, H, W): the held-out samples a calibration is fitted on.

    Raises:
        ValueError: mismatched shapes or a stride below 1.
    """
    if images.shape[:3] != labels.shape or stride_px < 1:
        raise ValueError(f"pixel_logits: images {images.shape}, labels {labels.shape}, stride {stride_px}")
    model.eval()
    num_classes = model.config.num_classes
    out_z, out_y = [], []
    with torch.no_grad():
        for start in range(0, len(images), batch):
            logits = model(torch.from_numpy(normalise(images[start : start + batch]))).numpy()
            sampled = logits[:, :, ::stride_px, ::stride_px]
            out_z.append(np.moveaxis(sampled, 1, -1).reshape(-1, num_classes))
            out_y.append(labels[start : start + batch, ::stride_px, ::stride_px].reshape(-1))
    return np.concatenate(out_z), np.concatenate(out_y)


@dataclass
class _Batch:
    """One training step's tensors: network input (N, 3, h, w) channels-last, crop origins (N, 2) (row,
    column in the frame), labels (N, h', w') on the loss grid, target smoothing (N,), log-range targets on the
    loss grid or None."""

    x: torch.Tensor
    origin: torch.Tensor
    labels: torch.Tensor
    smoothing: torch.Tensor
    log_range: torch.Tensor | None


class _BatchMaker:
    """Cuts, mirrors and augments the training batches of a run, drawing everything from `rng` in a fixed
    order per batch (batches made one after the other are the same whichever thread makes them)."""

    def __init__(self, split: SplitArrays, cfg: TrainConfig, model_config: ERFNetConfig, rng: np.random.Generator):
        self.split, self.cfg, self.rng = split, cfg, rng
        self.stride = model_config.input_stride if cfg.pooled_augmentation else 1
        self.pooled = _pooled_frames(split.images, self.stride) if cfg.pooled_augmentation else None
        # Loss-grid pixel j covers crop pixels [j s, (j + 1) s); its label is the one at j s + s // 2.
        self.on_grid = slice(cfg.loss_stride_px // 2, None, cfg.loss_stride_px)
        if self.pooled is not None:
            # The frames' own loss-grid samples, cut once: a mirrored crop then takes the same pixel of each
            # cell as the unmirrored one (as its pooled image takes the same block mean).
            self.grid_labels = np.ascontiguousarray(split.labels[:, self.on_grid, self.on_grid])
            self.grid_log_ranges = (
                np.ascontiguousarray(split.log_ranges[:, self.on_grid, self.on_grid])
                if cfg.range_loss_weight > 0
                else None
            )

    def __call__(self, idx: np.ndarray) -> _Batch:
        rng, cfg, on_grid = self.rng, self.cfg, self.on_grid
        h, w = self.split.images.shape[1:3]
        ch, cw = cfg.crop_height_px, cfg.crop_width_px
        s = self.stride  # crop corners on the grid of the pooled frames (every pixel without them)
        top = rng.integers(0, (h - ch) // s + 1, len(idx)) * s
        left = rng.integers(0, (w - cw) // s + 1, len(idx)) * s
        windows = list(zip(idx, top, left, strict=True))
        flip = rng.random(len(idx)) < 0.5
        # A mirrored crop is the crop of the mirrored frame at the mirrored place.
        origin = torch.from_numpy(np.stack([top, np.where(flip, w - cw - left, left)], axis=1))
        if self.pooled is None:
            x, smoothing = _augment(_crops(self.split.images, windows, (ch, cw), flip), rng, cfg.tone)
            labels = _crops(self.split.labels, windows, (ch, cw), flip)[:, on_grid, on_grid]
            log_range = None
            if cfg.range_loss_weight > 0:
                log_range = _crops(self.split.log_ranges, windows, (ch, cw), flip)[:, on_grid, on_grid]
        else:
            pooled_windows = [(i, t // s, x0 // s) for i, t, x0 in windows]
            crops = _crops(self.pooled, pooled_windows, (ch // s, cw // s), flip)
            x, smoothing = augment_pooled(crops, rng, s, cfg.tone)
            x -= INPUT_MEAN
            x /= INPUT_STD
            # Crop corners are multiples of the loss stride (it divides s): crops of the loss-grid samples.
            g = cfg.loss_stride_px
            grid_windows = [(i, t // g, x0 // g) for i, t, x0 in windows]
            labels = _crops(self.grid_labels, grid_windows, (ch // g, cw // g), flip)
            log_range = (
                None
                if self.grid_log_ranges is None
                else _crops(self.grid_log_ranges, grid_windows, (ch // g, cw // g), flip)
            )
        return _Batch(
            x=_input_tensor(x),
            origin=origin,
            labels=torch.from_numpy(labels.astype(np.int64)),
            smoothing=torch.from_numpy(smoothing),
            log_range=None if log_range is None else torch.from_numpy(log_range),
        )


def _train_step(
    model: RangeNet, optimiser: torch.optim.Optimizer, batch: _Batch, weights: torch.Tensor, cfg: TrainConfig
) -> float:
    """One optimiser step on a batch; returns its loss."""
    range_loss = 0.0
    pooled = cfg.pooled_augmentation
    if batch.log_range is not None:
        logits, log_range = model.forward_with_log_range(batch.x, batch.origin, cfg.loss_stride_px, pooled)
        range_loss = cfg.range_loss_weight * log_range_loss(log_range, batch.log_range)
    else:
        logits = model(batch.x, batch.origin, cfg.loss_stride_px, pooled)
    loss = focal_loss(logits, batch.labels, weights, cfg.focal_gamma, batch.smoothing) + range_loss
    optimiser.zero_grad()
    loss.backward()
    optimiser.step()
    return float(loss.item())


class WeightAverage:
    """Exponential moving average of a network's weights and buffers (`TrainConfig.ema_decay`).

    Float tensors follow avg += (1 - d) (current - avg) with d = min(decay, (1 + t) / (10 + t)) at update t, so
    the first updates are not held back by the initial weights; integer buffers (BatchNorm's batch counters)
    are copied.

    Args:
        model: the network being trained; its copy holds the average.
        decay: in (0, 1).
    """

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        self.model = copy.deepcopy(model)
        self.model.requires_grad_(False)
        self.decay = decay
        self.updates = 0

    def _pairs(self, model: torch.nn.Module):
        own = list(self.model.parameters()) + list(self.model.buffers())
        theirs = list(model.parameters()) + list(model.buffers())
        return zip(own, theirs, strict=True)

    def update(self, model: torch.nn.Module) -> None:
        """Move the average toward `model`'s current weights."""
        decay = min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))
        with torch.no_grad():
            for average, current in self._pairs(model):
                if average.dtype.is_floating_point:
                    average.lerp_(current.detach(), 1.0 - decay)
                else:
                    average.copy_(current)
        self.updates += 1

    def state_dict(self) -> dict:
        """The average's weights and update count (for last.pt)."""
        return {"model": self.model.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        """Restore `state_dict`'s output.

        Raises:
            KeyError / RuntimeError: a state of another form or network (torch's own errors).
        """
        self.model.load_state_dict(state["model"])
        self.updates = int(state["updates"])


def budget_epochs(cfg: TrainConfig, epochs_done: int, elapsed_minutes: float, epoch_minutes: float) -> int:
    """The epochs the run will have with `fit_schedule_to_budget`: those done, plus as many as fit in what is left
    of `max_minutes` at the typical epoch time (the median of this run's epochs: one slow epoch, the first with
    its setup or one the machine stalled in, would weigh on a mean for many epochs, and the rate is never raised
    again); at least those done (and 1), at most `epochs`."""
    if not (np.isfinite(epoch_minutes) and epoch_minutes > 0 and np.isfinite(elapsed_minutes)):
        return cfg.epochs
    fit = epochs_done + int(np.floor(max(cfg.max_minutes - elapsed_minutes, 0.0) / epoch_minutes + 1e-9))
    return int(min(cfg.epochs, max(epochs_done, fit, 1)))


def scheduled_learning_rate(cfg: TrainConfig, epoch: int, planned_epochs: int) -> float:
    """Learning rate of `epoch` (0-based) in a run of `planned_epochs`: the step decay of `epochs` epochs
    (a cut every `lr_step_epochs`) stretched onto the planned length."""
    position = epoch * cfg.epochs / planned_epochs
    return cfg.learning_rate * cfg.lr_gamma ** int(np.floor(position / cfg.lr_step_epochs + 1e-9))


def train(
    train_split: SplitArrays,
    val_split: SplitArrays,
    out_dir: str | Path,
    cfg: TrainConfig,
    *,
    progress: bool = True,
    on_epoch=None,
    init: RangeNet | None = None,
    data_record: Mapping[str, object] | None = None,
) -> dict[str, object]:
    """Train, keeping the best-validation-mIoU (or, with `cfg.keep` "last", the last) weights in OUT/best.pt;
    resumes from OUT/last.pt.

    Args:
        train_split, val_split: the data (see `reefmap.io.training_data.load_split`); labels may hold
            IGNORE_LABEL where a pixel has no measurement.
        out_dir: checkpoints, history and summary go here.
        cfg: training parameters.
        progress: show a progress bar.
        on_epoch: called with the history after each epoch (e.g. to draw the training curve).
        init: start from this network's weights and architecture (fine-tuning; `cfg.model` is not used).
        data_record: what is known of the training data beyond the splits (JSON-serialisable; e.g. the
            frames' `camera_envelope`, which the model card states), added to the summary.

    Returns:
        The summary written to OUT/training.json.

    Raises:
        ValueError: an empty split, a range loss without range targets, or an `init` network made for frames
            of another size than the data's.
    """
    if init is not None:
        frame = (int(train_split.images.shape[2]), int(train_split.images.shape[1]))
        if tuple(init.config.frame_size_px) != frame:
            raise ValueError(
                f"train: the initial network takes {init.config.frame_size_px[0]}x{init.config.frame_size_px[1]} "
                f"frames, the data's are {frame[0]}x{frame[1]}"
            )
        cfg = replace(cfg, model=init.config)
    if len(train_split.images) == 0 or len(val_split.images) == 0:
        raise ValueError("train: the training and validation splits must not be empty")
    with_range = cfg.range_loss_weight > 0
    if with_range and train_split.log_ranges is None:
        raise ValueError("train: range_loss_weight > 0 needs the training split's range images (log_ranges)")
    torch.set_num_threads(cfg.threads)
    # Denormal floats appear in the network as it trains and make CPU arithmetic slow: a whole-frame step of
    # the network trained 29 epochs took 0.59 s against 0.21 s at initialisation, 0.30 s with them flushed to
    # zero. The setting is process-wide, so it
    # is turned off again after training (with it on, hypothesis, for one, refuses to draw floats).
    torch.set_flush_denormal(True)
    try:
        return _train_run(train_split, val_split, out_dir, cfg, progress, on_epoch, init, data_record)
    finally:
        torch.set_flush_denormal(False)


@dataclass
class _Progress:
    """A run's record so far: what a resumed run takes up again."""

    history: list[dict] = field(default_factory=list)
    best_iou: float = -1.0
    first_epoch: int = 0
    numpy_rng: dict | None = None
    """The run's numpy generator state at the end of the last epoch (None in checkpoints without it)."""
    epoch_minutes: list[float] = field(default_factory=list)


def _resume(last_path: Path, model, optimiser, scheduler, average, started: float) -> tuple[_Progress, float]:
    """Load last.pt into the run's objects; the progress on record and the run's start on the clock.

    The run's clock goes on from the training time on record (the pause between the two calls is not counted):
    the budget, the budget plan's epoch times and the card's wall time are the whole run's, not only those of
    the part after the last resume.

    Raises:
        ValueError: a last.pt written without the weight average, resumed with it.
    """
    try:
        state = torch.load(last_path, weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file; all mean the same to the user
        raise ValueError(
            f"{last_path}: unreadable or unsafe checkpoint ({type(exc).__name__}); remove it to start the run afresh"
        ) from exc
    model.load_state_dict(state["model"])
    optimiser.load_state_dict(state["optimiser"])
    scheduler.load_state_dict(state["scheduler"])
    if average is not None:
        if "average" not in state:
            raise ValueError(f"{last_path}: written without ema_decay, cannot resume with it")
        average.load_state_dict(state["average"])
    progress = _Progress(state["history"], state["best_iou"], state["epoch"] + 1, state.get("numpy_rng"))
    if "torch_rng" in state:
        torch.set_rng_state(state["torch_rng"])
    if progress.history:
        started -= 60.0 * float(progress.history[-1]["elapsed_min"])
        progress.epoch_minutes = list(np.diff([0.0] + [float(r["elapsed_min"]) for r in progress.history]))
    logger.warning("resuming after epoch %d (best val mIoU %.3f)", progress.first_epoch, progress.best_iou)
    return progress, started


def _plan_epoch(
    cfg: TrainConfig, epoch: int, elapsed_min: float | None, progress: _Progress, planned: int, optimiser
) -> tuple[int, bool]:
    """The epochs planned with this epoch about to start, and whether to stop before it; sets the budget
    plan's rate.

    The budget is decided before each epoch after the first, from the run's clock: in a fresh run that is the
    clock at the end of the last epoch, in a resumed one the clock on record, so a run that had spent its
    budget trains no epoch more when the same command is given again.
    """
    if elapsed_min is not None:
        if cfg.fit_schedule_to_budget:
            planned = budget_epochs(cfg, epoch, elapsed_min, float(np.median(progress.epoch_minutes)))
        if elapsed_min > cfg.max_minutes:
            logger.warning("time budget of %.0f min reached after epoch %d", cfg.max_minutes, epoch)
            return planned, True
    if cfg.fit_schedule_to_budget:
        if epoch >= planned:
            logger.warning("the time budget of %.0f min fits %d epochs: stopping", cfg.max_minutes, epoch)
            return planned, True
        # never raise the rate again when the estimate grows
        rate = min(optimiser.param_groups[0]["lr"], scheduled_learning_rate(cfg, epoch, planned))
        for group in optimiser.param_groups:
            group["lr"] = rate
    return planned, False


def _train_epoch(model, optimiser, batch_of, order, weights, cfg: TrainConfig, average, desc, progress) -> list:
    """One epoch's steps over the batches of `order`; their losses."""
    model.train()
    steps = max(1, len(order) // cfg.batch_size)
    losses = []
    bar = tqdm(range(steps), desc=desc, unit="step", disable=not progress)
    # The next batch is cut and augmented in a worker thread while the network trains on this one: the serial
    # loop kept 2 cores at about 156 % of 200 %, the overlap took a whole-frame step from 0.438 to 0.406 s. One
    # worker takes the batches in order, so the random draws, and a run's batches, are those of a serial loop.
    batches = [order[k * cfg.batch_size : (k + 1) * cfg.batch_size] for k in range(steps)]
    with ThreadPoolExecutor(max_workers=1) as prefetch:
        pending = prefetch.submit(batch_of, batches[0])
        for step in bar:
            batch = pending.result()
            if step + 1 < steps:
                pending = prefetch.submit(batch_of, batches[step + 1])
            losses.append(_train_step(model, optimiser, batch, weights, cfg))
            if average is not None:
                average.update(model)
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
    return losses


def _save_last(path: Path, model, optimiser, scheduler, average, progress: _Progress, epoch: int, rng) -> None:
    """last.pt, with both random generators' states: a resumed run draws what an uninterrupted one would."""
    state = {
        "model": model.state_dict(),
        "optimiser": optimiser.state_dict(),
        "scheduler": scheduler.state_dict(),
        "history": progress.history,
        "best_iou": progress.best_iou,
        "epoch": epoch,
        "numpy_rng": rng.bit_generator.state,
        "torch_rng": torch.get_rng_state(),
    }
    if average is not None:
        state["average"] = average.state_dict()
    _save_atomic(lambda handle: torch.save(state, handle), path)


def _save_atomic(write, path: Path) -> None:
    """Write a file through `write(handle)` under a temporary name beside it and rename it into place: a run
    killed while saving leaves the previous file whole."""
    handle = tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp", delete=False)
    try:
        with handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(handle.name, path)
    except BaseException:
        Path(handle.name).unlink(missing_ok=True)
        raise


def _train_run(
    train_split: SplitArrays,
    val_split: SplitArrays,
    out_dir: str | Path,
    cfg: TrainConfig,
    progress: bool,
    on_epoch,
    init: RangeNet | None,
    data_record: Mapping[str, object] | None,
) -> dict[str, object]:
    """The training run of `train` (its arguments, checked)."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    train_x, train_y, val_x, val_y = train_split.images, train_split.labels, val_split.images, val_split.labels
    logger.info(
        "train %d frames (%d terrains), val %d frames", len(train_x), len(set(train_split.terrain_seeds)), len(val_x)
    )
    weights = torch.tensor(median_frequency_weights(train_y, cfg.model.num_classes), dtype=torch.float32)
    model_config = replace(cfg.model, frame_size_px=(int(train_x.shape[2]), int(train_x.shape[1])))
    # Channels-last tensors let oneDNN pick faster convolution kernels on CPU: a whole-frame step at input
    # stride 4 (network and loss only) took 0.149 s instead of 0.216 s (batch 12, 2 threads); crops the same.
    model = RangeNet(model_config)
    if init is not None:
        model.load_state_dict(init.state_dict())
    model = model.to(memory_format=torch.channels_last)
    optimiser = torch.optim.Adam(
        model.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps, weight_decay=cfg.weight_decay
    )
    scheduler = torch.optim.lr_scheduler.StepLR(optimiser, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
    average = WeightAverage(model, cfg.ema_decay) if cfg.ema_decay > 0 else None
    record = _Progress()
    last_path = out / "last.pt"
    if last_path.exists():
        record, started = _resume(last_path, model, optimiser, scheduler, average, started)
        rng = np.random.default_rng([cfg.seed, record.first_epoch])
        if record.numpy_rng is not None:
            rng.bit_generator.state = record.numpy_rng
    batch_of = _BatchMaker(train_split, cfg, model_config, rng)
    planned_epochs = cfg.epochs
    for epoch in range(record.first_epoch, cfg.epochs):
        epoch_started = time.perf_counter()
        elapsed_min = (epoch_started - started) / 60 if record.epoch_minutes else None
        planned_epochs, stop = _plan_epoch(cfg, epoch, elapsed_min, record, planned_epochs, optimiser)
        if stop:
            break
        order = rng.permutation(len(train_x))
        desc = f"epoch {epoch + 1}/{cfg.epochs}"
        losses = _train_epoch(model, optimiser, batch_of, order, weights, cfg, average, desc, progress)
        lr_of_epoch = optimiser.param_groups[0]["lr"]
        if not cfg.fit_schedule_to_budget:
            scheduler.step()
        kept = model if average is None else average.model
        scores = evaluate_arrays(kept, val_x, val_y)
        row = {
            "epoch": epoch + 1,
            "train_loss": float(np.mean(losses)),
            "val_pixel_accuracy": scores["pixel_accuracy"],
            "val_mean_iou": scores["mean_iou"],
            "lr": lr_of_epoch,
            "elapsed_min": (time.perf_counter() - started) / 60,
        }
        record.history.append(row)
        logger.info("epoch %d: %s", epoch + 1, row)
        if cfg.keep == "last" or scores["mean_iou"] > record.best_iou:
            record.best_iou = float(scores["mean_iou"])
            best = {"model": kept.state_dict(), "config": asdict(model_config), "epoch": epoch + 1, "val": scores}
            _save_atomic(lambda handle, best=best: torch.save(best, handle), out / "best.pt")
        _save_last(last_path, model, optimiser, scheduler, average, record, epoch, rng)
        _write_history(out, record.history)
        if on_epoch is not None:
            on_epoch(record.history)
        record.epoch_minutes.append((time.perf_counter() - epoch_started) / 60)
    summary = {
        "epochs_run": len(record.history),
        "planned_epochs": planned_epochs,
        "best_val_mean_iou": record.best_iou,
        "train_frames": int(len(train_x)),
        "train_terrains": len(set(train_split.terrain_seeds)),
        "val_frames": int(len(val_x)),
        "val_terrains": len(set(val_split.terrain_seeds)),
        "class_weights": weights.tolist(),
        "wall_min": (time.perf_counter() - started) / 60,
        **(data_record or {}),
    }
    text = json.dumps({"summary": summary, "history": record.history}, indent=2)
    _save_atomic(lambda handle: handle.write(text.encode("utf-8")), out / "training.json")
    return summary


def _write_history(out: Path, history: list[dict]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(history[0]))
    writer.writeheader()
    writer.writerows(history)
    _save_atomic(lambda handle: handle.write(buffer.getvalue().encode("utf-8")), out / "history.csv")
