"""Scan-grid helpers in numpy (the file side; :mod:`baselines.geometry` is the tensor side).

Scan points are pixel centres: a wall of side ``L`` with ``N`` points per side has
``x_i = -L/2 + (i + 1/2) L / N`` (docs/concepts.md).
"""

from __future__ import annotations

import numpy as np

C_LIGHT = 299_792_458.0
"""Speed of light in m/s, used to convert seconds to optical path length."""


def pixel_centres(side: float, n: int, centre: float = 0.0) -> np.ndarray:
    """Pixel-centre coordinates ``(n,)`` of ``n`` points over a segment of length ``side``."""
    return centre - side / 2 + (np.arange(n) + 0.5) * (side / n)


def wall_grid(
    width: float, n_w: int, height: float | None = None, n_h: int | None = None
) -> np.ndarray:
    """A planar scan grid on the relay wall z = 0, image-ordered.

    Parameters
    ----------
    width, height : float
        Side lengths (m) along x and y (``height`` defaults to ``width``).
    n_w, n_h : int
        Points along x (columns, W) and y (rows, H); ``n_h`` defaults to ``n_w``.

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` float64, ``grid[iy, ix] = (x_ix, y_iy, 0)``.
    """
    height = width if height is None else height
    n_h = n_w if n_h is None else n_h
    xs = pixel_centres(width, n_w)
    ys = pixel_centres(height, n_h)
    grid = np.zeros((n_h, n_w, 3), dtype=np.float64)
    grid[..., 0] = xs[None, :]
    grid[..., 1] = ys[:, None]
    return grid


def plus_z_normals(shape: tuple[int, ...]) -> np.ndarray:
    """Normals ``(*shape, 3)`` all equal to +z (the relay wall's normal)."""
    n = np.zeros((*shape, 3), dtype=np.float64)
    n[..., 2] = 1.0
    return n
