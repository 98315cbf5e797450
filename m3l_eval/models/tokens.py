"""Turning observations into tokens: early convolutions, 2-D sin-cos positions, modality embeddings.

As in M3L, a small CNN sees the full, unmasked input of each modality and emits an 8 x 8 grid of
tokens; masking later drops tokens (conv features), never raw pixels. Frames are stacked in
channels, so a token covers all stacked frames and masking is spatial only.
"""

from __future__ import annotations

import math

import torch
from torch import nn

GRID = 8  # tokens per side for every modality (the paper's); the CPU preset uses 4


class ImageStem(nn.Module):
    """(B, 3F, 64, 64) -> (B, grid^2, dim): 4x4/2 -> 4x4/2 -> 4x4/2 -> 1x1 (2x2/2 for a 4x4 grid)."""

    def __init__(self, in_channels: int, dim: int, widths=(32, 64, 128), grid: int = GRID):
        super().__init__()
        if grid not in (4, 8):
            raise ValueError(f"token grid must be 4 or 8, got {grid}")
        a, b, c = widths
        last = nn.Conv2d(c, dim, 1) if grid == 8 else nn.Conv2d(c, dim, 2, 2)
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, a, 4, 2, 1), nn.ReLU(),
            nn.Conv2d(a, b, 4, 2, 1), nn.ReLU(),
            nn.Conv2d(b, c, 4, 2, 1), nn.ReLU(),
            last,
        )
        self.net.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # channels-last convolutions: measured 0.73 -> 0.49 ms per sample (forward + backward) on a CPU core
        return self.net(x.contiguous(memory_format=torch.channels_last)).flatten(2).transpose(1, 2)


class TactileStem(nn.Module):
    """(B, 3F, 32, 32) -> (B, grid^2, dim): 4x4/2 -> 4x4/2 -> 3x3/1 (/2 for a 4x4 grid) -> 1x1.
    One stem is shared across sensors."""

    def __init__(self, in_channels: int, dim: int, widths=(32, 64, 128), grid: int = GRID):
        super().__init__()
        if grid not in (4, 8):
            raise ValueError(f"token grid must be 4 or 8, got {grid}")
        a, b, c = widths
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, a, 4, 2, 1), nn.ReLU(),
            nn.Conv2d(a, b, 4, 2, 1), nn.ReLU(),
            nn.Conv2d(b, c, 3, 1 if grid == 8 else 2, 1), nn.ReLU(),
            nn.Conv2d(c, dim, 1),
        )
        self.net.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.contiguous(memory_format=torch.channels_last)).flatten(2).transpose(1, 2)


def sincos_2d(grid: int, dim: int) -> torch.Tensor:
    """Fixed 2-D sin-cos positional encoding, (grid*grid, dim): half the channels for y, half for x."""
    if dim % 4:
        raise ValueError(f"embedding dim must be a multiple of 4, got {dim}")
    quarter = dim // 4
    omega = 1.0 / (10000 ** (torch.arange(quarter, dtype=torch.float32) / quarter))
    ys, xs = torch.meshgrid(torch.arange(grid, dtype=torch.float32), torch.arange(grid, dtype=torch.float32),
                            indexing="ij")
    y = ys.flatten()[:, None] * omega[None]
    x = xs.flatten()[:, None] * omega[None]
    return torch.cat([y.sin(), y.cos(), x.sin(), x.cos()], dim=1)


def image_channels_first(image: torch.Tensor) -> torch.Tensor:
    """(B, F, H, W, 3) in [0, 1] -> (B, 3F, H, W), channel 3f + c = frame f's colour c.

    One copy, laid out channels-last (the stems' convolution layout), so the stem does not copy
    again: the input copies were a third of an update's time."""
    b, f, h, w, c = image.shape
    return image.permute(0, 2, 3, 1, 4).reshape(b, h, w, f * c).permute(0, 3, 1, 2)


def tactile_per_sensor(tactile: torch.Tensor, normalise: bool = False) -> list[torch.Tensor]:
    """(B, F, 3S, 32, 32) -> S tensors (B, 3F, 32, 32), each sensor's frames stacked in channels
    (channel 3f + c), channels-last like `image_channels_first`; `normalise` applies
    `normalise_tactile` on that one copy."""
    b, f, c, h, w = tactile.shape
    sensors = c // 3
    per = tactile.reshape(b, f, sensors, 3, h, w).permute(2, 0, 4, 5, 1, 3).contiguous().reshape(sensors, b, h, w, f * 3)
    if normalise:  # in place on the copy; out of place if there was nothing to copy
        shares_input = per.untyped_storage().data_ptr() == tactile.untyped_storage().data_ptr()
        per = normalise_tactile(per) if shares_input else per.add_(TACTILE_SHIFT).div_(TACTILE_SCALE)
    return [per[s].permute(0, 3, 1, 2) for s in range(sensors)]


TACTILE_SHIFT, TACTILE_SCALE = 1.0, 2.0  # the reference's (x - (-1)) / (1 - (-1)) normalisation


def normalise_tactile(t: torch.Tensor) -> torch.Tensor:
    return (t + TACTILE_SHIFT) / TACTILE_SCALE


def patchify(x: torch.Tensor, patch: int) -> torch.Tensor:
    """(B, C, H, W) -> (B, (H/p)*(W/p), p*p*C), row-major patches: the MAE's targets."""
    b, c, h, w = x.shape
    x = x.reshape(b, c, h // patch, patch, w // patch, patch)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(b, (h // patch) * (w // patch), patch * patch * c)


def unpatchify(patches: torch.Tensor, patch: int, channels: int, size: int) -> torch.Tensor:
    b, n, _ = patches.shape
    g = size // patch
    x = patches.reshape(b, g, g, patch, patch, channels).permute(0, 5, 1, 3, 2, 4)
    return x.reshape(b, channels, size, size)


def init_linear(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.xavier_uniform_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


def layer_init(layer: nn.Linear, gain: float = math.sqrt(2), bias: float = 0.0) -> nn.Linear:
    """CleanRL's orthogonal init; gain 0.01 on the policy head keeps the first actions small."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.constant_(layer.bias, bias)
    return layer
