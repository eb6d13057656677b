"""Grids, time axes and voxel geometry for every method, as tensors (the one place for them).

Conventions (``docs/concepts.md``): lengths and times in metres (optical path), relay wall at
z = 0 with normal +z, scan points at pixel centres, image order ``(..., H, W)`` with rows
along y and columns along x. Bin ``k`` covers ``[t_start + k dt, t_start + (k + 1) dt)``.
"""

from __future__ import annotations

import contextlib
import contextvars
from dataclasses import dataclass

import torch

from baselines.registry import KINDS

_TIME_CROP = contextvars.ContextVar("baselines_time_crop", default=True)


@contextlib.contextmanager
def time_crop(enabled: bool):
    """Switch the path-window crop of every method built inside the block on or off.

    Methods crop time to the bins their voxels can reach (:meth:`Scan.bin_window`); inside
    ``with time_crop(False):`` they are built on the whole window instead. Results are the
    same (the crop is exact); this exists to measure what the crop saves (``bench/``).
    """
    token = _TIME_CROP.set(bool(enabled))
    try:
        yield
    finally:
        _TIME_CROP.reset(token)


def time_crop_enabled() -> bool:
    """Whether methods built now crop time (see :func:`time_crop`)."""
    return _TIME_CROP.get()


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


# ---------------------------------------------------------------------------- scans


@dataclass(frozen=True)
class RegularAxes:
    """A planar wall grid on z = 0 with ``x_ix = x0 + ix dx`` and ``y_iy = y0 + iy dy``."""

    x0: float
    dx: float
    y0: float
    dy: float
    shape: tuple[int, int]

    @property
    def width(self) -> float:
        """Side along x, ``W dx`` (the grid's points are the pixel centres)."""
        return self.shape[1] * self.dx

    @property
    def height(self) -> float:
        return self.shape[0] * self.dy

    @property
    def centre(self) -> tuple[float, float]:
        return (self.x0 + (self.shape[1] - 1) * self.dx / 2,
                self.y0 + (self.shape[0] - 1) * self.dy / 2)


def regular_axes(grid: torch.Tensor, rtol: float = 1e-4) -> RegularAxes | None:
    """Describe an ``(H, W, 3)`` grid as :class:`RegularAxes`, or ``None`` if it is not one.

    A grid is regular when it lies on z = 0, x varies only along W and y only along H, with
    constant positive spacings (relative tolerance ``rtol`` of the spacing).
    """
    g = torch.as_tensor(grid, dtype=torch.float64)
    if g.ndim != 3 or g.shape[-1] != 3:
        return None
    h, w = g.shape[:2]
    xs, ys = g[0, :, 0], g[:, 0, 1]
    dx = float(xs[1] - xs[0]) if w > 1 else 1.0
    dy = float(ys[1] - ys[0]) if h > 1 else dx
    if w == 1:
        dx = dy
    if not (dx > 0 and dy > 0):
        return None
    tol = rtol * min(dx, dy)
    want_x = xs[0] + torch.arange(w, dtype=torch.float64) * dx
    want_y = ys[0] + torch.arange(h, dtype=torch.float64) * dy
    ok = ((g[..., 0] - want_x[None, :]).abs().max() <= tol
          and (g[..., 1] - want_y[:, None]).abs().max() <= tol
          and g[..., 2].abs().max() <= tol)
    if not ok:
        return None
    return RegularAxes(float(xs[0]), dx, float(ys[0]), dy, (h, w))


@dataclass(frozen=True)
class Scan:
    """Geometry of a capture, as every method needs it (the one place that computes it).

    Parameters
    ----------
    kind : {'confocal', 'single_laser', 'exhaustive'}
    sensor_grid : torch.Tensor
        ``(H, W, 3)`` sensor wall spots (m), float64.
    delta_t : float
        Bin width (m of optical path).
    t_start : float
        Path length at the start of bin 0 (m); times exclude the device legs.
    n_bins : int
        ``T``.
    laser_grid : torch.Tensor, optional
        ``(1, 1, 3)`` or ``(Lh, Lw, 3)`` laser wall spots for non-confocal kinds.
    """

    kind: str
    sensor_grid: torch.Tensor
    delta_t: float
    t_start: float
    n_bins: int
    laser_grid: torch.Tensor | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind: expected one of {KINDS}, got {self.kind!r}")
        sg = torch.as_tensor(self.sensor_grid, dtype=torch.float64)
        if sg.ndim != 3 or sg.shape[-1] != 3:
            raise ValueError(f"sensor_grid: expected (H, W, 3), got {tuple(sg.shape)}")
        if not torch.isfinite(sg).all():
            raise ValueError("sensor_grid: contains NaN or Inf")
        object.__setattr__(self, "sensor_grid", sg)
        if not (self.delta_t > 0) or not torch.isfinite(torch.tensor(self.delta_t)):
            raise ValueError(f"delta_t: bin width must be finite and > 0, got {self.delta_t}")
        if int(self.n_bins) != self.n_bins or self.n_bins < 1:
            raise ValueError(f"n_bins: expected a positive integer, got {self.n_bins}")
        object.__setattr__(self, "n_bins", int(self.n_bins))
        object.__setattr__(self, "delta_t", float(self.delta_t))
        object.__setattr__(self, "t_start", float(self.t_start))
        if self.kind == "confocal":
            object.__setattr__(self, "laser_grid", None)
            return
        if self.laser_grid is None:
            raise ValueError(f"laser_grid: required for a {self.kind} capture")
        lg = torch.as_tensor(self.laser_grid, dtype=torch.float64)
        if lg.ndim != 3 or lg.shape[-1] != 3:
            raise ValueError(f"laser_grid: expected (Lh, Lw, 3), got {tuple(lg.shape)}")
        if self.kind == "single_laser" and lg.shape[:2] != (1, 1):
            raise ValueError(f"laser_grid: a single laser is (1, 1, 3), got {tuple(lg.shape)}")
        if not torch.isfinite(lg).all():
            raise ValueError("laser_grid: contains NaN or Inf")
        object.__setattr__(self, "laser_grid", lg)

    @classmethod
    def confocal_wall(cls, width: float, n: int, n_bins: int, delta_t: float,
                      t_start: float = 0.0) -> Scan:
        """A confocal scan of ``n x n`` pixel centres over a ``width``-sided wall at the origin."""
        return cls("confocal", wall_grid(width, n), delta_t, t_start, n_bins)

    # --------------------------------------------------------------- properties
    @property
    def grid_shape(self) -> tuple[int, int]:
        return tuple(self.sensor_grid.shape[:2])

    @property
    def laser_shape(self) -> tuple[int, ...]:
        return tuple(self.laser_grid.shape[:2]) if self.kind == "exhaustive" else ()

    @property
    def transient_shape(self) -> tuple[int, ...]:
        """Per-item transient shape ``(T, H, W)`` or ``(T, Lh, Lw, H, W)``."""
        return (self.n_bins, *self.laser_shape, *self.grid_shape)

    @property
    def axes(self) -> RegularAxes | None:
        """The sensor grid as :class:`RegularAxes`, or ``None`` when it is irregular."""
        return regular_axes(self.sensor_grid)

    def lasers(self) -> torch.Tensor:
        """``(L, 3)`` laser spots (``(0, 3)`` for confocal)."""
        if self.laser_grid is None:
            return torch.zeros(0, 3, dtype=torch.float64)
        return self.laser_grid.reshape(-1, 3)

    def bin_centres(self, dtype=torch.float64, device=None) -> torch.Tensor:
        return bin_centres(self.n_bins, self.delta_t, self.t_start, dtype=dtype, device=device)

    @property
    def t_end(self) -> float:
        return self.t_start + self.n_bins * self.delta_t

    def check(self, tau: torch.Tensor, name: str = "transient") -> torch.Tensor:
        """Check a batched transient ``(B, *transient_shape)``; returns it (floating)."""
        if not torch.is_tensor(tau):
            raise TypeError(f"{name}: expected a torch.Tensor, got {type(tau).__name__}")
        if not tau.is_floating_point():
            raise TypeError(f"{name}: expected a floating tensor, got {tau.dtype}")
        want = self.transient_shape
        if tau.ndim != len(want) + 1 or tuple(tau.shape[1:]) != want:
            raise ValueError(f"{name}: expected (B, {', '.join(map(str, want))}) for this "
                             f"{self.kind} scan, got {tuple(tau.shape)}")
        return tau

    def crop(self, k0: int, k1: int) -> Scan:
        """The same scan restricted to bins ``[k0, k1)`` (``t_start`` moves with ``k0``)."""
        k0, k1 = max(0, int(k0)), min(self.n_bins, int(k1))
        if not k1 > k0:
            raise ValueError(f"crop: empty bin range [{k0}, {k1}) of {self.n_bins} bins")
        return Scan(self.kind, self.sensor_grid, self.delta_t,
                    self.t_start + k0 * self.delta_t, k1 - k0, self.laser_grid)

    # --------------------------------------------------------------- path windows
    def path_window(self, z_range: tuple[float, float],
                    xy_box: tuple[float, float, float, float] | None = None
                    ) -> tuple[float, float]:
        """Shortest and longest three-bounce path a box of voxels can produce (m).

        The box is ``z in z_range`` and ``(x0, x1, y0, y1) = xy_box`` (default: the wall's
        extent). Lower bound: nearest point of the box to each pair; upper bound: farthest
        corner. Used to crop time before any FFT or back-projection.
        """
        z0, z1 = float(z_range[0]), float(z_range[1])
        s = self.sensor_grid.reshape(-1, 3)
        ls = s if self.kind == "confocal" else self.lasers()
        if xy_box is None:
            pts = torch.cat([s, ls])
            xy_box = (float(pts[:, 0].min()), float(pts[:, 0].max()),
                      float(pts[:, 1].min()), float(pts[:, 1].max()))
        bx0, bx1, by0, by1 = xy_box

        def near(p):
            cx = p[:, 0].clamp(bx0, bx1)
            cy = p[:, 1].clamp(by0, by1)
            cz = torch.full_like(cx, z0)
            return torch.sqrt((p[:, 0] - cx) ** 2 + (p[:, 1] - cy) ** 2 + (p[:, 2] - cz) ** 2)

        def far(p):
            fx = torch.maximum((p[:, 0] - bx0).abs(), (p[:, 0] - bx1).abs())
            fy = torch.maximum((p[:, 1] - by0).abs(), (p[:, 1] - by1).abs())
            fz = torch.maximum((p[:, 2] - z0).abs(), (p[:, 2] - z1).abs())
            return torch.sqrt(fx ** 2 + fy ** 2 + fz ** 2)

        if self.kind == "confocal":
            lo, hi = 2 * near(s).min(), 2 * far(s).max()
        else:
            # a lower bound of min_x |x-l| + |x-s| over the box (never above it): the sum of
            # the nearest distances, or the pair's separation when that is larger
            nl, ns = near(ls), near(s)
            lo = torch.maximum(nl[:, None] + ns[None, :], torch.cdist(ls, s)).min()
            hi = far(ls).max() + far(s).max()
        return float(lo), float(hi)

    def bin_window(self, z_range: tuple[float, float],
                   xy_box: tuple[float, float, float, float] | None = None
                   ) -> tuple[int, int]:
        """``[k0, k1)``: the bins a box of voxels can reach, clipped to ``[0, T)``
        (``[0, T)`` inside :func:`time_crop` ``(False)``)."""
        if not _TIME_CROP.get():
            return 0, self.n_bins
        lo, hi = self.path_window(z_range, xy_box)
        k0 = int(max(0, (lo - self.t_start) // self.delta_t))
        k1 = int(min(self.n_bins, -(-(hi - self.t_start) // self.delta_t)))
        return k0, max(k0 + 1, k1)

    def nearest_depth(self, path_min: float) -> float:
        """The nearest depth a surface can lie at when no return is shorter than ``path_min``.

        A voxel under sensor spot ``s_j`` at depth ``z`` returns no earlier than
        ``min_l sqrt(d_jl^2 + z^2) + z`` (``d_jl``: its lateral distance to laser spot ``l``;
        ``2 z`` for confocal scans). Every voxel of a plane nearer than the returned depth
        would answer before ``path_min``, so a capture whose earliest return is at
        ``path_min`` holds nothing there: with ``D`` the largest such lateral distance, the
        plane ``z = (p^2 - D^2) / (2 p)`` (``p / 2`` for confocal scans); 0 when
        ``p <= D``. Voxels between scan spots answer a fraction of a millimetre later,
        which the caller's margin covers.

        Parameters
        ----------
        path_min : float
            The earliest return's hidden path (m).

        Returns
        -------
        float
            Depth (m), ``>= 0``.
        """
        p = float(path_min)
        if p <= 0:
            return 0.0
        if self.kind == "confocal":
            return p / 2
        s = self.sensor_grid.reshape(-1, 3)[:, :2]
        d = torch.cdist(s, self.lasers()[:, :2]).min(1).values.max()
        d = float(d)
        return max(0.0, (p * p - d * d) / (2 * p)) if p > d else 0.0

    def default_z_range(self, z_near: float | None = None) -> tuple[float, float]:
        """From ``z_near`` (default: what the first bin can reach) to the farthest depth the
        time window reaches straight ahead of the wall (``t_end / 2`` for confocal)."""
        s = self.sensor_grid.reshape(-1, 3)
        if self.kind == "confocal":
            z_far = self.t_end / 2
            z_lo = max(self.t_start, 0.0) / 2
        else:
            ls = self.lasers()
            sep = torch.cdist(ls, s).min()
            z_far = float(torch.sqrt(torch.clamp((self.t_end / 2) ** 2 - (sep / 2) ** 2,
                                                 min=0)))
            z_lo = max(self.t_start, 0.0) / 2
        z0 = max(z_lo, 1e-3) if z_near is None else float(z_near)
        if not z_far > z0:
            raise ValueError(f"time window: the capture's window (t_end = {self.t_end:.4g} m) "
                             f"reaches no depth beyond z_near = {z0:.4g} m")
        return z0, float(z_far)


# ---------------------------------------------------------------------------- planes
def default_depth_planes(z_range: tuple[float, float], delta_t: float) -> int:
    """Planes one bin width apart (``delta_t`` of path is ``delta_t / 2`` of confocal depth,
    so this is half the native depth resolution), between 16 and 128 (the voxel methods'
    cost grows with the number of planes)."""
    return int(min(128, max(16, round((z_range[1] - z_range[0]) / delta_t))))


def plane_centres(z_range: tuple[float, float], n: int) -> torch.Tensor:
    """``(n,)`` centres of ``n`` equal slabs tiling ``z_range`` (float64)."""
    z0, z1 = z_range
    return z0 + (torch.arange(n, dtype=torch.float64) + 0.5) * (z1 - z0) / n


def lateral_voxels(scan: Scan, z: torch.Tensor, xy_upsample: int = 1) -> VoxelGrid:
    """Voxels under the scan on depths ``z``: at the sensor positions, ``xy_upsample``
    times denser along each axis (a regular grid's pixels split; an irregular grid's
    bounding box sampled evenly)."""
    h, w = scan.grid_shape
    f = int(xy_upsample)
    axes = scan.axes
    if axes is not None:
        xs = axes.x0 - axes.dx / 2 + (torch.arange(w * f, dtype=torch.float64) + 0.5) * (
            axes.dx / f)
        ys = axes.y0 - axes.dy / 2 + (torch.arange(h * f, dtype=torch.float64) + 0.5) * (
            axes.dy / f)
        return VoxelGrid(xs, ys, z)
    g = scan.sensor_grid.reshape(-1, 3)
    lo, hi = g.min(0).values, g.max(0).values
    xs = torch.linspace(float(lo[0]), float(hi[0]), w * f, dtype=torch.float64)
    ys = torch.linspace(float(lo[1]), float(hi[1]), h * f, dtype=torch.float64)
    return VoxelGrid(xs, ys, z)


def voxels_for(scan: Scan, z_range: tuple[float, float], depth_planes: int | None = None,
               xy_upsample: int = 1) -> VoxelGrid:
    """The voxels a voxel method reconstructs: :func:`lateral_voxels` on
    ``depth_planes`` planes over ``z_range`` (default :func:`default_depth_planes`)."""
    n = depth_planes or default_depth_planes(z_range, scan.delta_t)
    return lateral_voxels(scan, plane_centres(z_range, n), xy_upsample)
