"""Inference with exported models in onnxruntime: numpy, h5py and onnxruntime, no torch.

:class:`OnnxModel` opens ``MODEL.onnx`` with its sidecar ``MODEL.onnx.json`` (written by
:func:`nlosnet.export.export_onnx`), checks the file against the sidecar's sha256 and the
graph's input against the sidecar's geometry. :func:`fit_capture` brings a compatible capture
to the model's geometry (crop the time window, sum bins, sum scan-point blocks or serve a
dense scan as interleaved sub-scans, rescale) and says what it did; anything else is
refused with a :class:`~nlosnet.errors.CaptureError` that names the field.
:func:`infer_files` runs a model over files, folders and globs and writes one
reconstruction file per capture, ``DIR/<capture stem>.h5``, on the capture's own sensor grid
(``docs/concepts.md``).
"""

from __future__ import annotations

import glob
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nlosnet.errors import CaptureError, NlosError
from nlosnet.io.sidecar import ModelFileError, check_model_file, read_sidecar
from nlosnet.result import Reconstruction, repeat_back

log = logging.getLogger(__name__)

MAX_MODEL_BYTES = 1 << 30
CAPTURE_SUFFIXES = (".h5", ".hdf5", ".hdf", ".mat")


def _refuse_non_onnx(path: Path) -> None:
    """A clear error for a model file that is not ONNX: a torch checkpoint (a zip archive,
    or a ``.pt`` / ``.pth`` / ``.ckpt`` name) or an HDF5 capture given by mistake."""
    with open(path, "rb") as fh:
        head = fh.read(8)
    hint = (f"infer runs an exported ONNX model (MODEL.onnx with MODEL.onnx.json beside "
            f"it); `nlosnet export {path} --out {path.with_suffix('.onnx')}` makes one from "
            f"a checkpoint")
    if head.startswith(b"PK\x03\x04") or path.suffix.lower() in (".pt", ".pth", ".ckpt"):
        raise ModelFileError(f"{path}: a torch checkpoint, not an ONNX model; {hint}")
    if head.startswith(b"\x89HDF"):
        raise ModelFileError(f"{path}: an HDF5 file (a capture?), not an ONNX model; the "
                             f"model comes first: nlosnet infer MODEL.onnx CAPTURES ... "
                             f"--out DIR")


class OnnxModel:
    """An exported model in an onnxruntime session.

    Parameters
    ----------
    path : path-like
        ``MODEL.onnx``; ``MODEL.onnx.json`` must lie beside it.
    threads : int, optional
        onnxruntime intra-op threads (default: onnxruntime's choice, one per core).

    Attributes
    ----------
    geometry : nlosnet.geometry.CaptureGeometry
        What the model takes.
    sidecar : dict
        The sidecar.
    """

    def __init__(self, path, threads: int | None = None):
        from nlosnet.geometry import CaptureGeometry

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelFileError(f"{self.path}: no such model file")
        size = self.path.stat().st_size
        if size > MAX_MODEL_BYTES:
            raise ModelFileError(f"{self.path}: {size} bytes, larger than the 1 GiB limit")
        _refuse_non_onnx(self.path)
        self.sidecar = read_sidecar(self.path)
        check_model_file(self.path, self.sidecar)
        try:
            self.geometry = CaptureGeometry.from_dict(self.sidecar["geometry"])
        except TypeError as exc:
            raise ModelFileError(f"{self.path}.json: field 'geometry' invalid ({exc})") from None
        try:
            import onnxruntime as ort
        except ImportError:
            raise ModelFileError("onnxruntime is not installed: pip install onnxruntime") \
                from None
        opts = ort.SessionOptions()
        if threads:
            if int(threads) < 1:
                raise ModelFileError(f"threads: expected >= 1, got {threads}")
            opts.intra_op_num_threads = int(threads)
            opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.path), opts,
                                                providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelFileError(f"{self.path}: not a loadable ONNX model "
                                 f"({str(exc).splitlines()[0][:200]})") from None
        inputs = self.session.get_inputs()
        g = self.geometry
        want = [g.n_bins, g.n_points, g.n_points]
        if len(inputs) != 1 or list(inputs[0].shape[1:]) != want:
            got = [(i.name, i.shape) for i in inputs]
            raise ModelFileError(f"{self.path}: graph input {got} does not match the "
                                 f"sidecar's geometry (batch, {want})")
        self.input_name = inputs[0].name
        self.output_names = [o.name for o in self.session.get_outputs()]
        missing = [n for n in self.sidecar["outputs"].get("names", []) if n not in
                   self.output_names]
        if missing:
            raise ModelFileError(f"{self.path}: graph has no output {missing[0]!r} (sidecar "
                                 f"field 'outputs')")
        for _ in range(2):  # warm-up: first-call allocations, so runtime_s is steady
            self.run(np.zeros((1, *want), np.float32))

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def method(self) -> str:
        """How its reconstructions name what made them: ``onnx:MODEL.onnx``."""
        return f"onnx:{self.name}"

    @property
    def info(self) -> dict:
        """What its reconstructions record of it."""
        return {"model": self.name, "model_sha256": self.sidecar["sha256"],
                "family": self.sidecar["family"]}

    def run(self, batch: np.ndarray) -> dict[str, np.ndarray]:
        """``(B, T, H, W)`` counts -> ``{'depth', 'albedo', 'mask_logit'}``, each ``(B, H, W)``."""
        x = np.ascontiguousarray(batch, dtype=np.float32)
        if x.ndim == 3:
            x = x[None]
        want = (self.geometry.n_bins, self.geometry.n_points, self.geometry.n_points)
        if x.ndim != 4 or x.shape[1:] != want:
            raise CaptureError(f"expected (B, {', '.join(map(str, want))}), got {x.shape}",
                               field="transient")
        outs = self.session.run(self.output_names, {self.input_name: x})
        return dict(zip(self.output_names, outs, strict=True))


# ---------------------------------------------------------------------- adapting captures
@dataclass
class Fitted:
    """A capture brought to a model's geometry, and how the maps go back to it.

    ``rows`` / ``cols`` (optional) index the model's map for each of the capture's rows and
    columns (nearest pixel); without them the maps are repeated back over ``space_factor``
    blocks. ``depth_scale`` multiplies the model's depths (a capture rescaled into the
    model's frame gets its depths back in its own). ``phases = p > 1``: the transient is a
    scan of ``p n x p n`` points of the model's wall, served as ``p^2`` interleaved scans of
    the model's ``n x n`` (:meth:`inputs`: every ``p``-th point from each offset) whose maps
    are interleaved back (:meth:`interleave`); ``rows`` / ``cols`` then index that grid.
    """

    transient: np.ndarray  # (T, H, W) float32
    space_factor: int = 1  # scan-point blocks summed (maps are repeated back)
    steps: list[str] = field(default_factory=list)
    rows: np.ndarray | None = None
    cols: np.ndarray | None = None
    depth_scale: float = 1.0
    phases: int = 1

    def inputs(self) -> np.ndarray:
        """The model's inputs, ``(phases^2, T, n, n)``: the scan itself, or its interleaved
        sub-scans ``transient[:, a::p, b::p]`` in the order ``(a, b)`` = (0, 0), (0, 1), ..."""
        p = self.phases
        return np.stack([self.transient[:, a::p, b::p] for a in range(p) for b in range(p)])

    def interleave(self, maps: np.ndarray) -> np.ndarray:
        """``(phases^2, n, n)`` maps of :meth:`inputs` -> the ``(p n, p n)`` map (each
        sub-scan's values at its own points); ``(1, n, n)`` -> ``(n, n)``."""
        p = self.phases
        if p == 1:
            return maps[0]
        n = maps.shape[-1]
        out = np.empty((p * n, p * n), maps.dtype)
        for j in range(p * p):
            out[j // p::p, j % p::p] = maps[j]
        return out

    def back(self, a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """A model's map (:meth:`interleave`'s) on the capture's ``shape`` grid."""
        if self.rows is None:
            return repeat_back(a, self.space_factor, shape)
        return a[np.ix_(self.rows, self.cols)]


def _ratio(a: float, b: float, tol: float = 1e-6) -> int | None:
    """``a / b`` when it is a positive integer (to ``tol``), else ``None``."""
    r = a / b
    k = int(round(r))
    return k if k >= 1 and abs(r - k) <= tol * max(1.0, r) else None


def fit_capture(cap, geometry, source=None) -> Fitted:
    """Bring ``cap`` (a :class:`~nlosnet.capture.Capture`) to ``geometry``.

    First exactly (:func:`fit_exact`: crops, integer bin and block sums). A confocal capture
    that cannot be fitted exactly is rescaled into the model's frame instead
    (:func:`fit_rescaled`); anything else is refused with the error of the exact fit. A
    confocal capture that does not state its hidden volume and whose signal runs deeper
    than the model's depths at its wall's scale is shrunk to fit them, its scan padded
    inside the model's wall (:func:`signal_scale`; ``docs/concepts.md``, "Signal past a
    model's window"). A confocal scan of at least twice the model's points per side is
    served at twice the model's density (:func:`serve_phases`: interleaved sub-scans),
    unless it holds too few counts per point.
    """
    import dataclasses

    counts = whole_counts(cap)  # before the gate writes each point's mean background
    cap, gated = _gate_direct_light(cap)
    phases, dense = serve_phases(cap, geometry, counts)
    gated += dense
    cap, falloff = _to_diffuse(cap)
    gated += falloff
    target = geometry  # the grid the capture is fitted to: the model's, or p times as dense
    if phases > 1:
        target = dataclasses.replace(geometry, n_points=geometry.n_points * phases)
    excess = _excess_by_path(cap)  # once: the shrink and the warning both read it
    shrink = signal_scale(cap, geometry, excess)
    try:
        if shrink is not None:
            raise CaptureError("the signal runs deeper than the model's depths",
                               field="transient")
        fit = fit_exact(cap, target, source)
    except CaptureError as exact:
        if cap.kind != "confocal" or geometry.kind != "confocal":
            raise
        try:
            why = None if shrink is None else (
                f"{100 * SIGNAL_QUANTILE:.0f} % of the signal above background arrives by "
                f"{_path_quantile(excess, SIGNAL_QUANTILE):.3g} m of path, and the model's "
                f"depths end at {geometry.z_max:g} m ({2 * geometry.z_max:g} m of path "
                f"straight ahead)")
            fit = fit_rescaled(cap, target, source, scale=shrink, why=why)
        except CaptureError as other:
            where = f"field '{other.field}': " if other.field != exact.field else ""
            raise CaptureError(f"{exact.message}; nor can it be rescaled into the model's "
                               f"frame: {where}{other.message}", file=exact.file,
                               field=exact.field) from None
    fit.steps[:0] = gated
    if phases > 1:
        n = geometry.n_points
        fit.phases = phases
        fit.steps.append(f"served at {phases}x the model's density: the {n * phases}x"
                         f"{n * phases} scan as {phases * phases} interleaved {n}x{n} scans "
                         f"(each every other point along both axes, from its own offset), "
                         f"their maps interleaved back")
    beyond = _share_past_window(excess, geometry, 1.0 / fit.depth_scale)
    if beyond > BEYOND_WARN:
        msg = (f"WARNING: {100 * beyond:.0f} % of the signal above background arrives after "
               f"this model's time window ends (path {_window_end(geometry):.3g} m scaled, "
               f"{_window_end(geometry) * fit.depth_scale:.3g} m in the capture): surfaces "
               f"that far are not reconstructed; nlosnet reconstruct CAPTURE --method lct "
               f"covers them")
        log.warning("%s: %s", source or cap.source, msg.removeprefix("WARNING: "))
        fit.steps.append(msg)
    return fit


BEYOND_WARN = 0.10  # share of the signal past the model's window that gets a warning
PHASES = 2  # the density (points per side, over the model's) a dense scan is served at;
# the only one measured (docs/model_history.md)
PHASE_MIN_COUNTS = 150.0  # counts above background per scan point to serve it so


def whole_counts(cap) -> bool:
    """Whether ``cap``'s transient holds photon counts (whole numbers), as a SPAD's
    histograms and simulated noisy captures do, rather than expected values (a noise-free
    render)."""
    tr = np.asarray(cap.transient)
    return bool(np.issubdtype(tr.dtype, np.integer) or np.array_equal(tr, np.floor(tr)))


def serve_phases(cap, g, counts: bool) -> tuple[int, list[str]]:
    """How densely a model of geometry ``g`` serves ``cap``: :data:`PHASES` when the capture
    (confocal, square) has at least that many times the model's points per side, else 1;
    and a step saying why a dense scan is not (``docs/concepts.md``, "Dense scans").

    At ``p`` times the model's density the scan (rescaled or block-summed onto ``p n x p
    n`` points) is served as ``p^2`` interleaved sub-scans of ``n x n`` points, each the
    model's own scan shifted by a fraction of its pitch, and their maps interleaved: the
    maps have the capture's resolution, at ``p^2`` model runs. Each sub-scan keeps its
    points' counts where a block sum adds ``p^2`` of them, so a capture of counts
    (:func:`whole_counts`) with fewer than :data:`PHASE_MIN_COUNTS` counts above its
    background per point (after its direct light is gated) is summed in blocks instead.
    Chosen on the validation split of 64 x 64 scenes (docs/model_history.md): the 32 x 32
    default served so had a lower pooled depth RMSE noise-free and at 1e3 photons per
    point, and a higher one at 1e2.
    """
    h, w = cap.grid_shape
    if cap.kind != "confocal" or g.kind != "confocal" or h != w or h < PHASES * g.n_points:
        return 1, []
    if counts:
        excess = _excess_by_path(cap)
        per_point = 0.0 if excess is None else float(excess[1].sum()) / (h * w)
        if per_point < PHASE_MIN_COUNTS:
            return 1, [f"{h}x{w} points summed in blocks, not served at {PHASES}x the model's "
                       f"density: {per_point:.3g} counts above background per point, under "
                       f"{PHASE_MIN_COUNTS:g}"]
    return PHASES, []


def _window_end(g) -> float:
    """The path (m) at which the geometry's time window ends."""
    return g.t_start + g.n_bins * g.delta_t


def _excess_by_path(cap, support=None):
    """``(path, excess)``: each bin's path (m, bin centres) and its counts above the
    background, summed over scan points (``support``: :func:`nlosnet.reconstruct.
    signal_support` of ``cap``, computed when not given), or ``None`` where no signal is
    found."""
    from nlosnet.reconstruct import signal_support

    sup = signal_support(cap) if support is None else support
    if not sup.found:
        return None
    h = np.asarray(cap.transient).reshape(cap.n_bins, -1).sum(1, dtype=np.float64)
    excess = np.clip(h - sup.level, 0.0, None)
    if not excess.sum() > 0:
        return None
    return cap.bin_centres, excess


def _share_past_window(excess, g, s: float) -> float:
    """The share of the counts above background (:func:`_excess_by_path`) in bins whose
    path scaled by ``s`` lies past the model's time window: what the model never sees."""
    if excess is None:
        return 0.0
    path, e = excess
    return float(e[path * s >= _window_end(g)].sum() / e.sum())


def _path_quantile(excess, q: float) -> float | None:
    """The path (m) by which a share ``q`` of the counts above background
    (:func:`_excess_by_path`) has arrived; ``None`` without signal."""
    if excess is None:
        return None
    path, e = excess
    c = np.cumsum(e) / e.sum()
    return float(path[min(int(np.searchsorted(c, q)), path.size - 1)])


SIGNAL_QUANTILE = 0.95  # the share of the signal a shrunk capture brings inside 2 z_max


def signal_path(cap, q: float = SIGNAL_QUANTILE) -> float | None:
    """The path (m) by which a share ``q`` of ``cap``'s counts above background (summed
    over scan points) has arrived; ``None`` where no signal is found."""
    return _path_quantile(_excess_by_path(cap), q)


def _wall_side(cap) -> float | None:
    """The side (m) of ``cap``'s regular square scan (``n`` pixel pitches), else ``None``."""
    grid = np.asarray(cap.sensor_grid_xyz, np.float64)
    h, w = grid.shape[:2]
    if h != w or h < 2:
        return None
    dx = grid[0, 1, 0] - grid[0, 0, 0]
    dy = grid[1, 0, 1] - grid[0, 0, 1]
    want = grid[0, 0, :2] + np.stack(np.meshgrid(np.arange(w) * dx, np.arange(h) * dy,
                                                 indexing="xy"), -1)
    if not (dx > 0 and abs(dx - dy) <= 1e-6 * dx
            and np.abs(grid[..., :2] - want).max() <= 1e-3 * dx
            and np.abs(grid[..., 2]).max() <= 1e-3 * dx):
        return None
    return float(w * dx)


def signal_scale(cap, g, excess=None) -> float | None:
    """The scale that brings a confocal capture's signal inside a model's depths, where the
    wall's scale would lose a share of it, else ``None``.

    Only for a capture that does not state its hidden volume (``volume_bounds``: one that
    does is checked against the model's range instead), and only where, at the wall's
    scale ``model wall / capture wall``, more than ``BEYOND_WARN`` of its counts above
    background would arrive after the model's time window: then ``2 z_max / p``, with
    ``p`` the path by which 95 % of them have arrived (:func:`signal_path`). ``2 z_max`` is
    the straight-ahead return of the model's deepest depth; 99 % of the default training
    draw's scenes have their 95 % path inside it. A shrunk scan is padded with empty
    points, which costs accuracy, so it is the fallback (``docs/concepts.md``, "Signal past
    a model's window"). ``excess``: :func:`_excess_by_path` of ``cap``, if already made.
    """
    if cap.kind != "confocal" or g.kind != "confocal" or cap.volume_bounds is not None:
        return None
    side = _wall_side(cap)
    excess = _excess_by_path(cap) if excess is None else excess
    if side is None or _share_past_window(excess, g, g.wall_size / side) <= BEYOND_WARN:
        return None
    p = _path_quantile(excess, SIGNAL_QUANTILE)
    if p is None or p <= 0:
        return None
    s = 2.0 * g.z_max / p
    return s if s < (g.wall_size / side) * (1 - 1e-3) else None


def _gate_direct_light(cap):
    """``cap`` with its direct light gated, and the step's description.

    The bins below ``metadata['direct_light_path_m']`` (the direct light a real capture
    records first) and the decay of that light after them, up to the first run of flat bins
    (:func:`nlosnet.reconstruct.signal_support`), are set to each scan point's background
    per bin, measured over the flat bins after the gate. A model measures the background on
    its earliest bins (those the hidden volume cannot produce); left at zero there, a real
    capture's background (as large as its signal) would pass into the model unsubtracted.
    Without enough flat bins the gated bins are set to zero.
    """
    from nlosnet.reconstruct import signal_support

    gate = cap.metadata.get("direct_light_path_m")
    if not isinstance(gate, int | float) or not gate > cap.t_start:
        return cap, []
    k = min(cap.n_bins, int(np.ceil((gate - cap.t_start) / cap.delta_t - 1e-9)))
    tr = np.array(cap.transient, copy=True)
    after = cap.crop_bins(k, cap.n_bins) if k < cap.n_bins else None
    sup = signal_support(after) if after is not None else None
    flat = sup.flat if sup is not None and sup.found else None
    w = max(1, (cap.n_bins - k) // 128)
    start = None
    if flat is not None and flat.size >= max(8, (cap.n_bins - k) // 20):
        runs = np.nonzero(np.convolve(np.diff(flat) == 1, np.ones(w), "valid") == w)[0]
        start = int(flat[runs[0]]) if runs.size else None
    if start is None:
        tr[:k] = 0
        return cap.replace(transient=tr), [f"direct light gated: the {k} bins below "
                                           f"{gate:.4g} m of path set to 0"]
    bg = np.asarray(after.transient)[flat].astype(np.float64).mean(0)
    tr = tr.astype(np.float32, copy=False)  # counts may be integers; a mean is not
    tr[:k + start] = bg.astype(np.float32)
    end = cap.t_start + (k + start) * cap.delta_t
    return cap.replace(transient=tr), [
        f"direct light gated: the {k + start} bins below {end:.4g} m of path (the direct "
        f"light to {gate:.4g} m and its decay) set to each point's "
        f"background, {bg.mean():.3g} counts per bin on average over {flat.size} flat bins"]


def _to_diffuse(cap):
    """A retroreflective capture (``metadata['radiometry']``) brought to the diffuse
    fall-off models are trained on, and the step's description.

    A confocal bin at path ``2 r`` holds the surface points at distance ``r``: diffuse
    ones return ``~ 1 / r^4``, retroreflective ones ``~ 1 / r^2`` (``docs/concepts.md``,
    materials). Each point's counts above its background (the mean over the flat bins of
    :func:`nlosnet.reconstruct.signal_support`) are divided by ``(r / r_ref)^2``, ``r_ref``
    half the median path of the signal, so counts near the signal keep their size (``r``
    held at its value where the signal starts, so the bins before it are not amplified;
    the result clipped at 0); the background stays flat, as a model measures it. Other
    captures, or ones without flat bins, are returned as they are.
    """
    from nlosnet.reconstruct import signal_support

    if cap.metadata.get("radiometry") != "retroreflective" or cap.kind != "confocal":
        return cap, []
    sup = signal_support(cap)
    pm = _path_quantile(_excess_by_path(cap, sup), 0.5)
    if not sup.found or sup.background is None or pm is None or pm <= 0:
        return cap, []
    path = cap.bin_centres
    r = np.clip(path, max(path[sup.k0], 1e-6), None) / 2  # no gain before the signal
    gain = (r / (pm / 2)) ** 2
    bg = sup.background.astype(np.float64)
    tr = np.clip(bg + (np.asarray(cap.transient, np.float64) - bg) / gain[:, None, None], 0,
                 None)
    md = {**cap.metadata, "radiometry": "diffuse"}
    return cap.replace(transient=tr.astype(np.float32), metadata=md), [
        f"retroreflective fall-off (1/r^2) brought to the diffuse one (1/r^4) the model "
        f"was trained on: each point's counts above its background divided by "
        f"(r / {pm / 2:.3g} m)^2, r half the path; albedo in the capture's radiometry"]


def _check_depths(cap, g, s: float, src) -> None:
    """Refuse a capture that records hidden depths outside the model's range (scaled by
    ``s`` into the model's frame)."""
    vb = cap.volume_bounds
    if vb is None:
        return
    z0, z1 = float(vb[0][2]) * s, float(vb[1][2]) * s
    if z0 < g.z_min - 1e-6 or z1 > g.z_max + 1e-6:
        raise CaptureError(f"hidden depths {vb[0][2]:.3g}-{vb[1][2]:.3g} m; this model covers "
                           f"{g.z_min / s:.3g}-{g.z_max / s:.3g} m at this wall size; use "
                           f"nlosnet reconstruct", file=src, field="volume_bounds")


def fit_exact(cap, geometry, source=None) -> Fitted:
    """Bring ``cap`` (a :class:`~nlosnet.capture.Capture`) to ``geometry`` exactly.

    Allowed: a time window that covers the model's (cropped to it, bins aligned), bins
    an integer fraction of the model's (summed), and a scan of the same wall region at an
    integer multiple of the model's points per side (``f x f`` blocks summed; the maps come
    back on the capture's grid). The capture's own methods do the work
    (:meth:`~nlosnet.capture.Capture.crop_time`, ``bin_time``, ``bin_space``) and
    :meth:`CaptureGeometry.check` (at the capture's scan resolution) refuses the rest; anything
    else raises :class:`CaptureError` naming the field.
    """
    import dataclasses

    g = geometry
    src = source or cap.source
    _check_depths(cap, g, 1.0, src)
    steps: list[str] = []
    k = _ratio(g.delta_t, cap.delta_t)
    if k is None:
        raise CaptureError(f"bin width {cap.delta_t:g} m; this model takes {g.delta_t:g} m or "
                           f"an integer fraction of it", file=src, field="delta_t")
    t_end = _window_end(g)
    eps = 1e-6 * max(1.0, abs(t_end))
    if cap.t_start > g.t_start + eps or cap.t_end < t_end - eps:
        raise CaptureError(f"time window [{cap.t_start:.4g}, {cap.t_end:.4g}) m of path; this "
                           f"model needs [{g.t_start:.4g}, {t_end:.4g}) m covered",
                           file=src, field="t_start")
    off = (g.t_start - cap.t_start) / cap.delta_t
    k0 = int(round(off))
    if abs(off - k0) > 1e-4:
        raise CaptureError(f"bins start at {cap.t_start:g} m, not on the model's bin edges "
                           f"(t_start {g.t_start:g} m, width {g.delta_t:g} m)", file=src,
                           field="t_start")
    n_fine, n_all = g.n_bins * k, cap.n_bins
    if k0 or n_all != n_fine:
        cap = cap.crop_bins(k0, k0 + n_fine)
        steps.append(f"time cropped to bins [{k0}, {k0 + n_fine}) of {n_all} "
                     f"([{g.t_start:.4g}, {t_end:.4g}) m)")
    if k > 1:
        cap = cap.bin_time(k)
        steps.append(f"{k} bins of {cap.delta_t / k:g} m summed into each {g.delta_t:g} m bin")
    h, w = cap.grid_shape
    f = (_ratio(h, g.n_points) if h == w else None) or 1
    dataclasses.replace(g, n_points=g.n_points * f).check(cap, source=src)
    if f > 1:
        cap = cap.bin_space(f)
        steps.append(f"{f}x{f} scan points summed into each of {g.n_points}x{g.n_points}; "
                     f"maps repeated back to {h}x{w}")
    return Fitted(np.ascontiguousarray(cap.transient, dtype=np.float32), f, steps)


def overlap_matrix(src_edges: np.ndarray, dst_edges: np.ndarray) -> np.ndarray:
    """``(n_dst, n_src)``: the fraction of each source interval inside each destination
    interval (edges increasing). Applied to counts it conserves them where the destination
    covers the source (count-conserving fractional rebinning)."""
    lo = np.maximum(dst_edges[:-1, None], src_edges[None, :-1])
    hi = np.minimum(dst_edges[1:, None], src_edges[None, 1:])
    width = np.diff(src_edges)[None, :]
    return np.clip(hi - lo, 0.0, None) / width


def fit_rescaled(cap, geometry, source=None, scale: float | None = None,
                 why: str | None = None) -> Fitted:
    """Bring a confocal capture of another wall size, scan density, bin width or time offset
    to ``geometry`` (``docs/concepts.md``, "Defaults"):

    1. **scale**: a confocal transient is the same scene scaled when wall, path and depth
       scale together, so the capture's frame is scaled by ``s = model wall / capture
       wall`` (its regular grid's side, ``n`` pixel pitches) and the model's depths are
       divided by ``s`` on the way back; ``s`` must lie in [0.5, 2]. With ``scale``
       (:func:`signal_scale`: a signal deeper than the model's depths at that scale) the
       capture is shrunk further, to ``scale`` rounded down to a whole number of the
       model's pixels (at least half its wall, and ``s >= 0.5``), and its scan is padded
       with empty points around it, centred in the model's wall (``why``, the reason,
       ends that step's description);
    2. (the direct light is gated before, by :func:`fit_capture`);
    3. **time**: count-conserving fractional rebinning onto the model's bins (each capture
       bin's counts split over the model bins it overlaps); a capture bin, once scaled, may
       not be wider than the model's;
    4. **space**: count-conserving area resampling of the scan grid onto the model's
       ``n x n`` pixels (or the ``k x k`` of them the shrunk scan covers); the maps come
       back by nearest pixel.

    A capture that records hidden-volume depths outside the model's range (scaled) is
    refused.
    """
    g = geometry
    src = source or cap.source
    grid = np.asarray(cap.sensor_grid_xyz, np.float64)
    h, w = grid.shape[:2]
    if h != w or h < 2:
        raise CaptureError(f"a {h}x{w} scan; this model takes square scans of 2 points or "
                           f"more per side", file=src, field="sensor_grid_xyz")
    side = _wall_side(cap)
    if side is None:
        raise CaptureError("the scan is not a regular square grid on the wall plane; resample "
                           "it or use nlosnet reconstruct", file=src, field="sensor_grid_xyz")
    s = g.wall_size / side
    if not (0.5 <= s <= 2.0):
        raise CaptureError(f"a {side:.3g} m wall region; this model ({g.wall_size:g} m) serves "
                           f"walls of {g.wall_size / 2:g}-{2 * g.wall_size:g} m; use nlosnet "
                           f"reconstruct", file=src, field="sensor_grid_xyz")
    n = g.n_points
    k, steps = n, [f"scaled by {s:.4g} into the model's frame (wall {side:.3g} m -> "
                   f"{g.wall_size:g} m; depths scaled back)"]
    if scale is not None and scale < s:
        pitch = g.wall_size / n
        k = int(np.floor(max(scale, 0.5) * side / pitch + 1e-6))
        k = min(n, max(k, -(-n // 2), int(np.ceil(0.5 * side / pitch - 1e-6))))
        if k < n:
            s = k * pitch / side
            steps = [f"shrunk: scaled by {s:.4g} into the model's frame (wall {side:.3g} m "
                     f"-> {s * side:.3g} m, {k}x{k} of the {n}x{n} points on the model's wall, "
                     f"the scan padded with empty points around it; depths scaled back)"
                     + (f": {why}" if why else "")]
    _check_depths(cap, g, s, src)
    dt, t0 = cap.delta_t * s, cap.t_start * s
    if dt > g.delta_t * (1 + 1e-6):
        raise CaptureError(f"bins of {cap.delta_t:g} m ({dt:g} m scaled); this model takes bins "
                           f"up to {g.delta_t / s:g} m at this wall size", file=src,
                           field="delta_t")
    tr = np.asarray(cap.transient, np.float64)
    need0, need1 = 2 * g.z_min, 2 * g.z_max  # the straight-ahead returns of its depths
    if t0 > need0 + 1e-6 or t0 + cap.n_bins * dt < need1 - 1e-6:
        raise CaptureError(f"time window [{cap.t_start:.4g}, {cap.t_end:.4g}) m of path; "
                           f"this model's depths need [{need0 / s:.4g}, {need1 / s:.4g}) m "
                           f"covered at this wall size", file=src, field="t_start")
    src_edges = t0 + np.arange(cap.n_bins + 1) * dt
    dst_edges = g.t_start + np.arange(g.n_bins + 1) * g.delta_t
    wt = overlap_matrix(src_edges, dst_edges)  # (T_m, T_c)
    live = np.nonzero(wt.any(0))[0]
    if live.size == 0:
        raise CaptureError(f"time window [{cap.t_start:.4g}, {cap.t_end:.4g}) m of path does "
                           f"not overlap the model's", file=src, field="t_start")
    tr = np.tensordot(wt[:, live], tr[live], axes=(1, 0))  # (T_m, H, W)
    steps.append(f"{cap.n_bins} bins of {cap.delta_t:g} m rebinned (count-conserving) into "
                 f"{g.n_bins} of {g.delta_t:g} m")
    o = (n - k) // 2  # the first model pixel the (shrunk) scan covers
    if h != n or k != n:
        edges_c = (o + np.arange(h + 1) * k / h) / n
        edges_m = np.arange(n + 1) / n
        ws = overlap_matrix(edges_c, edges_m)  # (n, h)
        tr = ws @ tr @ ws.T  # (T, n, n); two matrix products, not an unoptimised einsum
        if h != k:
            steps.append(f"{h}x{w} scan points resampled (count-conserving) onto {k}x{k}; "
                         f"maps back by nearest pixel")
    idx = o + np.minimum(((np.arange(h) + 0.5) * k / h).astype(int), k - 1)
    return Fitted(np.ascontiguousarray(tr, dtype=np.float32), 1, steps, idx, idx.copy(),
                  1.0 / s)


# ---------------------------------------------------------------------- in memory
def infer_captures(captures, model, sources=None) -> list[Reconstruction]:
    """Run ``model`` on captures in memory, as one batch: fit each to the model's geometry
    (:func:`fit_capture`), run, repeat the maps back to each capture's own grid and
    threshold the mask logit at 0.

    Parameters
    ----------
    captures : list of Capture
    model : OnnxModel or nlosnet.models.CheckpointModel
        Anything with ``geometry``, ``method``, ``info`` and ``run(batch) -> {'depth',
        'albedo', 'mask_logit'}``.
    sources : list, optional
        Names for error messages (default: each capture's ``source``).

    Returns
    -------
    list of Reconstruction
        ``runtime_s`` is the model call's wall time per capture of the batch; the metadata
        has the model's ``info`` and the fitting steps (``fitted``). A capture that cannot
        be fitted raises :class:`~nlosnet.errors.CaptureError` before the model runs.
    """
    sources = sources or [None] * len(captures)
    fits = [fit_capture(c, model.geometry, source=s)
            for c, s in zip(captures, sources, strict=True)]
    return run_fitted(captures, fits, model)


def run_fitted(captures, fits: list[Fitted], model) -> list[Reconstruction]:
    """The model on captures already fitted to it (:func:`infer_captures`' second half), as
    one batch (a capture served as interleaved sub-scans is ``phases^2`` items of it)."""
    x = np.concatenate([f.inputs() for f in fits])
    t0 = time.perf_counter()
    res = model.run(x)
    dt = (time.perf_counter() - t0) / len(fits)
    out, j = [], 0
    for cap, fit in zip(captures, fits, strict=True):
        shape, k = cap.grid_shape, fit.phases ** 2

        def mp(name, j=j, k=k, fit=fit):
            return fit.interleave(np.asarray(res[name][j:j + k]))

        j += k
        depth = mp("depth").astype(np.float32) * np.float32(fit.depth_scale)
        out.append(Reconstruction(
            model.method, fit.back(depth, shape),
            fit.back(mp("albedo").astype(np.float32), shape),
            fit.back(mp("mask_logit") > 0, shape), dt,
            metadata={**model.info, "fitted": fit.steps,
                      **({"depth_scale": fit.depth_scale} if fit.depth_scale != 1 else {})},
            sensor_grid=cap.sensor_grid_xyz))
    return out


def infer_capture(capture, model, source=None) -> Reconstruction:
    """Run ``model`` on one capture in memory (:func:`infer_captures`)."""
    return infer_captures([capture], model, [source])[0]


# ---------------------------------------------------------------------- files
@dataclass
class Item:
    """One capture to run: a file, or one sample of a dataset file."""

    path: Path
    index: int | None = None

    @property
    def stem(self) -> str:
        return self.path.stem if self.index is None else f"{self.path.stem}_{self.index:05d}"


def expand_inputs(specs) -> list[Item]:
    """Files, folders (their capture files, sorted) and globs -> the captures to run; a
    dataset file gives one item per sample."""
    from nlosnet.io import DatasetFile, detect_format

    paths: list[Path] = []
    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            found = sorted(q for q in p.iterdir()
                           if q.is_file() and q.suffix.lower() in CAPTURE_SUFFIXES)
            if not found:
                raise CaptureError(f"no capture files ({', '.join(CAPTURE_SUFFIXES)}) in "
                                   f"this folder", file=p)
            paths += found
        elif any(c in str(spec) for c in "*?["):
            found = sorted(Path(q) for q in glob.glob(str(spec), recursive=True)
                           if Path(q).is_file())
            if not found:
                raise CaptureError("no file matches this pattern", file=spec)
            paths += found
        else:
            paths.append(p)
    items: list[Item] = []
    for p in paths:
        if detect_format(p) == "nlosnet-dataset":
            with DatasetFile(p) as ds:
                items += [Item(p, i) for i in range(len(ds))]
        else:
            items.append(Item(p))
    seen: dict[str, Path] = {}
    for it in items:
        if it.stem in seen and seen[it.stem] != it.path:
            raise CaptureError(f"two inputs would both write '{it.stem}.h5' ({seen[it.stem]} "
                               f"and {it.path}); run them into different --out folders",
                               file=it.path)
        seen[it.stem] = it.path
    return items


def _read(item: Item):
    from nlosnet.io import read_capture

    return read_capture(item.path, index=item.index or 0)


def progress_bar(total: int, enabled: bool, desc: str):
    """A tqdm bar on stderr, or a silent stand-in (``enabled`` false, tqdm missing)."""
    try:
        from tqdm import tqdm
    except ImportError:
        enabled = False
        tqdm = None
    if not enabled:
        class _Null:
            n = 0  # blocks done, as tqdm counts them

            def update(self, n=1):
                self.n += n

            def set_postfix_str(self, s):
                pass

            def close(self):
                pass

        return _Null()
    import sys

    return tqdm(total=total, desc=desc, file=sys.stderr, dynamic_ncols=True)


class InferError(NlosError):
    """Some captures were refused; ``records`` holds the reconstructions written."""

    def __init__(self, message: str, records: list):
        super().__init__(message)
        self.records = records


def infer_files(model: OnnxModel, specs, out, *, batch: int = 1, png: bool = False,
                progress: bool = True, overwrite: bool = False) -> list[Reconstruction]:
    """Run ``model`` over captures and write ``out/<stem>.h5`` (and ``.png``) for each.

    Every output is checked before the first capture runs (:mod:`nlosnet.io.outputs`): none
    may be an input, and one that holds another run's result (another model or capture) is
    refused unless ``overwrite``. The folder ``out`` is made when the first file is
    written, so a run whose captures are all refused leaves no empty folder.

    Returns one :class:`~nlosnet.result.Reconstruction` per capture written (:func:`
    infer_captures`; ``path`` is the file, ``metadata`` names the capture and holds the
    fitting steps). A capture that cannot be read or fitted is skipped, the others are
    written, and then :class:`InferError` lists the refused ones (with the reconstructions
    of those written).
    """
    from nlosnet.io.outputs import check_paths, claim

    if int(batch) < 1:
        raise NlosError(f"--batch: expected >= 1, got {batch}")
    items = expand_inputs(specs)
    out = Path(out)
    inputs = {"MODEL": model.path,
              **{f"CAPTURES[{i}]": p for i, p in enumerate(dict.fromkeys(it.path
                                                                         for it in items))}}
    files: list[tuple[str, Path, dict]] = []
    for it in items:
        run = _run_of(model, it)
        files.append(("--out", out / f"{it.stem}.h5", run))
        if png:
            files.append(("--png", out / f"{it.stem}.png", run))
    check_paths([(label, path) for label, path, _ in files], inputs, folders={"--out": out})
    for label, path, run in files:
        claim(path, run, overwrite=overwrite, label=label)
    records: list[Reconstruction] = []
    refused: list[str] = []
    bar = progress_bar(len(items), progress, "infer")
    try:
        for start in range(0, len(items), int(batch)):
            chunk, caps, fits = [], [], []
            for it in items[start:start + int(batch)]:
                try:
                    cap = _read(it)
                    fit = fit_capture(cap, model.geometry, source=str(it.path))
                except CaptureError as exc:
                    log.error("%s", exc)
                    refused.append(str(exc))
                    bar.update(1)
                    continue
                chunk.append(it)
                caps.append(cap)
                fits.append(fit)
            if not chunk:
                continue
            results = run_fitted(caps, fits, model)
            for it, cap, res in zip(chunk, caps, results, strict=True):
                records.append(_write_one(model, it, cap, res, out, png))
                bar.update(1)
    finally:
        bar.close()
    if refused:
        more = f" (and {len(refused) - 1} more)" if len(refused) > 1 else ""
        raise InferError(f"{len(refused)} of {len(items)} captures refused, "
                         f"{len(records)} written: {refused[0]}{more}", records)
    return records


def _run_of(model: OnnxModel, it: Item) -> dict:
    """The run record of one capture's output: the model (its sha256) and the capture."""
    from nlosnet.io.outputs import run_record

    return run_record("infer", model_sha256=model.sidecar["sha256"],
                      capture=str(it.path.resolve()), index=it.index)


def _write_one(model, it, cap, res: Reconstruction, out, png) -> Reconstruction:
    """Write one capture's reconstruction (and figure); returns it with ``path`` set and
    ``metadata['png']`` when a figure was drawn."""
    res.metadata.update({"capture": it.path.name, "capture_path": str(it.path),
                         "capture_index": it.index,
                         "capture_format": cap.metadata.get("format"),
                         "run": _run_of(model, it)})
    path = out / f"{it.stem}.h5"
    res.write(path)
    res.path = path
    if png:
        from nlosnet.figures import maps_figure

        g, k = model.geometry, res.metadata.get("depth_scale", 1.0)
        png_path = maps_figure(out / f"{it.stem}.png", res.depth, res.albedo, res.mask,
                               cap.sensor_grid_xyz, (g.z_min * k, g.z_max * k),
                               title=f"{it.stem}: {model.name} ({res.runtime_s * 1e3:.1f} ms)",
                               run=res.metadata["run"])
        res.metadata["png"] = str(png_path)
    return res
