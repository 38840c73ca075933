"""ERFNet-style encoder-decoder for coarse range classes (DESIGN §4).

After E. Romera et al., "ERFNet: Efficient residual factorized ConvNet for real-time semantic segmentation",
IEEE T-ITS 2018: downsampler blocks (a strided 3x3 conv concatenated with a 2x2 max-pool), non-bottleneck-1D
blocks (3x1 / 1x3 factorised convolutions, the second pair dilated) and a decoder of transposed convolutions
back to full resolution. The stage widths default to K = [8, 16, 32, 64] (the founding paper's) instead of
ERFNet's [16, 64, 128], which keeps the model far below 1 M parameters.
"""

from __future__ import annotations

import torch
from torch import nn

from reefmap.ranging.network_config import CONTEXT_THUMBNAIL_PX, ERFNetConfig

__all__ = ["CONTEXT_THUMBNAIL_PX", "ERFNetConfig", "RangeNet", "block_statistics", "count_parameters"]

_CONTEXT_WIDTHS = (16, 24, 32)
_CONTEXT_LAYOUT = (3, 4)  # rows, columns of the pooled context features
_CONTEXT_VECTOR = 64
_CONTEXT_INPUT_CHANNELS = 4
_CONTRAST_EPS = 1e-6  # a variance of the normalised input, whose unit is (1 / 0.25)^2 of the image's
# A mirrored image is the image of a camera mirrored in its x axis: its down direction's x flips sign.
_MIRROR_DOWN = torch.tensor([-1.0, 1.0, 1.0])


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


class _FrameContext(nn.Module):
    """Frame thumbnail (N, 3, 48, 64) -> context vector (N, _CONTEXT_VECTOR)."""

    def __init__(self) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_prev = 3
        for width in _CONTEXT_WIDTHS:
            layers += [nn.Conv2d(c_prev, width, 3, stride=2, padding=1), nn.BatchNorm2d(width, eps=1e-3), nn.ReLU()]
            c_prev = width
        self.features = nn.Sequential(*layers)
        rows, cols = _CONTEXT_LAYOUT
        self.vector = nn.Sequential(nn.Linear(c_prev * rows * cols, _CONTEXT_VECTOR), nn.ReLU())

    def forward(self, thumbnail: torch.Tensor) -> torch.Tensor:
        width, height = CONTEXT_THUMBNAIL_PX
        # (An ONNX export traces whole frames of the model's size: the check holds by construction.)
        if not torch.jit.is_tracing() and (thumbnail.shape[2] != height or thumbnail.shape[3] != width):
            raise ValueError(
                f"RangeNet: the frame context needs {width}x{height} thumbnails, got "
                f"{thumbnail.shape[3]}x{thumbnail.shape[2]} (whole frames of the model's frame size?)"
            )
        # Three stride-2 convolutions leave 8x6 cells, a 2x2 pool the 4x3 layout.
        f = self.features(thumbnail)
        return self.vector(torch.flatten(nn.functional.avg_pool2d(f, 2), 1))


class RangeNet(nn.Module):
    """Per-pixel class logits (N, C, H, W) of an RGB image batch (N, 3, H, W), H and W multiples of 2^stages.

    Input normalisation (documented for every backend): float32 RGB in [0, 1], then (x - 0.5) / 0.25.
    With `position_input` the network adds the pixel-position channels itself: a full frame needs nothing
    more; a crop passes its top-left corner in the frame (`crop_origin_px`). With `tilt_input` every call
    passes the camera's down direction (`down_sensor`).
    """

    def __init__(self, config: ERFNetConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or ERFNetConfig()
        encoder: list[nn.Module] = []
        self._stage_ends: list[int] = []  # index in the encoder of each stage's last layer (skip sources)
        c_prev = 3
        if cfg.tilt_input and not (cfg.intrinsics_px[0] > 0 and cfg.intrinsics_px[1] > 0):
            raise ValueError(
                f"RangeNet: tilt_input needs the camera's intrinsics_px (fx, fy, cx, cy), got {cfg.intrinsics_px}"
            )
        extra_inputs = (
            3 * cfg.contrast_input
            + 2 * cfg.position_input
            + cfg.tilt_input
            + _CONTEXT_INPUT_CHANNELS * cfg.frame_context
        )
        for stage, (width, blocks) in enumerate(zip(cfg.widths, cfg.blocks_per_stage, strict=True)):
            if stage == 0 and extra_inputs:
                encoder.append(_Downsampler(3 + extra_inputs, width, pooled=3))
            else:
                encoder.append(_Downsampler(c_prev, width))
            last = stage == len(cfg.widths) - 1
            for b in range(blocks):
                dilation = cfg.dilations[b % len(cfg.dilations)] if last else 1
                encoder.append(_NonBottleneck1D(width, dilation, cfg.dropout if last else 0.0))
            self._stage_ends.append(len(encoder) - 1)
            c_prev = width
        self.encoder = nn.Sequential(*encoder)
        if cfg.frame_context:
            self.context = _FrameContext()
            self.context_input = nn.Linear(_CONTEXT_VECTOR, _CONTEXT_INPUT_CHANNELS)
            # Starts as the identity (zero scale and shift), so the branch only adds what it learns to add.
            self.context_film = nn.Linear(_CONTEXT_VECTOR, 2 * c_prev)
            nn.init.zeros_(self.context_film.weight)
            nn.init.zeros_(self.context_film.bias)
        else:
            self.context = None
        decoder: list[nn.Module] = []
        self._upsamplers: list[int] = []  # index in the decoder of each upsampler (skip targets)
        for width in reversed(cfg.widths[:-1]):
            self._upsamplers.append(len(decoder))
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
        context: torch.Tensor | None = None,
        pooled_input: bool = False,
        down_sensor: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Logits (N, C, H / output_stride, W / output_stride) of normalised images x (N, 3, H, W).

        Args:
            x: normalised RGB.
            crop_origin_px: (N, 2) int (top row, left column) of each crop in its `frame_size_px` frame;
                None: x holds whole frames (of any size). Ignored without `position_input`.
            output_stride: 1 (inference): full resolution; a divisor of `input_stride` (training): logits on
                a coarser grid whose pixel j covers input pixels [j s, (j + 1) s).
            context: with `frame_context`, the thumbnails (N, 3, 48, 64) of the whole frames x was cropped
                from (normalised, average-pooled by `context_pool_px`); None: x holds whole frames of the
                model's frame size and gives its own. Ignored otherwise.
            pooled_input: x (N, 3, H / input_stride, W / input_stride) is already average-pooled by the
                input stride (training on pooled frames, `TrainConfig.pooled_augmentation`); crop origins
                and the output grid stay in full-resolution pixels.
            down_sensor: with `tilt_input`, (N, 3) unit down direction of each image's camera in its sensor
                frame (x right, y down, z forward); ignored otherwise.

        Raises:
            ValueError: an output_stride that does not divide the input stride; a frame context of the
                wrong size; pooled input to a network that needs the full-resolution image (frame context,
                contrast input); no down_sensor for a network with tilt_input; with `shift_average`,
                pooled input or an output_stride that does not divide half the input stride.
        """
        logits = self._mirror_averaged(x, crop_origin_px, output_stride, context, pooled_input, down_sensor)
        if not self.config.shift_average:
            return logits
        # Half a pooled block down and right: the shifted frame's pixel (i, j) is the frame's (i + d, j + d),
        # so its cells' positions are those of a crop with origin (d, d), and its logits move back by d.
        d = self.config.input_stride // 2
        if pooled_input or d % output_stride:
            raise ValueError(f"RangeNet: shift_average needs full-resolution input and an output_stride dividing {d}")
        shifted = nn.functional.pad(x[:, :, d:, d:], (0, d, 0, d), mode="replicate")
        origin = (x[:, 0, 0, :2] * 0.0).to(torch.int64) if crop_origin_px is None else crop_origin_px
        shifted_logits = self._mirror_averaged(shifted, origin + d, output_stride, context, False, down_sensor)
        k = d // output_stride
        back = nn.functional.pad(shifted_logits[:, :, :-k, :-k], (k, 0, k, 0), mode="replicate")
        return 0.5 * (logits + back)

    def _mirror_averaged(
        self,
        x: torch.Tensor,
        crop_origin_px: torch.Tensor | None,
        output_stride: int,
        context: torch.Tensor | None,
        pooled_input: bool,
        down_sensor: torch.Tensor | None,
    ) -> torch.Tensor:
        """The logits of `forward` before the shift average: one pass, or with `flip_average` the mean of the
        pass and, mirrored back, the mirrored frame's."""
        features = self._features(x, crop_origin_px, context, pooled_input, down_sensor)
        logits = self._upsampled(self.head(features), output_stride)
        if not self.config.flip_average:
            return logits
        # A mirrored crop is the crop of the mirrored frame at the mirrored place (as in training).
        mirrored_origin = None
        if crop_origin_px is not None:
            frame_w = self.config.frame_size_px[0]
            crop_w = x.shape[3] * (self.config.input_stride if pooled_input else 1)
            mirrored_origin = torch.stack([crop_origin_px[:, 0], frame_w - crop_w - crop_origin_px[:, 1]], dim=1)
        mirrored_context = None if context is None else context.flip(3)
        mirrored_down = None if down_sensor is None else down_sensor * _MIRROR_DOWN.to(down_sensor.dtype)
        mirrored = self.head(self._features(x.flip(3), mirrored_origin, mirrored_context, pooled_input, mirrored_down))
        return 0.5 * (logits + self._upsampled(mirrored, output_stride).flip(3))

    def forward_with_log_range(
        self,
        x: torch.Tensor,
        crop_origin_px: torch.Tensor | None = None,
        output_stride: int = 1,
        context: torch.Tensor | None = None,
        pooled_input: bool = False,
        down_sensor: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits (N, C, h, w) and predicted log range (N, h, w), log metres, of the same batch (training);
        h, w and the arguments as in `forward`.

        Raises:
            ValueError: the network has no range head, or as `forward`.
        """
        if self.log_range_head is None:
            raise ValueError("forward_with_log_range: this network has no range head (ERFNetConfig.range_head)")
        features = self._features(x, crop_origin_px, context, pooled_input, down_sensor)
        logits = self._upsampled(self.head(features), output_stride)
        return logits, self._upsampled(self.log_range_head(features), output_stride)[:, 0]

    def _features(
        self,
        x: torch.Tensor,
        crop_origin_px: torch.Tensor | None,
        context: torch.Tensor | None,
        pooled_input: bool = False,
        down_sensor: torch.Tensor | None = None,
    ) -> torch.Tensor:
        if pooled_input and (self.context is not None or self.config.contrast_input or self.config.input_stride == 1):
            raise ValueError(
                "RangeNet: pooled input needs input_stride > 1 and neither frame_context nor contrast_input"
            )
        vector = None
        if self.context is not None:
            if context is None:
                context = nn.functional.avg_pool2d(x, self.config.context_pool_px)
            vector = self.context(context)
        step = self.config.input_stride
        if step > 1 and not pooled_input:
            x = block_statistics(x, step, self.config.contrast_input)
        if self.config.position_input:
            # The block mean of a pixel coordinate is the block centre's: positions made on the pooled grid
            # equal the pooled full-resolution ones, without concatenating channels at full resolution.
            x = torch.cat([x, self._positions(x, crop_origin_px, step)], dim=1)
        if self.config.tilt_input:
            x = torch.cat([x, self._ray_depression(x, crop_origin_px, step, down_sensor)], dim=1)
        if vector is None:
            return self._decoded(*self._encoded(x))
        channels = self.context_input(vector)[:, :, None, None]
        x = torch.cat([x, x[:, :1] * 0.0 + channels], dim=1)  # broadcast; keeps ONNX shapes dynamic
        scale, shift = self.context_film(vector)[:, :, None, None].chunk(2, dim=1)
        deepest, skips = self._encoded(x)
        return self._decoded(deepest * (1.0 + scale) + shift, skips)

    def _encoded(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """The deepest features and, with `skip_connections`, the other stages' outputs (finest first)."""
        if not self.config.skip_connections:
            return self.encoder(x), []
        skips = []
        for i, layer in enumerate(self.encoder):
            x = layer(x)
            if i in self._stage_ends[:-1]:
                skips.append(x)
        return x, skips

    def _decoded(self, x: torch.Tensor, skips: list[torch.Tensor]) -> torch.Tensor:
        if not skips:
            return self.decoder(x)
        pending = list(skips)
        for i, layer in enumerate(self.decoder):
            x = layer(x)
            if i in self._upsamplers:
                x = x + pending.pop()
        return x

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

    def _ray_depression(
        self, x: torch.Tensor, crop_origin_px: torch.Tensor | None, step: int, down_sensor: torch.Tensor | None
    ) -> torch.Tensor:
        """(N, 1, h, w) sine of the depression of the ray through the centre of each of x's cells (`step`
        input pixels wide), `reefmap.ranging.tilt.ray_depression_sines` in the graph."""
        if down_sensor is None:
            raise ValueError("RangeNet: this network takes the camera's tilt (tilt_input); pass down_sensor (N, 3)")
        if not torch.jit.is_tracing() and (down_sensor.dim() != 2 or down_sensor.shape[1] != 3):
            raise ValueError(f"RangeNet: down_sensor must be (N, 3), got {tuple(down_sensor.shape)}")
        fx, fy, cx, cy = self.config.intrinsics_px
        height, width = x.shape[2], x.shape[3]
        # A cell's pixels j s ... j s + s - 1 have their mean (the pooled cell's centre) at j s + (s - 1) / 2.
        rows = torch.arange(height, dtype=x.dtype, device=x.device) * step + (step - 1) / 2
        cols = torch.arange(width, dtype=x.dtype, device=x.device) * step + (step - 1) / 2
        if crop_origin_px is None:
            v, u = rows.view(1, 1, -1, 1), cols.view(1, 1, 1, -1)
        else:
            origin = crop_origin_px.to(x.dtype)
            v = origin[:, 0].view(-1, 1, 1, 1) + rows.view(1, 1, -1, 1)
            u = origin[:, 1].view(-1, 1, 1, 1) + cols.view(1, 1, 1, -1)
        ray_x, ray_y = (u - cx) / fx, (v - cy) / fy
        d = down_sensor.to(x.dtype).view(-1, 3, 1, 1)
        return (d[:, 0:1] * ray_x + d[:, 1:2] * ray_y + d[:, 2:3]) / torch.sqrt(ray_x * ray_x + ray_y * ray_y + 1.0)


def block_statistics(x: torch.Tensor, step: int, with_spread: bool) -> torch.Tensor:
    """The mean (N, C, H / step, W / step) of each step x step block of x (N, C, H, W), and with `with_spread`
    after it the blocks' standard deviations, (N, 2C, H / step, W / step); x's units. H and W are multiples of
    step (a remainder would be dropped, as by average pooling).

    The deviation is sqrt(max(E[x^2] - E[x]^2, 0) + 1e-6): the difference can round below zero in a flat block,
    and the epsilon keeps the square root's slope finite there.

    Raises:
        RuntimeError: (torch) x is not a 4-D tensor.
    """
    mean = nn.functional.avg_pool2d(x, step)
    if not with_spread:
        return mean
    spread = nn.functional.avg_pool2d(x * x, step) - mean * mean
    return torch.cat([mean, torch.sqrt(torch.clamp(spread, min=0.0) + _CONTRAST_EPS)], dim=1)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
