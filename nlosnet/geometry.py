"""The geometry of a regular capture: one type for the default capture, the built-in scene,
data generation and the geometry a model was trained for (numpy only).

A :class:`CaptureGeometry` is a square wall region centred at the origin scanned at
``n_points x n_points`` pixel centres, ``n_bins`` bins of ``delta_t`` from ``t_start`` (m of
path), hidden objects within ``z_min <= z <= z_max``, and for a single-laser capture the laser
spot. :data:`DEFAULT_GEOMETRY` is the default configuration (``docs/concepts.md``,
"Defaults"): confocal, a 1 m wall region, 32 x 32 points, 256 bins of 1 cm, ``t_start = 0``,
objects within z in [0.3, 1.2] m. :meth:`CaptureGeometry.template` makes a
:class:`~nlosnet.capture.Capture` of it and :meth:`Capture.to_scan` the
:class:`baselines.geometry.Scan` every operator and method takes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nlosnet.errors import CaptureError
from nlosnet.grids import wall_grid


@dataclass(frozen=True)
class CaptureGeometry:
    """A regular capture's geometry.

    Attributes
    ----------
    kind : {'confocal', 'single_laser'}
    wall_size : float
        Side of the square scanned wall region (m), centred at the origin.
    n_points : int
        Scan points per side (``H = W``).
    n_bins : int
        ``T``.
    delta_t, t_start : float
        Bin width and start (m of path).
    z_min, z_max : float
        Depth range of the hidden volume (and of a model's outputs), m.
    laser_spot : (float, float)
        Wall position (x, y) of a single-laser capture's laser.

    Examples
    --------
    >>> g = CaptureGeometry(n_points=16, n_bins=128, delta_t=0.02)
    >>> cap = g.template()
    >>> cap.transient.shape, cap.kind
    ((128, 16, 16), 'confocal')
    >>> g.check(cap)  # the same geometry: no error
    >>> CaptureGeometry.from_dict(g.to_dict()) == g
    True
    """

    wall_size: float = 1.0
    n_points: int = 32
    n_bins: int = 256
    delta_t: float = 0.01
    t_start: float = 0.0
    z_min: float = 0.3
    z_max: float = 1.2
    kind: str = "confocal"
    laser_spot: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if self.kind not in ("confocal", "single_laser"):
            raise ValueError(f"kind: expected 'confocal' or 'single_laser', got {self.kind!r}")

    def to_dict(self) -> dict:
        """As a plain dict (``laser_spot`` only for a single-laser geometry, so a confocal
        model's sidecar and checkpoint keep their keys)."""
        d = asdict(self)
        if self.kind == "confocal":
            d.pop("laser_spot")
        else:
            d["laser_spot"] = list(self.laser_spot)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CaptureGeometry:
        """From :meth:`to_dict`'s dict (unknown keys ignored)."""
        kw = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        if "laser_spot" in kw:
            kw["laser_spot"] = tuple(kw["laser_spot"])
        return cls(**kw)

    @property
    def volume_bounds(self) -> np.ndarray:
        """``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` of the hidden volume (m)."""
        half = self.wall_size / 2
        return np.array([[-half, -half, self.z_min], [half, half, self.z_max]])

    def template(self, transient=None):
        """A :class:`~nlosnet.capture.Capture` with this geometry (zero transient unless one
        is given)."""
        from nlosnet.capture import Capture

        if transient is None:
            transient = np.zeros((self.n_bins, self.n_points, self.n_points), np.float32)
        laser = None
        if self.kind == "single_laser":
            laser = np.array([[[self.laser_spot[0], self.laser_spot[1], 0.0]]])
        return Capture(transient=transient, kind=self.kind, laser_grid_xyz=laser,
                       sensor_grid_xyz=wall_grid(self.wall_size, self.n_points),
                       delta_t=self.delta_t, t_start=self.t_start,
                       volume_bounds=self.volume_bounds)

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
        want = wall_grid(self.wall_size, self.n_points)
        grid = np.asarray(capture.sensor_grid_xyz)
        err = float(np.abs(grid - want).max()) if grid.shape == want.shape else float("inf")
        if err > 1e-3 * self.wall_size / self.n_points:
            raise CaptureError(f"this model takes a {self.wall_size:g} m wall region scanned "
                               f"at {self.n_points}x{self.n_points} pixel centres; the "
                               f"capture's grid differs by up to {err:.3g} m",
                               file=src, field="sensor_grid_xyz")


#: The default configuration (``docs/concepts.md``, "Defaults").
DEFAULT_GEOMETRY = CaptureGeometry()
