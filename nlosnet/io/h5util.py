"""Guarded HDF5 access for untrusted files: clear errors and bounded sizes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from nlosnet.errors import CaptureError

MAX_ELEMENTS = int(os.environ.get("NLOSNET_MAX_ELEMENTS", 2**31))
"""Largest array (in elements) a reader loads from a file (env ``NLOSNET_MAX_ELEMENTS``)."""

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def open_h5(path: str | os.PathLike):
    """Open an HDF5 file read-only, turning h5py's errors into :class:`CaptureError`."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise CaptureError("no such file", file=path)
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise CaptureError(f"cannot be opened as HDF5 (truncated or not HDF5: {exc})",
                           file=path) from None


def read_array(h5, name: str, path, *, required: bool = True, ndim: tuple[int, ...] | None = None,
               dtype=None):
    """Read dataset ``name`` from an open file, checking presence, size, rank and values.

    Parameters
    ----------
    h5 : h5py.File or h5py.Group
        Open file.
    name : str
        Dataset name.
    path : path-like
        The file (for error messages).
    required : bool
        Raise when missing (else return ``None``).
    ndim : tuple of int, optional
        Allowed ranks.
    dtype : numpy dtype, optional
        Cast to this dtype after reading.

    Returns
    -------
    numpy.ndarray or None
    """
    import h5py

    if name not in h5:
        if required:
            raise CaptureError("missing", file=path, field=name)
        return None
    ds = h5[name]
    if not isinstance(ds, h5py.Dataset):
        raise CaptureError("expected a dataset, found a group", file=path, field=name)
    if ds.shape is None:  # h5py.Empty
        if required:
            raise CaptureError("is empty", file=path, field=name)
        return None
    n = int(np.prod(ds.shape, dtype=np.int64)) if ds.shape else 1
    if n > MAX_ELEMENTS:
        raise CaptureError(f"has {n} elements, more than the limit {MAX_ELEMENTS} "
                           f"(NLOSNET_MAX_ELEMENTS)", file=path, field=name)
    if ndim is not None and len(ds.shape) not in ndim:
        raise CaptureError(f"expected {' or '.join(map(str, ndim))} dimensions, got shape "
                           f"{ds.shape}", file=path, field=name)
    try:
        arr = ds[()]
    except (OSError, ValueError, KeyError) as exc:
        raise CaptureError(f"cannot be read (truncated or corrupt file: {exc})", file=path,
                           field=name) from None
    arr = np.asarray(arr)
    if dtype is not None:
        try:
            arr = arr.astype(dtype, copy=False)
        except (TypeError, ValueError):
            raise CaptureError(f"expected numeric data, got {arr.dtype}", file=path,
                               field=name) from None
    return arr


def read_scalar(h5, name: str, path, *, required: bool = True, default=None) -> float | None:
    """Read a numeric scalar dataset (any shape with one element)."""
    arr = read_array(h5, name, path, required=required, dtype=np.float64)
    if arr is None:
        return default
    if arr.size != 1:
        raise CaptureError(f"expected a scalar, got shape {arr.shape}", file=path, field=name)
    value = float(arr.reshape(()))
    if not np.isfinite(value):
        raise CaptureError(f"must be finite, got {value}", file=path, field=name)
    return value


def sniff(path: str | os.PathLike) -> str:
    """Tell a file's container from its first bytes: ``'hdf5'``, ``'mat5'`` or ``'unknown'``.

    HDF5 files may carry a user block (MATLAB v7.3 files have a 512-byte one), so the HDF5
    signature is looked for at offsets 0, 512, 1024, 2048, ...
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(128)
            if head.startswith(HDF5_SIGNATURE):
                return "hdf5"
            if head[:10] == b"MATLAB 5.0":
                return "mat5"
            size = path.stat().st_size
            offset = 512
            while offset + 8 <= size and offset <= 1 << 20:
                fh.seek(offset)
                if fh.read(8) == HDF5_SIGNATURE:
                    return "hdf5"
                offset *= 2
    except OSError as exc:
        raise CaptureError(f"cannot be read: {exc}", file=path) from None
    return "unknown"
