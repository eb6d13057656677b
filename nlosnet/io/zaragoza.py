"""Reader for the Zaragoza NLOS dataset HDF5 format (Galindo et al. 2019).

``data`` holds colour and bounce axes besides time and space, in one of two orders (as h5py
reads them; the same two y-tal accepts):

- confocal ``(colors, T, bounces, Sy, Sx)`` or ``(Sx, Sy, bounces, T, colors)``;
- exhaustive ``(colors, T, bounces, Sy, Sx, Ly, Lx)`` or ``(Ly, Lx, Sy, Sx, bounces, T,
  colors)``.

The order is told from ``cameraGridPoints``/``laserGridPoints`` where present, else from
which end carries the colour axis. Colours and bounces are summed. Grids come as
``(3, Ny, Nx)`` or ``(Nx, Ny, 3)``. Times include the device legs (``t0`` with
``cameraPosition``/``laserPosition``), which are removed on load; the geometry is moved into
the wall frame (z = 0, normal +z) by :mod:`nlosnet.io.layout`.
"""

from __future__ import annotations

import numpy as np

from nlosnet.capture import Capture
from nlosnet.errors import CaptureError
from nlosnet.io.h5util import open_h5, read_array, read_scalar
from nlosnet.io.layout import capture_from_ytal_layout


def _xy3(arr, path, name, expect: tuple[int, int] | None = None, prefer: str = "3yx"):
    """A grid field as ``(Nx, Ny, 3)``; files store ``(3, Ny, Nx)`` or ``(Nx, Ny, 3)``.

    Where both readings fit (e.g. a 3 x 3 grid), ``prefer`` (the camera grid's layout) wins.
    """
    if arr is None:
        return None
    if arr.size == 3:
        return arr.reshape(1, 1, 3)
    if arr.ndim == 2 and 3 in arr.shape:  # a list of points: one row of a grid
        arr = arr.T if arr.shape[0] == 3 and arr.shape[1] != 3 else arr
        arr = arr.reshape(1, -1, 3)
        return arr.reshape(*expect, 3) if expect is not None and \
            arr.shape[1] == expect[0] * expect[1] else arr
    if arr.ndim == 3:
        if expect is not None:
            nx, ny = expect
            fits = {"xy3": arr.shape == (nx, ny, 3), "3yx": arr.shape == (3, ny, nx)}
            if fits[prefer]:
                return arr if prefer == "xy3" else np.transpose(arr)
            if fits["xy3"]:
                return arr
            if fits["3yx"]:
                return np.transpose(arr)
            raise CaptureError(f"expected (3, {ny}, {nx}) or ({nx}, {ny}, 3) to match 'data', "
                               f"got {arr.shape}", file=path, field=name)
        if arr.shape[0] == 3 and arr.shape[-1] != 3:
            return np.transpose(arr)
        if arr.shape[-1] == 3:
            return arr
    raise CaptureError(f"expected (3, Ny, Nx) or (Nx, Ny, 3), got {arr.shape}", file=path,
                       field=name)


def _to_ytal(data: np.ndarray, confocal: bool, cam_pts, path) -> np.ndarray:
    """``data`` -> y-tal ``(T, Sx, Sy)`` or ``(T, Lx, Ly, Sx, Sy)`` (colours, bounces summed)."""
    if confocal and data.ndim != 5:
        raise CaptureError(f"a confocal 'data' must be 5-D (colors, T, bounces, Sy, Sx), got "
                           f"shape {data.shape}", file=path, field="data")
    if not confocal and data.ndim != 7:
        raise CaptureError(f"a non-confocal 'data' must be 7-D (colors, T, bounces, Sy, Sx, "
                           f"Ly, Lx), got shape {data.shape}", file=path, field="data")
    first = None
    if cam_pts is not None and cam_pts.size == 2:
        nx, ny = (int(v) for v in cam_pts.reshape(2))
        if confocal:
            if tuple(data.shape[3:]) == (ny, nx):
                first = "colors"
            elif tuple(data.shape[:2]) == (nx, ny):
                first = "space"
        else:
            if tuple(data.shape[3:5]) == (ny, nx):
                first = "colors"
            elif tuple(data.shape[2:4]) == (ny, nx):
                first = "space"
    if first is None:
        first = "colors" if data.shape[0] <= 3 and data.shape[-1] > 3 else (
            "space" if data.shape[-1] <= 3 else None)
    if first is None:
        raise CaptureError(f"cannot tell the axis order of shape {data.shape}", file=path,
                           field="data")
    work = data.astype(np.float64) if not np.issubdtype(data.dtype, np.floating) else data
    if confocal:
        if first == "colors":  # (c, T, b, Sy, Sx) -> (T, Sx, Sy)
            out = work.sum(axis=(0, 2)).transpose(0, 2, 1)
        else:  # (Sx, Sy, b, T, c) -> (T, Sx, Sy)
            out = work.sum(axis=(2, 4)).transpose(2, 0, 1)
    else:
        if first == "colors":  # (c, T, b, Sy, Sx, Ly, Lx) -> (T, Lx, Ly, Sx, Sy)
            out = work.sum(axis=(0, 2)).transpose(0, 4, 3, 2, 1)
        else:  # (Ly, Lx, Sy, Sx, b, T, c) -> (T, Lx, Ly, Sx, Sy)
            out = work.sum(axis=(4, 6)).transpose(4, 1, 0, 3, 2)
    return np.ascontiguousarray(out)


def read_zaragoza(path) -> Capture:
    """Read a Zaragoza NLOS dataset HDF5 file.

    Parameters
    ----------
    path : path-like
        The ``.hdf5`` file.

    Returns
    -------
    Capture
        Confocal, single-laser (one laser point) or exhaustive.
    """
    with open_h5(path) as h5:
        data = read_array(h5, "data", path, ndim=(5, 7))
        conf_arr = read_array(h5, "isConfocal", path, required=False)
        confocal = bool(conf_arr.reshape(-1)[0]) if conf_arr is not None else data.ndim == 5
        cam_pts = read_array(h5, "cameraGridPoints", path, required=False, dtype=np.float64)
        H = _to_ytal(data, confocal, cam_pts, path)
        s_exp = tuple(H.shape[-2:])
        l_exp = None if confocal else tuple(H.shape[1:3])
        grids, prefer = {}, "3yx"
        for name, exp, req in (("cameraGridPositions", s_exp, True),
                               ("cameraGridNormals", s_exp, False),
                               ("laserGridPositions", l_exp, False),
                               ("laserGridNormals", l_exp, False)):
            arr = read_array(h5, name, path, required=req, dtype=np.float64)
            if name == "cameraGridPositions" and arr.ndim == 3 and arr.shape[-1] == 3 and \
                    arr.shape[0] != 3:
                prefer = "xy3"
            grids[name] = _xy3(arr, path, name, exp, prefer)
        sg, sn = grids["cameraGridPositions"], grids["cameraGridNormals"]
        lg, ln = grids["laserGridPositions"], grids["laserGridNormals"]
        cam = read_array(h5, "cameraPosition", path, dtype=np.float64)
        las = read_array(h5, "laserPosition", path, dtype=np.float64)
        delta_t = read_scalar(h5, "deltaT", path)
        t0 = read_scalar(h5, "t0", path, required=False, default=0.0)
        vpos = read_array(h5, "hiddenVolumePosition", path, required=False, dtype=np.float64)
        vsize = read_array(h5, "hiddenVolumeSize", path, required=False, dtype=np.float64)
        engine = read_array(h5, "engine", path, required=False)
    if confocal:
        kind = "confocal"
    else:
        if lg is None:
            raise CaptureError("missing (needed for non-confocal data)", file=path,
                               field="laserGridPositions")
        if lg.shape[:2] == (1, 1) and H.shape[1:3] == (1, 1):
            kind, H = "single_laser", H[:, 0, 0]
        else:
            kind = "exhaustive"
    bounds = None
    if vpos is not None and vsize is not None:
        c = vpos.reshape(-1)[:3]
        s = np.broadcast_to(vsize.reshape(-1), (3,)) if vsize.size in (1, 3) else None
        if s is not None and c.size == 3:
            bounds = np.stack([c - s / 2, c + s / 2])
    meta = {"source_format": "zaragoza-hdf5", "bounces_summed": True}
    if engine is not None:
        meta["engine"] = str(engine.reshape(-1)[0])
    return capture_from_ytal_layout(
        H, kind=kind, sensor_grid_xyz=sg, delta_t=delta_t, t_start=t0, laser_grid_xyz=lg,
        sensor_grid_normals=sn, laser_grid_normals=ln, sensor_xyz=cam, laser_xyz=las,
        legs_included=True, volume_bounds=bounds, metadata=meta, source=path,
    )
