"""Benchmark the classical reconstructions: time, peak memory, error, skips, and y-tal.

Run::

    .venv/bin/python bench/bench_baselines.py [--repeats 5] [--ytal-python PY] [--quick]
    .venv/bin/python bench/bench_baselines.py --methods lct cgls sart admm --no-skip-table

Captures: the built-in default scene (``nlosnet.default_scene``: a T at 0.55 m and a square at
0.85 m) rendered by the forward model, blurred by the 60 ps detector jitter and Poisson
sampled at 1e4 photons per scan point (seed 0), at the standard sizes:

- confocal 32 x 32 x 256 (1 m wall, 1 cm bins) to 32 planes over the hidden volume
  z in [0.3, 1.2] m (bp, fbp, pf, rsd; lct and f-k on their native planes), and fbp to
  64^3 voxels (``xy_upsample=2``, 64 planes);
- confocal 64 x 64 x 512 (5 mm bins), 64 planes;
- single-laser 32 x 32 x 256 (laser 0.25 m right of the wall centre), 32 planes. Normal
  moveout (lct, f-k) images only the region under the laser-sensor midpoints (the half of
  the wall around the laser): the true shapes outside it count as depth error; y-tal's bp
  and fbp beside it;
- exhaustive 16 x 16 lasers x 16 x 16 sensors x 256 bins (``exh16``: the lasers scanned over
  the sensors' own grid, 1e4 photons per pair), 32 planes; y-tal's bp and fbp beside it.

Each measurement runs in its own process (so peak memory is that method's). Per repeat the
method is built, run once and run again: ``build`` is the median time to build it (most
tables and kernels are made on the first run, in the input's precision), ``total`` the
median of build + first run (what a one-off CLI call costs, and what the bars and the y-tal
ratios use), ``run`` the median of the second run (a built layer, as in training),
``first`` the first build + run in the fresh process, ``mem`` the peak resident memory
above the process's level before building (MB; Linux ``clear_refs``).
Errors against the ground truth on the sensor grid: depth RMSE on the true mask (mm) and
albedo PSNR after a least-squares scale (dB). The skip table rebuilds each method with the
time crop off (``baselines.geometry.time_crop(False)``) on a 32 x 32 x 512 capture of the
same scene whose hidden volume is known to lie in z in [0.45, 0.95] m (the window is longer
than the volume needs, as in the Stanford captures), and bp with half the scan points empty
without and with skipping them; for bp and fbp also voxels over the volume only against
every depth the window reaches; for bp and pf on the exhaustive case (when it runs) the
reciprocal pairs folded against the same capture with its lasers listed in reverse order
(nothing to fold). ``--bias-table`` adds each method's depth bias on noise-free planes
rendered as the default scene is (:func:`plane_capture`) at four depths (40 planes 2.5 mm
apart around each; y-tal's bp, fbp and, on exhaustive captures, pf_dev beside them with
``--ytal-python``): the 32-plane error columns above lie between planes 2.8 cm apart, where
a bias of a few mm picks the plane.
``--ytal-recentred`` also runs y-tal's phasor methods (its fbp, pf, pf_dev) with the offset
its wavelet adds (measured by the driver: an impulse comes out half a bin early) taken out of
the capture's time axis, a "re-centred" column and rows beside its own: their errors without
that shift (y-tal 0.20's pf_dev refuses a capture whose ``t_start`` is not 0, an error in its
row). ``--mitsuba-table`` adds every method's depth RMSE on four check-set scenes
(:data:`MITSUBA_SCENES`, ``data_gen/checkset/scenes.yaml``) rendered by Mitsuba
(:func:`data_gen.render.render`) at each case's geometry and noised as the default scene is,
y-tal's beside them with ``--ytal-python`` (Mitsuba and libLLVM 19 needed:
``scripts/setup.sh``).
With ``--ytal-python`` (an interpreter with y-tal 0.20 and
pyfftw) y-tal runs on the same captures and the table gives our speed-up over y-tal's
nearest method (its ``pf`` is RSD, on exhaustive captures its ``pf_dev`` with the virtual
illumination focused on each voxel, one call per depth plane as y-tal 0.20 needs; its ``fbp``
is Morlet-filtered BP; lct is compared with its f-k). y-tal is not a dependency:
``python3.11 -m venv /tmp/ytal && /tmp/ytal/bin/pip install -c constraints.txt torch==2.13.0
y-tal==0.20.0 pyfftw``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from baselines import registry

HERE = Path(__file__).resolve().parent
METHODS = registry.names(iterative=False)
ITERATIVE = registry.names(iterative=True)  # the iterative solvers: rows on request (--methods)
YTAL_NEAREST = {"bp": "bp", "fbp": "fbp", "pf": "fbp", "rsd": "pf", "lct": "fk", "fk": "fk"}
# on exhaustive captures y-tal's RSD is pf_dev (its pf takes confocal and single-laser ones)
YTAL_NEAREST_EXHAUSTIVE = {"rsd": "pf_dev"}
Z_RANGE = (0.3, 1.2)
CASES = {
    "conf32": dict(label="confocal 32x32x256", kind="confocal", n=32, bins=256, dt=0.01,
                   planes=32),
    "conf64": dict(label="confocal 64x64x512", kind="confocal", n=64, bins=512, dt=0.005,
                   planes=64),
    "single32": dict(label="single-laser 32x32x256", kind="single_laser", n=32, bins=256,
                     dt=0.01, planes=32),
    "exh16": dict(label="exhaustive 16^2x16^2x256", kind="exhaustive", n=16, bins=256,
                  dt=0.01, planes=32),
}
# the skip table: a window twice as long as the default, the hidden volume known to lie in
# z in [0.45, 0.95] m (the scene's shapes are at 0.55 and 0.85 m)
SKIP_CASE = dict(label="confocal 32x32x512", kind="confocal", n=32, bins=512, dt=0.01,
                 planes=32)
SKIP_Z = (0.45, 0.95)
# the bias table (--bias-table): a 0.4 m square plane at each depth, 40 planes 2.5 mm apart
# over +-5 cm around it, the mean signed depth error over the plane's inner 0.3 m
BIAS_DEPTHS = (0.513, 0.547, 0.582, 0.618)
BIAS_PLANES = 40
BIAS_METHODS = ("bp", "fbp", "pf", "rsd", "lct", "fk")
# the Mitsuba table (--mitsuba-table): these check-set scenes (data_gen/checkset/scenes.yaml)
# rendered by Mitsuba at each case's geometry, noised as the default scene is
MITSUBA_SCENES = ("plane_0.55", "steps", "sphere", "several")
MITSUBA_SPP = 1024
YTAL_WANT = {"conf32": ["bp", "fbp", "pf", "fk"], "conf64": ["pf", "fk"],
             "single32": ["bp", "fbp"], "exh16": ["bp", "fbp", "pf_dev"]}
# (case, method, variant label, options); bars: (case, method, variant) -> seconds (total)
BARS = {("conf64", "lct", ""): 0.5, ("conf64", "fk", ""): 0.8, ("conf64", "rsd", ""): 1.5,
        ("conf32", "fbp", "to 64^3"): 1.0}


def case_geometry(case: dict):
    """``(config, scan)`` of a case: the default configuration's geometry at the case's
    size (a single laser 0.25 m right of the wall centre). An exhaustive case scans the
    lasers over the sensors' own grid (a scanned grid, as the Zaragoza captures); its
    config, for the ground truth, is the confocal one of that grid."""
    from baselines import Scan
    from nlosnet.geometry import CaptureGeometry

    exhaustive = case["kind"] == "exhaustive"
    cfg = CaptureGeometry(kind="confocal" if exhaustive else case["kind"],
                          n_points=case["n"], n_bins=case["bins"], delta_t=case["dt"],
                          laser_spot=(0.25, 0.0))
    scan = cfg.template().to_scan()
    if exhaustive:
        scan = Scan("exhaustive", scan.sensor_grid, scan.delta_t, scan.t_start, scan.n_bins,
                    scan.sensor_grid)
    return cfg, scan


def _capture_dict(case: dict, cfg, scan, transient, depth, mask, albedo) -> dict:
    """What a measurement child reads (:func:`child`): the transient, its geometry and its
    ground truth."""
    laser = np.zeros((1, 1, 3)) if scan.laser_grid is None else scan.laser_grid.numpy()
    return dict(transient=transient, grid=scan.sensor_grid.numpy(), laser=laser,
                kind=case["kind"], delta_t=cfg.delta_t, t_start=cfg.t_start, depth=depth,
                mask=mask, albedo=albedo)


def make_capture(case: dict, seed: int = 0):
    """Noisy capture and ground truth of the default scene for one case."""
    from nlosnet.default_scene import render_scene, render_transient, scene_ground_truth

    cfg, scan = case_geometry(case)
    if scan.kind == "exhaustive":
        clean = render_transient(scan, wall_size=cfg.wall_size)
    else:
        clean = render_scene(config=cfg, photons_per_point=None).transient
    return _capture_dict(case, cfg, scan, _noisy(clean, cfg.delta_t, seed),
                         *scene_ground_truth(config=cfg))


def _noisy(clean, delta_t: float, seed: int) -> np.ndarray:
    """The bench's measurement: the 60 ps jitter, then Poisson counts at 1e4 photons per scan
    point (per pair) on average."""
    import torch

    from baselines.filters import temporal_jitter

    tau = temporal_jitter(torch.as_tensor(clean, dtype=torch.float64)[None], delta_t)[0]
    tau = tau * (1e4 / tau.sum(0).mean())
    g = torch.Generator().manual_seed(seed)
    return torch.poisson(tau, generator=g).numpy().astype(np.float32)


def mitsuba_capture(case: dict, name: str, seed: int = 0) -> dict:
    """A check-set scene (:data:`MITSUBA_SCENES`) rendered by Mitsuba
    (:func:`data_gen.render.render`, ``MITSUBA_SPP`` samples) at the case's geometry, noised
    as :func:`make_capture`'s; its ground truth is the renderer's."""
    from data_gen.checkset import load_scenes, scene_spec
    from data_gen.render import render

    cfg, scan = case_geometry(case)
    entry = next(e for e in load_scenes() if e["name"] == name)
    spec = scene_spec(entry, dataclasses.replace(cfg, kind="confocal"), MITSUBA_SPP)
    spec["capture"]["kind"] = case["kind"]
    if case["kind"] == "single_laser":
        spec["capture"]["laser_spot"] = list(cfg.laser_spot)
    out = render(spec, seed)
    laser = np.zeros((1, 1, 3)) if out["laser_grid"] is None else out["laser_grid"]
    return dict(transient=_noisy(out["transient"], cfg.delta_t, seed),
                grid=out["sensor_grid"], laser=laser, kind=case["kind"], delta_t=cfg.delta_t,
                t_start=cfg.t_start, depth=out["depth"].astype(np.float64),
                mask=out["mask"], albedo=out["albedo"].astype(np.float64))


def plane_capture(case: dict, depth: float) -> dict:
    """Noise-free capture of a 0.4 m square plane parallel to the wall at ``depth`` (the
    default scene's renderer, :func:`nlosnet.default_scene.render_transient`, and the 60 ps
    jitter) on the case's geometry; its ground truth is the depth over the plane's inner
    0.3 m (away from its edges)."""
    import torch

    from baselines.filters import temporal_jitter
    from nlosnet.default_scene import render_transient

    cfg, scan = case_geometry(case)
    clean = render_transient(scan, rects=((-0.2, 0.2, -0.2, 0.2, depth, 1.0),),
                             wall_size=cfg.wall_size)
    tau = temporal_jitter(torch.as_tensor(clean)[None], cfg.delta_t)[0]
    g = scan.sensor_grid.numpy()
    inner = (np.abs(g[..., 0]) < 0.15) & (np.abs(g[..., 1]) < 0.15)
    return _capture_dict(case, cfg, scan, tau.numpy().astype(np.float32),
                         np.full(inner.shape, depth), inner, inner.astype(np.float64))


def depth_bias(vol, z, truth: dict) -> float:
    """Mean signed depth error (mm) on the true mask where the reconstruction's own mask
    (0.5 of its peak) holds: positive is too deep."""
    from baselines.maps import volume_maps

    maps = volume_maps(vol, z, 0.5)
    d = maps.depth[0].double().numpy()
    m = truth["mask"].astype(bool) & maps.mask[0].numpy()
    return float(np.mean(d[m] - truth["depth"][m])) * 1000 if m.any() else math.nan


# ---------------------------------------------------------------------------- child
def _status_mb(field: str) -> float | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _reset_peak() -> float:
    """Reset the peak resident set size (Linux ``clear_refs`` 5) and return the current one
    (MB); elsewhere the peak cannot be reset and the current maximum is returned."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return _status_mb("VmRSS") or 0.0
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _peak_mb() -> float:
    hwm = _status_mb("VmHWM")
    return hwm if hwm is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def child(spec: dict) -> dict:
    """One measurement in this (fresh) process."""
    import torch

    from baselines.geometry import Scan, time_crop
    from baselines.methods import Reconstructor
    from baselines.nmo import resample_lateral

    torch.set_num_threads(spec["threads"])
    z = dict(np.load(spec["npz"]))
    tau = torch.as_tensor(z["transient"])[None]
    if spec.get("empty_half"):
        tau = tau.clone()
        tau[..., : tau.shape[-1] // 2] = 0
    kind = str(z["kind"])
    laser = None if kind == "confocal" else torch.as_tensor(z["laser"])
    if spec.get("unfolded"):  # the same capture, its lasers listed in reverse order: no
        # reciprocal pairs to fold (baselines.backprojection.reciprocal_grid)
        laser, tau = laser.flip(0, 1), tau.flip(2, 3)
    scan = Scan(kind, torch.as_tensor(z["grid"]), float(z["delta_t"]), float(z["t_start"]),
                tau.shape[1], laser)
    opts = dict(spec.get("options", {}))
    planes = spec.get("planes") if spec["method"] in ("bp", "fbp", "pf", "rsd") else None
    # the method's module imported before timing (its builder is loaded on first use): an
    # import, not part of building the method
    registry.get(spec["method"]).load_builder()
    base = _reset_peak()

    def build():
        with time_crop(spec.get("crop", True)):
            zr = spec.get("z_range", Z_RANGE)
            zr = scan.default_z_range(z_near=0.05) if zr == "window" else tuple(zr)
            return Reconstructor(spec["method"], scan, zr, depth_planes=planes, **opts)

    builds, runs, layer, first = [], [], [], None
    vol = rec = None
    with torch.no_grad():
        for i in range(spec["repeats"]):  # build, first run, a second run of the built layer
            rec = vol = None
            t0 = time.perf_counter()
            rec = build()
            t1 = time.perf_counter()
            vol = rec(tau)
            t2 = time.perf_counter()
            vol = rec(tau)
            t3 = time.perf_counter()
            builds.append(t1 - t0)
            runs.append(t2 - t1)
            layer.append(t3 - t2)
            if i == 0:
                first = t2 - t0
    peak = _peak_mb() - base
    if rec.output_axes is not None and vol.shape[-2:] != scan.grid_shape:
        vol = resample_lateral(vol, rec.output_axes, scan.sensor_grid)
    rmse, psnr = errors(vol, rec.z, z)
    extra = {"bias_mm": depth_bias(vol, rec.z, z)} if spec.get("bias") else {}
    return dict(**extra, build=statistics.median(builds), run=statistics.median(layer),
                total=statistics.median([b + r for b, r in zip(builds, runs, strict=True)]),
                first=first,
                mem=peak, rmse_mm=rmse, psnr=psnr, shape=list(vol.shape),
                planes=int(rec.z.numel()))


def errors(vol, z, truth: dict) -> tuple[float, float]:
    """``(depth RMSE mm on the true mask, albedo PSNR dB after a least-squares scale)`` of a
    ``(1, Z, H, W)`` volume on depths ``z`` (its maps: :func:`baselines.maps.volume_maps`,
    mask at 0.25 of the peak), against the capture's ground truth."""
    from baselines.maps import volume_maps

    maps = volume_maps(vol, z, 0.25)
    d = maps.depth[0].double().numpy()
    a = maps.albedo[0].double().numpy()
    gt_m = truth["mask"].astype(bool)
    rmse = float(np.sqrt(np.mean((d[gt_m] - truth["depth"][gt_m]) ** 2))) * 1000
    g = truth["albedo"] / truth["albedo"].max()
    s = float((a * g).sum() / max((a * a).sum(), 1e-30))
    mse = float(np.mean((s * a - g) ** 2))
    return rmse, 10 * math.log10(1.0 / max(mse, 1e-30))


def run_child(spec: dict) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(spec)]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr else "failed"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------- y-tal
def run_ytal(py: str, npz: str, case: dict, methods, repeats: int,
             z_range: tuple[float, float] = Z_RANGE, bias: bool = False,
             recentre: bool = False) -> dict:
    """y-tal's ``methods`` on a capture (``bench/ytal_driver.py`` under ``py``): ``{method:
    {"times", "rmse_mm", "psnr", ["bias_mm"], ["error"]}}``; with ``recentre`` only its phasor
    methods, their wavelet's offset taken out of the capture's time axis (the driver's
    ``--recentre``), each entry with ``"offset_bins"``."""
    if recentre:
        methods = [m for m in methods if m in ("fbp", "pf", "pf_dev")]
        if not methods:
            return {}
    z = dict(np.load(npz))
    spacing = float(z["grid"][0, 1, 0] - z["grid"][0, 0, 0])
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "ytal_input.npz")
        extra = {"laser": z["laser"]} if str(z["kind"]) != "confocal" else {}
        np.savez(path, H=z["transient"], grid=z["grid"], delta_t=z["delta_t"], **extra,
                 t_start=z["t_start"], zmin=z_range[0], zmax=z_range[1],
                 planes=case["planes"], wavelength=2 * spacing, cycles=4.0)
        vols = os.path.join(tmp, "ytal_volumes.npz")
        cmd = [py, str(HERE / "ytal_driver.py"), path, "--methods", *methods,
               "--repeats", str(repeats), "--volumes", vols, *(["--recentre"] if recentre
                                                                else [])]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        if proc.returncode != 0:
            msg = proc.stderr.strip().splitlines()[-1] if proc.stderr else "failed"
            return {m: {"error": msg} for m in methods}
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        offset = out.pop("wavelet_offset_bins", None)
        if offset is not None:
            for entry in out.values():
                entry["offset_bins"] = offset
        if os.path.exists(vols):  # y-tal's errors, measured as ours are
            import torch

            v = dict(np.load(vols))
            zs = torch.as_tensor(v.pop("z"))
            for m, vol in v.items():
                out[m]["rmse_mm"], out[m]["psnr"] = errors(torch.as_tensor(vol)[None], zs, z)
                if bias:
                    out[m]["bias_mm"] = depth_bias(torch.as_tensor(vol)[None], zs, z)
    return out


# ---------------------------------------------------------------------------- main
def fmt(x, spec="8.3f"):
    return f"{x:{spec}}" if isinstance(x, (int, float)) and math.isfinite(x) else \
        f"{'-':>{spec.split('.')[0]}}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=max(1, os.cpu_count() or 1))
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--methods", nargs="+", default=list(METHODS),
                    choices=(*METHODS, *ITERATIVE),
                    help="default: the six non-iterative methods; add cgls sart admm for "
                         "the iterative solvers' rows")
    ap.add_argument("--ytal-python", default=os.environ.get("NLOSNET_YTAL_PYTHON"),
                    help="interpreter with y-tal installed (env NLOSNET_YTAL_PYTHON)")
    ap.add_argument("--ytal-repeats", type=int, default=2)
    ap.add_argument("--ytal-recentred", action="store_true",
                    help="also y-tal's phasor methods with its wavelet's offset taken out of "
                    "the capture's time axis (bench/ytal_driver.py --recentre): their errors "
                    "without the half-bin shift the offset adds")
    ap.add_argument("--no-skip-table", action="store_true")
    ap.add_argument("--bias-table", action="store_true",
                    help="also the depth bias on planes (forward model) of the cases given, "
                    "and y-tal's with --ytal-python")
    ap.add_argument("--mitsuba-table", action="store_true",
                    help="also every method's depth error on check-set scenes rendered by "
                    "Mitsuba (MITSUBA_SCENES) at the cases given, and y-tal's with "
                    "--ytal-python")
    ap.add_argument("--quick", action="store_true", help="2 repeats, 32x32 cases only")
    ap.add_argument("--json", help="also write all numbers to this JSON file")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace an existing --json file (refused otherwise)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.json and Path(args.json).exists() and not args.overwrite:
        ap.error(f"--json {args.json}: the file exists; refusing to replace it: pass "
                 "--overwrite, or choose another --json")
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0
    if args.quick:
        args.repeats = 2
        args.cases = [c for c in args.cases if c not in ("conf64", "exh16")]
    import torch

    print(f"# bench_baselines: torch {torch.__version__}, {args.threads} threads, "
          f"{args.repeats} repeats, {os.cpu_count()} CPUs", flush=True)
    rows, ytal, ytal_re, results = [], {}, {}, {"rows": [], "ytal": {}, "skip": []}
    with tempfile.TemporaryDirectory() as tmp:
        npz = {}
        for key in args.cases:
            cap = make_capture(CASES[key])
            npz[key] = os.path.join(tmp, f"{key}.npz")
            np.savez(npz[key], **cap)
        for key in args.cases:
            case = CASES[key]
            plan = [(m, "", {}) for m in args.methods]
            if key == "conf32" and "fbp" in args.methods:
                plan.append(("fbp", "to 64^3", {"xy_upsample": 2, "planes": 64}))
            for method, variant, extra in plan:
                spec = dict(npz=npz[key], method=method, repeats=args.repeats,
                            threads=args.threads, planes=extra.get("planes", case["planes"]),
                            options={k: v for k, v in extra.items() if k != "planes"})
                r = run_child(spec)
                rows.append((key, method, variant, r))
                print(f"  {case['label']:24s} {method:4s} {variant:8s} "
                      f"total {fmt(r.get('total'))} s", file=sys.stderr, flush=True)
            if args.ytal_python and key in YTAL_WANT:
                ytal[key] = run_ytal(args.ytal_python, npz[key], case, YTAL_WANT[key],
                                     1 if key == "conf64" else args.ytal_repeats)
                if args.ytal_recentred:
                    ytal_re[key] = run_ytal(args.ytal_python, npz[key], case, YTAL_WANT[key],
                                            1, recentre=True)
        skip_rows = []
        if not args.no_skip_table:
            path = os.path.join(tmp, "skip.npz")
            np.savez(path, **make_capture(SKIP_CASE))
            reps = max(args.repeats, 7)
            for method in args.methods:
                spec = dict(npz=path, method=method, repeats=reps, threads=args.threads,
                            planes=SKIP_CASE["planes"], z_range=SKIP_Z)
                on, off = run_child(spec), run_child({**spec, "crop": False})
                skip_rows.append((f"{method}: time crop", on, off))
            for method in [m for m in ("bp", "fbp") if m in args.methods]:
                # voxels: only the known volume, or every depth the window reaches (0.05 to
                # 2.56 m) at the same plane spacing
                spec = dict(npz=path, method=method, repeats=reps, threads=args.threads,
                            planes=SKIP_CASE["planes"], z_range=SKIP_Z)
                n_off = round(SKIP_CASE["planes"] * (2.56 - 0.05) / (SKIP_Z[1] - SKIP_Z[0]))
                off = run_child({**spec, "z_range": "window", "planes": n_off})
                on = next(r for name, r, _ in skip_rows if name == f"{method}: time crop")
                skip_rows.append((f"{method}: volume's voxels", on, off))
            if "bp" in args.methods and "conf32" in npz:
                spec = dict(npz=npz["conf32"], method="bp", repeats=reps,
                            threads=args.threads, planes=CASES["conf32"]["planes"],
                            empty_half=True)
                on = run_child(spec)
                off = run_child({**spec, "options": {"skip_empty": False}})
                skip_rows.append(("bp: half the scan empty", on, off))
            for method in [m for m in ("bp", "pf") if m in args.methods and "exh16" in npz]:
                spec = dict(npz=npz["exh16"], method=method, repeats=max(3, args.repeats // 2),
                            threads=args.threads, planes=CASES["exh16"]["planes"])
                on, off = run_child(spec), run_child({**spec, "unfolded": True})
                skip_rows.append((f"{method}: reciprocal pairs", on, off))

        bias_rows = []  # (case, method, [bias per depth])
        if args.bias_table:
            ytal_bias = {"confocal": ["bp", "fbp"], "single_laser": ["bp", "fbp"],
                         "exhaustive": ["bp", "fbp", "pf_dev"]}
            for key in args.cases:
                case = {**CASES[key], "planes": BIAS_PLANES}
                per: dict = {}
                for depth in BIAS_DEPTHS:
                    path = os.path.join(tmp, f"bias_{key}_{depth}.npz")
                    np.savez(path, **plane_capture(case, depth))
                    zr = (depth - 0.05, depth + 0.05)
                    for method in [m for m in BIAS_METHODS if m in args.methods]:
                        r = run_child(dict(npz=path, method=method, repeats=1,
                                           threads=args.threads, planes=BIAS_PLANES,
                                           z_range=zr, bias=True))
                        per.setdefault(method, []).append(r.get("bias_mm", math.nan))
                    for re in ((False, True) if args.ytal_recentred else (False,)) \
                            if args.ytal_python else ():
                        yt = run_ytal(args.ytal_python, path, case, ytal_bias[case["kind"]], 1,
                                      z_range=zr, bias=True, recentre=re)
                        for m, entry in yt.items():
                            per.setdefault(f"y-tal {m}{' re-centred' if re else ''}", []).append(
                                entry.get("bias_mm", math.nan))
                    print(f"  bias {case['label']} at {depth} m", file=sys.stderr, flush=True)
                bias_rows += [(key, m, v) for m, v in per.items()]

        mitsuba_rows = []  # (case, method, [depth RMSE per scene])
        if args.mitsuba_table:
            for key in [k for k in args.cases if k != "conf64"]:
                case, per = CASES[key], {}
                for name in MITSUBA_SCENES:
                    path = os.path.join(tmp, f"mitsuba_{key}_{name}.npz")
                    np.savez(path, **mitsuba_capture(case, name))
                    for method in args.methods:
                        r = run_child(dict(npz=path, method=method, repeats=1,
                                           threads=args.threads, planes=case["planes"]))
                        per.setdefault(method, []).append(r.get("rmse_mm", math.nan))
                    for re in ((False, True) if args.ytal_recentred else (False,)) \
                            if args.ytal_python else ():
                        yt = run_ytal(args.ytal_python, path, case, YTAL_WANT[key], 1,
                                      recentre=re)
                        for m, entry in yt.items():
                            per.setdefault(f"y-tal {m}{' re-centred' if re else ''}", []).append(
                                entry.get("rmse_mm", math.nan))
                    print(f"  mitsuba {case['label']} {name}", file=sys.stderr, flush=True)
                mitsuba_rows += [(key, m, v) for m, v in per.items()]

    # ------------------------------------------------------------------ tables
    print()
    print("## Classical reconstructions (fp32; times in s, memory in MB)")
    print(f"| {'capture':24s} | {'method':13s} | {'planes':>6s} | {'total':>7s} | "
          f"{'build':>7s} | {'run':>7s} | {'first':>7s} | {'mem':>6s} | "
          f"{'depth RMSE mm':>13s} | {'albedo PSNR':>11s} | {'bar':>9s} |")
    print("|" + "|".join("-" * (w + 2) for w in (24, 13, 6, 7, 7, 7, 7, 6, 13, 11, 9)) + "|")
    for key, method, variant, r in rows:
        name = f"{method} {variant}".strip()
        bar = BARS.get((key, method, variant))
        verdict = "" if bar is None else (
            f"{'ok' if r.get('total', math.inf) <= bar else 'MISS'} {bar:g}")
        if "error" in r:
            print(f"| {CASES[key]['label']:24s} | {name:13s} | error: {r['error'][:80]}")
            continue
        print(f"| {CASES[key]['label']:24s} | {name:13s} | {r['planes']:6d} | "
              f"{fmt(r['total'], '7.3f')} | {fmt(r['build'], '7.3f')} | "
              f"{fmt(r['run'], '7.3f')} | {fmt(r['first'], '7.3f')} | {fmt(r['mem'], '6.0f')} | "
              f"{fmt(r['rmse_mm'], '13.1f')} | {fmt(r['psnr'], '11.1f')} | {verdict:>9s} |")
        results["rows"].append(dict(case=key, method=method, variant=variant, **r))
    if ytal:
        print()
        print("## Against y-tal 0.20 on the same captures (total time, s)")
        print(f"| {'capture':24s} | {'method':6s} | {'ours':>7s} | {'y-tal':14s} | "
              f"{'y-tal s':>8s} | {'speed-up':>8s} | {'needed':>6s} | {'RMSE mm':>7s} | "
              f"{'y-tal RMSE':>10s} | {'re-centred':>10s} |")
        print("|" + "|".join("-" * (w + 2) for w in (24, 6, 7, 14, 8, 8, 6, 7, 10, 10)) + "|")
        for key, yt in ytal.items():
            for k2, method, variant, r in rows:
                if k2 != key or variant or "error" in r:
                    continue
                ym = {**YTAL_NEAREST, **YTAL_NEAREST_EXHAUSTIVE}.get(method) if \
                    key == "exh16" else YTAL_NEAREST.get(method)
                entry = yt.get(ym) if ym else None
                if entry is None:
                    continue
                # the aims: the BP family 20x on confocal and exhaustive captures, the FFT
                # methods 5x; none is set for single-laser back-projection
                need = ("-" if CASES[key]["kind"] == "single_laser" else "20x") \
                    if method in ("bp", "fbp", "pf") else "5x"
                if entry.get("times"):
                    ys = statistics.median(entry["times"])
                    up = ys / r["total"]
                    re_rmse = ytal_re.get(key, {}).get(ym, {}).get("rmse_mm")
                    print(f"| {CASES[key]['label']:24s} | {method:6s} | {r['total']:7.3f} | "
                          f"{ym:14s} | {ys:8.2f} | {up:7.0f}x | {need:>6s} | "
                          f"{fmt(r['rmse_mm'], '7.1f')} | {fmt(entry.get('rmse_mm'), '10.1f')} | "
                          f"{fmt(re_rmse, '10.1f')} |")
                    results["ytal"].setdefault(key, {})[method] = dict(
                        ytal_method=ym, ytal_s=ys, ours_s=r["total"], speedup=up,
                        ytal_rmse_mm=entry.get("rmse_mm"), ytal_psnr=entry.get("psnr"),
                        ytal_recentred_rmse_mm=re_rmse)
                else:
                    print(f"| {CASES[key]['label']:24s} | {method:6s} | {r['total']:7.3f} | "
                          f"{ym:14s} | error: {entry.get('error', '')[:60]}")
    if skip_rows:
        print()
        print("## What the skips save (time crop: confocal 32x32x512, volume z in "
              "[0.45, 0.95] m; empty points: confocal 32x32x256; reciprocal pairs: "
              "exhaustive 16^2x16^2x256; total time)")
        print(f"| {'skip':24s} | {'on s':>7s} | {'off s':>7s} | {'saved':>6s} | "
              f"{'mem on':>6s} | {'mem off':>7s} | {'RMSE on':>7s} | {'RMSE off':>8s} |")
        print("|" + "|".join("-" * (w + 2) for w in (24, 7, 7, 6, 6, 7, 7, 8)) + "|")
        for name, on, off in skip_rows:
            if "error" in on or "error" in off:
                print(f"| {name:24s} | error: {on.get('error') or off.get('error')}")
                continue
            saved = 1 - on["total"] / off["total"]
            print(f"| {name:24s} | {on['total']:7.3f} | {off['total']:7.3f} | {saved:6.0%} | "
                  f"{on['mem']:6.0f} | {off['mem']:7.0f} | {on['rmse_mm']:7.1f} | "
                  f"{off['rmse_mm']:8.1f} |")
            results["skip"].append(dict(skip=name, on=on, off=off))
    if bias_rows:
        print()
        print(f"## Depth bias on planes (the default scene's forward model with its cosines, "
              f"noise-free, {BIAS_PLANES} planes "
              f"2.5 mm apart over +-5 cm; mean signed error over the plane's inner 0.3 m, mm; "
              f"positive is too deep)")
        print(f"| {'capture':24s} | {'method':13s} | "
              + " | ".join(f"{d:>7.3f}" for d in BIAS_DEPTHS) + f" | {'mean':>6s} |")
        print("|" + "|".join("-" * (w + 2) for w in (24, 13, *(7,) * len(BIAS_DEPTHS), 6))
              + "|")
        for key, method, vals in bias_rows:
            mean = float(np.mean(vals)) if all(map(math.isfinite, vals)) else math.nan
            print(f"| {CASES[key]['label']:24s} | {method:13s} | "
                  + " | ".join(fmt(v, '7.2f') for v in vals) + f" | {fmt(mean, '6.2f')} |")
            results.setdefault("bias", []).append(dict(case=key, method=method, bias_mm=vals,
                                                       mean_mm=mean))
    if mitsuba_rows:
        print()
        print(f"## Depth RMSE on Mitsuba renders (check-set scenes, {MITSUBA_SPP} spp, the "
              f"jitter and 1e4 photons per scan point; the cases' planes; mm on the true mask)")
        print(f"| {'capture':24s} | {'method':13s} | "
              + " | ".join(f"{n:>10s}" for n in MITSUBA_SCENES) + f" | {'mean':>6s} |")
        print("|" + "|".join("-" * (w + 2) for w in (24, 13, *(10,) * len(MITSUBA_SCENES),
                                                     6)) + "|")
        for key, method, vals in mitsuba_rows:
            mean = float(np.mean(vals)) if all(map(math.isfinite, vals)) else math.nan
            print(f"| {CASES[key]['label']:24s} | {method:13s} | "
                  + " | ".join(fmt(v, '10.1f') for v in vals) + f" | {fmt(mean, '6.1f')} |")
            results.setdefault("mitsuba", []).append(dict(case=key, method=method,
                                                          rmse_mm=vals, mean_mm=mean))
    if args.json:
        from nlosnet.io.atomic import atomic_path

        with atomic_path(args.json) as tmp:  # a reader never sees half a file
            tmp.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
