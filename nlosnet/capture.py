"""The capture data model: one type for confocal, single-laser and exhaustive transients.

Units and axes follow ``docs/concepts.md``: lengths in metres, time as optical path length in
metres (``delta_t`` is the bin width, ``t_start`` the path length at the start of bin 0, bin
``k`` covers ``[t_start + k delta_t, t_start + (k + 1) delta_t)``), the relay wall is the
plane z = 0 with normal +z, and the times in memory are those of the hidden part of the
path only (wall spot -> hidden scene -> wall spot).

In memory every image-like array is image-ordered, rows ``H`` along y (increasing) and
columns ``W`` along x (increasing):

=============  ==========================  ===============================
kind           ``transient``               ``laser_grid_xyz``
=============  ==========================  ===============================
confocal       ``(T, H, W)``               ``(H, W, 3)`` (= sensor grid)
single_laser   ``(T, H, W)``               ``(1, 1, 3)``
exhaustive     ``(T, Lh, Lw, H, W)``       ``(Lh, Lw, 3)``
=============  ==========================  ===============================

``sensor_grid_xyz`` is ``(H, W, 3)``: ``sensor_grid_xyz[iy, ix]`` is the wall spot seen by
pixel ``(iy, ix)``. ``laser_xyz`` and ``sensor_xyz`` are the *device* positions (as in y-tal),
not wall spots. This module imports numpy only; :meth:`Capture.to_tensor` imports torch.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from baselines.registry import KINDS  # the one definition (torch-free)
from nlosnet.errors import CaptureError
from nlosnet.grids import C_LIGHT, plus_z_normals

log = logging.getLogger(__name__)

_COUNT_DTYPES = (np.floating, np.integer, np.bool_)


def _as_float_array(value, name: str, source) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CaptureError(f"expected a numeric array ({exc})", file=source, field=name) from None
    if not np.all(np.isfinite(arr)):
        raise CaptureError("contains NaN or Inf", file=source, field=name)
    return arr


def _as_scalar(value, name: str, source) -> float:
    arr = np.asarray(value)
    if arr.size != 1:
        raise CaptureError(f"expected a scalar, got shape {arr.shape}", file=source, field=name)
    try:
        out = float(arr.reshape(()))
    except (TypeError, ValueError):
        raise CaptureError(f"expected a number, got {arr.dtype}", file=source, field=name) from None
    if not np.isfinite(out):
        raise CaptureError(f"must be finite, got {out}", file=source, field=name)
    return out


@dataclass(eq=False)
class Capture:
    """A transient capture and its geometry.

    Parameters
    ----------
    transient : numpy.ndarray
        Counts (or a quantity proportional to expected counts): ``(T, H, W)`` for confocal and
        single-laser captures, ``(T, Lh, Lw, H, W)`` for exhaustive ones. Any real dtype; it is
        kept as given (files round-trip bit-identically).
    kind : {'confocal', 'single_laser', 'exhaustive'}
        The capture kind.
    sensor_grid_xyz : numpy.ndarray
        ``(H, W, 3)`` wall spots of the sensor, metres.
    delta_t : float
        Bin width in metres of optical path (> 0).
    t_start : float
        Path length (m) at the start of bin 0, hidden part of the path only.
    laser_grid_xyz : numpy.ndarray, optional
        Laser wall spots: ``(H, W, 3)`` (confocal, defaults to the sensor grid),
        ``(1, 1, 3)`` (single laser) or ``(Lh, Lw, 3)`` (exhaustive).
    sensor_grid_normals, laser_grid_normals : numpy.ndarray, optional
        Unit normals with the shapes of the grids; default +z.
    sensor_xyz, laser_xyz : numpy.ndarray, optional
        ``(3,)`` device positions, when known.
    volume_bounds : numpy.ndarray, optional
        ``(2, 3)`` hidden-volume bounds ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``.
    metadata : dict
        Free-form, JSON-serialisable metadata.
    source : str, optional
        Where the capture came from (used in error messages).

    Raises
    ------
    CaptureError
        If any field is invalid (see :meth:`validate`).
    """

    transient: np.ndarray
    kind: str
    sensor_grid_xyz: np.ndarray
    delta_t: float
    t_start: float = 0.0
    laser_grid_xyz: np.ndarray | None = None
    sensor_grid_normals: np.ndarray | None = None
    laser_grid_normals: np.ndarray | None = None
    sensor_xyz: np.ndarray | None = None
    laser_xyz: np.ndarray | None = None
    volume_bounds: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self):
        src = self.source
        if self.kind not in KINDS:
            raise CaptureError(f"unknown capture kind {self.kind!r}; expected one of {KINDS}",
                               file=src, field="kind")
        self.transient = np.asarray(self.transient)
        self.sensor_grid_xyz = _as_float_array(self.sensor_grid_xyz, "sensor_grid_xyz", src)
        if self.laser_grid_xyz is None:
            if self.kind != "confocal":
                raise CaptureError(f"a {self.kind} capture needs a laser grid",
                                   file=src, field="laser_grid_xyz")
            self.laser_grid_xyz = self.sensor_grid_xyz.copy()
        else:
            self.laser_grid_xyz = _as_float_array(self.laser_grid_xyz, "laser_grid_xyz", src)
        if self.sensor_grid_normals is None:
            self.sensor_grid_normals = plus_z_normals(self.sensor_grid_xyz.shape[:-1])
        else:
            self.sensor_grid_normals = _as_float_array(
                self.sensor_grid_normals, "sensor_grid_normals", src)
        if self.laser_grid_normals is None:
            if self.kind == "confocal":
                self.laser_grid_normals = self.sensor_grid_normals.copy()
            else:
                self.laser_grid_normals = plus_z_normals(self.laser_grid_xyz.shape[:-1])
        else:
            self.laser_grid_normals = _as_float_array(
                self.laser_grid_normals, "laser_grid_normals", src)
        for name in ("sensor_xyz", "laser_xyz"):
            value = getattr(self, name)
            if value is not None:
                arr = _as_float_array(value, name, src).reshape(-1)
                if arr.shape != (3,):
                    raise CaptureError(f"expected 3 coordinates, got {arr.size}",
                                       file=src, field=name)
                setattr(self, name, arr)
        if self.volume_bounds is not None:
            self.volume_bounds = _as_float_array(self.volume_bounds, "volume_bounds", src)
        self.delta_t = _as_scalar(self.delta_t, "delta_t", src)
        self.t_start = _as_scalar(self.t_start, "t_start", src)
        self.metadata = dict(self.metadata or {})
        self.validate()

    # ------------------------------------------------------------------ validation
    def validate(self) -> Capture:
        """Check shapes, values and geometry; raise :class:`CaptureError` naming the field.

        Checks: known kind; transient rank and shape consistent with the grids; real dtype;
        no NaN/Inf; no negative counts; non-empty time axis; ``delta_t > 0``; grids ``(..., 3)``
        and finite; normals of unit length; volume bounds ``(2, 3)`` with min < max.

        Returns
        -------
        Capture
            ``self``, for chaining.
        """
        src, tr = self.source, self.transient
        if not any(np.issubdtype(tr.dtype, t) for t in _COUNT_DTYPES):
            raise CaptureError(f"expected real-valued counts, got dtype {tr.dtype}",
                               file=src, field="transient")
        want_ndim = 5 if self.kind == "exhaustive" else 3
        if tr.ndim != want_ndim:
            layout = "(T, Lh, Lw, H, W)" if want_ndim == 5 else "(T, H, W)"
            raise CaptureError(f"a {self.kind} transient must be {layout}, got shape {tr.shape}",
                               file=src, field="transient")
        if tr.shape[0] < 1 or tr.size == 0:
            raise CaptureError(f"empty transient, shape {tr.shape}", file=src, field="transient")
        sg = self.sensor_grid_xyz
        if sg.ndim != 3 or sg.shape[-1] != 3:
            raise CaptureError(f"expected (H, W, 3), got {sg.shape}", file=src,
                               field="sensor_grid_xyz")
        if tuple(tr.shape[-2:]) != tuple(sg.shape[:2]):
            raise CaptureError(
                f"sensor grid {sg.shape[:2]} does not match the transient's (H, W) = "
                f"{tuple(tr.shape[-2:])}", file=src, field="sensor_grid_xyz")
        lg = self.laser_grid_xyz
        if lg.ndim != 3 or lg.shape[-1] != 3:
            raise CaptureError(f"expected (Lh, Lw, 3), got {lg.shape}", file=src,
                               field="laser_grid_xyz")
        if self.kind == "confocal" and lg.shape != sg.shape:
            raise CaptureError(f"a confocal laser grid must match the sensor grid {sg.shape}, "
                               f"got {lg.shape}", file=src, field="laser_grid_xyz")
        if self.kind == "single_laser" and lg.shape != (1, 1, 3):
            raise CaptureError(f"a single-laser grid must be (1, 1, 3), got {lg.shape}",
                               file=src, field="laser_grid_xyz")
        if self.kind == "exhaustive" and tuple(tr.shape[1:3]) != tuple(lg.shape[:2]):
            raise CaptureError(
                f"laser grid {lg.shape[:2]} does not match the transient's (Lh, Lw) = "
                f"{tuple(tr.shape[1:3])}", file=src, field="laser_grid_xyz")
        for name, grid in (("sensor_grid_normals", sg), ("laser_grid_normals", lg)):
            normals = getattr(self, name)
            if normals.shape != grid.shape:
                raise CaptureError(f"expected shape {grid.shape}, got {normals.shape}",
                                   file=src, field=name)
            if not np.allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-3):
                raise CaptureError("normals must have unit length", file=src, field=name)
        if not self.delta_t > 0:
            raise CaptureError(f"bin width must be > 0 m, got {self.delta_t}", file=src,
                               field="delta_t")
        if self.volume_bounds is not None:
            vb = self.volume_bounds
            if vb.shape != (2, 3) or not np.all(vb[0] < vb[1]):
                raise CaptureError(f"expected [[xmin, ymin, zmin], [xmax, ymax, zmax]] with "
                                   f"min < max, got {vb.tolist()}", file=src,
                                   field="volume_bounds")
        if np.issubdtype(tr.dtype, np.floating):
            finite = np.isfinite(tr)
            if not finite.all():
                n_bad = int(tr.size - np.count_nonzero(finite))
                raise CaptureError(f"{n_bad} values are NaN or Inf", file=src, field="transient")
        if not np.issubdtype(tr.dtype, np.unsignedinteger) and tr.dtype != np.bool_:
            n_neg = int(np.count_nonzero(tr < 0))
            if n_neg:
                raise CaptureError(f"{n_neg} negative counts (min {tr.min()}); counts must be "
                                   f">= 0", file=src, field="transient")
        return self

    # ------------------------------------------------------------------ properties
    @property
    def n_bins(self) -> int:
        """Number of time bins ``T``."""
        return int(self.transient.shape[0])

    @property
    def grid_shape(self) -> tuple[int, int]:
        """Sensor grid shape ``(H, W)``."""
        return tuple(int(s) for s in self.sensor_grid_xyz.shape[:2])

    @property
    def t_end(self) -> float:
        """Path length (m) at the end of the last bin."""
        return self.t_start + self.n_bins * self.delta_t

    @property
    def bin_centres(self) -> np.ndarray:
        """``(T,)`` path length at the centre of each bin, ``t_start + (k + 1/2) delta_t``."""
        return self.t_start + (np.arange(self.n_bins) + 0.5) * self.delta_t

    @property
    def total_counts(self) -> float:
        """Sum of the transient."""
        return float(self.transient.sum(dtype=np.float64))

    def wall_extent(self) -> np.ndarray:
        """``(2, 3)`` bounding box of all laser and sensor wall spots."""
        pts = np.concatenate([self.sensor_grid_xyz.reshape(-1, 3),
                              self.laser_grid_xyz.reshape(-1, 3)])
        return np.stack([pts.min(0), pts.max(0)])

    def summary(self) -> dict[str, Any]:
        """A JSON-serialisable summary (what ``nlosnet info`` prints)."""
        ext = self.wall_extent()
        out = {
            "kind": self.kind,
            "shape": list(self.transient.shape),
            "dtype": str(self.transient.dtype),
            "n_bins": self.n_bins,
            "delta_t_m": self.delta_t,
            "delta_t_ps": self.delta_t / C_LIGHT * 1e12,
            "time_window_m": [self.t_start, self.t_end],
            "wall_extent_m": {"x": [ext[0, 0], ext[1, 0]], "y": [ext[0, 1], ext[1, 1]],
                              "z": [ext[0, 2], ext[1, 2]]},
            "total_counts": self.total_counts,
            "volume_bounds_m": None if self.volume_bounds is None else
            self.volume_bounds.tolist(),
        }
        if self.kind == "confocal":
            out["depth_window_m"] = [self.t_start / 2, self.t_end / 2]
        return out

    # ------------------------------------------------------------------ conversions
    def replace(self, **changes) -> Capture:
        """A copy with some fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_scan(self):
        """The :class:`baselines.geometry.Scan` of this capture: the geometry every operator
        and method takes (imports torch)."""
        import torch

        from baselines.geometry import Scan

        lg = None if self.kind == "confocal" else torch.as_tensor(self.laser_grid_xyz,
                                                                   dtype=torch.float64)
        return Scan(self.kind, torch.as_tensor(self.sensor_grid_xyz, dtype=torch.float64),
                    self.delta_t, self.t_start, self.n_bins, lg)

    def to_tensor(self, device=None, dtype=None, batch: bool = False):
        """The transient as a torch tensor (imports torch).

        Parameters
        ----------
        device : torch.device or str, optional
            Target device (default CPU).
        dtype : torch.dtype, optional
            Target floating dtype (default ``torch.float32``).
        batch : bool
            Prepend a batch axis of size 1: ``(1, T, H, W)`` (or ``(1, T, Lh, Lw, H, W)``).

        Returns
        -------
        torch.Tensor
            ``(T, H, W)`` (or ``(T, Lh, Lw, H, W)``), with a leading batch axis if ``batch``.
        """
        import torch

        dtype = torch.float32 if dtype is None else dtype
        arr = self.transient
        if np.issubdtype(arr.dtype, np.unsignedinteger) and arr.dtype != np.uint8:
            arr = arr.astype(np.float64)  # torch has no general unsigned types
        t = torch.as_tensor(np.ascontiguousarray(arr)).to(device=device, dtype=dtype)
        return t.unsqueeze(0) if batch else t

    # ------------------------------------------------------------------ time operations
    def crop_time(self, path_min: float | None = None, path_max: float | None = None) -> Capture:
        """Keep the bins that overlap the path-length window ``[path_min, path_max)``.

        Parameters
        ----------
        path_min, path_max : float, optional
            Window in metres of (hidden) optical path; ``None`` leaves that side open.

        Returns
        -------
        Capture
            The cropped capture; ``t_start`` moves to the first kept bin.
        """
        lo = 0 if path_min is None else int(np.floor((path_min - self.t_start) / self.delta_t))
        hi = self.n_bins if path_max is None else int(
            np.ceil((path_max - self.t_start) / self.delta_t))
        lo, hi = max(lo, 0), min(hi, self.n_bins)
        if hi <= lo:
            raise CaptureError(
                f"window [{path_min}, {path_max}) m lies outside the capture's time window "
                f"[{self.t_start}, {self.t_end}) m", file=self.source, field="transient")
        return self.replace(transient=self.transient[lo:hi],
                            t_start=self.t_start + lo * self.delta_t)

    def crop_bins(self, k0: int, k1: int) -> Capture:
        """Keep bins ``[k0, k1)``, counted in bins: no round trip through metres, where
        ``floor((t_start + k dt - t_start) / dt)`` is not always ``k`` and a window would
        lose or gain a bin.

        Returns
        -------
        Capture
            ``k1 - k0`` bins; ``t_start`` moves to ``t_start + k0 * delta_t``.
        """
        k0, k1 = int(k0), int(k1)
        if not 0 <= k0 < k1 <= self.n_bins:
            raise CaptureError(f"bins [{k0}, {k1}) are not a window of the capture's "
                               f"{self.n_bins} bins", file=self.source, field="transient")
        return self.replace(transient=self.transient[k0:k1],
                            t_start=self.t_start + k0 * self.delta_t)

    def bin_time(self, factor: int) -> Capture:
        """Sum groups of ``factor`` consecutive bins (a trailing partial group is dropped).

        Returns
        -------
        Capture
            ``T // factor`` bins of width ``factor * delta_t``; counts are summed.
        """
        factor = _check_factor(factor, "factor", self.source)
        t_new = self.n_bins // factor
        if t_new == 0:
            raise CaptureError(f"cannot bin {self.n_bins} bins by {factor}", file=self.source,
                               field="transient")
        if t_new * factor != self.n_bins:
            log.warning("bin_time: dropping %d trailing bins (%d is not a multiple of %d)",
                        self.n_bins - t_new * factor, self.n_bins, factor)
        tr = self.transient[: t_new * factor]
        tr = tr.reshape(t_new, factor, *tr.shape[1:]).sum(axis=1, dtype=_sum_dtype(tr.dtype))
        return self.replace(transient=tr, delta_t=self.delta_t * factor)

    # ------------------------------------------------------------------ space operations
    def bin_space(self, factor: int, laser_factor: int | None = None) -> Capture:
        """Bin scan points in ``factor x factor`` blocks: counts summed, positions averaged.

        Parameters
        ----------
        factor : int
            Block size on the sensor grid (a trailing partial block is dropped).
        laser_factor : int, optional
            Block size on the laser grid of an exhaustive capture (default ``factor``). A
            confocal capture's laser grid follows the sensor grid; a single laser is kept.

        Returns
        -------
        Capture
            The binned capture (normals are averaged and renormalised).
        """
        factor = _check_factor(factor, "factor", self.source)
        sdt = _sum_dtype(self.transient.dtype)
        tr = _block_sum(self.transient, factor, axes=(-2, -1), dtype=sdt)
        sg = _block_mean(self.sensor_grid_xyz, factor)
        sn = _normalise(_block_mean(self.sensor_grid_normals, factor))
        lg, ln = self.laser_grid_xyz, self.laser_grid_normals
        if self.kind == "confocal":
            lg, ln = sg.copy(), sn.copy()
        elif self.kind == "exhaustive":
            lf = factor if laser_factor is None else _check_factor(
                laser_factor, "laser_factor", self.source)
            tr = _block_sum(tr, lf, axes=(1, 2), dtype=sdt)
            lg, ln = _block_mean(lg, lf), _normalise(_block_mean(ln, lf))
        return self.replace(transient=tr, sensor_grid_xyz=sg, sensor_grid_normals=sn,
                            laser_grid_xyz=lg, laser_grid_normals=ln)


# ---------------------------------------------------------------------- helpers
def _check_factor(factor, name, source) -> int:
    if int(factor) != factor or factor < 1:
        raise CaptureError(f"expected a positive integer, got {factor!r}", file=source, field=name)
    return int(factor)


def _sum_dtype(dtype: np.dtype):
    if np.issubdtype(dtype, np.floating):
        return dtype
    return np.float64 if dtype == np.bool_ else np.int64


def _block_sum(arr: np.ndarray, f: int, axes: tuple[int, int], dtype) -> np.ndarray:
    a0, a1 = (ax % arr.ndim for ax in axes)
    n0, n1 = arr.shape[a0] // f, arr.shape[a1] // f
    if n0 == 0 or n1 == 0:
        raise CaptureError(f"cannot bin a {arr.shape[a0]}x{arr.shape[a1]} grid by {f}",
                           field="transient")
    if (n0 * f, n1 * f) != (arr.shape[a0], arr.shape[a1]):
        log.warning("bin_space: dropping trailing rows/columns (%dx%d not a multiple of %d)",
                    arr.shape[a0], arr.shape[a1], f)
    sl = [slice(None)] * arr.ndim
    sl[a0], sl[a1] = slice(0, n0 * f), slice(0, n1 * f)
    arr = arr[tuple(sl)]
    shape = list(arr.shape)
    shape[a1:a1 + 1] = [n1, f]
    shape[a0:a0 + 1] = [n0, f]
    return arr.reshape(shape).sum(axis=(a0 + 1, a1 + 2), dtype=dtype)


def _block_mean(grid: np.ndarray, f: int) -> np.ndarray:
    return _block_sum(grid, f, axes=(0, 1), dtype=np.float64) / (f * f)


def _normalise(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)
