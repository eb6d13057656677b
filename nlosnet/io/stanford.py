"""Reader for Stanford confocal ``.mat`` captures (O'Toole et al. 2018, Lindell et al. 2019).

Fields: ``rect_data (N, N, T)`` photon counts at 4 ps bins, pre-rectified (time starts at the
wall, confocal path), and ``width`` = half the side of the scanned wall patch (m).

Axis mapping (proved by ``tests/test_real_stanford.py`` on the exit-sign capture, whose
reconstruction must read "EXIT" upright, left to right): ``rect_data[i, j, t]`` is the scan
point ``x = x_{N-1-i}``, ``y = y_{N-1-j}``, i.e. ``transient[t, iy, ix] =
rect_data[N-1-ix, N-1-iy, t]`` (both MATLAB axes run against ours). This matches the authors'
own display code, which flips the ``i`` axis before showing ``j`` down the rows.

Time: bin width = 4 ps x c with **c = 3e8 m/s**, the value the authors binned and calibrated
with (so depths agree with their reconstructions): ``delta_t = 1.2e-3`` m of path,
``t_start = 0``. MATLAB v5 files are read with :func:`nlosnet.io.mat5.loadmat` (numpy and
zlib: no scipy); v7.3 files (HDF5) with h5py, where the axes come out reversed ``(T, j, i)``.
"""

from __future__ import annotations

import numpy as np

from nlosnet.capture import Capture
from nlosnet.errors import CaptureError
from nlosnet.grids import wall_grid
from nlosnet.io.h5util import MAX_ELEMENTS, open_h5, read_array, sniff

STANFORD_BIN_S = 4e-12
STANFORD_C = 3e8
DIRECT_LIGHT_BINS = 600
"""Native bins the authors' code zeroes (``z_trim = 600``): direct light, 0.36 m of depth."""


def rect_to_transient(rect: np.ndarray) -> np.ndarray:
    """``rect_data (N, N, T)`` -> ``transient (T, H, W)`` in memory order:
    ``transient[t, iy, ix] = rect[N-1-ix, N-1-iy, t]`` (the module docstring's mapping)."""
    return np.ascontiguousarray(np.transpose(np.asarray(rect)[::-1, ::-1, :], (2, 1, 0)))


def transient_to_rect(transient: np.ndarray) -> np.ndarray:
    """The inverse of :func:`rect_to_transient`: ``(T, H, W)`` -> ``rect_data (N, N, T)``
    (to write a capture as a Stanford file)."""
    return np.ascontiguousarray(np.transpose(np.asarray(transient), (2, 1, 0))[::-1, ::-1, :])


def _load_mat5(path):
    from nlosnet.io.mat5 import loadmat

    return loadmat(path, variable_names=["rect_data", "width", "meas", "tofgrid"])


def _load_mat73(path):
    with open_h5(path) as h5:
        out = {}
        for name in ("rect_data", "width", "meas"):
            if name in h5:
                arr = read_array(h5, name, path)
                out[name] = np.transpose(arr)  # MATLAB v7.3 via h5py is axis-reversed
        return out


def read_stanford(path) -> Capture:
    """Read a Stanford confocal ``.mat`` capture (MATLAB v5 or v7.3).

    Parameters
    ----------
    path : path-like
        The ``.mat`` file.

    Returns
    -------
    Capture
        Confocal, ``(T, N, N)`` with the file's dtype; ``metadata['direct_light_path_m']`` is
        the path length (0.72 m) below which the authors gate direct light.
    """
    kind = sniff(path)
    mat = _load_mat5(path) if kind == "mat5" else _load_mat73(path)
    if "rect_data" not in mat:
        hint = " (un-rectified 'meas'/'tofgrid' captures are not supported)" if "meas" in mat \
            else ""
        raise CaptureError(f"missing{hint}", file=path, field="rect_data")
    if "width" not in mat:
        raise CaptureError("missing (half the scanned wall side, m)", file=path, field="width")
    rect = np.asarray(mat["rect_data"])
    if rect.ndim != 3 or rect.shape[0] != rect.shape[1]:
        raise CaptureError(f"expected (N, N, T), got shape {rect.shape}", file=path,
                           field="rect_data")
    if rect.size > MAX_ELEMENTS:
        raise CaptureError(f"too large ({rect.size} elements)", file=path, field="rect_data")
    if not (np.issubdtype(rect.dtype, np.number) or rect.dtype == np.bool_) or \
            np.iscomplexobj(rect):
        raise CaptureError(f"expected real counts, got {rect.dtype}", file=path,
                           field="rect_data")
    width = np.asarray(mat["width"], dtype=np.float64)
    if width.size != 1 or not np.isfinite(width).all() or float(width.reshape(())) <= 0:
        raise CaptureError(f"expected one positive number (m), got {width.ravel()[:4]}",
                           file=path, field="width")
    width = float(width.reshape(()))
    n = rect.shape[0]
    transient = rect_to_transient(rect)
    delta_t = STANFORD_C * STANFORD_BIN_S
    return Capture(
        transient=transient, kind="confocal", sensor_grid_xyz=wall_grid(2 * width, n),
        delta_t=delta_t, t_start=0.0,
        metadata={
            "source_format": "stanford-mat",
            "c_m_per_s": STANFORD_C,
            "native_bin_s": STANFORD_BIN_S,
            "radiometry": "retroreflective",
            "direct_light_path_m": DIRECT_LIGHT_BINS * delta_t,
            "axis_mapping": "transient[t, iy, ix] = rect_data[N-1-ix, N-1-iy, t]",
        },
        source=str(path),
    )
