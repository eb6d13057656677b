"""MATLAB level-5 ``.mat`` files: numeric arrays, read with numpy and zlib only (no scipy).

The format (MathWorks, "MAT-File Format", level 5): a 128-byte header (text, subsystem
offset, version ``0x0100``, endian indicator ``'IM'`` little-endian or ``'MI'`` big-endian),
then data elements, each an 8-byte tag (type, byte count) or a 4-byte small-element tag
(byte count and type in one word, data in the next four bytes), padded to 8 bytes.
A variable is a ``miMATRIX`` element, or an ``miCOMPRESSED`` element holding one zlib-packed
``miMATRIX``; its sub-elements are the array flags (class), the dimensions, the name and the
real (then imaginary) part, stored column-major in a type that may be narrower than the
class (MATLAB packs whole-number doubles as ``uint16``, for example).

Only numeric (and logical) arrays are returned; cells, structs, sparse and character arrays
are skipped. Sizes are bounded: an array of more than ``MAX_ELEMENTS`` elements, or a
compressed element that inflates beyond that, is refused with a :class:`CaptureError`.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

from nlosnet.errors import CaptureError
from nlosnet.io.h5util import MAX_ELEMENTS

MI_MATRIX, MI_COMPRESSED = 14, 15
MI_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 9: "f8",
            12: "i8", 13: "u8"}
MX_CLASSES = {6: "f8", 7: "f4", 8: "i1", 9: "u1", 10: "i2", 11: "u2", 12: "i4", 13: "u4",
              14: "i8", 15: "u8"}
LOGICAL_FLAG = 1 << 9
COMPLEX_FLAG = 1 << 11


class _Reader:
    def __init__(self, buf: bytes, order: str, path):
        self.buf, self.order, self.path, self.pos = buf, order, path, 0

    def element(self) -> tuple[int, memoryview] | None:
        """The next element's type and data (``None`` at the end), position past it."""
        buf, o = self.buf, self.order
        if self.pos + 8 > len(buf):
            return None
        first = int(np.frombuffer(buf, o + "u4", 1, self.pos)[0])
        if first >> 16:  # small element: byte count in the upper half, data in 4 bytes
            kind, n = first & 0xFFFF, first >> 16
            if n > 4:
                raise self.error("small data element longer than 4 bytes")
            data = memoryview(buf)[self.pos + 4:self.pos + 4 + n]
            self.pos += 8
            return kind, data
        kind = first
        n = int(np.frombuffer(buf, o + "u4", 1, self.pos + 4)[0])
        start = self.pos + 8
        if start + n > len(buf):
            raise self.error(f"element of {n} bytes runs past the end (truncated file)")
        self.pos = start + n + ((-n) % 8 if kind != MI_COMPRESSED else 0)
        return kind, memoryview(buf)[start:start + n]

    def error(self, what: str) -> CaptureError:
        return CaptureError(f"cannot be read as a MATLAB v5 file ({what})", file=self.path)


def _numeric(kind: int, data: memoryview, order: str, r: _Reader) -> np.ndarray:
    if kind not in MI_TYPES:
        raise r.error(f"numeric data of unknown type {kind}")
    dt = np.dtype(MI_TYPES[kind]).newbyteorder("<" if order == "<" else ">")
    if len(data) % dt.itemsize:
        raise r.error("numeric data not a whole number of elements")
    return np.frombuffer(data, dt)


def _matrix(data: memoryview, order: str, path) -> tuple[str, np.ndarray] | None:
    """Name and array of one ``miMATRIX`` element (``None``: not a numeric array)."""
    r = _Reader(bytes(data), order, path)
    head = r.element()
    if head is None:
        return None
    flags = _numeric(*head, order, r)
    cls = int(flags[0]) & 0xFF
    if cls not in MX_CLASSES:
        return None  # cell, struct, object, char or sparse: not read
    parts = [head]
    while len(parts) < 5 and (el := r.element()) is not None:
        parts.append(el)
    if len(parts) < 4:
        return None  # an empty matrix
    name = bytes(parts[2][1]).decode("latin-1")
    dims = [int(d) for d in _numeric(parts[1][0], parts[1][1], order, r)]
    n = int(np.prod(dims, dtype=np.int64))
    if n > MAX_ELEMENTS:
        raise CaptureError(f"has {n} elements, more than the limit {MAX_ELEMENTS} "
                           f"(NLOSNET_MAX_ELEMENTS)", file=path, field=name)
    real = _numeric(parts[3][0], parts[3][1], order, r)
    if real.size != n:
        raise CaptureError(f"holds {real.size} values for dimensions {dims}", file=path,
                           field=name)
    arr = real.astype(real.dtype.newbyteorder("="))  # the stored type, as scipy's default
    if int(flags[0]) & COMPLEX_FLAG and len(parts) >= 5:
        imag = _numeric(parts[4][0], parts[4][1], order, r)
        arr = arr.astype(np.result_type(MX_CLASSES[cls], np.complex64)) + 1j * imag
    if int(flags[0]) & LOGICAL_FLAG:
        arr = arr.astype(bool)
    return name, arr.reshape(dims, order="F")


def _inflate(data: memoryview, path) -> bytes:
    d = zlib.decompressobj()
    limit = 8 * MAX_ELEMENTS + (1 << 20)
    try:
        out = d.decompress(bytes(data), limit)
    except zlib.error as exc:
        raise CaptureError(f"cannot be read as a MATLAB v5 file (corrupt compressed data: "
                           f"{exc})", file=path) from None
    if d.unconsumed_tail:
        raise CaptureError(f"a compressed variable inflates beyond {limit} bytes", file=path)
    return out


def loadmat(path, variable_names=None) -> dict[str, np.ndarray]:
    """The numeric arrays of a MATLAB v5 file, by name (the subset ``variable_names``).

    Parameters
    ----------
    path : path-like
        A ``.mat`` file of MATLAB level 5 (``save -v6``/``-v7``; v7.3 files are HDF5).
    variable_names : iterable of str, optional
        Read only these (others are skipped without inflating them where they are stored
        uncompressed).

    Returns
    -------
    dict of str to numpy.ndarray
        Arrays in MATLAB's shape (column-major data reshaped with ``order='F'``), in the
        type they are stored in (as :func:`scipy.io.loadmat` gives them by default: MATLAB
        stores whole-number doubles as integers), logical arrays as bool.

    Raises
    ------
    CaptureError
        A file that is not MATLAB v5, is truncated, or holds an array over the size limit.
    """
    path = Path(path)
    buf = path.read_bytes()
    if len(buf) < 128 or not buf.startswith(b"MATLAB 5.0"):
        raise CaptureError("not a MATLAB v5 file (no 'MATLAB 5.0' header)", file=path)
    endian = buf[126:128]
    if endian not in (b"IM", b"MI"):
        raise CaptureError("cannot be read as a MATLAB v5 file (bad endian indicator)",
                           file=path)
    order = "<" if endian == b"IM" else ">"
    want = None if variable_names is None else set(variable_names)
    r = _Reader(buf, order, path)
    r.pos = 128
    out: dict[str, np.ndarray] = {}
    while (el := r.element()) is not None:
        kind, data = el
        if kind == MI_COMPRESSED:
            inner = _Reader(_inflate(data, path), order, path)
            el = inner.element()
            if el is None:
                continue
            kind, data = el
        if kind != MI_MATRIX:
            continue
        got = _matrix(data, order, path)
        if got is not None and (want is None or got[0] in want):
            out[got[0]] = got[1]
    return out
