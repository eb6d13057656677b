"""Reader for y-tal HDF5 captures (``tal render`` output; Royo et al., y-tal).

Fields used: ``H`` with ``H_format`` (1 = ``T_Sx_Sy`` confocal or single laser, 2 =
``T_Lx_Ly_Sx_Sy`` exhaustive), ``sensor_grid_xyz``/``laser_grid_xyz`` ``(Sx, Sy, 3)``,
their ``*_normals``, ``sensor_xyz``/``laser_xyz`` (device positions), ``delta_t``,
``t_start``, ``t_accounts_first_and_last_bounces`` and ``scene_info`` (YAML). When the times
include the device legs they are removed on load (see :mod:`nlosnet.io.layout`).
"""

from __future__ import annotations

import logging

import numpy as np

from nlosnet.capture import Capture
from nlosnet.errors import CaptureError
from nlosnet.io.h5util import open_h5, read_array, read_scalar
from nlosnet.io.layout import capture_from_ytal_layout, check_sensor_grid

log = logging.getLogger(__name__)

H_FORMATS = {1: "T_Sx_Sy", 2: "T_Lx_Ly_Sx_Sy", 3: "T_Si", 4: "T_Li_Si"}


def _read_flag(h5, name, path, default: bool) -> bool:
    arr = read_array(h5, name, path, required=False)
    if arr is None:
        return default
    if arr.size != 1:
        raise CaptureError(f"expected one boolean, got shape {arr.shape}", file=path, field=name)
    return bool(arr.reshape(()))


def _scene_info(h5, path) -> dict:
    arr = read_array(h5, "scene_info", path, required=False)
    if arr is None:
        return {}
    raw = arr.reshape(()).item() if arr.size == 1 else None
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    if not isinstance(raw, str):
        return {}
    try:
        import yaml
    except ImportError:
        return {"raw": raw[:10000]}
    try:
        info = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        log.warning("%s: scene_info is not valid YAML (%s); kept as text", path, exc)
        return {"raw": raw[:10000]}
    return info if isinstance(info, dict) else {"raw": raw[:10000]}


def _volume_bounds(info: dict):
    vol = info.get("volume") if isinstance(info, dict) else None
    if not isinstance(vol, dict):
        return None
    try:
        centre = np.asarray(vol["center"], dtype=np.float64).reshape(3)
        size = np.broadcast_to(np.asarray(vol["size"], dtype=np.float64).reshape(-1), (3,))
    except (KeyError, TypeError, ValueError):
        return None
    return np.stack([centre - size / 2, centre + size / 2])


def _json_safe(obj, depth=0):
    if depth > 8:
        return None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v, depth + 1) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v, depth + 1) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist() if obj.size <= 1000 else f"<array {obj.shape}>"
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, str | int | float | bool) or obj is None:
        return obj
    return str(obj)


def read_ytal(path) -> Capture:
    """Read a y-tal HDF5 capture.

    Parameters
    ----------
    path : path-like
        The ``.hdf5``/``.h5`` file.

    Returns
    -------
    Capture
        Confocal, single-laser or exhaustive, in memory order, times of the hidden path only.
    """
    with open_h5(path) as h5:
        fmt_arr = read_array(h5, "H_format", path, required=False)
        H = read_array(h5, "H", path, ndim=(2, 3, 5))
        if fmt_arr is None:
            fmt = 2 if H.ndim == 5 else 1
        else:
            try:
                fmt = int(np.asarray(fmt_arr).reshape(-1)[0])
            except (TypeError, ValueError):
                raise CaptureError(f"expected a y-tal HFormat value, got {fmt_arr!r}",
                                   file=path, field="H_format") from None
        if fmt not in (1, 2):
            raise CaptureError(f"H_format {fmt} ({H_FORMATS.get(fmt, 'unknown')}) is not "
                               f"supported; expected 1 (T_Sx_Sy) or 2 (T_Lx_Ly_Sx_Sy)",
                               file=path, field="H_format")
        if H.ndim != (3 if fmt == 1 else 5):
            raise CaptureError(f"H_format {H_FORMATS[fmt]} needs a {3 if fmt == 1 else 5}-D H, "
                               f"got shape {H.shape}", file=path, field="H")
        sg = read_array(h5, "sensor_grid_xyz", path, ndim=(3,), dtype=np.float64)
        sn = read_array(h5, "sensor_grid_normals", path, required=False, dtype=np.float64)
        lg = read_array(h5, "laser_grid_xyz", path, required=False, dtype=np.float64)
        ln = read_array(h5, "laser_grid_normals", path, required=False, dtype=np.float64)
        sxyz = read_array(h5, "sensor_xyz", path, required=False, dtype=np.float64)
        lxyz = read_array(h5, "laser_xyz", path, required=False, dtype=np.float64)
        delta_t = read_scalar(h5, "delta_t", path)
        t_start = read_scalar(h5, "t_start", path, required=False, default=0.0)
        legs = _read_flag(h5, "t_accounts_first_and_last_bounces", path, default=False)
        info = _scene_info(h5, path)

    check_sensor_grid(H, sg, path)  # before the kind is told from the laser grid
    if fmt == 2:
        kind = "exhaustive"
    elif lg is None or (lg.shape == sg.shape and np.allclose(lg, sg)):
        kind = "confocal"
    elif lg.size == 3:
        kind, lg = "single_laser", lg.reshape(1, 1, 3)
        ln = None if ln is None else ln.reshape(1, 1, 3)
    else:
        raise CaptureError(f"a T_Sx_Sy capture needs a laser grid equal to the sensor grid "
                           f"(confocal) or a single laser point, got shape {lg.shape}",
                           file=path, field="laser_grid_xyz")
    if sn is not None and sn.shape != sg.shape:
        raise CaptureError(f"expected shape {sg.shape}, got {sn.shape}", file=path,
                           field="sensor_grid_normals")
    return capture_from_ytal_layout(
        H, kind=kind, sensor_grid_xyz=sg, delta_t=delta_t, t_start=t_start,
        laser_grid_xyz=lg, sensor_grid_normals=sn,
        laser_grid_normals=None if kind == "confocal" else ln,
        sensor_xyz=sxyz, laser_xyz=lxyz, legs_included=legs,
        volume_bounds=_volume_bounds(info),
        metadata={"source_format": "ytal-hdf5", "scene_info": _json_safe(info)}, source=path,
    )
