"""The capture geometry a model was trained for, and the check that refuses other captures."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nlosnet.errors import CaptureError


@dataclass(frozen=True)
class ModelGeometry:
    """Confocal wall region, scan grid and time axis a model expects.

    Attributes
    ----------
    wall_size : float
        Side of the square scanned wall region (m), centred at the origin.
    n_points : int
        Scan points per side (``H = W``).
    n_bins : int
        ``T``.
    delta_t, t_start : float
        Bin width and start (m of path).
    z_min, z_max : float
        Depth range of the outputs (m).
    kind : str
        Capture kind (``'confocal'``).
    """

    wall_size: float = 1.0
    n_points: int = 32
    n_bins: int = 256
    delta_t: float = 0.01
    t_start: float = 0.0
    z_min: float = 0.3
    z_max: float = 1.2
    kind: str = "confocal"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelGeometry:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})

    def check(self, capture, source=None) -> None:
        """Raise a :class:`CaptureError` naming what differs when ``capture`` (a
        :class:`~nlosnet.capture.Capture`) does not have this geometry."""
        src = source or getattr(capture, "source", None)
        if capture.kind != self.kind:
            raise CaptureError(f"this model takes {self.kind} captures, got {capture.kind}",
                               file=src, field="kind")
        want_shape = (self.n_bins, self.n_points, self.n_points)
        if tuple(capture.transient.shape) != want_shape:
            raise CaptureError(f"this model takes (T, H, W) = {want_shape}, got "
                               f"{tuple(capture.transient.shape)}; resample the capture "
                               f"(Capture.bin_time / crop_time) or use a matching model",
                               file=src, field="transient")
        for name, want, got in (("delta_t", self.delta_t, capture.delta_t),
                                ("t_start", self.t_start, capture.t_start)):
            if abs(want - got) > 1e-6 * max(1.0, abs(want)):
                raise CaptureError(f"this model takes {name} = {want:g} m, got {got:g} m",
                                   file=src, field=name)
        from nlosnet.grids import wall_grid

        want = wall_grid(self.wall_size, self.n_points)
        grid = np.asarray(capture.sensor_grid_xyz)
        err = float(np.abs(grid - want).max()) if grid.shape == want.shape else float("inf")
        if err > 1e-3 * self.wall_size / self.n_points:
            raise CaptureError(f"this model takes a {self.wall_size:g} m wall region scanned "
                               f"at {self.n_points}x{self.n_points} pixel centres; the "
                               f"capture's grid differs by up to {err:.3g} m",
                               file=src, field="sensor_grid_xyz")
