"""Capture file I/O: read every supported format, write nlosnet's own.

Formats are detected from content, not the extension:

=====================  =================================================================
format                 how it is recognised
=====================  =================================================================
``nlosnet``            HDF5 with root attribute ``nlosnet_format = "capture"``
``nlosnet-dataset``    HDF5 with root attribute ``nlosnet_format = "dataset"``
``ytal``               HDF5 with a dataset ``H``
``zaragoza``           HDF5 with datasets ``data`` and ``cameraGridPositions``
``stanford``           MATLAB v5 file, or MATLAB v7.3 (HDF5) file with ``rect_data``
=====================  =================================================================
"""

from __future__ import annotations

from pathlib import Path

from nlosnet.capture import Capture
from nlosnet.errors import CaptureError
from nlosnet.io.h5util import open_h5, sniff
from nlosnet.io.nlosnet_h5 import (
    DatasetFile,
    DatasetWriter,
    read_nlosnet_capture,
    write_capture,
    write_dataset,
)

FORMATS = ("nlosnet", "nlosnet-dataset", "ytal", "zaragoza", "stanford")

__all__ = ["FORMATS", "DatasetFile", "DatasetWriter", "detect_format", "read_capture",
           "write_capture", "write_dataset"]


_MARKERS = {
    "ytal": {"H", "H_format", "sensor_grid_xyz", "laser_grid_xyz", "sensor_grid_format",
             "t_accounts_first_and_last_bounces", "delta_t", "t_start", "scene_info"},
    "zaragoza": {"data", "cameraGridPositions", "cameraGridNormals", "cameraPosition",
                 "laserGridPositions", "laserPosition", "deltaT", "t0", "isConfocal",
                 "hiddenVolumePosition", "cameraGridPoints"},
    "stanford": {"rect_data", "width", "meas", "tofgrid"},
}
_DECISIVE = {"ytal": {"H"}, "zaragoza": {"data", "cameraGridPositions"},
             "stanford": {"rect_data"}}


def detect_format(path) -> str:
    """Name the format of ``path`` from its content (one of :data:`FORMATS`).

    Raises
    ------
    CaptureError
        If the file is missing, unreadable, or none of the supported formats.
    """
    path = Path(path)
    if not path.exists():
        raise CaptureError("no such file", file=path)
    if path.is_dir():
        raise CaptureError("is a directory, expected a capture file", file=path)
    container = sniff(path)
    if container == "mat5":
        return "stanford"
    if container != "hdf5":
        raise CaptureError("not a capture file: neither HDF5 nor a MATLAB .mat file "
                           "(empty, truncated or another format)", file=path)
    with open_h5(path) as h5:
        fmt = h5.attrs.get("nlosnet_format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode()
        if fmt == "capture":
            return "nlosnet"
        if fmt == "dataset":
            return "nlosnet-dataset"
        keys = set(h5.keys())
    # a file missing a required field is still recognised, so its reader can name the field
    scores = {fmt: len(keys & marks) for fmt, marks in _MARKERS.items()}
    best = max(scores, key=scores.get)
    if scores[best] >= 2 or (scores[best] == 1 and keys & _DECISIVE[best]):
        return best
    shown = ", ".join(sorted(keys)[:8]) or "none"
    raise CaptureError(f"HDF5 file of no known capture format (datasets: {shown}); expected "
                       f"nlosnet, y-tal ('H'), Zaragoza ('data', 'cameraGridPositions') or "
                       f"Stanford ('rect_data')", file=path)


def read_capture(path, index: int | None = None) -> Capture:
    """Read a capture in any supported format (detected from content).

    Parameters
    ----------
    path : path-like
        The file.
    index : int, optional
        Sample to read when ``path`` is a dataset file (default 0); another file takes no
        index other than 0.

    Returns
    -------
    Capture
        In memory conventions: image order, hidden-path times, wall at z = 0. The format is
        recorded in ``metadata['format']``.
    """
    fmt = detect_format(path)
    if fmt != "nlosnet-dataset" and index not in (None, 0):
        raise CaptureError(f"a {fmt} file holds one capture; an index ({index}) applies to "
                           f"dataset files only", file=path, field="index")
    index = 0 if index is None else index
    if fmt == "nlosnet":
        cap = read_nlosnet_capture(path)
    elif fmt == "nlosnet-dataset":
        with DatasetFile(path) as ds:
            cap = ds.capture(index)
    elif fmt == "ytal":
        from nlosnet.io.ytal import read_ytal

        cap = read_ytal(path)
    elif fmt == "zaragoza":
        from nlosnet.io.zaragoza import read_zaragoza

        cap = read_zaragoza(path)
    else:
        from nlosnet.io.stanford import read_stanford

        cap = read_stanford(path)
    cap.metadata["format"] = fmt
    return cap
