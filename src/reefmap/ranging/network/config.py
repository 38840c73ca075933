"""Architecture of the range network: a plain dataclass, importable without PyTorch (the ONNX Runtime
inference path reads it from a model card and needs no torch)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ERFNetConfig"]


@dataclass(frozen=True)
class ERFNetConfig:
    """Architecture of the range network."""

    widths: tuple[int, ...] = (8, 16, 32, 64)
    """Channels after the input downsampler and each later stage (the paper's K)."""
    blocks_per_stage: tuple[int, ...] = (0, 2, 2, 4)
    """Non-bottleneck-1D blocks after each downsampler."""
    dilations: tuple[int, ...] = (2, 4, 8, 16)
    """Dilations cycled through the blocks of the deepest stage (context without more layers)."""
    decoder_blocks: int = 1
    """Non-bottleneck-1D blocks after each upsampler."""
    num_classes: int = 4
    """near, mid, far, free."""
    dropout: float = 0.05
    """Dropout in the deepest stage's blocks."""
    position_input: bool = False
    """Feed each pixel's normalised position in the full frame (column, row in [-1, 1]) as two extra input
    channels. Training crops keep their place in the frame this way: the image row is a strong range cue
    (the floor recedes toward the top of the frame) that random crops would otherwise hide."""
    frame_size_px: tuple[int, int] = (512, 384)
    """Full frame (width, height) that crop positions are relative to (used with `position_input`)."""
    input_stride: int = 1
    """Average-pool the input (image and position channels) by this factor before the encoder and upsample
    the logits bilinearly back to full resolution. Range classes are smooth at this scale, and a stride of 2
    makes every layer 4x cheaper, which buys width or training epochs on a CPU."""
    range_head: bool = False
    """A second head predicting log range per pixel, trained as an auxiliary regression target
    (`TrainConfig.range_loss_weight`). Four classes give no gradient inside a correctly labelled region; the
    continuous range does, everywhere, and teaches the geometry the class boundaries follow. Inference and
    the exported graph use only the class logits."""
    flip_average: bool = False
    """Inference option (set at export, `reefmap export-model --flip-average`): the logits are the mean of the
    network's on the image and, mirrored back, on the mirrored image (test-time augmentation with the flip
    the network was trained with). Twice the inference cost; the output is exactly mirror-equivariant."""

    def __post_init__(self) -> None:
        if self.input_stride not in (1, 2, 4):
            raise ValueError(f"input_stride must be 1, 2 or 4, got {self.input_stride}")
        if len(self.widths) < 2 or len(self.widths) != len(self.blocks_per_stage):
            raise ValueError("widths and blocks_per_stage: need two or more stages of equal count")
        if min(self.widths) < 1 or self.num_classes < 2:
            raise ValueError("widths must be positive and num_classes >= 2")
