"""Classical reconstructions of a :class:`~nlosnet.capture.Capture` (the CLI's engine).

Turns a capture into the tensors and geometry of :mod:`baselines`, applies the defaults of
``docs/concepts.md`` that make every method work with no flags, runs the method and returns the
maps on the capture's own sensor grid:

- direct light gated: bins whose path is shorter than ``metadata['direct_light_path_m']``
  (recorded by the Stanford reader: its first 600 native bins) are dropped;
- depth range: the capture's hidden-volume bounds when it records them; otherwise from the
  nearest depth the signal's earliest return allows (less a margin of the timing response;
  never nearer than the direct-light gate) to the farthest depth its latest return, or the
  time window, reaches (``docs/concepts.md``, "Defaults");
- long windows are binned in time so that at most ``max_bins`` bins remain (the Stanford
  captures' 4 ps bins become 12 ps);
- radiometry from ``metadata['radiometry']`` (``'retroreflective'`` for the Stanford
  captures, ``'diffuse'`` otherwise);
- the signal's support in time is estimated from the counts summed over scan points
  (:func:`signal_support`): without known hidden-volume bounds the depth range ends where
  the latest return can come from, and a constant per-point background (ambient light, dark
  counts), measured on the bins outside the support, is subtracted;
- a capture with no time structure (all zeros, or the same count in every bin) holds no
  object: the result has an empty mask and ``metadata['no_signal']`` says why.

:func:`default_method` picks the method when none is given: the fastest one accurate for
the capture's kind.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from baselines import registry
from nlosnet.capture import Capture
from nlosnet.errors import CaptureError
from nlosnet.result import Reconstruction

log = logging.getLogger(__name__)

DEFAULT_MAX_BINS = 512
DEFAULT_MASK_FRACTION = 0.25


def methods() -> tuple[str, ...]:
    """The registered method names (:mod:`baselines.registry`), in registry order."""
    return registry.names()


def default_method(capture: Capture) -> tuple[str, str]:
    """The method ``reconstruct`` uses when none is given, and why.

    The fastest method that is accurate for the capture's kind, as measured: confocal
    captures get the LCT (on the default configuration's test split it has the lowest depth
    error of the classical methods, the model card's table, and is among the fastest);
    single-laser captures get the fast phasor-field RSD (``bench/bench_near_range.py --kind
    single_laser``: 47.5 mm mean depth RMSE against 72.6 for ``pf`` and 298 for the LCT
    through moveout, in 0.45 s); exhaustive captures get phasor-field back-projection
    (``pf``), which uses every laser-sensor pair through the full geometry (as ``rsd`` does,
    at about its cost on 16 x 16 lasers x 16 x 16 sensors; the LCT, f-k and the solvers see
    them through moveout).

    Returns
    -------
    (str, str)
        The method and a one-line reason.
    """
    if capture.kind == "confocal":
        return "lct", ("confocal capture: the light-cone transform is the most accurate "
                       "classical method on confocal scans and among the fastest")
    if capture.kind == "single_laser":
        return "rsd", ("single-laser capture: the phasor-field RSD is the most accurate "
                       "classical method on single-laser scans and among the fastest, using "
                       "the whole scan")
    return "pf", ("exhaustive capture: phasor-field back-projection uses every laser-sensor "
                  "pair through the full three-bounce geometry")


def moveout_warning(capture: Capture, method: str) -> str | None:
    """Why ``method`` sees only part of a non-confocal capture (``None`` when it does not)."""
    if not registry.get(method).uses_moveout(capture.kind):
        return None
    whole = [m for m in methods() if m not in registry.moveout_methods(capture.kind)]
    return (f"{method} on a {capture.kind.replace('_', '-')} capture: normal moveout turns it "
            f"into a virtual confocal scan at the laser-sensor midpoints, so only the hidden "
            f"region in front of those midpoints is imaged; {', '.join(whole)} use the whole "
            f"scan")


@contextlib.contextmanager
def quiet_log() -> Iterator[None]:
    """Silence this module's one INFO line per reconstruction for a block (evaluations and
    stress tests run thousands); ``-vv`` (DEBUG) keeps them. The level is restored after."""
    level = log.level
    if not log.isEnabledFor(logging.DEBUG):
        log.setLevel(logging.WARNING)
    try:
        yield
    finally:
        log.setLevel(level)


@dataclass
class Support:
    """Where a capture's signal lies in time, and its background.

    Attributes
    ----------
    k0, k1 : int
        Bins ``[k0, k1)`` that hold the signal (with a margin).
    background : numpy.ndarray or None
        Per-scan-point background per bin (the transient's shape without time), measured on
        the bins outside ``[k0, k1)``; ``None`` when too few bins lie outside.
    level : float
        Background of the counts summed over scan points, per bin.
    found : bool
        Whether any bin holds signal above the background; ``False`` for a capture with no
        time structure (all zeros, or the same count in every bin), whose support is then
        the whole window.
    flat : numpy.ndarray or None
        Every flat bin (within 3 standard deviations of the level), inside the support as
        well: the quiet bins between the decay of gated direct light and the first hidden
        return are among them.
    """

    k0: int
    k1: int
    background: np.ndarray | None
    level: float
    found: bool = True
    flat: np.ndarray | None = None


def signal_support(capture: Capture, sigmas: float = 6.0, rel: float = 0.01) -> Support:
    """Estimate the bins that hold signal from the counts summed over scan points.

    The summed histogram is smoothed over ``w = max(1, T // 128)`` bins; its background
    level is the 20th percentile, and bins count as signal where the smoothed histogram
    exceeds it by ``sigmas`` Poisson standard deviations and by ``rel`` of the peak above
    it. The support runs from the first to the last such bin, widened by ``2 w`` bins on
    each side. The per-point background is the mean over the *flat* bins, those within
    3 standard deviations of the level (so signal tails and the decay of gated direct light
    are left out); ``None`` when fewer than ``max(8, T // 20)`` bins are flat.
    """
    tr = np.asarray(capture.transient)
    t = tr.shape[0]
    h = tr.reshape(t, -1).sum(1, dtype=np.float64)
    w = max(1, t // 128)
    hs = np.convolve(h, np.ones(w) / w, mode="same")
    level = float(np.percentile(hs, 20))
    sd = math.sqrt(max(level, 0.0) / w)
    thresh = level + max(sigmas * sd, rel * (hs.max() - level))
    above = np.nonzero(hs > thresh)[0]
    if above.size == 0:
        return Support(0, t, None, level, found=False)
    k0, k1 = max(0, int(above[0]) - 2 * w), min(t, int(above[-1]) + 1 + 2 * w)
    every = np.nonzero(hs <= level + 3 * sd + 1e-9 * max(level, 1.0))[0]
    flat = every[(every < k0) | (every >= k1)]
    bg = None
    if flat.size >= max(8, t // 20):
        bg = tr[flat].astype(np.float64).mean(0)
    return Support(k0, k1, bg, level, flat=every)


def timing_margin(capture: Capture) -> float:
    """Path (m) by which the depth range's near end stays short of the earliest return: the
    system's timing response (``metadata['timing_fwhm_m']`` when the capture records it)
    and at least four bins, which the temporal filters of the phasor methods need before
    the first return (``bench/bench_near_range.py``: with two, RSD lost 2 mm of depth RMSE
    on 36 scenes; with four it is within 0.3 mm of the range from the wall)."""
    fwhm = capture.metadata.get("timing_fwhm_m")
    fwhm = float(fwhm) if isinstance(fwhm, int | float) and math.isfinite(fwhm) else 0.0
    return max(fwhm, 4 * capture.delta_t)


def prepare(capture: Capture, zmin: float | None = None, zmax: float | None = None,
            max_bins: int = DEFAULT_MAX_BINS, subtract_background: bool = True,
            near_from_support: bool = True
            ) -> tuple[Capture, tuple[float, float], dict, np.ndarray | None]:
    """Gate direct light, choose the depth range, measure the background, bin long windows.

    ``near_from_support=False`` starts the depth range at the wall (or the gate) instead of
    at the earliest return, as before that default (kept for ``bench/bench_near_range.py``).

    Returns
    -------
    (Capture, (zmin, zmax), dict, numpy.ndarray or None)
        The capture to reconstruct, the depth range, what was done (for metadata), and the
        per-point background per bin of the returned capture to subtract (``None``: none).
    """
    notes: dict[str, Any] = {}
    cap = capture
    gate = cap.metadata.get("direct_light_path_m")
    if gate is not None and gate > cap.t_start:
        cap = cap.crop_time(path_min=float(gate))
        notes["gated_below_path_m"] = float(gate)
    scan = cap.to_scan()
    vb = cap.volume_bounds
    z_near = None
    if zmin is not None:
        z_near = float(zmin)
    elif vb is not None:
        z_near = float(vb[0][2])
    elif gate is not None:
        z_near = float(gate) / 2
    try:
        lo, hi = scan.default_z_range(z_near)
    except ValueError as exc:
        raise CaptureError(str(exc), file=capture.source, field="transient") from None
    support = signal_support(cap)
    notes["signal_found"] = bool(support.found)
    if (near_from_support and zmin is None and vb is None and support.found
            and support.k0 > 0):
        # nothing returns before the support's start: no voxel nearer than it can answer
        path0 = cap.t_start + support.k0 * cap.delta_t - timing_margin(cap)
        near = scan.nearest_depth(path0)
        if near > lo:
            notes["zmin_from_signal_support"] = near
            lo = near
    if zmax is not None:
        hi = float(zmax)
    elif vb is not None:
        hi = min(hi, float(vb[1][2]))
    elif support.k1 < cap.n_bins:
        # nothing returns after the support's end: no voxel farther than it can reach
        try:
            reach = scan.crop(0, support.k1).default_z_range(lo)[1]
        except ValueError:
            reach = hi
        if reach < hi:
            notes["zmax_from_signal_support"] = reach
            hi = reach
    background = None
    if subtract_background and support.background is not None and support.level > 0:
        background = support.background
        notes["background_subtracted_per_bin"] = float(background.mean())
    if not (0 < lo < hi):
        raise CaptureError(f"depth range [{lo:.4g}, {hi:.4g}] m is empty; expected "
                           f"0 < zmin < zmax", file=capture.source, field="zmin/zmax")
    k0, k1 = scan.bin_window((lo, hi))
    if k1 - k0 > max_bins:
        factor = math.ceil((k1 - k0) / max_bins)
        n_keep = ((cap.n_bins - k0) // factor) * factor
        cap = cap.crop_bins(k0, k0 + n_keep)
        cap = cap.bin_time(factor)
        notes["time_binned_by"] = factor
        if background is not None:
            background = background * factor
    notes["z_range_m"] = [lo, hi]
    return cap, (lo, hi), notes, background


def reconstruct_capture(capture: Capture, method: str, *, zmin: float | None = None,
                        zmax: float | None = None, depth_planes: int | None = None,
                        dtype: str = "float32", device: str = "cpu",
                        mask_fraction: float = DEFAULT_MASK_FRACTION,
                        max_bins: int = DEFAULT_MAX_BINS, subtract_background: bool = True,
                        near_from_support: bool = True, **options) -> Reconstruction:
    """Reconstruct a capture with one classical method.

    Parameters
    ----------
    capture : Capture
        Any kind the method takes (its registry entry: directly or through normal
        moveout).
    method : str
        A registered method (:mod:`baselines.registry`).
    zmin, zmax : float, optional
        Depth range (m); defaults as in the module docstring.
    depth_planes : int, optional
        Number of depth planes (method default otherwise).
    dtype : {'float32', 'float64'}
    device : str
        Torch device.
    mask_fraction : float
        Mask threshold as a fraction of the albedo peak.
    max_bins : int
        Longest time window reconstructed without binning.
    subtract_background : bool
        Subtract the per-point background measured outside the signal's support.
    near_from_support : bool
        Start the depth range at the nearest depth the earliest return allows when the
        capture records no hidden-volume bounds (default); ``False``: at the wall.
    **options
        The method's options (its registry entry, with their defaults).

    Returns
    -------
    Reconstruction
        ``runtime_s`` is the wall time of building the method and running it, without I/O.
    """
    import torch

    from baselines.maps import volume_maps
    from baselines.methods import Reconstructor
    from baselines.nmo import resample_lateral

    if method not in registry.METHODS:
        raise CaptureError(f"unknown method {method!r}; expected one of {methods()}",
                           field="method")
    if dtype not in ("float32", "float64"):
        raise CaptureError(f"dtype must be float32 or float64, got {dtype!r}", field="dtype")
    cap, z_range, notes, background = prepare(capture, zmin, zmax, max_bins,
                                              subtract_background, near_from_support)
    if not notes["signal_found"]:
        return _no_signal(capture, cap, method, z_range, depth_planes, notes)
    tdtype = getattr(torch, dtype)
    tau = cap.to_tensor(device=device, dtype=tdtype, batch=True)
    if background is not None:
        tau = tau - torch.as_tensor(background, dtype=tdtype, device=device)[None, None]
    radiometry = cap.metadata.get("radiometry", "diffuse")
    scan = cap.to_scan()
    t0 = time.perf_counter()
    try:
        with torch.no_grad():
            rec = Reconstructor(method, scan, z_range, depth_planes=depth_planes,
                                radiometry=radiometry, **options).to(device)
            vol = rec(tau)
            if rec.output_axes is not None and vol.shape[-2:] != tuple(scan.grid_shape):
                vol = resample_lateral(vol, rec.output_axes, scan.sensor_grid)
            maps = volume_maps(vol, rec.z, mask_fraction)
    except ValueError as exc:
        raise CaptureError(f"{method}: {exc}", file=capture.source) from None
    runtime = time.perf_counter() - t0
    notes.update({"method_options": {k: v for k, v in options.items()},
                  "radiometry": radiometry, "dtype": dtype, "mask_fraction": mask_fraction,
                  "map_power": registry.get(method).map_power, "depth_planes": int(rec.z.numel()),
                  "kind": capture.kind})
    log.info("%s: %s reconstruction in %.3f s (%d planes over [%.3g, %.3g] m)",
             capture.source or "capture", method, runtime, rec.z.numel(), *z_range)
    return Reconstruction(method, maps.depth[0].cpu().numpy().astype(np.float32),
                          maps.albedo[0].cpu().numpy().astype(np.float32),
                          maps.mask[0].cpu().numpy(), runtime,
                          vol[0].cpu().numpy().astype(np.float32), rec.z.cpu().numpy(), notes,
                          capture.sensor_grid_xyz)


def _no_signal(capture: Capture, cap: Capture, method: str, z_range, depth_planes,
               notes: dict) -> Reconstruction:
    """The result of a capture with no time structure: no object, an empty mask.

    Every method would turn a flat histogram into structure (the LCT's mask covered 804 of
    1024 pixels of a uniform capture); without a return above the background there is
    nothing to place, exactly as for an all-zero capture.
    """
    n = int(depth_planes or 2)
    z = np.linspace(z_range[0], z_range[1], n).astype(np.float64)
    shape = cap.grid_shape
    total = float(np.asarray(capture.transient, np.float64).sum())
    what = ("no counts" if total == 0 else
            "no time structure (every time bin holds the same counts)")
    notes.update({"no_signal": f"{what}: no return above the background, so no object",
                  "kind": capture.kind, "depth_planes": n})
    log.debug("%s: %s; the mask is empty", capture.source or "capture", notes["no_signal"])
    zeros = np.zeros(shape, np.float32)
    return Reconstruction(method, zeros, zeros.copy(), np.zeros(shape, bool), 0.0,
                          np.zeros((n, *shape), np.float32), z, notes, capture.sensor_grid_xyz)
