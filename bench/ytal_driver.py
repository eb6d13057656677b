"""Time y-tal's reconstructions on a capture (run with an interpreter that has y-tal).

Called by ``bench/bench_baselines.py --ytal-python PY``; not imported by nlosnet. Reads an
``.npz`` written by the benchmark (``H (T, H, W)`` in our wall frame, ``grid (H, W, 3)``,
``delta_t``, ``t_start``, ``zmin``, ``zmax``, ``planes``, ``wavelength``, ``cycles``), writes
it as a y-tal HDF5 file, and prints one JSON object: ``{method: {"times": [...], "error":
msg}}`` with wall times of ``solve`` (setup included) per repeat.

Usage: ``PY bench/ytal_driver.py CAPTURE.npz --methods bp fbp pf pf_dev fk --repeats 2
[--volumes OUT.npz]`` (each method's ``|volume|`` on the given depths, for its errors)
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("capture")
    ap.add_argument("--methods", nargs="+", default=["bp", "fbp", "pf", "fk"])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--volumes", help="also write each method's last volume, as |volume| "
                    "(Z, H, W) in our wall frame, and the depths, to this .npz")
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

    out, volumes = {}, {"z": depths}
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
