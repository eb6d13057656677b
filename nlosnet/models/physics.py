"""Physics-informed models built on the differentiable layers of :mod:`baselines`.

- :class:`LCTNet`: learned 3-D features of the transient -> the light-cone transform
  (:class:`baselines.lct.LCT`, per feature channel) -> depth planes as channels -> a 2-D
  U-Net (the learned feature embedding of Chen et al., ACM TOG 39(6), 2020).
- :class:`UnrolledLCT`: ``K`` iterations that alternate a data-consistency gradient step
  with the light-cone forward model and its exact adjoint (``LCT.A``, ``LCT.A_adjoint``) and a
  small learned regulariser on the volume (depth planes as channels), then a 2-D U-Net.
"""

from __future__ import annotations

import torch
from torch import nn

from nlosnet.models.geometry import ModelGeometry
from nlosnet.models.normalise import normalise_counts
from nlosnet.models.unet import MapsHead, UNet2D


def _scan(g: ModelGeometry):
    from baselines.geometry import Scan

    return Scan.confocal_wall(g.wall_size, g.n_points, g.n_bins, g.delta_t, g.t_start)


def _planes(g: ModelGeometry, n: int) -> torch.Tensor:
    from baselines.methods import plane_centres

    return plane_centres((g.z_min, g.z_max), n)


class LCTNet(nn.Module):
    """Learned features -> LCT -> 2-D U-Net.

    ``forward(tau (B, T, H, W)) -> (B, 3, H, W)``.
    """

    family = "physics"

    def __init__(self, geometry: ModelGeometry, features: int = 2, planes: int = 32,
                 base: int = 16, levels: int = 3, snr: float = 10.0):
        super().__init__()
        from baselines.lct import LCT

        self.geometry, self.features = geometry, int(features)
        # learned temporal features per scan point (3-D kernels of extent 1 across the wall:
        # lateral mixing is the LCT's job, and full 3x3 kernels cost 9x more here)
        self.embed = nn.Sequential(nn.Conv3d(1, 4, (9, 1, 1), padding=(4, 0, 0)), nn.SiLU(),
                                   nn.Conv3d(4, features, (9, 1, 1), padding=(4, 0, 0)))
        self.lct = LCT(_scan(geometry), (geometry.z_min, geometry.z_max),
                       z=_planes(geometry, planes), snr=snr, oversample=1.0)
        self.net = UNet2D(features * planes + 2, 3, base, levels)
        self.head = MapsHead(geometry.z_min, geometry.z_max)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        b, t, h, w = tau.shape
        x = normalise_counts(tau)
        f = self.embed(x[:, None])  # (B, F, T, H, W)
        vol = self.lct(f.reshape(b * self.features, t, h, w))  # (B F, Z, H, W)
        vol = vol.reshape(b, -1, h, w)
        scale = vol.flatten(1).abs().amax(1).clamp_min(1e-12).view(b, 1, 1, 1)
        vol = vol / scale
        raw = self.lct(x)  # the plain LCT of the normalised data, as two summary maps
        raw = raw / raw.flatten(1).abs().amax(1).clamp_min(1e-12).view(b, 1, 1, 1)
        summary = torch.stack([raw.amax(1), raw.mean(1)], 1)
        return self.head(self.net(torch.cat([vol, summary], 1)))


class UnrolledLCT(nn.Module):
    """Unrolled proximal-gradient reconstruction with the light-cone model.

    ``x_{k+1} = x_k - eta_k A^T (A x_k - y) + R_k(x_k)``, ``y`` the transient's window scaled
    to a unit mean, ``x_0 = A^T y``; ``R_k`` a two-layer convolution over depth planes as
    channels. ``forward(tau (B, T, H, W)) -> (B, 3, H, W)``.
    """

    family = "unrolled"

    def __init__(self, geometry: ModelGeometry, iterations: int = 2, planes: int = 32,
                 base: int = 16, levels: int = 3):
        super().__init__()
        from baselines.lct import LCT

        self.geometry = geometry
        self.lct = LCT(_scan(geometry), (geometry.z_min, geometry.z_max),
                       z=_planes(geometry, planes), method="bp", oversample=1.0)
        self.eta = nn.Parameter(torch.full((iterations,), 0.5))
        self.reg = nn.ModuleList([nn.Sequential(nn.Conv2d(planes, planes, 3, padding=1),
                                                nn.SiLU(),
                                                nn.Conv2d(planes, planes, 3, padding=1))
                                  for _ in range(iterations)])
        self.net = UNet2D(planes, 3, base, levels)
        self.head = MapsHead(geometry.z_min, geometry.z_max)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        b = tau.shape[0]
        y = tau[:, self.lct.k0:self.lct.k1].clamp_min(0)
        y = y / y.flatten(1).mean(1).clamp_min(1e-12).view(b, 1, 1, 1)
        x = self.lct.A_adjoint(y)
        norm = x.flatten(1).abs().amax(1).clamp_min(1e-12).view(b, 1, 1, 1)
        x, y = x / norm, y / norm  # the same scale for both sides of A x = y
        for eta, reg in zip(self.eta, self.reg, strict=True):
            x = x - eta * self.lct.A_adjoint(self.lct.A(x) - y)
            x = x + reg(x)
        return self.head(self.net(x))
