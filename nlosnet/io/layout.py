"""The one place where foreign layouts become the in-memory conventions.

Every reader hands its arrays here in y-tal's layout (``H (T, Sx, Sy)`` or
``(T, Lx, Ly, Sx, Sy)``, grids ``(Sx, Sy, 3)``), and :func:`capture_from_ytal_layout`

1. removes the device legs (device -> first wall spot and last wall spot -> device) from the
   times when the file includes them (:func:`remove_device_legs`);
2. transposes to image order ``(T, H, W)``, grids ``(H, W, 3)``;
3. moves the geometry into the wall frame (relay wall at z = 0, normal +z) with a rigid
   transform when it is not already there (:func:`wall_frame_transform`);
4. flips or transposes the grid axes so that x increases along W and y along H.

Steps 1, 3 and 4 are the identity for data already in our conventions, so such data keeps
its transient bit-identical.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from nlosnet.capture import Capture
from nlosnet.errors import CaptureError

log = logging.getLogger(__name__)


def remove_device_legs(transient: np.ndarray, legs: np.ndarray, delta_t: float) -> np.ndarray:
    """Shift each trace earlier by its device-leg path length, conserving counts.

    A bin's counts are taken as spread evenly over the bin; shifted by ``s = leg / delta_t``
    bins, they are split between the two bins they land on (``1 - frac(s)`` and
    ``frac(s)``). Counts that would land before bin 0 or after the last bin are dropped.

    Parameters
    ----------
    transient : numpy.ndarray
        ``(T, ...)`` counts, time first.
    legs : numpy.ndarray
        ``(...)`` path length (m) to remove from each trace (>= 0).
    delta_t : float
        Bin width (m).

    Returns
    -------
    numpy.ndarray
        ``(T, ...)`` floating array (float64 for integer input, else the input's dtype).
    """
    T = transient.shape[0]
    spatial = transient.shape[1:]
    legs = np.broadcast_to(np.asarray(legs, dtype=np.float64), spatial)
    out_dtype = transient.dtype if np.issubdtype(transient.dtype, np.floating) else np.float64
    flat = transient.reshape(T, -1).astype(out_dtype, copy=False)
    s = legs.reshape(-1) / delta_t
    n = np.floor(s).astype(np.int64)
    f = (s - n).astype(out_dtype)
    j = np.arange(T)[:, None]
    out = np.zeros_like(flat)
    for offset, weight in ((0, 1 - f), (1, f)):
        src = j + n[None, :] + offset
        ok = (src >= 0) & (src < T)
        vals = np.take_along_axis(flat, np.clip(src, 0, T - 1), axis=0)
        out += np.where(ok, vals, 0) * weight[None, :]
    return out.reshape(transient.shape)


def wall_frame_transform(grid: np.ndarray, normals: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """The rigid transform ``x -> R x + t`` that puts the relay wall at z = 0 with normal +z.

    ``R`` is the smallest rotation taking the mean wall normal to +z; ``t`` only moves along
    z (the wall's in-plane coordinates are kept).

    Parameters
    ----------
    grid, normals : numpy.ndarray
        ``(..., 3)`` wall spots and their normals.

    Returns
    -------
    tuple of numpy.ndarray or None
        ``(R (3, 3), t (3,))``, or ``None`` when the wall is already in place.
    """
    n = normals.reshape(-1, 3).mean(0)
    norm = np.linalg.norm(n)
    if norm < 1e-9:
        raise CaptureError("wall normals cancel out; cannot orient the relay wall",
                           field="sensor_grid_normals")
    n = n / norm
    z = np.array([0.0, 0.0, 1.0])
    if np.allclose(n, z, atol=1e-9) and np.allclose(grid[..., 2], 0.0, atol=1e-9):
        return None
    v = np.cross(n, z)
    c = float(n @ z)
    if np.linalg.norm(v) < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + vx + vx @ vx / (1 + c)
    rotated = grid.reshape(-1, 3) @ R.T
    t = np.array([0.0, 0.0, -rotated[:, 2].mean()])
    return R, t


def _apply(R, t, pts):
    return None if pts is None else pts @ R.T + t


def _orient(grid: np.ndarray) -> tuple[bool, bool, bool]:
    """(transpose, flip rows, flip columns) that make x grow along W and y along H."""
    h, w = grid.shape[:2]
    transpose = False
    if w > 1:
        d = grid[0, -1] - grid[0, 0]
        transpose = abs(d[1]) > abs(d[0])
    elif h > 1:
        d = grid[-1, 0] - grid[0, 0]
        transpose = abs(d[0]) > abs(d[1])
    g = grid.transpose(1, 0, 2) if transpose else grid
    h, w = g.shape[:2]
    flip_w = w > 1 and g[0, -1, 0] < g[0, 0, 0]
    flip_h = h > 1 and g[-1, 0, 1] < g[0, 0, 1]
    return transpose, flip_h, flip_w


def _reorient_axes(arr: np.ndarray, ax_h: int, ax_w: int, plan) -> np.ndarray:
    transpose, flip_h, flip_w = plan
    if transpose:
        arr = np.swapaxes(arr, ax_h, ax_w)
    if flip_h:
        arr = np.flip(arr, axis=ax_h)
    if flip_w:
        arr = np.flip(arr, axis=ax_w)
    return arr


def check_sensor_grid(H: np.ndarray, grid: np.ndarray, source=None) -> None:
    """Raise unless ``grid`` is ``(Sx, Sy, 3)`` matching the last two axes of ``H``."""
    if grid.ndim != 3 or grid.shape[-1] != 3 or tuple(grid.shape[:2]) != tuple(H.shape[-2:]):
        raise CaptureError(f"expected (Sx, Sy, 3) = {(*H.shape[-2:], 3)} to match H "
                           f"{H.shape}, got {grid.shape}", file=source, field="sensor_grid_xyz")


def capture_from_ytal_layout(
    H: np.ndarray,
    *,
    kind: str,
    sensor_grid_xyz: np.ndarray,
    delta_t: float,
    t_start: float,
    laser_grid_xyz: np.ndarray | None = None,
    sensor_grid_normals: np.ndarray | None = None,
    laser_grid_normals: np.ndarray | None = None,
    sensor_xyz: np.ndarray | None = None,
    laser_xyz: np.ndarray | None = None,
    legs_included: bool = False,
    volume_bounds: np.ndarray | None = None,
    metadata: dict | None = None,
    source=None,
) -> Capture:
    """Build a :class:`Capture` from arrays in y-tal's layout (see the module docstring).

    Parameters
    ----------
    H : numpy.ndarray
        ``(T, Sx, Sy)`` (confocal, single laser) or ``(T, Lx, Ly, Sx, Sy)`` (exhaustive).
    kind : str
        Capture kind.
    sensor_grid_xyz, laser_grid_xyz : numpy.ndarray
        ``(Sx, Sy, 3)`` and ``(Lx, Ly, 3)`` wall spots in the file's frame.
    sensor_grid_normals, laser_grid_normals : numpy.ndarray, optional
        Same shapes; default +z.
    sensor_xyz, laser_xyz : numpy.ndarray, optional
        Device positions; required when ``legs_included``.
    legs_included : bool
        Whether the times include the device legs (y-tal's
        ``t_accounts_first_and_last_bounces``).
    volume_bounds : numpy.ndarray, optional
        ``(2, 3)`` hidden-volume bounds in the file's frame.
    metadata : dict, optional
        Extra metadata; what this function did is added under ``'layout'``.
    source : path-like, optional
        The file (for error messages).

    Returns
    -------
    Capture
    """
    metadata = dict(metadata or {})
    metadata.pop("layout", None)  # describes *this* load only, never an earlier one
    w = _checked_arrays(H, kind, sensor_grid_xyz, laser_grid_xyz, sensor_grid_normals,
                        laser_grid_normals, source)
    w.sensor_xyz, w.laser_xyz, w.volume_bounds = sensor_xyz, laser_xyz, volume_bounds
    if legs_included:
        _remove_legs(w, delta_t, source)
    _to_image_order(w)
    _to_wall_frame(w, source)
    _orient_axes(w)
    if w.notes:
        metadata["layout"] = w.notes
    return Capture(
        transient=np.ascontiguousarray(w.transient), kind=kind,
        sensor_grid_xyz=np.ascontiguousarray(w.sg), delta_t=delta_t, t_start=t_start,
        laser_grid_xyz=np.ascontiguousarray(w.lg),
        sensor_grid_normals=None if w.sn is None else np.ascontiguousarray(w.sn),
        laser_grid_normals=None if w.ln is None else np.ascontiguousarray(w.ln),
        sensor_xyz=w.sensor_xyz, laser_xyz=w.laser_xyz, volume_bounds=w.volume_bounds,
        metadata=metadata, source=None if source is None else str(source),
    )


@dataclass
class _Layout:
    """A capture's arrays on their way from the file's layout to the package's: the
    transient, sensor and laser grids with their normals, the devices and the hidden
    volume, and what was done (``notes``, recorded as ``metadata['layout']``)."""

    kind: str
    transient: np.ndarray
    sg: np.ndarray
    sn: np.ndarray | None
    lg: np.ndarray
    ln: np.ndarray | None
    sensor_xyz: np.ndarray | None = None
    laser_xyz: np.ndarray | None = None
    volume_bounds: np.ndarray | None = None
    notes: dict = field(default_factory=dict)

    @property
    def exhaustive(self) -> bool:
        return self.kind == "exhaustive"


def _checked_arrays(H, kind, sensor_grid_xyz, laser_grid_xyz, sensor_grid_normals,
                    laser_grid_normals, source) -> _Layout:
    """Step 0: the arrays as float64, their shapes checked against ``H`` (a confocal
    capture's laser grid is its sensor grid)."""
    sg = np.asarray(sensor_grid_xyz, dtype=np.float64)
    want = 5 if kind == "exhaustive" else 3
    if H.ndim != want:
        raise CaptureError(f"a {kind} H must have {want} dimensions, got shape {H.shape}",
                           file=source, field="H")
    check_sensor_grid(H, sg, source)
    sn = None if sensor_grid_normals is None else np.asarray(sensor_grid_normals, np.float64)
    if kind == "confocal":
        lg, ln = sg, sn
    else:
        if laser_grid_xyz is None:
            raise CaptureError("missing", file=source, field="laser_grid_xyz")
        lg = np.asarray(laser_grid_xyz, dtype=np.float64)
        if lg.ndim == 2:
            lg = lg.reshape(1, -1, 3) if lg.shape[-1] == 3 else lg
        if lg.ndim != 3 or lg.shape[-1] != 3:
            raise CaptureError(f"expected (Lx, Ly, 3), got {lg.shape}", file=source,
                               field="laser_grid_xyz")
        if kind == "exhaustive" and tuple(lg.shape[:2]) != tuple(H.shape[1:3]):
            raise CaptureError(f"expected (Lx, Ly, 3) = {(*H.shape[1:3], 3)} to match H "
                               f"{H.shape}, got {lg.shape}", file=source,
                               field="laser_grid_xyz")
        ln = None if laser_grid_normals is None else np.asarray(laser_grid_normals, np.float64)
        if ln is not None:
            ln = ln.reshape(lg.shape)
    for name, arr in (("sensor_grid_normals", sn), ("laser_grid_normals", ln)):
        ref = sg if name.startswith("sensor") else lg
        if arr is not None and arr.shape != ref.shape:
            raise CaptureError(f"expected shape {ref.shape}, got {arr.shape}", file=source,
                               field=name)
    return _Layout(kind, H, sg, sn, lg, ln)


def _remove_legs(w: _Layout, delta_t: float, source) -> None:
    """Step 1: subtract the device legs (device -> wall spot) from the times."""
    if w.sensor_xyz is None or w.laser_xyz is None:
        raise CaptureError("times include the device legs but the device positions "
                           "(laser_xyz, sensor_xyz) are missing", file=source,
                           field="laser_xyz")
    lx = np.asarray(w.laser_xyz, np.float64).reshape(3)
    sx = np.asarray(w.sensor_xyz, np.float64).reshape(3)
    leg_s = np.linalg.norm(w.sg - sx, axis=-1)  # (Sx, Sy)
    leg_l = np.linalg.norm(w.lg - lx, axis=-1)  # (Sx, Sy) confocal, (1, 1) or (Lx, Ly)
    if w.exhaustive:
        legs = leg_l[:, :, None, None] + leg_s[None, None]
    else:
        legs = leg_l + leg_s if w.kind == "confocal" else leg_l.reshape(()) + leg_s
    w.transient = remove_device_legs(w.transient, legs, delta_t)
    w.notes["device_legs_removed_m"] = [float(legs.min()), float(legs.max())]
    log.info("removed device legs of %.4f-%.4f m from the times", legs.min(), legs.max())


def _to_image_order(w: _Layout) -> None:
    """Step 2: ``(T, Sx, Sy) -> (T, Sy, Sx) = (T, H, W)``; grids ``(Sx, Sy, 3) -> (Sy, Sx,
    3)`` (and the laser axes of an exhaustive capture likewise)."""
    w.transient = np.swapaxes(w.transient, -1, -2)
    if w.exhaustive:
        w.transient = np.swapaxes(w.transient, 1, 2)
    w.sg, w.lg = w.sg.transpose(1, 0, 2), w.lg.transpose(1, 0, 2)
    w.sn = None if w.sn is None else w.sn.transpose(1, 0, 2)
    w.ln = None if w.ln is None else w.ln.transpose(1, 0, 2)


def _to_wall_frame(w: _Layout, source) -> None:
    """Step 3: move everything to the wall frame (wall on z = 0, normal +z) when the grid
    is not already there: from the normals, or a plane fit without them."""
    if w.sn is not None:
        tf = wall_frame_transform(w.sg, w.sn)
    else:
        tf = None if np.allclose(w.sg[..., 2], 0.0, atol=1e-9) else _fit_frame(w.sg, source)
    if tf is None:
        return
    R, t = tf
    w.sg, w.lg = _apply(R, t, w.sg), _apply(R, t, w.lg)
    w.sn = None if w.sn is None else w.sn @ R.T
    w.ln = None if w.ln is None else w.ln @ R.T
    if w.sensor_xyz is not None:
        w.sensor_xyz = _apply(R, t, np.asarray(w.sensor_xyz, np.float64))
    if w.laser_xyz is not None:
        w.laser_xyz = _apply(R, t, np.asarray(w.laser_xyz, np.float64))
    if w.volume_bounds is not None:
        vb = np.asarray(w.volume_bounds, np.float64)
        corners = np.array([[vb[i, 0], vb[j, 1], vb[k, 2]] for i in (0, 1) for j in (0, 1)
                            for k in (0, 1)])
        c = _apply(R, t, corners)
        w.volume_bounds = np.stack([c.min(0), c.max(0)])
    w.notes["wall_frame"] = {"rotation": R.tolist(), "translation": t.tolist()}


def _orient_axes(w: _Layout) -> None:
    """Step 4: transpose / flip so that x grows along W and y along H (the sensor axes,
    and an exhaustive capture's laser axes)."""
    plan = _orient(w.sg)
    if any(plan):
        w.transient = _reorient_axes(w.transient, -2, -1, plan)
        w.sg = _reorient_axes(w.sg, 0, 1, plan)
        w.sn = None if w.sn is None else _reorient_axes(w.sn, 0, 1, plan)
        if w.kind == "confocal":
            w.lg, w.ln = w.sg, w.sn
        w.notes["sensor_axes"] = dict(zip(("transposed", "flipped_h", "flipped_w"),
                                          map(bool, plan), strict=True))
    if w.exhaustive:
        lplan = _orient(w.lg)
        if any(lplan):
            w.transient = _reorient_axes(w.transient, 1, 2, lplan)
            w.lg = _reorient_axes(w.lg, 0, 1, lplan)
            w.ln = None if w.ln is None else _reorient_axes(w.ln, 0, 1, lplan)
            w.notes["laser_axes"] = dict(zip(("transposed", "flipped_h", "flipped_w"),
                                             map(bool, lplan), strict=True))


def _fit_frame(grid: np.ndarray, source) -> tuple[np.ndarray, np.ndarray]:
    """Wall frame from a plane fit when a file gives no normals (normal towards +z side)."""
    pts = grid.reshape(-1, 3)
    centred = pts - pts.mean(0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    if s.size < 3 or s[1] < 1e-12:
        raise CaptureError("the wall grid is degenerate (all points on a line); cannot "
                           "orient the relay wall without normals", file=source,
                           field="sensor_grid_xyz")
    n = vt[-1]
    if n[np.argmax(np.abs(n))] < 0:
        n = -n
    tf = wall_frame_transform(grid, np.broadcast_to(n, grid.shape))
    return tf if tf is not None else (np.eye(3), np.zeros(3))
