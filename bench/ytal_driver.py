"""Time y-tal's reconstructions on a capture (run with an interpreter that has y-tal).

Called by ``bench/bench_baselines.py --ytal-python PY``; not imported by nlosnet. Reads an
``.npz`` written by the benchmark (``H (T, H, W)`` in our wall frame, ``grid (H, W, 3)``,
``delta_t``, ``t_start``, ``zmin``, ``zmax``, ``planes``, ``wavelength``, ``cycles``), writes
it as a y-tal HDF5 file, and prints one JSON object: ``{method: {"times": [...], "error":
msg}}`` with wall times of ``solve`` (setup included) per repeat.

Usage: ``PY bench/ytal_driver.py CAPTURE.npz --methods bp fbp pf pf_dev fk --repeats 2
[--volumes OUT.npz] [--recentre]`` (each method's ``|volume|`` on the given depths, for its
errors).

``--recentre``: y-tal's phasor filter (``tal.reconstruct.filter_H``, used by its fbp, pf and
pf_dev) does not centre its wavelet on the bin it filters; the driver measures where an
impulse at the middle bin comes out (the envelope's peak, to a fraction of a bin by a
parabola through its three highest samples), prints it as ``"wavelet_offset_bins"``, and
runs the phasor methods with the capture's ``t_start`` moved by that offset the other way,
so that their images are not shifted by it (bp and fk have no such filter and are not run).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np


def write_ytal_file(path: str, z: dict) -> None:
    """Confocal ``H (T, H, W)``, single-laser ``H (T, H, W)`` with ``laser (1, 1, 3)``, or
    exhaustive ``H (T, Lh, Lw, H, W)`` with ``laser (Lh, Lw, 3)``, in our wall frame (rows
    along y) -> y-tal's ``T_Sx_Sy`` / ``T_Lx_Ly_Sx_Sy``."""
    import h5py

    exhaustive = z["H"].ndim == 5
    # (T, Lx, Ly, Sx, Sy) or (T, Sx, Sy)
    H = np.ascontiguousarray(z["H"].transpose(0, 2, 1, 4, 3) if exhaustive
                             else z["H"].transpose(0, 2, 1))
    grid = np.ascontiguousarray(z["grid"].transpose(1, 0, 2))  # (Sx, Sy, 3)
    # the laser spots (Lx, Ly, 3); a confocal capture's (no laser given) are its sensors'
    lgrid = np.ascontiguousarray(z["laser"].transpose(1, 0, 2)) if "laser" in z else grid
    normals = np.zeros_like(grid)
    normals[..., 2] = 1.0
    lnormals = np.zeros_like(lgrid)
    lnormals[..., 2] = 1.0
    with h5py.File(path, "w") as f:
        f["H"] = H.astype(np.float32)
        f["sensor_grid_xyz"] = grid
        f["sensor_grid_normals"] = normals
        f["laser_grid_xyz"] = lgrid
        f["laser_grid_normals"] = lnormals
        f["sensor_xyz"] = np.array([0.0, 0.0, 0.5])
        f["laser_xyz"] = np.array([0.0, 0.0, 0.5])
        f["delta_t"] = np.float32(z["delta_t"])
        f["t_start"] = np.float32(z["t_start"])
        f["t_accounts_first_and_last_bounces"] = False
        f["scene_info"] = "original_format: HDF5_TAL\n"
        dt = h5py.enum_dtype({"UNKNOWN": 0, "T_Sx_Sy": 1, "T_Lx_Ly_Sx_Sy": 2, "T_Si": 3,
                              "T_Li_Si": 4}, basetype="i")
        ds = f.create_dataset("H_format", (1,), dtype=dt)
        ds[0] = 2 if exhaustive else 1
        f["sensor_grid_format"] = 2
        f["laser_grid_format"] = 2


PHASOR = ("fbp", "pf", "pf_dev")  # the methods that filter with y-tal's wavelet


def wavelet_offset(n_bins: int, delta_t: float, wavelength: float, sigma: float) -> float:
    """Where y-tal's phasor filter puts the envelope's peak of an impulse at bin
    ``n_bins // 2`` (bins; negative is earlier)."""
    import tal
    from tal.enums import HFormat

    H = np.zeros((n_bins, 1, 1), np.float32)
    H[n_bins // 2] = 1.0
    y = tal.reconstruct.filter_H(H, filter_name="pf", data_format=HFormat.T_Sx_Sy,
                                 wl_mean=wavelength, wl_sigma=sigma, delta_t=delta_t,
                                 border="zero", progress=False)
    a = np.abs(np.asarray(y)[:, 0, 0])
    k = int(a.argmax())
    p0, p1, p2 = a[k - 1], a[k], a[k + 1]
    return k + 0.5 * (p0 - p2) / (p0 - 2 * p1 + p2) - n_bins // 2


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("capture")
    ap.add_argument("--methods", nargs="+", default=["bp", "fbp", "pf", "fk"])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--volumes", help="also write each method's last volume, as |volume| "
                    "(Z, H, W) in our wall frame, and the depths, to this .npz")
    ap.add_argument("--recentre", action="store_true",
                    help="run the phasor methods with t_start moved by the offset y-tal's "
                    "wavelet adds (module docstring)")
    args = ap.parse_args()
    import tal
    from tal.enums import CameraSystem

    try:
        tal.set_resources(cpu_processes=os.cpu_count(), downscale=None)
    except Exception:  # older or newer signatures: keep y-tal's defaults
        pass
    z = dict(np.load(args.capture))
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "capture.hdf5")
        write_ytal_file(path, z)
        data = tal.io.read_capture(path)
    planes = int(z["planes"])
    zmin, zmax = float(z["zmin"]), float(z["zmax"])
    depths = zmin + (np.arange(planes) + 0.5) * (zmax - zmin) / planes
    volume = tal.reconstruct.get_volume_project_rw(data, depths)
    wl, cycles = float(z["wavelength"]), float(z["cycles"])
    out, volumes = {}, {"z": depths}
    if args.recentre:
        offset = wavelet_offset(data.H.shape[0], float(data.delta_t), wl, wl * cycles / 6)
        data.t_start = float(data.t_start) - offset * float(data.delta_t)
        args.methods = [m for m in args.methods if m in PHASOR]
        out["wavelet_offset_bins"] = offset

    def run(method):
        if method == "bp":
            return tal.reconstruct.bp.solve(data, volume_xyz=volume,
                                            camera_system=CameraSystem.DIRECT_LIGHT,
                                            progress=False)
        if method == "fbp":
            return tal.reconstruct.fbp.solve(data, wl_mean=wl, wl_sigma=wl * cycles / 6,
                                             volume_xyz=volume,
                                             camera_system=CameraSystem.DIRECT_LIGHT,
                                             progress=False)
        if method == "pf":
            return tal.reconstruct.pf.solve(data, wl, cycles,
                                            camera_system=CameraSystem.DIRECT_LIGHT,
                                            volume=volume)
        if method == "pf_dev":
            # RSD of any kind, the virtual illumination focused on each voxel (its default).
            # y-tal 0.20 needs nt given, and focuses on one depth slice per call ("does not
            # work for multiple Z slices"): one call per plane
            return np.concatenate([
                tal.reconstruct.pf_dev.solve(data, wl_mean=wl, wl_sigma=wl * cycles / 6,
                                             volume_xyz=volume[:, :, i:i + 1],
                                             camera_system=CameraSystem.DIRECT_LIGHT,
                                             progress=False, nt=data.H.shape[0])
                for i in range(volume.shape[2])], axis=-1)
        if method == "fk":
            return tal.reconstruct.fk.solve(data)
        raise ValueError(method)

    for method in args.methods:
        times, err = [], None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            try:
                vol = run(method)
            except Exception as exc:  # report, do not hide: the table shows the error
                err = f"{type(exc).__name__}: {exc}"[:200]
                break
            times.append(time.perf_counter() - t0)
        entry = {"times": times}
        if err:
            entry["error"] = err
        else:
            entry["shape"] = list(np.shape(vol))
            sx, sy = z["grid"].shape[1], z["grid"].shape[0]
            if np.shape(vol) == (sx, sy, planes):  # on our volume: (Sx, Sy, Z) -> (Z, H, W)
                volumes[method] = np.abs(np.asarray(vol)).transpose(2, 1, 0)
        out[method] = entry
        print(f"ytal {method}: {times} {err or ''}", file=sys.stderr, flush=True)
    if args.volumes:
        np.savez(args.volumes, **volumes)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
