"""nlosnet's own HDF5 schema: capture files and dataset files.

Capture file (``nlosnet_format = "capture"``, schema 1). Field names are y-tal's where they
mean the same thing, and so is the on-disk axis order:

==================================  ==========================================================
root attribute                      meaning
==================================  ==========================================================
``nlosnet_format``                  ``"capture"``
``nlosnet_schema``                  1
``package_version``                 nlosnet version that wrote the file
``capture_kind``                    ``confocal`` / ``single_laser`` / ``exhaustive``
``metadata``                        JSON text (free-form)
==================================  ==========================================================

==================================  ==========================================================
dataset                             shape / meaning
==================================  ==========================================================
``H``                               ``(T, Sx, Sy)`` or ``(T, Lx, Ly, Sx, Sy)``, gzip-chunked,
                                    the file's count dtype
``H_format``                        1 (``T_Sx_Sy``) or 2 (``T_Lx_Ly_Sx_Sy``), as in y-tal
``sensor_grid_xyz``, ``..._normals``  ``(Sx, Sy, 3)`` float64
``laser_grid_xyz``, ``..._normals``   ``(Lx, Ly, 3)`` float64
``sensor_xyz``, ``laser_xyz``       ``(3,)`` device positions (optional)
``delta_t``, ``t_start``            bin width and start, metres of optical path
``t_accounts_first_and_last_bounces``  always ``False``: times are hidden-path only
``volume_bounds``                   ``(2, 3)`` hidden-volume bounds (optional)
==================================  ==========================================================

Dataset file (``nlosnet_format = "dataset"``, schema 1), one split, stacked, one sample per
chunk (gzip): ``transient (N, T, H, W)`` float32 (image order, as in memory), ``depth``,
``albedo`` ``(N, H, W)`` float32, ``mask (N, H, W)`` bool, ``seed (N,)`` int64,
``scene_spec (N,)`` JSON text; optional extra per-sample arrays (e.g. ``transient_clean``).
The shared geometry is stored as in a capture file (``sensor_grid_xyz`` ``(Sx, Sy, 3)``,
``laser_grid_xyz``, normals, ``delta_t``, ``t_start``, attribute ``capture_kind``), and
attribute ``metadata`` (JSON) holds the noise model, renderer versions, split and seeds.
Every write goes to a temporary file that is renamed over the target when complete.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from nlosnet._version import __version__
from nlosnet.capture import Capture
from nlosnet.errors import CaptureError
from nlosnet.io.atomic import atomic_path
from nlosnet.io.h5util import open_h5, read_array, read_scalar
from nlosnet.io.layout import capture_from_ytal_layout

SCHEMA = 1
_GZIP = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


def _json_attr(obj) -> str:
    return json.dumps(obj, allow_nan=False, default=_json_default)


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def _read_json_attr(h5, name, path) -> dict:
    raw = h5.attrs.get(name)
    if raw is None:
        return {}
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    try:
        out = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise CaptureError(f"is not valid JSON ({exc})", file=path, field=name) from None
    return out if isinstance(out, dict) else {"value": out}


def _write_geometry(h5, cap: Capture) -> None:
    """Geometry datasets in y-tal's on-disk order ``(Sx, Sy, 3)``."""
    h5["sensor_grid_xyz"] = cap.sensor_grid_xyz.transpose(1, 0, 2)
    h5["sensor_grid_normals"] = cap.sensor_grid_normals.transpose(1, 0, 2)
    h5["laser_grid_xyz"] = cap.laser_grid_xyz.transpose(1, 0, 2)
    h5["laser_grid_normals"] = cap.laser_grid_normals.transpose(1, 0, 2)
    for name in ("sensor_xyz", "laser_xyz", "volume_bounds"):
        value = getattr(cap, name)
        if value is not None:
            h5[name] = value
    h5["delta_t"] = np.float64(cap.delta_t)
    h5["t_start"] = np.float64(cap.t_start)
    h5["t_accounts_first_and_last_bounces"] = False
    h5.attrs["capture_kind"] = cap.kind


def write_capture(path, capture: Capture) -> Path:
    """Write ``capture`` to ``path`` in nlosnet's HDF5 capture schema, atomically.

    Parameters
    ----------
    path : path-like
        Target file (conventionally ``.h5``).
    capture : Capture
        The capture (validated again before writing).

    Returns
    -------
    pathlib.Path
        The written file.
    """
    import h5py

    capture.validate()
    path = Path(path)
    tr = capture.transient
    if capture.kind == "exhaustive":
        H = tr.transpose(0, 2, 1, 4, 3)  # (T, Lh, Lw, H, W) -> (T, Lx, Ly, Sx, Sy)
    else:
        H = tr.transpose(0, 2, 1)  # (T, H, W) -> (T, Sx, Sy)
    chunks = (H.shape[0],) + tuple(1 for _ in H.shape[1:-1]) + (H.shape[-1],)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as h5:
        h5.attrs["nlosnet_format"] = "capture"
        h5.attrs["nlosnet_schema"] = SCHEMA
        h5.attrs["package_version"] = __version__
        h5.attrs["metadata"] = _json_attr(capture.metadata)
        h5.create_dataset("H", data=np.ascontiguousarray(H), chunks=chunks, **_GZIP)
        h5["H_format"] = np.int32(2 if capture.kind == "exhaustive" else 1)
        _write_geometry(h5, capture)
    return path


def _check_header(h5, path, want: str) -> None:
    fmt = h5.attrs.get("nlosnet_format")
    if isinstance(fmt, bytes):
        fmt = fmt.decode()
    if fmt != want:
        raise CaptureError(f"expected an nlosnet {want} file, found {fmt!r}", file=path,
                           field="nlosnet_format")
    schema = int(h5.attrs.get("nlosnet_schema", -1))
    if schema > SCHEMA:
        raise CaptureError(f"schema {schema} is newer than this nlosnet understands ({SCHEMA}); "
                           f"upgrade nlosnet", file=path, field="nlosnet_schema")


def _read_kind(h5, path) -> str:
    kind = h5.attrs.get("capture_kind")
    if kind is None:
        raise CaptureError("missing", file=path, field="capture_kind")
    return kind.decode() if isinstance(kind, bytes) else str(kind)


def _read_geometry(h5, path) -> dict:
    return {
        "sensor_grid_xyz": read_array(h5, "sensor_grid_xyz", path, ndim=(3,), dtype=np.float64),
        "sensor_grid_normals": read_array(h5, "sensor_grid_normals", path, required=False,
                                          ndim=(3,), dtype=np.float64),
        "laser_grid_xyz": read_array(h5, "laser_grid_xyz", path, required=False, ndim=(3,),
                                     dtype=np.float64),
        "laser_grid_normals": read_array(h5, "laser_grid_normals", path, required=False,
                                         ndim=(3,), dtype=np.float64),
        "sensor_xyz": read_array(h5, "sensor_xyz", path, required=False, dtype=np.float64),
        "laser_xyz": read_array(h5, "laser_xyz", path, required=False, dtype=np.float64),
        "volume_bounds": read_array(h5, "volume_bounds", path, required=False,
                                    dtype=np.float64),
        "delta_t": read_scalar(h5, "delta_t", path),
        "t_start": read_scalar(h5, "t_start", path),
    }


def read_nlosnet_capture(path) -> Capture:
    """Read a capture file written by :func:`write_capture`."""
    with open_h5(path) as h5:
        _check_header(h5, path, "capture")
        kind = _read_kind(h5, path)
        H = read_array(h5, "H", path, ndim=(3, 5))
        geo = _read_geometry(h5, path)
        legs = read_array(h5, "t_accounts_first_and_last_bounces", path, required=False)
        meta = _read_json_attr(h5, "metadata", path)
    return capture_from_ytal_layout(
        H, kind=kind, legs_included=bool(legs is not None and legs.reshape(-1)[0]),
        metadata=meta, source=path, **geo,
    )


# ---------------------------------------------------------------------- datasets
GT_FIELDS = ("depth", "mask", "albedo")


def write_dataset(
    path,
    template: Capture,
    transients: np.ndarray,
    depth: np.ndarray,
    mask: np.ndarray,
    albedo: np.ndarray,
    *,
    seeds: Sequence[int],
    scene_specs: Sequence[dict],
    extra: dict[str, np.ndarray] | None = None,
    metadata: dict | None = None,
) -> Path:
    """Write one split of a dataset in nlosnet's stacked HDF5 layout, atomically.

    Parameters
    ----------
    path : path-like
        Target file.
    template : Capture
        A capture with the geometry every sample shares (its transient is not stored).
    transients : numpy.ndarray
        ``(N, T, H, W)`` (stored float32).
    depth, mask, albedo : numpy.ndarray
        ``(N, H, W)`` ground truth (m, bool, [0, 1]); 0 where the mask is false.
    seeds : sequence of int
        ``(N,)`` per-sample seeds.
    scene_specs : sequence of dict
        ``(N,)`` JSON-serialisable scene descriptions.
    extra : dict of numpy.ndarray, optional
        More per-sample arrays, leading axis ``N`` (e.g. ``transient_clean``).
    metadata : dict, optional
        Dataset-level metadata (noise model, renderer versions, split, ...).

    Returns
    -------
    pathlib.Path

    See Also
    --------
    DatasetWriter : the same file written a block of samples at a time (bounded memory).
    """
    transients = np.asarray(transients)
    n = transients.shape[0] if transients.ndim else 0
    with DatasetWriter(path, template, n) as w:
        w.append(transients, depth, mask, albedo, **(extra or {}))
        return w.finish(seeds=seeds, scene_specs=scene_specs, metadata=metadata)


class SampleIndexError(CaptureError, IndexError):
    """A sample index outside a dataset file's range (names the file and the range)."""


class DatasetWriter:
    """Write a dataset file a block of samples at a time, atomically.

    Memory is bounded by a block: a split of thousands of scenes is never held whole.
    Each block is checked as :func:`write_dataset` checks its arrays; :meth:`finish` writes
    the seeds, scene specs and metadata and renames the temporary file over ``path``. If the
    ``with`` block raises, or ends without :meth:`finish`, the temporary file is removed and
    ``path`` is left untouched.

    Parameters
    ----------
    path : path-like
        Target file.
    template : Capture
        The shared geometry (as for :func:`write_dataset`).
    n : int
        Number of samples the file will hold.

    Examples
    --------
    >>> with DatasetWriter("train.h5", template, n) as w:       # doctest: +SKIP
    ...     for blk in blocks:
    ...         w.append(blk["transient"], blk["depth"], blk["mask"], blk["albedo"],
    ...                  transient_clean=blk["clean"])
    ...     w.finish(seeds=seeds, scene_specs=specs, metadata=meta)
    """

    def __init__(self, path, template: Capture, n: int):
        import h5py

        if template.kind == "exhaustive":
            raise CaptureError("datasets hold confocal or single-laser captures", field="kind")
        self.path, self.template, self.n = Path(path), template, int(n)
        self.shape = (template.n_bins, *template.grid_shape)
        self.written = 0
        self._finished = False
        with contextlib.ExitStack() as stack:  # on an error here the temporary file goes
            tmp = stack.enter_context(atomic_path(self.path))
            self._h5 = stack.enter_context(h5py.File(tmp, "w"))
            t, (hh, ww) = self.shape[0], self.shape[1:]
            self._h5.create_dataset("transient", shape=(self.n, t, hh, ww), dtype=np.float32,
                                    chunks=(1, t, hh, ww), **_GZIP)
            for name in GT_FIELDS:
                self._h5.create_dataset(name, shape=(self.n, hh, ww),
                                        dtype=bool if name == "mask" else np.float32,
                                        chunks=(1, hh, ww), **_GZIP)
            self._stack = stack.pop_all()  # kept open until finish() or __exit__
        self._extra: list[str] | None = None  # names, fixed by the first block

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None and not self._finished:
            err = RuntimeError(f"{self.path}: DatasetWriter closed without finish(); "
                               "nothing written")
            self._stack.__exit__(type(err), err, None)
            raise err
        return self._stack.__exit__(exc_type, exc, tb)

    def append(self, transients, depth, mask, albedo, **extra) -> None:
        """Add the next block: ``transients (B, T, H, W)``, ``depth``, ``mask``, ``albedo``
        ``(B, H, W)`` and the extra per-sample arrays ``(B, ...)`` by name (the same names,
        and the same trailing shapes, in every block)."""
        transients = np.asarray(transients)
        b = transients.shape[0] if transients.ndim else 0
        t, (hh, ww) = self.shape[0], self.shape[1:]
        if transients.shape != (b, t, hh, ww):
            raise CaptureError(f"expected (N, T, H, W) = (N, {t}, {hh}, {ww}), got "
                               f"{transients.shape}", field="transient")
        gts = {"depth": np.asarray(depth, np.float32), "mask": np.asarray(mask, bool),
               "albedo": np.asarray(albedo, np.float32)}
        for name, arr in gts.items():
            if arr.shape != (b, hh, ww):
                raise CaptureError(f"expected (N, H, W) = {(b, hh, ww)}, got {arr.shape}",
                                   field=name)
            if arr.dtype != bool and not np.isfinite(arr).all():
                raise CaptureError("contains NaN or Inf", field=name)
        if not np.isfinite(transients).all() or (transients < 0).any():
            raise CaptureError("transients must be finite and >= 0", field="transient")
        if self.written + b > self.n:
            raise CaptureError(f"expected {self.n} samples, got at least {self.written + b}",
                               field="transient")
        extra = {k: np.asarray(v) for k, v in extra.items()}
        for name, arr in extra.items():
            if arr.ndim == 0 or arr.shape[0] != b:
                raise CaptureError(f"expected {b} samples, got "
                                   f"{arr.shape[0] if arr.ndim else 0}", field=name)
            if name in (self._extra or ()):
                tail = self._h5[name].shape[1:]
                if arr.shape[1:] != tail:
                    raise CaptureError(f"expected (N, ...) = (N, {', '.join(map(str, tail))}"
                                       f"), got {arr.shape}", field=name)
        if self._extra is None:
            self._extra = list(extra)
            for name, arr in extra.items():
                self._h5.create_dataset(name, shape=(self.n, *arr.shape[1:]), dtype=arr.dtype,
                                        chunks=(1, *arr.shape[1:]), **_GZIP)
        elif sorted(extra) != sorted(self._extra):
            raise CaptureError(f"expected the extra fields {sorted(self._extra)}, got "
                               f"{sorted(extra)}", field="extra")
        sl = slice(self.written, self.written + b)
        self._h5["transient"][sl] = transients.astype(np.float32, copy=False)
        for name, arr in gts.items():
            self._h5[name][sl] = arr
        for name, arr in extra.items():
            self._h5[name][sl] = arr
        self.written += b

    def finish(self, *, seeds: Sequence[int], scene_specs: Sequence[dict],
               metadata: dict | None = None) -> Path:
        """Write the seeds, scene specs, metadata and geometry; rename into place."""
        import h5py

        n = self.n
        if self.written != n:
            raise CaptureError(f"expected {n} samples, got {self.written}", field="transient")
        if len(seeds) != n or len(scene_specs) != n:
            raise CaptureError(f"expected {n} seeds and scene specs, got {len(seeds)} and "
                               f"{len(scene_specs)}", field="seed")
        h5 = self._h5
        h5.attrs["nlosnet_format"] = "dataset"
        h5.attrs["nlosnet_schema"] = SCHEMA
        h5.attrs["package_version"] = __version__
        h5.attrs["metadata"] = _json_attr(metadata or {})
        h5["seed"] = np.asarray(seeds, dtype=np.int64)
        h5.create_dataset("scene_spec", data=[_json_attr(s) for s in scene_specs],
                          dtype=h5py.string_dtype())
        _write_geometry(h5, self.template)
        self._finished = True
        self._stack.close()  # closes the file, then renames it over the target
        return self.path


class DatasetFile:
    """Read access to a dataset file, one sample at a time.

    Parameters
    ----------
    path : path-like
        A file written by :func:`write_dataset`.

    Examples
    --------
    >>> with DatasetFile("train.h5") as ds:        # doctest: +SKIP
    ...     cap, gt = ds.capture(0), ds.ground_truth(0)
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._h5 = open_h5(self.path)
        try:
            _check_header(self._h5, self.path, "dataset")
            self.kind = _read_kind(self._h5, self.path)
            self._geo = _read_geometry(self._h5, self.path)
            self.metadata = _read_json_attr(self._h5, "metadata", self.path)
            for name in ("transient", "seed", *GT_FIELDS):
                if name not in self._h5:
                    raise CaptureError("missing", file=self.path, field=name)
            ds = self._h5["transient"]
            if ds.ndim != 4:
                raise CaptureError(f"expected (N, T, H, W), got {ds.shape}", file=self.path,
                                   field="transient")
            self.n, self.n_bins, h, w = ds.shape
            sx, sy = self._geo["sensor_grid_xyz"].shape[:2]
            if (sy, sx) != (h, w):
                raise CaptureError(f"grid (Sx, Sy) = {(sx, sy)} does not match the "
                                   f"transients' (H, W) = {(h, w)}", file=self.path,
                                   field="sensor_grid_xyz")
            for name in GT_FIELDS:
                if self._h5[name].shape != (self.n, h, w):
                    raise CaptureError(f"expected {(self.n, h, w)}, got "
                                       f"{self._h5[name].shape}", file=self.path, field=name)
        except BaseException:
            self._h5.close()
            raise

    def __len__(self) -> int:
        return int(self.n)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self._h5.close()

    def check_index(self, i: int) -> int:
        """``i`` when it names a sample of this file, else :class:`SampleIndexError` with
        the valid range (negative indices are refused: a sample's index is its name)."""
        if isinstance(i, bool) or int(i) != i or not 0 <= i < self.n:
            last = f"0 to {self.n - 1}" if self.n else "none: the file holds no samples"
            raise SampleIndexError(f"expected a sample index from {last} (the file holds "
                                   f"{self.n} samples), got {i}", file=self.path,
                                   field="index")
        return int(i)

    def _sample(self, name: str, i: int) -> np.ndarray:
        i = self.check_index(i)
        try:
            return self._h5[name][i]
        except (OSError, ValueError) as exc:
            raise CaptureError(f"sample {i} cannot be read (corrupt: {exc})", file=self.path,
                               field=name) from None

    def capture(self, i: int, field: str = "transient") -> Capture:
        """Sample ``i`` as a :class:`Capture` (``field`` may name an extra transient array)."""
        return capture_from_ytal_layout(
            np.swapaxes(self._sample(field, i), -1, -2), kind=self.kind,
            metadata={"dataset": str(self.path), "index": i, "seed": int(self.seed(i))},
            source=f"{self.path}[{i}]", **self._geo)

    def has_field(self, name: str) -> bool:
        """Whether the file holds the per-sample array ``name`` (e.g. ``transient_clean``)."""
        return name in self._h5

    def ground_truth(self, i: int) -> dict[str, np.ndarray]:
        """``{'depth', 'mask', 'albedo'}`` maps ``(H, W)`` of sample ``i``."""
        return {name: self._sample(name, i) for name in GT_FIELDS}

    def seed(self, i: int) -> int:
        return int(self._sample("seed", i))

    def scene_spec(self, i: int) -> dict:
        raw = self._sample("scene_spec", i)
        return json.loads(raw.decode() if isinstance(raw, bytes) else raw)

    def summary(self) -> dict:
        tmpl = self.capture(0) if self.n else None
        out = {"n_samples": int(self.n), "kind": self.kind, "n_bins": int(self.n_bins),
               "delta_t_m": self._geo["delta_t"], "t_start_m": self._geo["t_start"],
               "fields": sorted(self._h5.keys()), "metadata": self.metadata}
        if tmpl is not None:
            out["grid"] = list(tmpl.grid_shape)
            out["wall_extent_m"] = tmpl.wall_extent().tolist()
        return out
