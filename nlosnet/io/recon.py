"""Reconstruction files: depth, mask and albedo maps on the capture's sensor grid.

HDF5 with datasets ``depth``, ``mask``, ``albedo`` (each ``(H, W)``, image order, on the
capture's own sensor grid at full resolution), optionally ``volume (Z, H, W)``,
``volume_z (Z,)`` and the wall positions of the pixels ``sensor_grid_xyz (H, W, 3)``;
attributes ``nlosnet_format = "reconstruction"``, ``method``, ``runtime_s`` (wall time of the
reconstruction itself, without file I/O), ``package_version`` and ``metadata`` (JSON, with
``run``, the run that made it: :mod:`nlosnet.io.outputs`). Written atomically.
Ground-truth maps use the same layout with ``method = "ground_truth"``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nlosnet._version import __version__
from nlosnet.errors import CaptureError
from nlosnet.io.atomic import atomic_path
from nlosnet.io.h5util import open_h5, read_array

MAPS = ("depth", "mask", "albedo")


def write_reconstruction(path, depth, mask, albedo, *, method: str, runtime_s: float | None,
                         volume=None, volume_z=None, metadata: dict | None = None,
                         sensor_grid=None) -> Path:
    """Write a reconstruction file (see the module docstring); returns its path."""
    import h5py

    depth = np.asarray(depth, np.float32)
    albedo = np.asarray(albedo, np.float32)
    mask = np.asarray(mask, bool)
    if depth.ndim != 2 or albedo.shape != depth.shape or mask.shape != depth.shape:
        raise CaptureError(f"depth, mask and albedo must share one (H, W) shape, got "
                           f"{depth.shape}, {mask.shape}, {albedo.shape}", field="depth")
    for name, arr in (("depth", depth), ("albedo", albedo)):
        if not np.isfinite(arr).all():
            raise CaptureError("contains NaN or Inf", field=name)
    path = Path(path)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as h5:
        h5["depth"], h5["mask"], h5["albedo"] = depth, mask, albedo
        if sensor_grid is not None:
            grid = np.asarray(sensor_grid, np.float64)
            if grid.shape != (*depth.shape, 3):
                raise CaptureError(f"expected (H, W, 3) with (H, W) = {depth.shape}, got "
                                   f"{grid.shape}", field="sensor_grid_xyz")
            h5["sensor_grid_xyz"] = grid
        if volume is not None:
            vol = np.asarray(volume, np.float32)
            if vol.ndim != 3 or vol.shape[1:] != depth.shape:
                raise CaptureError(f"expected (Z, H, W) with (H, W) = {depth.shape}, got "
                                   f"{vol.shape}", field="volume")
            h5.create_dataset("volume", data=vol, compression="gzip", compression_opts=4)
            if volume_z is not None:
                h5["volume_z"] = np.asarray(volume_z, np.float64)
        h5.attrs["nlosnet_format"] = "reconstruction"
        h5.attrs["method"] = method
        h5.attrs["runtime_s"] = float("nan") if runtime_s is None else float(runtime_s)
        h5.attrs["package_version"] = __version__
        h5.attrs["metadata"] = json.dumps(metadata or {}, allow_nan=False)
    return path


def read_reconstruction(path):
    """Read a reconstruction file as a :class:`~nlosnet.result.Reconstruction` (shapes,
    NaN/Inf and missing fields checked; the error names the file and the field)."""
    from nlosnet.result import Reconstruction

    with open_h5(path) as h5:
        maps = {name: read_array(h5, name, path, ndim=(2,)) for name in MAPS}
        extra = {name: read_array(h5, name, path, required=False)
                 for name in ("volume", "volume_z", "sensor_grid_xyz")}
        method = str(h5.attrs.get("method", ""))
        runtime = float(h5.attrs.get("runtime_s", float("nan")))
        meta = json.loads(h5.attrs.get("metadata", "{}"))
    shape = maps["depth"].shape
    for name in MAPS:
        if maps[name].shape != shape:
            raise CaptureError(f"expected {shape} like 'depth', got {maps[name].shape}",
                               file=path, field=name)
    return Reconstruction(method, maps["depth"], maps["albedo"], maps["mask"].astype(bool),
                          runtime, extra["volume"], extra["volume_z"], meta,
                          extra["sensor_grid_xyz"], Path(path))


def is_reconstruction(path) -> bool:
    """Whether ``path`` is a reconstruction file (HDF5 with ``depth``, ``mask``, ``albedo``
    and a ``method`` attribute); ``False`` for captures, datasets and other files."""
    from nlosnet.io.h5util import sniff

    p = Path(path)
    if not p.is_file() or sniff(p) != "hdf5":
        return False
    import h5py

    try:
        with h5py.File(p, "r") as h5:
            fmt = h5.attrs.get("nlosnet_format")
            if fmt is not None:
                return (fmt.decode() if isinstance(fmt, bytes) else str(fmt)) == \
                    "reconstruction"
            return all(k in h5 for k in MAPS) and "method" in h5.attrs
    except OSError:
        return False


def summarise_reconstruction(rec) -> dict:
    """What ``nlosnet info`` prints of a :class:`~nlosnet.result.Reconstruction`: method,
    capture, run time, map shape, mask size, depths and albedo on the mask, the volume's
    shape and depth range, and any no-signal note."""
    mask = rec.mask
    meta = rec.metadata
    out = {"method": rec.method, "capture": meta.get("capture"),
           "runtime_s": None if not np.isfinite(rec.runtime_s) else rec.runtime_s,
           "shape": list(mask.shape), "pixels": int(mask.size),
           "mask_pixels": int(mask.sum()),
           "albedo_max": float(rec.albedo.max()) if rec.albedo.size else None,
           "no_signal": meta.get("no_signal"), "default_method": meta.get("method_chosen")}
    if mask.any():
        d = rec.depth[mask]
        out["depth_m_on_mask"] = [float(d.min()), float(np.median(d)), float(d.max())]
    if rec.volume is not None:
        out["volume_shape"] = list(rec.volume.shape)
        if rec.z is not None and rec.z.size:
            out["volume_z_range_m"] = [float(rec.z[0]), float(rec.z[-1])]
    return out
