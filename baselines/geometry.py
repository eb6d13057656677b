"""Grids, time axes and voxel geometry for every method, as tensors (the one place for them).

Conventions (``conventions.md``): lengths and times in metres (optical path), relay wall at
z = 0 with normal +z, scan points at pixel centres, image order ``(..., H, W)`` with rows
along y and columns along x. Bin ``k`` covers ``[t_start + k dt, t_start + (k + 1) dt)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


def pixel_centres(side: float, n: int, centre: float = 0.0, *, dtype=torch.float64,
                  device=None) -> torch.Tensor:
    """``(n,)`` pixel-centre coordinates ``centre - side/2 + (i + 1/2) side / n``."""
    return centre - side / 2 + (torch.arange(n, dtype=dtype, device=device) + 0.5) * (side / n)


def wall_grid(width: float, n_w: int, height: float | None = None, n_h: int | None = None, *,
              dtype=torch.float64, device=None) -> torch.Tensor:
    """``(H, W, 3)`` scan grid on the wall z = 0: ``grid[iy, ix] = (x_ix, y_iy, 0)``."""
    height = width if height is None else height
    n_h = n_w if n_h is None else n_h
    xs = pixel_centres(width, n_w, dtype=dtype, device=device)
    ys = pixel_centres(height, n_h, dtype=dtype, device=device)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy, torch.zeros_like(gx)], dim=-1)


def bin_centres(n_bins: int, delta_t: float, t_start: float = 0.0, *, dtype=torch.float64,
                device=None) -> torch.Tensor:
    """``(T,)`` path length at the centre of each bin, ``t_start + (k + 1/2) delta_t``."""
    return t_start + (torch.arange(n_bins, dtype=dtype, device=device) + 0.5) * delta_t


def path_to_bin(path: torch.Tensor, delta_t: float, t_start: float = 0.0) -> torch.Tensor:
    """Index of the bin that contains each path length (``floor``; may be out of range)."""
    return torch.floor((path - t_start) / delta_t).to(torch.int64)


@dataclass(frozen=True)
class VoxelGrid:
    """A separable grid of point voxels at the given centres.

    Attributes
    ----------
    x, y, z : torch.Tensor
        ``(X,)``, ``(Y,)``, ``(Z,)`` voxel-centre coordinates (m). A volume on this grid is
        ``(..., Z, Y, X)``.
    """

    x: torch.Tensor
    y: torch.Tensor
    z: torch.Tensor

    @classmethod
    def regular(cls, x_range: tuple[float, float], y_range: tuple[float, float],
                z_range: tuple[float, float], shape: tuple[int, int, int], *,
                dtype=torch.float64, device=None) -> VoxelGrid:
        """Cells tiling the box, voxels at cell centres; ``shape = (Z, Y, X)``."""
        nz, ny, nx = shape

        def axis(lo, hi, n):
            return pixel_centres(hi - lo, n, (lo + hi) / 2, dtype=dtype, device=device)

        return cls(axis(*x_range, nx), axis(*y_range, ny), axis(*z_range, nz))

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(Z, Y, X)``."""
        return (self.z.numel(), self.y.numel(), self.x.numel())

    @property
    def n_voxels(self) -> int:
        z, y, x = self.shape
        return z * y * x

    def points(self) -> torch.Tensor:
        """``(Z, Y, X, 3)`` voxel centres."""
        gz, gy, gx = torch.meshgrid(self.z, self.y, self.x, indexing="ij")
        return torch.stack([gx, gy, gz], dim=-1)

    def to(self, device=None, dtype=None) -> VoxelGrid:
        return VoxelGrid(*(a.to(device=device, dtype=dtype) for a in (self.x, self.y, self.z)))
