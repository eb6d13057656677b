"""Stress tests of numerical stability, per method.

Each case builds a capture (a small square patch parallel to the wall, rendered by the
three-bounce forward model of :mod:`baselines.forward`, so the right depth is known), runs a
method on it and reports ``pass``, ``fail``, ``rejected`` (the method refused the input
with an error that says why: a valid outcome) or ``n/a`` (the case does not apply, e.g. the
Wiener SNR of a method without one), with the measured deviation. No method may return NaN
or Inf for valid input: a non-finite map is a ``fail`` in every case.

==================  ===========================================================  ===========
case                what                                                          measured
==================  ===========================================================  ===========
float32_vs_float64  the same capture in both dtypes (classical methods)            rel. volume
                                                                                   deviation
wiener_snr_tiny     LCT with SNR 1e-8 (and 1e8: ``wiener_snr_huge``)             depth error
all_zero            a capture of zeros: maps all zero / no object, no NaN         max albedo
huge_counts         the capture scaled to a peak of 1e9 counts per bin            albedo dev.
saturated           every bin above 20 % of the peak clipped to it (pile-up)      depth error
hot_pixel           one bin of one scan point at 1e6 times the peak               finite only
few_photons         Poisson counts, 100 photons in the whole capture              finite only
odd_prime_grid      a 13 x 17 scan grid (odd, prime, not square)                  depth error
prime_bins          T = 251 bins (prime, not a power of two)                      depth error
tiny_bins           bin width 1 mm (the window is binned to ``max_bins``)         depth error
huge_bins           bin width 12 cm                                               depth error
==================  ===========================================================  ===========

Depth errors are measured at the patch's pixels and must stay below
``max(3 * plane spacing, 2 * bin width, 3 cm)``; deviations between dtypes below 1e-3 of the
volume's peak (float32 rounding after FFTs and sums of ~1e5 terms); the ``huge_counts``
albedo within 1e-3 of the unscaled capture's. ``size='small'`` (CI) uses 12 x 12 scans and
64-160 bins, ``'full'`` the default configuration (32 x 32 x 256). Models take the geometry
they were trained for (the base capture is built at it); other geometries are refused by
:func:`nlosnet.infer.fit_capture` (``rejected``).
"""

from __future__ import annotations

import logging
import math
import traceback
from dataclasses import dataclass

import numpy as np

from eval.runners import make_runner, method_key, resolve_method
from eval.settings import is_model
from nlosnet.errors import NlosError

log = logging.getLogger(__name__)

CASES = ("float32_vs_float64", "wiener_snr_tiny", "wiener_snr_huge", "all_zero",
         "huge_counts", "saturated", "hot_pixel", "few_photons", "odd_prime_grid",
         "prime_bins", "tiny_bins", "huge_bins")
DTYPE_RTOL = 1e-3
SCALE_ATOL = 1e-3


@dataclass
class Geometry:
    """A confocal capture geometry (wall region centred at the origin, t_start 0)."""

    nx: int = 12
    ny: int = 12
    n_bins: int = 96
    delta_t: float = 0.03
    wall: float = 0.8
    z: float = 0.5  # depth of the patch


def patch_capture(g: Geometry, patch: float = 0.2):
    """A square patch of side ``patch`` at depth ``g.z`` facing the wall, rendered with the
    three-bounce model (wall and surface cosines); returns ``(Capture, patch mask (H, W))``."""
    import torch

    from baselines import Scan, ThreeBounceOperator, VoxelGrid
    from nlosnet.capture import Capture
    from nlosnet.grids import pixel_centres, wall_grid

    height = g.wall * g.ny / g.nx
    grid = wall_grid(g.wall, g.nx, height, g.ny)
    m = 9
    vox = VoxelGrid(torch.as_tensor(pixel_centres(patch, m, 0.03)),
                    torch.as_tensor(pixel_centres(patch, m, -0.02)),
                    torch.tensor([g.z], dtype=torch.float64))
    normals = torch.zeros(*vox.shape, 3, dtype=torch.float64)
    normals[..., 2] = -1.0
    op = ThreeBounceOperator(Scan("confocal", grid, g.delta_t, 0.0, g.n_bins), vox,
                             wall_cosines=True, voxel_normals=normals)
    with torch.no_grad():
        y = op.A(torch.ones(1, *vox.shape, dtype=torch.float64))[0].numpy()
    y = y / max(float(y.max()), 1e-300) * 1000.0
    xs, ys = grid[0, :, 0], grid[:, 0, 1]
    inside_x = np.abs(xs - 0.03) < patch / 2
    inside_y = np.abs(ys + 0.02) < patch / 2
    mask = inside_y[:, None] & inside_x[None, :]
    cap = Capture(transient=y.astype(np.float32), kind="confocal", sensor_grid_xyz=grid,
                  delta_t=g.delta_t, t_start=0.0,
                  volume_bounds=np.array([[-g.wall / 2, -height / 2, 0.3],
                                          [g.wall / 2, height / 2, 1.2]]),
                  metadata={"made_by": "eval.stress", "noise": "none"})
    return cap, mask


def base_geometry(size: str) -> Geometry:
    if size == "small":
        return Geometry()
    if size == "full":
        return Geometry(32, 32, 256, 0.01, 1.0, 0.6)
    raise ValueError(f"size: expected 'small' or 'full', got {size!r}")


def model_geometry(runner) -> Geometry:
    g = runner.geometry
    return Geometry(g.n_points, g.n_points, g.n_bins, g.delta_t, g.wall_size,
                    0.5 * (g.z_min + g.z_max))


def _case_inputs(case: str, g: Geometry, seed: int):
    """``(capture, patch mask, expected depth or None, setting)`` of one case."""
    import dataclasses

    if case == "odd_prime_grid":
        g = dataclasses.replace(g, nx=17, ny=13)
    elif case == "prime_bins":
        g = dataclasses.replace(g, n_bins=251 if g.n_bins < 251 else 509,
                                delta_t=g.delta_t * g.n_bins / (251 if g.n_bins < 251 else 509))
    elif case == "tiny_bins":
        g = dataclasses.replace(g, delta_t=0.001, n_bins=int(round(g.n_bins * g.delta_t / 0.001)))
    elif case == "huge_bins":
        g = dataclasses.replace(g, delta_t=0.12, n_bins=max(12, int(g.n_bins * g.delta_t / 0.12)))
    cap, mask = patch_capture(g)
    tr = cap.transient.astype(np.float64)
    if case == "all_zero":
        tr = np.zeros_like(tr)
    elif case == "huge_counts":
        tr = tr / tr.max() * 1e9
    elif case == "saturated":
        tr = np.minimum(tr, 0.2 * tr.max())
    elif case == "hot_pixel":
        tr = tr.copy()
        tr[tr.shape[0] // 3, 0, tr.shape[2] - 1] = 1e6 * tr.max()
    elif case == "few_photons":
        rng = np.random.default_rng(seed)
        tr = rng.poisson(tr / tr.sum() * 100.0).astype(np.float64)
    cap = cap.replace(transient=tr.astype(np.float32))
    expect = None if case in ("all_zero", "hot_pixel", "few_photons") else g.z
    setting = {}
    if case == "wiener_snr_tiny":
        setting = {"snr": 1e-8}
    elif case == "wiener_snr_huge":
        setting = {"snr": 1e8}
    return cap, mask, expect, setting, g


def _tolerance(g: Geometry, planes: np.ndarray | None) -> float:
    dz = float(np.median(np.diff(planes))) if planes is not None and len(planes) > 1 else 0.0
    return max(3 * dz, 2 * g.delta_t, 0.03)


def _result(method, case, status, deviation=None, detail=""):
    if deviation is not None and not math.isfinite(deviation):
        deviation = None
    return {"method": method, "case": case, "status": status, "deviation": deviation,
            "detail": detail}


def run_case(method: str, runner, case: str, base: Geometry, seed: int = 0) -> dict:
    """One stress case for one method (``runner`` from :func:`eval.runners.make_runner`)."""
    key = method_key(method)
    model = is_model(method)
    if case.startswith("wiener") and method != "lct":
        return _result(key, case, "n/a", detail="no Wiener SNR parameter")
    if case == "float32_vs_float64" and model:
        return _result(key, case, "n/a", detail="models run in float32")
    cap, mask, expect, setting, g = _case_inputs(case, base, seed)
    try:
        if case == "float32_vs_float64":
            from nlosnet.reconstruct import reconstruct_capture

            r32 = reconstruct_capture(cap, method, dtype="float32")
            r64 = reconstruct_capture(cap, method, dtype="float64")
            if not (np.isfinite(r32.volume).all() and np.isfinite(r64.volume).all()):
                return _result(key, case, "fail", detail="NaN or Inf in the volume")
            peak = float(np.abs(r64.volume).max())
            dev = float(np.abs(r32.volume - r64.volume).max()) / max(peak, 1e-300)
            ok = dev <= DTYPE_RTOL
            return _result(key, case, "pass" if ok else "fail", dev,
                           f"max |V32 - V64| / max |V64| (bar {DTYPE_RTOL:g})")
        out = runner(cap, setting)
        planes = out.z
    except (NlosError, ValueError) as exc:
        return _result(key, case, "rejected", detail=str(exc).replace("\n", " ")[:300])
    except Exception as exc:  # a crash is a failure, reported with its type
        log.debug("%s", traceback.format_exc())
        return _result(key, case, "fail", detail=f"{type(exc).__name__}: {exc}"[:300])
    if not out.finite():
        return _result(key, case, "fail", detail="NaN or Inf in the maps")
    if case == "all_zero":
        if model:
            frac = float(out.mask.mean())
            return _result(key, case, "pass" if frac == 0 else "fail", frac,
                           "fraction of pixels the mask claims (must be 0)")
        peak = float(np.abs(out.albedo).max())
        ok = peak == 0 and not out.mask.any()
        return _result(key, case, "pass" if ok else "fail", peak,
                       "max albedo of a zero capture (must be 0, empty mask)")
    if case == "huge_counts":
        ref_cap, _, _, _, _ = _case_inputs("none", base, seed)
        ref = runner(ref_cap, {})
        dev = float(np.abs(out.albedo / max(out.albedo.max(), 1e-30)
                           - ref.albedo / max(ref.albedo.max(), 1e-30)).max())
        derr = float(np.abs(out.depth[mask] - ref.depth[mask]).max())
        ok = dev <= SCALE_ATOL * (10 if model else 1) and derr <= 1e-3 * (10 if model else 1)
        return _result(key, case, "pass" if ok else "fail", dev,
                       f"max |albedo - albedo at 1e3 peak| (normalised; depth change "
                       f"{derr * 1000:.2g} mm)")
    if expect is None:
        return _result(key, case, "pass", None, "finite maps")
    err = float(np.median(np.abs(out.depth[mask] - expect)))
    tol = _tolerance(g, planes) if not model else max(0.05, 2 * g.delta_t)
    return _result(key, case, "pass" if err <= tol else "fail", err,
                   f"median |depth - {expect:g} m| on the patch (m), bar {tol:.3g} m")


def stress(methods, size: str = "small", cases=CASES, seed: int = 0,
           progress: bool = True) -> dict:
    """Run every case for every method; returns ``{'size', 'cases': [...]}``."""
    resolved = [resolve_method(m) for m in methods]
    unknown = set(cases) - set(CASES)
    if unknown:
        raise ValueError(f"cases: unknown {sorted(unknown)}; expected some of {CASES}")
    from nlosnet.infer import progress_bar
    from nlosnet.reconstruct import quiet_log

    out = []
    bar = progress_bar(len(resolved) * len(cases), progress, "stress")
    with quiet_log():  # the table says it all; -vv shows each case and reconstruction
        for m in resolved:
            runner = make_runner(m)
            base = model_geometry(runner) if is_model(m) else base_geometry(size)
            for case in cases:
                res = run_case(m, runner, case, base, seed)
                log.debug("stress %s %s: %s %s", res["method"], case, res["status"],
                          res["deviation"])
                out.append(res)
                bar.update()
    bar.close()
    return {"size": size, "seed": seed, "cases": out}


def markdown(stress_result: dict) -> str:
    from eval.report import _md_table, _stress_rows, stress_summary

    return stress_summary(stress_result) + "\n\n" + _md_table(*_stress_rows(stress_result))
