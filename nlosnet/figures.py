"""Figures of reconstructions (matplotlib, imported lazily; written atomically).

:func:`maps_figure` draws the depth, albedo and mask maps of a model (no volume).
:func:`reconstruction_figure` draws three panels: the front view (maximum over depth, the
wall seen from the hidden side's opposite, x to the right and y up), the top view (maximum
over y: x to the right, depth up) and the depth map (colour = depth, brightness = albedo,
pixels off the mask dimmed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nlosnet.io.atomic import atomic_path


def save_figure(fig, path, title: str = "", dpi: int = 110, run: dict | None = None) -> Path:
    """Title, write atomically as PNG, close; returns the path. ``run`` (a
    :func:`nlosnet.io.outputs.run_record`) is stored in the PNG's ``nlosnet-run`` text chunk,
    so a later command can tell its own figure from another run's."""
    import json

    import matplotlib.pyplot as plt

    from nlosnet.io.outputs import PNG_RUN_KEY

    if title:
        fig.suptitle(title)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png",
                    metadata={PNG_RUN_KEY: json.dumps(run)} if run else None)
    plt.close(fig)
    return path


def _extent_xy(grid: np.ndarray) -> list[float]:
    xs, ys = grid[0, :, 0], grid[:, 0, 1]
    dx = (xs[-1] - xs[0]) / max(1, len(xs) - 1) if len(xs) > 1 else 1.0
    dy = (ys[-1] - ys[0]) / max(1, len(ys) - 1) if len(ys) > 1 else 1.0
    return [xs[0] - dx / 2, xs[-1] + dx / 2, ys[0] - dy / 2, ys[-1] + dy / 2]


def reconstruction_figure(path, volume: np.ndarray, z: np.ndarray, depth: np.ndarray,
                          albedo: np.ndarray, mask: np.ndarray, sensor_grid: np.ndarray, *,
                          title: str = "", dpi: int = 110, run: dict | None = None) -> Path:
    """Write a PNG of a reconstruction.

    Parameters
    ----------
    path : path-like
        Output ``.png``.
    volume : numpy.ndarray
        ``(Z, H, W)`` on the sensor grid.
    z : numpy.ndarray
        ``(Z,)`` depths (m).
    depth, albedo, mask : numpy.ndarray
        ``(H, W)`` maps.
    sensor_grid : numpy.ndarray
        ``(H, W, 3)`` wall positions of the map pixels (m).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    vol = np.abs(np.asarray(volume, np.float64))
    peak = vol.max() if vol.size and vol.max() > 0 else 1.0
    front = vol.max(axis=0) / peak
    top = vol.max(axis=1) / peak  # (Z, W)
    ext = _extent_xy(np.asarray(sensor_grid))
    z = np.asarray(z, np.float64)
    dz = (z[-1] - z[0]) / max(1, len(z) - 1) if len(z) > 1 else 0.01
    fig, axes = plt.subplots(1, 3, figsize=(12.5, 4.4), constrained_layout=True)
    ax = axes[0]
    im = ax.imshow(front, origin="lower", extent=ext, cmap="inferno", vmin=0, vmax=1)
    ax.set(title="front: max over depth", xlabel="x (m)", ylabel="y (m)")
    fig.colorbar(im, ax=ax, shrink=0.8, label="relative intensity")
    ax = axes[1]
    im = ax.imshow(top, origin="lower", aspect="auto", cmap="inferno", vmin=0, vmax=1,
                   extent=[ext[0], ext[1], z[0] - dz / 2, z[-1] + dz / 2])
    ax.set(title="top: max over y", xlabel="x (m)", ylabel="depth z (m)")
    fig.colorbar(im, ax=ax, shrink=0.8, label="relative intensity")
    ax = axes[2]
    norm = Normalize(vmin=float(z[0]), vmax=float(z[-1]))
    rgba = plt.get_cmap("viridis")(norm(np.asarray(depth, np.float64)))
    a = np.clip(np.asarray(albedo, np.float64), 0, 1)
    shade = np.where(np.asarray(mask, bool), 0.35 + 0.65 * a, 0.12)
    rgba[..., :3] *= shade[..., None]
    ax.imshow(rgba, origin="lower", extent=ext)
    ax.set(title="depth (brightness = albedo, dim = off mask)", xlabel="x (m)",
           ylabel="y (m)")
    sm = plt.cm.ScalarMappable(norm=norm, cmap="viridis")
    fig.colorbar(sm, ax=ax, shrink=0.8, label="depth z (m)")
    return save_figure(fig, path, title, dpi, run)


def maps_figure(path, depth: np.ndarray, albedo: np.ndarray, mask: np.ndarray,
                sensor_grid: np.ndarray, z_range: tuple[float, float], *, title: str = "",
                dpi: int = 110, run: dict | None = None) -> Path:
    """Write a PNG of three maps: depth (dim off the mask), albedo and the mask.

    For reconstructions without a volume (the learned models). ``depth``, ``albedo``,
    ``mask``: ``(H, W)``; ``sensor_grid``: ``(H, W, 3)`` (m); ``z_range``: the depth colour
    scale (m).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    ext = _extent_xy(np.asarray(sensor_grid))
    m = np.asarray(mask, bool)
    fig, axes = plt.subplots(1, 3, figsize=(12.5, 4.2), constrained_layout=True)
    norm = Normalize(vmin=float(z_range[0]), vmax=float(z_range[1]))
    rgba = plt.get_cmap("viridis")(norm(np.asarray(depth, np.float64)))
    rgba[..., :3] *= np.where(m, 1.0, 0.2)[..., None]
    axes[0].imshow(rgba, origin="lower", extent=ext)
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="viridis"), ax=axes[0], shrink=0.8,
                 label="depth z (m)")
    im = axes[1].imshow(np.asarray(albedo, np.float64), origin="lower", extent=ext,
                        cmap="gray", vmin=0, vmax=1)
    fig.colorbar(im, ax=axes[1], shrink=0.8, label="albedo")
    axes[2].imshow(m, origin="lower", extent=ext, cmap="gray", vmin=0, vmax=1)
    for ax, t in zip(axes, ("depth (dim = off mask)", "albedo", "mask"), strict=True):
        ax.set(title=t, xlabel="x (m)", ylabel="y (m)")
    return save_figure(fig, path, title, dpi, run)


def figure_of_reconstruction(path, rec, *, title: str = "", run: dict | None = None
                             ) -> Path:
    """The figure of a :class:`~nlosnet.result.Reconstruction`: :func:`reconstruction_figure`
    when it holds its volume, else :func:`maps_figure`, on its wall positions
    (``sensor_grid``); one without them is drawn on a grid of unit spacing centred on the
    wall's origin."""
    depth, albedo, mask = rec.depth, rec.albedo, rec.mask
    h, w = depth.shape
    grid = rec.sensor_grid
    if grid is None or grid.shape != (h, w, 3):
        grid = np.zeros((h, w, 3))
        grid[..., 0], grid[..., 1] = np.meshgrid(np.arange(w) - (w - 1) / 2,
                                                 np.arange(h) - (h - 1) / 2)
    if rec.volume is not None and rec.z is not None and rec.volume.shape[1:] == depth.shape:
        return reconstruction_figure(path, rec.volume, rec.z, depth, albedo, mask,
                                     grid, title=title, run=run)
    zr = (float(depth[mask].min()), float(depth[mask].max())) if mask.any() else (0.0, 1.0)
    if zr[1] <= zr[0]:
        zr = (zr[0], zr[0] + 1e-3)
    return maps_figure(path, depth, albedo, mask, grid, zr, title=title, run=run)
