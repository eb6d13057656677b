"""Render a scene spec with Mitsuba 3 + mitransient, and its ground truth by ray casting.

The whole scan is one ``render()`` call: mitransient's ``transient_nlos_path`` integrator with
``capture_type`` confocal, single or exhaustive and a ``nlos_capture_meter`` on the relay
wall (a ``rectangle`` of the wall's size at z = 0, normal +z) whose film is the scan grid
(scan points at pixel centres, the grid of ``docs/concepts.md``). What the data do not need is
not simulated: direct paths are discarded, paths longer than ``max_bounces`` bounces are not
traced (3 = exactly the three-bounce signal), the film keeps only the capture's time window,
and times exclude the device legs (``account_first_and_last_bounces`` off).

The laser is a point projector at ``capture.device``: in a confocal or exhaustive scan each
spot receives power proportional to ``cos(theta) / d^2`` from the device, which a galvo
scanner does not have. That factor is divided out (normalised to the spot straight ahead of
the device), and the metadata says so.

Mitsuba and mitransient are imported here only, on first use (``llvm_ad_mono``; libLLVM 19).
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from data_gen.config import check_scene, object_mesh

log = logging.getLogger(__name__)
VARIANT = "llvm_ad_mono"
_LOCK = threading.Lock()
_MI = None


def mitsuba():
    """Import mitsuba (variant ``llvm_ad_mono``) and mitransient once; returns ``(mi, dr)``."""
    global _MI
    with _LOCK:
        if _MI is None:
            try:
                import drjit as dr
                import mitsuba as mi

                mi.set_variant(VARIANT)
                import mitransient  # noqa: F401  (registers the transient plugins)
            except ImportError as exc:
                raise RuntimeError("simulation needs mitsuba and mitransient: pip install "
                                   "'nlosnet[sim]'") from exc
            except Exception as exc:  # set_variant fails without libLLVM 19
                raise RuntimeError(f"mitsuba variant {VARIANT} unavailable ({exc}); install "
                                   "libLLVM 19 (apt-get install libllvm19)") from exc
            _MI = (mi, dr)
    return _MI


def versions() -> dict:
    mi, dr = mitsuba()
    import mitransient

    return {"mitsuba": mi.__version__, "mitransient": mitransient.__version__,
            "drjit": dr.__version__, "variant": VARIANT}


def _mesh(mi, dr, name: str, v: np.ndarray, f: np.ndarray, albedo: float):
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "diffuse",
                                  "reflectance": {"type": "uniform", "value": float(albedo)}})
    mesh = mi.Mesh(name, len(v), len(f), props=props)
    p = mi.traverse(mesh)
    p["vertex_positions"] = dr.ravel(mi.Point3f(np.ascontiguousarray(v.T, np.float32)))
    p["faces"] = dr.ravel(mi.Vector3u(np.ascontiguousarray(f.T, np.uint32)))
    p.update()
    return mesh


def build_scene(spec: dict):
    """The Mitsuba scene of a (validated) spec."""
    mi, dr = mitsuba()
    T = mi.ScalarTransform4f
    cap, vol = spec["capture"], spec["volume"]
    n, kind = int(cap["n_points"]), cap["kind"]
    dev = [float(x) for x in cap["device"]]
    target = [0.0, 0.0, 0.0] if kind != "single_laser" else [*map(float, cap["laser_spot"]),
                                                              0.0]
    film = {"type": "transient_hdr_film", "width": n, "height": n,
            "temporal_bins": int(cap["n_bins"]), "bin_width_opl": float(cap["delta_t"]),
            "start_opl": float(cap["t_start"]), "rfilter": {"type": "box"}}
    if kind == "exhaustive":
        film.update(exhaustive_scan=True, laser_scan_width=n, laser_scan_height=n)
    half = float(cap["wall_size"]) / 2
    d = {
        "type": "scene",
        "integrator": {
            "type": "transient_nlos_path", "nlos_laser_sampling": True,
            "nlos_hidden_geometry_sampling": True,
            "nlos_hidden_geometry_sampling_includes_relay_wall": False,
            "temporal_filter": "box", "discard_direct_paths": True,
            "account_first_and_last_bounces": False,
            "capture_type": {"confocal": "confocal", "single_laser": "single",
                             "exhaustive": "exhaustive"}[kind],
            "max_depth": int(spec.get("max_bounces", 3)),
        },
        "emitter": {"type": "projector", "irradiance": 1.0, "fov": 0.2,
                    "to_world": T().look_at(origin=dev, target=target, up=[0, 1, 0])},
        "relay_wall": {
            "type": "rectangle", "to_world": T().scale([half, half, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 1.0}},
            "nlos_sensor": {"type": "nlos_capture_meter", "sensor_origin": dev, "film": film},
        },
    }
    for i, o in enumerate(spec["objects"]):
        v, f = object_mesh(o)
        d[f"hidden_{i:02d}"] = _mesh(mi, dr, f"hidden_{i:02d}", v, f, o["albedo"])
    cl = spec.get("clutter", {})
    hw, z1 = float(vol["half_width"]), float(vol["z_max"])
    if cl.get("floor"):  # below the volume, facing up
        d["clutter_floor"] = {
            "type": "rectangle",
            "to_world": T().translate([0, -hw - 0.02, (z1 + 0.3) / 2])
            @ T().rotate([1, 0, 0], -90) @ T().scale([hw + 0.3, (z1 + 0.3) / 2, 1]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform",
                                                         "value": float(cl["albedo"])}}}
    if cl.get("back_wall"):  # behind the volume, facing the relay wall
        d["clutter_back"] = {
            "type": "rectangle",
            "to_world": T().translate([0, 0, z1 + 0.05]) @ T().rotate([0, 1, 0], 180)
            @ T().scale([hw + 0.5, hw + 0.5, 1]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform",
                                                         "value": float(cl["albedo"])}}}
    return mi.load_dict(d)


def wall_points(cap: dict) -> np.ndarray:
    """``(H, W, 3)`` scan points at pixel centres of the wall (the film's grid)."""
    from nlosnet.grids import wall_grid

    return wall_grid(float(cap["wall_size"]), int(cap["n_points"]))


def laser_falloff(cap: dict, spots: np.ndarray) -> np.ndarray:
    """``cos(theta) / d^2`` from the device to wall spots ``(..., 3)``, relative to the spot
    straight ahead of the device."""
    dev = np.asarray(cap["device"], dtype=np.float64)
    r = spots - dev
    d2 = (r ** 2).sum(-1)
    cos = np.abs(r[..., 2]) / np.sqrt(d2)
    return cos / d2 * dev[2] ** 2


def ground_truth(scene, spec: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth, mask, albedo ``(H, W)`` by casting rays from each scan point along +z."""
    mi, dr = mitsuba()
    cap, vol = spec["capture"], spec["volume"]
    pts = wall_points(cap).reshape(-1, 3)
    o = pts.T.astype(np.float32).copy()
    o[2] += 1e-4
    dirs = np.zeros_like(o)
    dirs[2] = 1.0
    si = scene.ray_intersect(mi.Ray3f(mi.Point3f(o), mi.Vector3f(dirs)))
    hit = np.array(si.is_valid())
    p = np.array(si.p).T
    alb = np.array(si.bsdf().eval_diffuse_reflectance(si)).reshape(-1)
    hw = float(vol["half_width"])
    inside = hit & (p[:, 2] >= vol["z_min"] - 1e-4) & (p[:, 2] <= vol["z_max"] + 1e-4) \
        & (np.abs(p[:, 0]) <= hw + 1e-4) & (np.abs(p[:, 1]) <= hw + 1e-4)
    n = int(cap["n_points"])
    depth = np.where(inside, p[:, 2], 0.0).reshape(n, n).astype(np.float32)
    albedo = np.where(inside, np.clip(alb, 0, 1), 0.0).reshape(n, n).astype(np.float32)
    return depth, inside.reshape(n, n), albedo


def render(spec: dict, seed: int = 0, *, spp: int | None = None) -> dict:
    """Render a scene spec: the clean transient and its ground truth.

    Returns
    -------
    dict
        ``transient`` float32 ``(T, H, W)`` (exhaustive: ``(T, Lh, Lw, H, W)``), ``depth``,
        ``mask``, ``albedo`` ``(H, W)``, ``laser_grid`` ``(Lh, Lw, 3)`` or ``None``,
        ``sensor_grid`` ``(H, W, 3)``, ``render_s`` and ``metadata``.
    """
    spec = check_scene(spec)
    mi, dr = mitsuba()
    cap = spec["capture"]
    t0 = time.perf_counter()
    scene = build_scene(spec)
    spp = int(cap["spp"] if spp is None else spp)
    _, tr = mi.render(scene, spp=spp, seed=int(seed) & 0xFFFFFFFF)
    tr = np.array(tr, dtype=np.float32)
    render_s = time.perf_counter() - t0
    grid = wall_points(cap)
    kind = cap["kind"]
    if kind == "exhaustive":
        # film: (sensor y, sensor x, laser y, laser x, t, channel), checked against the
        # forward model (tests/test_data_gen.py)
        transient = np.ascontiguousarray(tr[..., 0].transpose(4, 2, 3, 0, 1))
        transient = transient / laser_falloff(cap, grid)[None, :, :, None, None]
        laser = grid.copy()
    else:
        transient = np.ascontiguousarray(tr[..., 0].transpose(2, 0, 1))  # (T, H, W)
        if kind == "confocal":
            transient = transient / laser_falloff(cap, grid)[None]
            laser = None
        else:
            laser = np.array([[[*map(float, cap["laser_spot"]), 0.0]]])
    if spec.get("material", "diffuse") == "retroreflective":
        from baselines.filters import retroreflective_gain

        g = retroreflective_gain(int(cap["n_bins"]), float(cap["delta_t"]),
                                 float(cap["t_start"])).numpy()
        transient = transient * g[:, None, None]
    depth, mask, albedo = ground_truth(scene, spec)
    meta = {"renderer": versions(), "spp": spp, "render_seed": int(seed),
            "laser_falloff_divided_out": kind != "single_laser",
            "max_bounces": int(spec["max_bounces"]), "discard_direct_paths": True,
            "times": "hidden path only (device legs excluded)",
            "material": spec.get("material", "diffuse")}
    return {"transient": transient.astype(np.float32), "depth": depth, "mask": mask,
            "albedo": albedo, "sensor_grid": grid, "laser_grid": laser,
            "render_s": render_s, "metadata": meta, "spec": spec}


def to_capture(result: dict, transient: np.ndarray | None = None):
    """A :class:`nlosnet.capture.Capture` of a render result (optionally another transient,
    e.g. a noisy one)."""
    from nlosnet.capture import Capture

    spec = result["spec"]
    cap, vol = spec["capture"], spec["volume"]
    hw = float(vol["half_width"])
    return Capture(
        transient=result["transient"] if transient is None else transient,
        kind=cap["kind"], sensor_grid_xyz=result["sensor_grid"],
        laser_grid_xyz=result["laser_grid"], delta_t=float(cap["delta_t"]),
        t_start=float(cap["t_start"]), sensor_xyz=np.asarray(cap["device"], float),
        laser_xyz=np.asarray(cap["device"], float),
        volume_bounds=np.array([[-hw, -hw, vol["z_min"]], [hw, hw, vol["z_max"]]]),
        metadata={**result["metadata"], "scene": spec})
