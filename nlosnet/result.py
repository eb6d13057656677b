"""The one result type: a reconstruction's maps on the capture's own grid (numpy only).

Every way of reconstructing a capture returns a :class:`Reconstruction`: a classical method
(:func:`nlosnet.reconstruct.reconstruct_capture`), a model (:func:`nlosnet.infer.
infer_capture`, in memory) and a reconstruction file read back (:meth:`Reconstruction.read`).
``nlosnet eval`` scores them, the figures draw them and :meth:`Reconstruction.write` writes
them (the file layout is in ``docs/concepts.md``, "Maps, ground truth and files").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Reconstruction:
    """Maps ``(H, W)`` on a capture's sensor grid, and optionally the volume.

    Attributes
    ----------
    method : str
        What made it: a method of :mod:`baselines.registry`, or ``'onnx:MODEL'`` /
        ``'torch:MODEL'`` for a model.
    depth, albedo : numpy.ndarray
        ``(H, W)`` float32: depth (m) and albedo (peak 1 for the classical methods).
    mask : numpy.ndarray
        ``(H, W)`` bool: where an object was found.
    runtime_s : float
        Wall time from the capture in memory to the maps (no file I/O); NaN when unknown.
    volume : numpy.ndarray, optional
        ``(Z, H, W)`` float32 on the sensor grid (classical methods).
    z : numpy.ndarray, optional
        ``(Z,)`` depths of the volume's planes (m).
    metadata : dict
        What was done (depth range, gating, options, fitting steps, the run record).
    sensor_grid : numpy.ndarray, optional
        ``(H, W, 3)`` wall positions of the maps' pixels.
    path : pathlib.Path, optional
        The file it was read from or written to.

    Examples
    --------
    >>> import numpy as np
    >>> r = Reconstruction("lct", np.full((2, 2), 0.5, np.float32), np.ones((2, 2), np.float32),
    ...                    np.array([[True, False], [False, False]]), runtime_s=0.01)
    >>> r.shape, r.finite()
    ((2, 2), True)
    >>> int(r.repeated(2, (4, 4)).mask.sum())  # a 2 x 2 block per value
    4
    """

    method: str
    depth: np.ndarray
    albedo: np.ndarray
    mask: np.ndarray
    runtime_s: float = float("nan")
    volume: np.ndarray | None = None
    z: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    sensor_grid: np.ndarray | None = None
    path: Path | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.depth.shape)

    def finite(self) -> bool:
        """Whether the depth and albedo maps hold no NaN or Inf."""
        return bool(np.isfinite(self.depth).all() and np.isfinite(self.albedo).all())

    def repeated(self, f: int, shape: tuple[int, int]) -> Reconstruction:
        """The maps of ``f x f`` scan-point blocks back on a ``shape`` grid
        (:func:`repeat_back`); the volume is left out."""
        if f == 1 and self.shape == tuple(shape):
            return self
        return Reconstruction(self.method, repeat_back(self.depth, f, shape),
                              repeat_back(self.albedo, f, shape),
                              repeat_back(self.mask, f, shape), self.runtime_s,
                              metadata=dict(self.metadata))

    def write(self, path, *, with_volume: bool = True, extra: dict | None = None):
        """Write as a reconstruction file (:func:`nlosnet.io.recon.write_reconstruction`,
        atomic); ``extra`` is merged into the metadata."""
        from nlosnet.io.recon import write_reconstruction

        meta = {**self.metadata, **(extra or {})}
        keep = with_volume and self.volume is not None
        return Path(write_reconstruction(
            path, self.depth, self.mask, self.albedo, method=self.method,
            runtime_s=self.runtime_s, volume=self.volume if keep else None,
            volume_z=self.z if keep else None, metadata=meta, sensor_grid=self.sensor_grid))

    @classmethod
    def read(cls, path) -> Reconstruction:
        """Read a reconstruction file (checked: shapes, NaN/Inf, missing fields)."""
        from nlosnet.io.recon import read_reconstruction

        return read_reconstruction(path)


def repeat_back(a: np.ndarray, f: int, shape: tuple[int, int]) -> np.ndarray:
    """A map of ``f x f`` scan-point blocks back on a capture's ``shape`` grid: each value
    repeated ``f`` times along both axes, a trailing partial block padded with edge values."""
    if f == 1 and a.shape == tuple(shape):
        return a
    r = np.repeat(np.repeat(a, f, axis=0), f, axis=1)[: shape[0], : shape[1]]
    ph, pw = shape[0] - r.shape[0], shape[1] - r.shape[1]
    if ph or pw:
        r = np.pad(r, ((0, ph), (0, pw)), mode="edge")
    return r
