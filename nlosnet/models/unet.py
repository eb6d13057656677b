"""A small 2-D U-Net and the transient U-Net (time treated as channels).

Ronneberger, Fischer, Brox, MICCAI 2015 (U-Net); the output head follows conventions.md:
``(B, 3, H, W)`` = depth (m, in the model's depth range), albedo in [0, 1], foreground logit.
"""

from __future__ import annotations

import torch
from torch import nn

from nlosnet.models.geometry import ModelGeometry
from nlosnet.models.normalise import normalise_counts


def block(cin: int, cout: int) -> nn.Sequential:
    g = 8 if cout % 8 == 0 else 1
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.GroupNorm(g, cout), nn.SiLU(),
                         nn.Conv2d(cout, cout, 3, padding=1), nn.GroupNorm(g, cout), nn.SiLU())


class UNet2D(nn.Module):
    """``(B, C_in, H, W) -> (B, C_out, H, W)``; ``levels`` poolings (H, W divisible by
    ``2**levels``)."""

    def __init__(self, cin: int, cout: int = 3, base: int = 32, levels: int = 3):
        super().__init__()
        chs = [base * 2 ** i for i in range(levels + 1)]
        self.down = nn.ModuleList([block(cin, chs[0])] +
                                  [block(chs[i], chs[i + 1]) for i in range(levels)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(chs[i + 1], chs[i], 2, stride=2)
                                 for i in reversed(range(levels))])
        self.merge = nn.ModuleList([block(2 * chs[i], chs[i]) for i in reversed(range(levels))])
        self.out = nn.Conv2d(chs[0], cout, 1)
        self.pool = nn.MaxPool2d(2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, blk in enumerate(self.down):
            x = blk(x if i == 0 else self.pool(x))
            skips.append(x)
        x = skips.pop()
        for up, merge in zip(self.up, self.merge, strict=True):
            x = merge(torch.cat([up(x), skips.pop()], 1))
        return self.out(x)


class MapsHead(nn.Module):
    """Raw ``(B, 3, H, W)`` -> depth in ``[z_min, z_max]``, albedo in [0, 1], mask logit."""

    def __init__(self, z_min: float, z_max: float):
        super().__init__()
        self.z_min, self.z_max = float(z_min), float(z_max)

    def forward(self, raw: torch.Tensor) -> torch.Tensor:
        depth = self.z_min + (self.z_max - self.z_min) * torch.sigmoid(raw[:, 0:1])
        albedo = torch.sigmoid(raw[:, 1:2])
        return torch.cat([depth, albedo, raw[:, 2:3]], 1)


class TransientUNet(nn.Module):
    """U-Net on the normalised transient with time as channels (a 1x1 convolution compresses
    the ``T`` bins to ``base * 2`` channels first).

    ``forward(tau (B, T, H, W)) -> (B, 3, H, W)``: depth (m), albedo, foreground logit.
    """

    family = "unet"

    def __init__(self, geometry: ModelGeometry, base: int = 16, levels: int = 3):
        super().__init__()
        self.geometry = geometry
        t = geometry.n_bins
        self.squeeze = nn.Sequential(nn.Conv2d(t, base * 2, 1), nn.SiLU())
        self.net = UNet2D(base * 2, 3, base, levels)
        self.head = MapsHead(geometry.z_min, geometry.z_max)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        return self.head(self.net(self.squeeze(normalise_counts(tau))))
