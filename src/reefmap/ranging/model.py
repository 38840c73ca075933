"""ERFNet-style encoder-decoder for coarse range classes (DESIGN §4).

After E. Romera et al., "ERFNet: Efficient residual factorized ConvNet for real-time semantic segmentation",
IEEE T-ITS 2018: downsampler blocks (a strided 3x3 conv concatenated with a 2x2 max-pool), non-bottleneck-1D
blocks (3x1 / 1x3 factorised convolutions, the second pair dilated) and a decoder of transposed convolutions
back to full resolution. The stage widths default to K = [8, 16, 32, 64] (the founding paper's) instead of
ERFNet's [16, 64, 128], which keeps the model far below 1 M parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

__all__ = ["ERFNetConfig", "RangeNet", "count_parameters"]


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

    def __post_init__(self) -> None:
        if len(self.widths) < 2 or len(self.widths) != len(self.blocks_per_stage):
            raise ValueError("widths and blocks_per_stage: need two or more stages of equal count")
        if min(self.widths) < 1 or self.num_classes < 2:
            raise ValueError("widths must be positive and num_classes >= 2")


class _Downsampler(nn.Module):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out - c_in, 3, stride=2, padding=1, bias=True) if c_out > c_in else None
        self.pool = nn.MaxPool2d(2, stride=2)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3)
        self.proj = nn.Conv2d(c_in, c_out, 3, stride=2, padding=1) if c_out <= c_in else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.conv is not None:
            x = torch.cat([self.conv(x), self.pool(x)], dim=1)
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
    """

    def __init__(self, config: ERFNetConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or ERFNetConfig()
        encoder: list[nn.Module] = []
        c_prev = 3
        for stage, (width, blocks) in enumerate(zip(cfg.widths, cfg.blocks_per_stage, strict=True)):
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

    @property
    def stride(self) -> int:
        """Input sizes must be multiples of this."""
        return 2 ** len(self.config.widths)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.decoder(self.encoder(x)))


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
