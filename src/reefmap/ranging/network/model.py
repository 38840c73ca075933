"""ERFNet-style encoder-decoder for coarse range classes (docs/architecture.md §4).

After E. Romera et al., "ERFNet: Efficient residual factorized ConvNet for real-time semantic segmentation",
IEEE T-ITS 2018: downsampler blocks (a strided 3x3 conv concatenated with a 2x2 max-pool), non-bottleneck-1D
blocks (3x1 / 1x3 factorised convolutions, the second pair dilated) and a decoder of transposed convolutions
back to full resolution. The stage widths default to K = [8, 16, 32, 64] (the founding paper's) instead of
ERFNet's [16, 64, 128], which keeps the model far below 1 M parameters.
"""

from __future__ import annotations

import torch
from torch import nn

from reefmap.ranging.network.config import ERFNetConfig

__all__ = ["ERFNetConfig", "RangeNet", "count_parameters"]


class _Downsampler(nn.Module):
    """Strided conv over all input channels, concatenated with a max-pool of the first `pooled` of them."""

    def __init__(self, c_in: int, c_out: int, pooled: int | None = None) -> None:
        super().__init__()
        self.pooled = c_in if pooled is None else pooled
        c_conv = c_out - self.pooled
        self.conv = nn.Conv2d(c_in, c_conv, 3, stride=2, padding=1, bias=True) if c_conv > 0 else None
        self.pool = nn.MaxPool2d(2, stride=2)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3)
        self.proj = nn.Conv2d(c_in, c_out, 3, stride=2, padding=1) if c_conv <= 0 else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.conv is not None:
            x = torch.cat([self.conv(x), self.pool(x[:, : self.pooled])], dim=1)
        else:
            x = self.proj(x)
        return torch.relu(self.bn(x))


class _NonBottleneck1D(nn.Module):
    def __init__(self, channels: int, dilation: int, dropout: float) -> None:
        super().__init__()
        d = dilation
        self.conv1 = nn.Conv2d(channels, channels, (3, 1), padding=(1, 0))
        self.conv2 = nn.Conv2d(channels, channels, (1, 3), padding=(0, 1))
        self.bn1 = nn.BatchNorm2d(channels, eps=1e-3)
        self.conv3 = nn.Conv2d(channels, channels, (3, 1), padding=(d, 0), dilation=(d, 1))
        self.conv4 = nn.Conv2d(channels, channels, (1, 3), padding=(0, d), dilation=(1, d))
        self.bn2 = nn.BatchNorm2d(channels, eps=1e-3)
        self.dropout = nn.Dropout2d(dropout) if dropout > 0 else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.conv1(x))
        y = torch.relu(self.bn1(self.conv2(y)))
        y = torch.relu(self.conv3(y))
        y = self.dropout(self.bn2(self.conv4(y)))
        return torch.relu(x + y)


class _Upsampler(nn.Module):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.ConvTranspose2d(c_in, c_out, 3, stride=2, padding=1, output_padding=1)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.bn(self.conv(x)))


class RangeNet(nn.Module):
    """Per-pixel class logits (N, C, H, W) of an RGB image batch (N, 3, H, W), H and W multiples of 2^stages.

    Input normalisation (documented for every backend): float32 RGB in [0, 1], then (x - 0.5) / 0.25.
    With `position_input` the network adds the pixel-position channels itself: a full frame needs nothing
    more; a crop passes its top-left corner in the frame (`crop_origin_px`).
    """

    def __init__(self, config: ERFNetConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or ERFNetConfig()
        encoder: list[nn.Module] = []
        c_prev = 3
        for stage, (width, blocks) in enumerate(zip(cfg.widths, cfg.blocks_per_stage, strict=True)):
            if stage == 0 and cfg.position_input:
                encoder.append(_Downsampler(3 + 2, width, pooled=3))
            else:
                encoder.append(_Downsampler(c_prev, width))
            last = stage == len(cfg.widths) - 1
            for b in range(blocks):
                dilation = cfg.dilations[b % len(cfg.dilations)] if last else 1
                encoder.append(_NonBottleneck1D(width, dilation, cfg.dropout if last else 0.0))
            c_prev = width
        self.encoder = nn.Sequential(*encoder)
        decoder: list[nn.Module] = []
        for width in reversed(cfg.widths[:-1]):
            decoder.append(_Upsampler(c_prev, width))
            decoder += [_NonBottleneck1D(width, 1, 0.0) for _ in range(cfg.decoder_blocks)]
            c_prev = width
        self.decoder = nn.Sequential(*decoder)
        self.head = nn.ConvTranspose2d(c_prev, cfg.num_classes, 2, stride=2)
        self.log_range_head = nn.ConvTranspose2d(c_prev, 1, 2, stride=2) if cfg.range_head else None

    @property
    def stride(self) -> int:
        """Input sizes must be multiples of this."""
        return 2 ** len(self.config.widths) * self.config.input_stride

    def forward(
        self,
        x: torch.Tensor,
        crop_origin_px: torch.Tensor | None = None,
        output_stride: int = 1,
        pooled_input: bool = False,
    ) -> torch.Tensor:
        """Logits (N, C, H / output_stride, W / output_stride) of normalised images x (N, 3, H, W).

        One pass, or with `flip_average` the mean of the pass and, mirrored back, the mirrored frame's.

        Args:
            x: normalised RGB.
            crop_origin_px: (N, 2) int (top row, left column) of each crop in its `frame_size_px` frame;
                None: x holds whole frames (of any size). Ignored without `position_input`.
            output_stride: 1 (inference): full resolution; a divisor of `input_stride` (training): logits on
                a coarser grid whose pixel j covers input pixels [j s, (j + 1) s).
            pooled_input: x (N, 3, H / input_stride, W / input_stride) is already average-pooled by the
                input stride (training on pooled frames, `TrainConfig.pooled_augmentation`); crop origins
                and the output grid stay in full-resolution pixels.

        Raises:
            ValueError: an output_stride that does not divide the input stride; pooled input to a network
                with input_stride 1.
        """
        return self.forward_with_features(x, crop_origin_px, output_stride, pooled_input)[0]

    def forward_with_features(
        self,
        x: torch.Tensor,
        crop_origin_px: torch.Tensor | None = None,
        output_stride: int = 1,
        pooled_input: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits as `forward` and (N, widths[-1]) the mean over the frame of the deepest encoder features
        (with `flip_average`, of both passes): what `reefmap.ranging.network.familiarity` measures an image's
        distance from the training frames by. Arguments and errors as `forward`.
        """
        encoded = self._encoded(x, crop_origin_px, pooled_input)
        logits = self._upsampled(self.head(self.decoder(encoded)), output_stride)
        features = encoded.mean(dim=(2, 3))
        if not self.config.flip_average:
            return logits, features
        # A mirrored crop is the crop of the mirrored frame at the mirrored place (as in training).
        mirrored_origin = None
        if crop_origin_px is not None:
            frame_w = self.config.frame_size_px[0]
            crop_w = x.shape[3] * (self.config.input_stride if pooled_input else 1)
            mirrored_origin = torch.stack([crop_origin_px[:, 0], frame_w - crop_w - crop_origin_px[:, 1]], dim=1)
        encoded = self._encoded(x.flip(3), mirrored_origin, pooled_input)
        mirrored = self.head(self.decoder(encoded))
        logits = 0.5 * (logits + self._upsampled(mirrored, output_stride).flip(3))
        return logits, 0.5 * (features + encoded.mean(dim=(2, 3)))

    def forward_with_log_range(
        self,
        x: torch.Tensor,
        crop_origin_px: torch.Tensor | None = None,
        output_stride: int = 1,
        pooled_input: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits (N, C, h, w) and predicted log range (N, h, w), log metres, of the same batch (training);
        h, w and the arguments as in `forward`.

        Raises:
            ValueError: the network has no range head, or as `forward`.
        """
        if self.log_range_head is None:
            raise ValueError("forward_with_log_range: this network has no range head (ERFNetConfig.range_head)")
        features = self._features(x, crop_origin_px, pooled_input)
        logits = self._upsampled(self.head(features), output_stride)
        return logits, self._upsampled(self.log_range_head(features), output_stride)[:, 0]

    def _features(self, x: torch.Tensor, crop_origin_px: torch.Tensor | None, pooled_input: bool) -> torch.Tensor:
        return self.decoder(self._encoded(x, crop_origin_px, pooled_input))

    def _encoded(self, x: torch.Tensor, crop_origin_px: torch.Tensor | None, pooled_input: bool) -> torch.Tensor:
        step = self.config.input_stride
        if pooled_input and step == 1:
            raise ValueError("RangeNet: pooled input needs input_stride > 1")
        if step > 1 and not pooled_input:
            x = nn.functional.avg_pool2d(x, step)
        if self.config.position_input:
            # The block mean of a pixel coordinate is the block centre's: positions made on the pooled grid
            # equal the pooled full-resolution ones, without concatenating channels at full resolution.
            x = torch.cat([x, self._positions(x, crop_origin_px, step)], dim=1)
        return self.encoder(x)

    def _upsampled(self, y: torch.Tensor, output_stride: int) -> torch.Tensor:
        if output_stride < 1 or self.config.input_stride % output_stride:
            raise ValueError(
                f"RangeNet: output_stride {output_stride} does not divide input_stride {self.config.input_stride}"
            )
        factor = self.config.input_stride // output_stride
        if factor == 1:
            return y
        return nn.functional.interpolate(y, scale_factor=factor, mode="bilinear", align_corners=False)

    def _positions(self, x: torch.Tensor, crop_origin_px: torch.Tensor | None, step: int) -> torch.Tensor:
        """(N, 2, h, w) normalised (column, row) in the frame of the centres of x's cells, each cell `step`
        input pixels wide."""
        height, width = x.shape[2], x.shape[3]
        rows = (torch.arange(height, dtype=x.dtype, device=x.device) + 0.5) * step
        cols = (torch.arange(width, dtype=x.dtype, device=x.device) + 0.5) * step
        zeros = x[:, :1] * 0.0  # (N, 1, h, w) keeps the batch axis dynamic in an ONNX export
        if crop_origin_px is None:
            v = rows / (height * step) * 2.0 - 1.0
            u = cols / (width * step) * 2.0 - 1.0
            return torch.cat([zeros + u.view(1, 1, 1, -1), zeros + v.view(1, 1, -1, 1)], dim=1)
        frame_w, frame_h = self.config.frame_size_px
        origin = crop_origin_px.to(x.dtype)
        v = (origin[:, 0:1] + rows.view(1, -1)) / frame_h * 2.0 - 1.0  # (N, H)
        u = (origin[:, 1:2] + cols.view(1, -1)) / frame_w * 2.0 - 1.0  # (N, W)
        return torch.cat([zeros + u[:, None, None, :], zeros + v[:, None, :, None]], dim=1)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
