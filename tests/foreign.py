"""Writers of the foreign file schemas, for tests only (nlosnet itself writes its own format).

Each takes a :class:`nlosnet.capture.Capture` in memory conventions and writes it as that
format would store it: y-tal's ``(T, Sx, Sy)`` layout and enums, Zaragoza's colour/bounce
axes and (optionally) a wall in another frame with the device legs in the times, Stanford's
``rect_data (N, N, T)`` in MATLAB v5 or v7.3.
"""

from __future__ import annotations

import h5py
import numpy as np

from nlosnet.capture import Capture


def add_device_legs(transient: np.ndarray, legs: np.ndarray, delta_t: float) -> np.ndarray:
    """Shift each trace later by ``legs`` (m), splitting counts linearly (inverse of removal)."""
    T = transient.shape[0]
    flat = transient.reshape(T, -1).astype(np.float64)
    s = np.broadcast_to(legs, transient.shape[1:]).reshape(-1) / delta_t
    n = np.floor(s).astype(int)
    f = s - n
    out = np.zeros_like(flat)
    for p in range(flat.shape[1]):
        for k in range(T):
            for off, w in ((n[p], 1 - f[p]), (n[p] + 1, f[p])):
                if 0 <= k + off < T:
                    out[k + off, p] += w * flat[k, p]
    return out.reshape(transient.shape)


def _ytal_H(cap: Capture) -> np.ndarray:
    tr = cap.transient
    return tr.transpose(0, 2, 1, 4, 3) if cap.kind == "exhaustive" else tr.transpose(0, 2, 1)


def _legs(cap: Capture) -> np.ndarray:
    ls = np.linalg.norm(cap.sensor_grid_xyz - cap.sensor_xyz, axis=-1)  # (H, W)
    ll = np.linalg.norm(cap.laser_grid_xyz - cap.laser_xyz, axis=-1)
    if cap.kind == "confocal":
        return ll + ls
    if cap.kind == "single_laser":
        return ll.reshape(()) + ls
    return ll[:, :, None, None] + ls[None, None]


def write_ytal(path, cap: Capture, legs: bool = False, drop: tuple[str, ...] = (),
               override: dict | None = None):
    """Write a y-tal HDF5 file (``tal render`` layout)."""
    tr = cap.transient
    if legs:
        tr = add_device_legs(tr, _legs(cap), cap.delta_t)
    H = _ytal_H(cap.replace(transient=tr))
    fields = {
        "H": H,
        "sensor_grid_xyz": cap.sensor_grid_xyz.transpose(1, 0, 2),
        "sensor_grid_normals": cap.sensor_grid_normals.transpose(1, 0, 2),
        "laser_grid_xyz": cap.laser_grid_xyz.transpose(1, 0, 2),
        "laser_grid_normals": cap.laser_grid_normals.transpose(1, 0, 2),
        "sensor_xyz": cap.sensor_xyz, "laser_xyz": cap.laser_xyz,
        "delta_t": np.float32(cap.delta_t), "t_start": np.float32(cap.t_start),
        "t_accounts_first_and_last_bounces": legs,
        "scene_info": "original_format: HDF5_TAL\nvolume:\n  center: [0.0, 0.0, 0.45]\n"
                      "  size: [0.8, 0.6, 0.3]\n",
    }
    fields.update(override or {})
    with h5py.File(path, "w") as f:
        for k, v in fields.items():
            if k in drop:
                continue
            f[k] = h5py.Empty(float) if v is None else v
        if "H_format" not in drop and "H_format" not in fields:
            dt = h5py.enum_dtype({"UNKNOWN": 0, "T_Sx_Sy": 1, "T_Lx_Ly_Sx_Sy": 2, "T_Si": 3,
                                  "T_Li_Si": 4}, basetype="i")
            ds = f.create_dataset("H_format", (1,), dtype=dt)
            ds[0] = 2 if cap.kind == "exhaustive" else 1
        f["sensor_grid_format"] = 2
        f["laser_grid_format"] = 2


# Zaragoza files here use a wall in the plane y = 0 facing -y (depth along -y), like the
# dataset's scenes: our frame (x, y, z) maps to theirs as (x, -z, y).
TO_ZARAGOZA = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


def write_zaragoza(path, cap: Capture, order: str = "colors", grid_layout: str = "3yx",
                   drop: tuple[str, ...] = (), override: dict | None = None):
    """Write a Zaragoza NLOS HDF5 file (times include the device legs, rotated frame)."""
    tr = add_device_legs(cap.transient, _legs(cap), cap.delta_t)
    H = _ytal_H(cap.replace(transient=tr))  # (T, Sx, Sy) / (T, Lx, Ly, Sx, Sy)
    if cap.kind == "single_laser":
        H = H[:, None, None]
    confocal = cap.kind == "confocal"
    # two bounce orders: split counts 70/30 between them; three colours, counts in one
    if confocal:
        core = H.transpose(0, 2, 1)  # (T, Sy, Sx)
        stack = np.stack([0.7 * core, 0.3 * core], axis=1)  # (T, b, Sy, Sx)
        data = np.stack([stack, 0 * stack, 0 * stack], axis=0)  # (c, T, b, Sy, Sx)
        if order == "space":
            data = data.transpose(4, 3, 2, 1, 0)  # (Sx, Sy, b, T, c)
    else:
        core = H.transpose(0, 4, 3, 2, 1)  # (T, Sy, Sx, Ly, Lx)
        stack = np.stack([0.7 * core, 0.3 * core], axis=1)
        data = np.stack([stack, 0 * stack, 0 * stack], axis=0)  # (c, T, b, Sy, Sx, Ly, Lx)
        if order == "space":
            data = data.transpose(6, 5, 4, 3, 2, 1, 0).transpose(1, 0, 3, 2, 4, 5, 6)

    def grid(g):  # memory (H, W, 3) in our frame -> their frame and layout
        g = g @ TO_ZARAGOZA.T
        return g.transpose(2, 0, 1) if grid_layout == "3yx" else g.transpose(1, 0, 2)

    vb = cap.volume_bounds
    fields = {
        "data": data,
        "cameraGridPositions": grid(cap.sensor_grid_xyz),
        "cameraGridNormals": grid(cap.sensor_grid_normals),
        "cameraGridPoints": np.array([cap.grid_shape[1], cap.grid_shape[0]], np.float64),
        "cameraGridSize": np.array([0.8, 0.6]),
        "cameraPosition": cap.sensor_xyz @ TO_ZARAGOZA.T,
        "laserGridPositions": grid(cap.laser_grid_xyz),
        "laserGridNormals": grid(cap.laser_grid_normals),
        "laserGridPoints": np.array(cap.laser_grid_xyz.shape[1::-1], np.float64),
        "laserPosition": cap.laser_xyz @ TO_ZARAGOZA.T,
        "deltaT": np.float64(cap.delta_t),
        "t0": np.float64(cap.t_start),
        "isConfocal": np.int32(confocal),
        "hiddenVolumePosition": ((vb[0] + vb[1]) / 2) @ TO_ZARAGOZA.T,
        "hiddenVolumeRotation": np.zeros(3),
        "hiddenVolumeSize": np.float64(0.3),
        "engine": np.bytes_(b"test-writer"),
    }
    fields.update(override or {})
    with h5py.File(path, "w") as f:
        for k, v in fields.items():
            if k not in drop:
                f[k] = v


def write_stanford(path, cap: Capture, version: str = "v5", dtype=np.uint16,
                   drop: tuple[str, ...] = (), override: dict | None = None):
    """Write a Stanford ``.mat`` (``rect_data (N, N, T)``, ``width``) as MATLAB v5 or v7.3."""
    from nlosnet.io.stanford import transient_to_rect

    rect = transient_to_rect(cap.transient).astype(dtype)
    width = float(cap.wall_extent()[1, 0] + 0.5 * (cap.sensor_grid_xyz[0, 1, 0]
                                                   - cap.sensor_grid_xyz[0, 0, 0]))
    fields = {"rect_data": rect, "width": np.array([[width]])}
    fields.update(override or {})
    fields = {k: v for k, v in fields.items() if k not in drop}
    if version == "v5":
        import scipy.io

        scipy.io.savemat(path, fields)
    else:
        with h5py.File(path, "w", userblock_size=512) as f:
            for k, v in fields.items():
                f[k] = np.asarray(v).T  # MATLAB v7.3 stores column-major: axes reversed
        with open(path, "r+b") as fh:
            fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created by: nlosnet tests"
                     .ljust(116, b" "))
