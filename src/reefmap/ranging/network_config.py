"""Architecture of the range network: a plain dataclass, importable without PyTorch (the ONNX Runtime
inference path reads it from a model card and needs no torch)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CONTEXT_THUMBNAIL_PX", "ERFNetConfig"]

CONTEXT_THUMBNAIL_PX = (64, 48)
"""(width, height) of the frame thumbnail the context branch sees (a 512x384 frame pooled by 8)."""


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
    contrast_input: bool = False
    """With `input_stride` > 1, feed each pooled cell's per-channel standard deviation over its block as three
    more input channels. Average pooling keeps a block's colour and drops its detail, yet detail is a range
    cue of its own: texture contrast falls with range (attenuation, backscatter and forward-scatter blur) and
    the texture's image scale shrinks. The block statistics keep some of it at almost no cost."""
    range_head: bool = False
    """A second head predicting log range per pixel, trained as an auxiliary regression target
    (`TrainConfig.range_loss_weight`). Four classes give no gradient inside a correctly labelled region; the
    continuous range does, everywhere, and teaches the geometry the class boundaries follow. Inference and
    the exported graph use only the class logits."""
    frame_context: bool = False
    """A context branch that sees the whole frame: a small encoder of the frame average-pooled to
    CONTEXT_THUMBNAIL_PX (`context_pool_px`; the frame size must be a multiple of it) summarises it in a
    vector (on a coarse 3x4 layout), which enters the main network as extra input channels and as a
    per-channel scale and shift of the deepest features. How hazy the open water is and where the floor and
    the water lie in the frame set the range of a pixel's colour; a training crop alone shows a quarter of
    that. Training passes the thumbnail of the crop's whole frame (`context`); a whole frame at inference
    needs nothing (the network pools it itself)."""

    tilt_input: bool = False
    """Feed each pixel's ray depression, the sine of its ray's angle below the horizontal, as one more input
    channel (`reefmap.ranging.tilt`): computed in the network from the camera's down direction in the sensor
    frame (`down_sensor`, from the IMU's roll and pitch or the pose and the mounting), which every caller then
    passes beside the image, and the pinhole `intrinsics_px`. Over a flat floor at altitude A a pixel's range is
    A over its ray's depression: with the tilt given, the network need not guess it from the image."""
    intrinsics_px: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """(fx, fy, cx, cy) of the `frame_size_px` frame, pixels, for `tilt_input` (training sets them from the
    dataset's camera_info.yaml). Mirrored frames (flip augmentation, `flip_average`) keep cx, exact for a
    principal point on the centre column as the simulator's."""

    skip_connections: bool = False
    """Add each encoder stage's output to the decoder's features of the same scale, after that scale's
    upsampler (additive skips as in LinkNet, Chaurasia and Culurciello, VCIP 2017; no parameters, widths match
    by construction). ERFNet's decoder rebuilds the class borders from the deepest, 64x coarser features
    alone; the skips hand it the finer stages' features, which is where a band border is placed."""

    flip_average: bool = False
    """Inference option (set at export, `reefmap export-model --flip-average`): the logits are the mean of the
    network's on the image and, mirrored back, on the mirrored image (test-time augmentation with the flip
    the network was trained with). Twice the inference cost; the output is exactly mirror-equivariant."""

    shift_average: bool = False
    """Inference option (set at export, `reefmap export-model --shift-average`), for `input_stride` > 1: the
    logits are also averaged with the network's on the image shifted by half a pooling block (input_stride / 2
    pixels down and right; the edge row and column repeated), shifted back. The pooled cells of the two passes
    straddle each other's borders, so each pass sees detail the other's cells split. Twice the inference cost
    (four passes with `flip_average`). Whole frames are taken to be `frame_size_px` (as the exported graph
    enforces)."""

    @property
    def context_pool_px(self) -> int:
        """Average-pooling factor from the full frame to the context thumbnail."""
        return self.frame_size_px[0] // CONTEXT_THUMBNAIL_PX[0]

    def __post_init__(self) -> None:
        if self.input_stride not in (1, 2, 4):
            raise ValueError(f"input_stride must be 1, 2 or 4, got {self.input_stride}")
        if self.shift_average and self.input_stride == 1:
            raise ValueError("shift_average needs input_stride 2 or 4 (it shifts by half a pooled block)")
        if self.contrast_input and self.input_stride == 1:
            raise ValueError("contrast_input needs input_stride 2 or 4 (the statistics are over a pooled block)")
        if len(self.widths) < 2 or len(self.widths) != len(self.blocks_per_stage):
            raise ValueError("widths and blocks_per_stage: need two or more stages of equal count")
        if min(self.widths) < 1 or self.num_classes < 2:
            raise ValueError("widths must be positive and num_classes >= 2")
        if self.frame_context:
            pool = self.context_pool_px
            if pool < 1 or tuple(pool * t for t in CONTEXT_THUMBNAIL_PX) != tuple(self.frame_size_px):
                raise ValueError(
                    f"frame_context: the frame {self.frame_size_px[0]}x{self.frame_size_px[1]} must be a whole "
                    f"multiple of the {CONTEXT_THUMBNAIL_PX[0]}x{CONTEXT_THUMBNAIL_PX[1]} context thumbnail"
                )
