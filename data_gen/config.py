"""Configurations and scene specs: plain dicts (YAML on disk), validated before rendering.

A **scene spec** describes one hidden scene completely, so that it can be rendered again::

    capture:  kind (confocal | single_laser | exhaustive), wall_size (m), n_points, n_bins,
              delta_t (m), t_start (m), spp, laser_spot [x, y] (single laser), device [x, y, z]
    volume:   z_min, z_max (m), half_width (m; the volume is |x|, |y| <= half_width)
    objects:  list of {shape, size, position [x, y, z], rotation [yaw, pitch, roll] (deg),
              albedo, and char (letter, digit) or name (mesh)}
    clutter:  {floor: bool, back_wall: bool, albedo}; max_bounces (3 = three-bounce only)
    material: diffuse (default) | retroreflective (confocal only; docs/concepts.md)

An object's depth must lie inside the volume; across, it may overhang the volume's sides
(a partial object) as long as its centre lies inside.

A **dataset config** holds ``capture`` and ``volume`` as above plus ``scenes`` (how random
scenes are drawn: families, held-out families, objects per scene, sizes, albedos, clutter
probabilities, and the opt-in widenings ``flat_probability``, ``partial_probability``,
``layer_probability``, ``paint_probability`` and ``retroreflective_probability`` of
:data:`DEFAULT_SCENES`) and
``noise`` (the SPAD model of docs/concepts.md). ``DEFAULT_CONFIG`` is the
default configuration of docs/concepts.md.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from baselines.registry import KINDS
from data_gen.shapes import (
    DEFAULT_FAMILIES,
    DIGITS,
    FAMILIES,
    GENERIC_FAMILIES,
    LETTERS,
    PYVISTA_MESHES,
    rotation,
)
from nlosnet.geometry import DEFAULT_GEOMETRY

SPLITS = ("train", "val", "test")
MATERIALS = ("diffuse", "retroreflective")

_G = DEFAULT_GEOMETRY
DEFAULT_CAPTURE = {
    "kind": _G.kind, "wall_size": _G.wall_size, "n_points": _G.n_points, "n_bins": _G.n_bins,
    "delta_t": _G.delta_t, "t_start": _G.t_start, "spp": 1024,
    "laser_spot": list(_G.laser_spot), "device": [0.0, 0.0, 0.25],
}
DEFAULT_VOLUME = {"z_min": _G.z_min, "z_max": _G.z_max, "half_width": _G.wall_size / 2}
DEFAULT_SCENES = {
    "families": list(DEFAULT_FAMILIES),  # polygon and blob are opt-in
    "held_out": ["digit", "mesh"],  # drawn only in the test split
    "objects": [1, 3],
    "size": [0.15, 0.5],
    "albedo": [0.2, 1.0],
    "tilt_deg": 30.0,
    "floor_probability": 0.0,
    "back_wall_probability": 0.0,
    "max_bounces": 3,
    # opt-in widenings of the draw (0: off, and no random number drawn for them)
    "flat_probability": 0.0,  # a planar object faces the wall exactly (no tilt)
    "partial_probability": 0.0,  # an object may overhang the volume's sides (half at most)
    "layer_probability": 0.0,  # a large panel behind the objects (an occluded background)
    "paint_probability": 0.0,  # a flat plate carries glyphs of another albedo (a sign)
    "paint_glyph": [0.3, 0.7],  # a painted glyph's size, as a share of the plate's shorter side
    "paint_min_side": 0.0,  # m: plates whose shorter side is smaller are not painted
    "retroreflective_probability": 0.0,  # the scene's surfaces are retroreflective
}
DEFAULT_NOISE = {
    "photons": [100.0, 1e5],  # per scan point; a range is drawn log-uniformly per sample
    "background": [0.0, 1.0],  # total background per point / photon budget
    "dark_counts": 0.0,  # per bin
    "jitter_fwhm": 0.018,  # m of path (60 ps)
    "tail_m": 0.0,  # 1/e length of the timing response's slow tail, m of path (0: none)
    "tail_fraction": 0.0,  # share of the counts in that tail
}
DEFAULT_CONFIG = {"capture": DEFAULT_CAPTURE, "volume": DEFAULT_VOLUME,
                  "scenes": DEFAULT_SCENES, "noise": DEFAULT_NOISE}


class ConfigError(ValueError):
    """A configuration or scene spec that cannot be rendered; names the field."""

    def __init__(self, message: str, field: str | None = None, source=None):
        self.field, self.source = field, source
        where = f"{source}: " if source else ""
        what = f"field '{field}': " if field else ""
        super().__init__(f"{where}{what}{message}")


def _merge(base: dict, over: dict | None, path: str = "") -> dict:
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if k not in base:
            raise ConfigError(f"unknown key; expected one of {sorted(base)}",
                              field=f"{path}{k}")
        out[k] = _merge(base[k], v, f"{path}{k}.") if isinstance(base[k], dict) and \
            isinstance(v, dict) else copy.deepcopy(v)
    return out


def _num(d: dict, key: str, path: str, lo=None, hi=None, integer=False, strict_lo=False):
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"expected a number, got {v!r}", field=f"{path}{key}")
    if integer and int(v) != v:
        raise ConfigError(f"expected an integer, got {v!r}", field=f"{path}{key}")
    if lo is not None and (v < lo or (strict_lo and v == lo)):
        raise ConfigError(f"expected {'>' if strict_lo else '>='} {lo}, got {v!r}",
                          field=f"{path}{key}")
    if hi is not None and v > hi:
        raise ConfigError(f"expected <= {hi}, got {v!r}", field=f"{path}{key}")
    return int(v) if integer else float(v)


def _range(d: dict, key: str, path: str, lo=None, hi=None) -> tuple[float, float]:
    v = d.get(key)
    vals = [v, v] if isinstance(v, (int, float)) and not isinstance(v, bool) else v
    if not isinstance(vals, (list, tuple)) or len(vals) != 2:
        raise ConfigError(f"expected a number or [min, max], got {v!r}", field=f"{path}{key}")
    a = _num({"x": vals[0]}, "x", f"{path}{key}", lo, hi)
    b = _num({"x": vals[1]}, "x", f"{path}{key}", lo, hi)
    if b < a:
        raise ConfigError(f"expected min <= max, got {vals}", field=f"{path}{key}")
    return a, b


def check_capture(c: dict, path: str = "capture.") -> dict:
    if c.get("kind") not in KINDS:
        raise ConfigError(f"expected one of {KINDS}, got {c.get('kind')!r}", field=path + "kind")
    _num(c, "wall_size", path, 0, strict_lo=True)
    _num(c, "n_points", path, 2, 512, integer=True)
    _num(c, "n_bins", path, 1, 1 << 16, integer=True)
    _num(c, "delta_t", path, 0, strict_lo=True)
    _num(c, "t_start", path, 0)
    _num(c, "spp", path, 1, 1 << 20, integer=True)
    for key, n in (("laser_spot", 2), ("device", 3)):
        v = c.get(key)
        if not isinstance(v, (list, tuple)) or len(v) != n or not all(
                isinstance(x, (int, float)) and math.isfinite(x) for x in v):
            raise ConfigError(f"expected {n} numbers, got {v!r}", field=path + key)
    if c["device"][2] <= 0:
        raise ConfigError("the device must be in front of the wall (z > 0)",
                          field=path + "device")
    return c


def check_volume(v: dict, path: str = "volume.") -> dict:
    _num(v, "z_min", path, 0, strict_lo=True)
    _num(v, "z_max", path, 0, strict_lo=True)
    _num(v, "half_width", path, 0, strict_lo=True)
    if v["z_max"] <= v["z_min"]:
        raise ConfigError(f"expected z_max > z_min = {v['z_min']}, got {v['z_max']}",
                          field=path + "z_max")
    return v


def load_config(cfg: dict | None = None, source=None) -> dict:
    """Merge a dataset config over :data:`DEFAULT_CONFIG` and validate it."""
    try:
        out = _merge(DEFAULT_CONFIG, cfg)
        check_capture(out["capture"])
        check_volume(out["volume"])
        s = out["scenes"]
        fams = s["families"]
        if not isinstance(fams, list) or not fams or any(f not in FAMILIES for f in fams):
            bad = [f for f in (fams if isinstance(fams, list) else [fams]) if f not in FAMILIES]
            raise ConfigError(f"unknown shape family {bad}; expected some of {FAMILIES}",
                              field="scenes.families")
        if any(f not in fams for f in s["held_out"]):
            raise ConfigError("held-out families must be among scenes.families",
                              field="scenes.held_out")
        if set(s["held_out"]) >= set(fams):
            raise ConfigError("every family is held out: the training split would be empty",
                              field="scenes.held_out")
        lo, hi = _range(s, "objects", "scenes.", 1, 16)
        if int(lo) != lo or int(hi) != hi:
            raise ConfigError("expected integers", field="scenes.objects")
        _range(s, "size", "scenes.", 0.01)
        _range(s, "albedo", "scenes.", 0.0, 1.0)
        _num(s, "tilt_deg", "scenes.", 0, 80)
        _num(s, "floor_probability", "scenes.", 0, 1)
        _num(s, "back_wall_probability", "scenes.", 0, 1)
        for k in ("flat_probability", "partial_probability", "layer_probability",
                  "paint_probability", "retroreflective_probability"):
            _num(s, k, "scenes.", 0, 1)
        _range(s, "paint_glyph", "scenes.", 0.01, 1.0)
        _num(s, "paint_min_side", "scenes.", 0)
        _num(s, "max_bounces", "scenes.", 3, 8, integer=True)
        n = out["noise"]
        _range(n, "photons", "noise.", 1.0)
        _range(n, "background", "noise.", 0.0)
        _num(n, "dark_counts", "noise.", 0)
        _num(n, "jitter_fwhm", "noise.", 0)
        _num(n, "tail_m", "noise.", 0)
        _num(n, "tail_fraction", "noise.", 0, 1)
    except ConfigError as exc:
        if source and not exc.source:
            raise ConfigError(str(exc), source=source) from None
        raise
    return out


# ---------------------------------------------------------------------------- scene specs
SHAPE_KEYS = {"shape", "size", "position", "rotation", "albedo", "char", "name", "seed"}


def object_mesh(obj: dict):
    """The object's triangles in world coordinates: ``(V, 3)``, ``(F, 3)``."""
    from data_gen import shapes as S

    shape, size = obj["shape"], obj["size"]
    if shape == "rect":
        w, h = (size, size) if np.isscalar(size) else size[:2]
        v, f = S.rectangle(w, h)
    elif shape == "plane":
        w, h = (size, size) if np.isscalar(size) else size[:2]
        v, f = S.rectangle(w, h)
    elif shape in ("letter", "digit"):
        v, f = S.glyph(obj["char"], float(size))
    elif shape == "cube":
        sx, sy, sz = (size,) * 3 if np.isscalar(size) else size
        v, f = S.box(sx, sy, sz)
    elif shape == "sphere":
        v, f = S.uv_sphere(float(size) / 2)
    elif shape == "cylinder":
        v, f = S.cylinder(float(size) / 4, float(size))
    elif shape == "mesh":
        v, f = S.pyvista_mesh(obj["name"], float(size))
    elif shape == "polygon":
        v, f = S.polygon(float(size), int(obj["seed"]))
    elif shape == "blob":
        v, f = S.blob(float(size), int(obj["seed"]))
    else:
        raise ConfigError(f"unknown shape {shape!r}; expected one of {FAMILIES}",
                          field="objects.shape")
    yaw, pitch, roll = np.radians(obj.get("rotation", [0.0, 0.0, 0.0]))
    rot = S.rotation(yaw, pitch, roll)
    return v @ rot.T + np.asarray(obj["position"], dtype=np.float64), f


def check_scene(spec: dict, source=None) -> dict:
    """Validate a scene spec (capture, volume, objects inside the volume); returns it with
    defaults filled in."""
    try:
        spec = dict(spec)
        unknown = set(spec) - {"capture", "volume", "objects", "clutter", "max_bounces",
                               "family", "seed", "material"}
        if unknown:
            raise ConfigError(f"unknown key(s) {sorted(unknown)}", field="scene")
        spec["capture"] = check_capture(_merge(DEFAULT_CAPTURE, spec.get("capture")))
        spec["volume"] = check_volume(_merge(DEFAULT_VOLUME, spec.get("volume")))
        spec["clutter"] = _merge({"floor": False, "back_wall": False, "albedo": 0.5},
                                 spec.get("clutter"), "clutter.")
        spec["max_bounces"] = int(_num({"m": spec.get("max_bounces", 3)}, "m", "max_bounces",
                                       3, 8, integer=True))
        spec["material"] = spec.get("material", "diffuse")
        if spec["material"] not in MATERIALS:
            raise ConfigError(f"expected one of {MATERIALS}, got {spec['material']!r}",
                              field="material")
        if spec["material"] == "retroreflective" and spec["capture"]["kind"] != "confocal":
            raise ConfigError("retroreflective surfaces are modelled for confocal captures "
                              f"only, got kind {spec['capture']['kind']!r}", field="material")
        objs = spec.get("objects")
        if not isinstance(objs, list) or not objs:
            raise ConfigError("expected a non-empty list of objects", field="objects")
        vol = spec["volume"]
        for i, o in enumerate(objs):
            p = f"objects[{i}]."
            if not isinstance(o, dict):
                raise ConfigError("expected a mapping", field=p[:-1])
            bad = set(o) - SHAPE_KEYS
            if bad:
                raise ConfigError(f"unknown key(s) {sorted(bad)}", field=p[:-1])
            if o.get("shape") not in FAMILIES:
                raise ConfigError(f"unknown shape {o.get('shape')!r}; expected one of "
                                  f"{FAMILIES}", field=p + "shape")
            if o["shape"] == "letter" and o.get("char") not in LETTERS:
                raise ConfigError(f"expected one of A-Z, got {o.get('char')!r}", field=p + "char")
            if o["shape"] == "digit" and o.get("char") not in DIGITS:
                raise ConfigError(f"expected one of 0-9, got {o.get('char')!r}", field=p + "char")
            if o["shape"] == "mesh" and o.get("name") not in PYVISTA_MESHES:
                raise ConfigError(f"expected one of {PYVISTA_MESHES}, got {o.get('name')!r}",
                                  field=p + "name")
            if o["shape"] in GENERIC_FAMILIES:
                sd = o.get("seed")
                if isinstance(sd, bool) or not isinstance(sd, (int, np.integer)) or sd < 0:
                    raise ConfigError(f"expected a non-negative integer shape seed, got {sd!r}",
                                      field=p + "seed")
            _num(o, "albedo", p, 0, 1)
            sz = o.get("size")
            sizes = [sz] if np.isscalar(sz) else sz
            if not isinstance(sizes, (list, tuple)) or not sizes or not all(
                    isinstance(s, (int, float)) and s > 0 for s in sizes):
                raise ConfigError(f"expected a positive size, got {sz!r}", field=p + "size")
            pos = o.get("position")
            if not isinstance(pos, (list, tuple)) or len(pos) != 3:
                raise ConfigError(f"expected [x, y, z], got {pos!r}", field=p + "position")
            v, _ = object_mesh(o)
            lo, hi = v.min(0), v.max(0)
            hw = vol["half_width"]
            tol = 1e-6
            # depth must lie in the volume; across, an object may overhang the volume's sides
            # (a partial object: the ground truth is cast from the scan points, so it holds
            # the part inside) as long as its centre lies inside
            mid = (lo[:2] + hi[:2]) / 2
            if (lo[2] < vol["z_min"] - tol or hi[2] > vol["z_max"] + tol
                    or (np.abs(mid) > hw + tol).any()):
                raise ConfigError(
                    f"object spans x [{lo[0]:.3f}, {hi[0]:.3f}], y [{lo[1]:.3f}, {hi[1]:.3f}], "
                    f"z [{lo[2]:.3f}, {hi[2]:.3f}] m, outside the hidden volume (z in "
                    f"[{vol['z_min']}, {vol['z_max']}], centre within |x|, |y| <= {hw})",
                    field=p + "position")
        return spec
    except ConfigError as exc:
        if source and not exc.source:
            raise ConfigError(str(exc), source=source) from None
        raise


def random_scene(cfg: dict, rng: np.random.Generator, split: str = "train") -> dict:
    """Draw a scene spec from a (validated) dataset config.

    Families in ``scenes.held_out`` are drawn only in the test split. Each object's size,
    orientation (planar shapes tilt by at most ``tilt_deg`` and keep facing the wall),
    position (its bounding box inside the hidden volume) and albedo are uniform draws.
    With ``paint_probability``, a rect or plane may carry glyphs of another albedo on its
    face (:func:`_paint`).
    """
    if split not in SPLITS:
        raise ConfigError(f"expected one of {SPLITS}, got {split!r}", field="split")
    s, vol = cfg["scenes"], cfg["volume"]
    fams = [f for f in s["families"] if split == "test" or f not in s["held_out"]]
    n_lo, n_hi = (int(x) for x in _range(s, "objects", "scenes."))
    n = int(rng.integers(n_lo, n_hi + 1))
    objs = []
    fam0 = None
    for _ in range(n):
        fam = str(rng.choice(fams))
        fam0 = fam0 or fam
        size = float(rng.uniform(*_range(s, "size", "scenes.")))
        tilt = math.radians(s["tilt_deg"])
        if fam in ("rect", "letter", "digit", "polygon"):
            rot = [float(rng.uniform(-tilt, tilt)), float(rng.uniform(-tilt, tilt)),
                   float(rng.uniform(-0.3, 0.3))]
            if s["flat_probability"] and rng.uniform() < s["flat_probability"]:
                rot[:2] = [0.0, 0.0]
        elif fam == "plane":
            size = float(max(size, 0.5) * 1.5)
            rot = [float(rng.uniform(-tilt, tilt)), float(rng.uniform(-tilt, tilt)), 0.0]
        else:
            rot = [float(x) for x in rng.uniform(-math.pi, math.pi, 3)]
        o = {"shape": fam, "size": size, "rotation": [math.degrees(r) for r in rot],
             "albedo": float(rng.uniform(*_range(s, "albedo", "scenes."))),
             "position": [0.0, 0.0, 0.0]}
        if fam == "rect":
            o["size"] = [size, float(size * rng.uniform(0.3, 1.0))]
        elif fam == "letter":
            o["char"] = str(rng.choice(LETTERS))
        elif fam == "digit":
            o["char"] = str(rng.choice(DIGITS))
        elif fam == "mesh":
            o["name"] = str(rng.choice(PYVISTA_MESHES))
        elif fam in GENERIC_FAMILIES:
            o["seed"] = int(rng.integers(2 ** 31))
        v, _ = object_mesh(o)
        lo, hi = v.min(0), v.max(0)
        ext = hi - lo
        hw = vol["half_width"]
        room = np.array([2 * hw, 2 * hw, vol["z_max"] - vol["z_min"]]) - ext
        if (room < 0).any():  # too big for the volume: shrink to fit
            shrink = float(np.min(np.array([2 * hw, 2 * hw, vol["z_max"] - vol["z_min"]])
                                  / np.maximum(ext, 1e-9))) * 0.95
            o["size"] = (np.asarray(o["size"]) * shrink).tolist() \
                if isinstance(o["size"], list) else o["size"] * shrink
            v, _ = object_mesh(o)
            lo, hi = v.min(0), v.max(0)
            room = np.array([2 * hw, 2 * hw, vol["z_max"] - vol["z_min"]]) - (hi - lo)
        base = np.array([-hw, -hw, vol["z_min"]])
        corner = base + rng.uniform(0, 1, 3) * np.maximum(room, 0)
        if s["partial_probability"] and rng.uniform() < s["partial_probability"]:
            # overhang a side by up to half the object's extent (its centre stays inside)
            ext = hi - lo
            side = rng.integers(2)
            sign = 1.0 if rng.uniform() < 0.5 else -1.0
            over = float(rng.uniform(0.1, 0.5)) * ext[side]
            corner[side] = (hw - ext[side] + over) if sign > 0 else (-hw - over)
        o["position"] = (corner - lo).tolist()
        objs.append(o)
        if (s["paint_probability"] and fam in ("rect", "plane")
                and rng.uniform() < s["paint_probability"]):
            objs.extend(_paint(o, vol, s, rng, split))
    if s["layer_probability"] and rng.uniform() < s["layer_probability"]:
        panel = _backing_panel(objs, vol, s, rng)
        if panel is not None:
            objs.append(panel)
    clutter = {"floor": bool(rng.uniform() < s["floor_probability"]),
               "back_wall": bool(rng.uniform() < s["back_wall_probability"]), "albedo": 0.5}
    out = {"capture": copy.deepcopy(cfg["capture"]), "volume": copy.deepcopy(vol),
           "objects": objs, "clutter": clutter, "max_bounces": int(s["max_bounces"]),
           "family": fam0}
    if s["retroreflective_probability"] and rng.uniform() < s["retroreflective_probability"]:
        out["material"] = "retroreflective"
    return out


PAINT_OFFSET_M = 0.002  # a glyph painted on a plate lies this far in front of it


def _paint(plate: dict, vol: dict, s: dict, rng: np.random.Generator, split: str) -> list:
    """One to three glyphs painted on a rect or plane ``plate``: an albedo pattern on a
    flat surface, as on a sign (text, an arrow), which uniform objects never show.

    Each glyph is a letter (a digit too where digits may be drawn: not in the training
    split when ``digit`` is held out), a share ``scenes.paint_glyph`` of the plate's shorter
    side (30-70 % by default; plates shorter than ``scenes.paint_min_side`` are left bare),
    turned with the plate and lying in front of its face (towards the wall) by
    :data:`PAINT_OFFSET_M` times 1, 1.5, 2 (the first, second, third glyph: overlapping
    glyphs do not share a plane), well below a time bin: the depth is the plate's, the
    albedo the glyph's. Its albedo differs from the plate's by at least 0.3 within
    ``scenes.albedo`` (dark on bright or bright on dark). A glyph whose centre would leave
    the volume is dropped.
    """
    w, h = (plate["size"], plate["size"]) if np.isscalar(plate["size"]) else plate["size"][:2]
    if min(w, h) < s["paint_min_side"]:
        return []
    lo_a, hi_a = _range(s, "albedo", "scenes.")
    g_lo, g_hi = _range(s, "paint_glyph", "scenes.")
    chars = LETTERS + (DIGITS if split == "test" or "digit" not in s["held_out"] else ())
    rot = plate["rotation"]
    R = rotation(*np.radians(rot))
    a = plate["albedo"]
    room = [(x, y) for x, y in ((lo_a, a - 0.3), (a + 0.3, hi_a)) if y >= x]
    out = []
    for k in range(int(rng.integers(1, 4))):
        size = float(rng.uniform(g_lo, g_hi)) * min(w, h)
        local = np.array([rng.uniform(-1, 1) * max(w - size, 0) / 2,
                          rng.uniform(-1, 1) * max(h - size, 0) / 2,
                          -PAINT_OFFSET_M * (1 + k / 2)])
        if not room:  # no albedo 0.3 from the plate's fits scenes.albedo
            break
        x, y = room[int(rng.integers(len(room)))]
        g = {"shape": "letter", "char": str(rng.choice(chars)), "size": size,
             "rotation": list(rot), "albedo": float(rng.uniform(x, y)),
             "position": (np.asarray(plate["position"]) + R @ local).tolist()}
        if g["char"] in DIGITS:
            g["shape"] = "digit"
        v, _ = object_mesh(g)
        mid = (v.min(0)[:2] + v.max(0)[:2]) / 2
        if (v[:, 2].min() < vol["z_min"] or v[:, 2].max() > vol["z_max"]
                or (np.abs(mid) > vol["half_width"]).any()):
            continue
        out.append(g)
    return out


def _backing_panel(objs: list, vol: dict, s: dict, rng: np.random.Generator) -> dict | None:
    """A large rect behind every drawn object (the nearer surface occludes it: depth is the
    nearer one), facing the wall within 10 degrees, 5-30 cm behind the deepest object; None
    when the volume has no room behind them."""
    deepest = max(float(object_mesh(o)[0][:, 2].max()) for o in objs)
    gap = float(rng.uniform(0.05, 0.3))
    side = float(rng.uniform(0.5, 1.0)) * 2 * vol["half_width"]
    rot = [float(rng.uniform(-10, 10)), float(rng.uniform(-10, 10)), 0.0]
    albedo = float(rng.uniform(*_range(s, "albedo", "scenes.")))
    xy = rng.uniform(-0.25, 0.25, 2) * vol["half_width"]
    panel = {"shape": "rect", "size": [side, side * float(rng.uniform(0.6, 1.0))],
             "rotation": rot, "albedo": albedo, "position": [float(xy[0]), float(xy[1]), 0.0]}
    v, _ = object_mesh(panel)
    half_depth = float(v[:, 2].max() - v[:, 2].min()) / 2
    z = deepest + gap + half_depth
    if z + half_depth > vol["z_max"]:
        return None
    panel["position"][2] = z
    return panel


def scene_summary(spec: dict) -> dict[str, Any]:
    """Families and object count of a spec (for tables)."""
    return {"families": sorted({o["shape"] for o in spec["objects"]}),
            "n_objects": len(spec["objects"])}
