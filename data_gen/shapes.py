"""Triangle meshes of the hidden objects, as numpy arrays (no renderer needed).

Every builder returns ``(vertices (V, 3) float64, faces (F, 3) int64)`` in a local frame
centred at the origin. Planar shapes lie in the plane z = 0 with their face normal along
-z, so that placed in front of the relay wall (z = 0, objects at z > 0) they face it: with
Mitsuba's hidden-geometry sampling, a surface whose normal points away from the wall renders
nothing (docs/concepts.md). Closed solids have outward normals.

Families: ``rect`` (planar rectangle), ``letter`` (A-Z) and ``digit`` (0-9) from real font
glyphs (matplotlib's TextPath, triangulated), ``cube``, ``sphere``, ``cylinder``, ``plane``
(a large tilted rectangle) and ``mesh`` (the surface meshes that ship with pyvista:
airplane, ant, nut) make the default configuration. Two generic families are opt-in (a
dataset config lists them in ``scenes.families``), for training sets meant to cover shapes
no named family has: ``polygon`` (a random star-shaped planar polygon, concave in general)
and ``blob`` (a random star-shaped closed solid: a sphere whose radius carries a few random
bumps and dents, stretched along random axes). Both are drawn from the object's own
integer ``seed``, so a scene spec fixes them.
"""

from __future__ import annotations

import string
from functools import lru_cache

import numpy as np

LETTERS = tuple(string.ascii_uppercase)
DIGITS = tuple(string.digits)
PYVISTA_MESHES = ("airplane", "ant", "nut")
DEFAULT_FAMILIES = ("rect", "letter", "digit", "cube", "sphere", "cylinder", "plane", "mesh")
GENERIC_FAMILIES = ("polygon", "blob")
FAMILIES = DEFAULT_FAMILIES + GENERIC_FAMILIES


def _facing_minus_z(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Flip planar triangles whose normal has a positive z component."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = n[:, 2] > 0
    f = f.copy()
    f[flip] = f[flip][:, [0, 2, 1]]
    return f


def rectangle(width: float = 1.0, height: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A ``width x height`` rectangle in z = 0, facing -z."""
    w, h = width / 2, height / 2
    v = np.array([[-w, -h, 0], [w, -h, 0], [w, h, 0], [-w, h, 0]], dtype=np.float64)
    f = np.array([[0, 2, 1], [0, 3, 2]], dtype=np.int64)
    return v, _facing_minus_z(v, f)


@lru_cache(maxsize=64)
def _glyph_cached(char: str, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    from matplotlib.font_manager import FontProperties
    from matplotlib.path import Path
    from matplotlib.textpath import TextPath
    from scipy.spatial import Delaunay

    path = TextPath((0, 0), char, size=1.0, prop=FontProperties(family="DejaVu Sans",
                                                                 weight="bold"))
    polys = [p for p in path.to_polygons(closed_only=True) if len(p) >= 3]
    if not polys:
        raise ValueError(f"glyph: no outline for {char!r}")
    allp = np.concatenate(polys)
    lo, hi = allp.min(0), allp.max(0)
    size = float((hi - lo).max())
    step = size / resolution
    pts = []
    for poly in polys:  # outline, densified to ~step spacing
        for a, b in zip(poly[:-1], poly[1:], strict=True):
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
            t = np.arange(n)[:, None] / n
            pts.append(a + t * (b - a))
    outline = np.concatenate(pts)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step))
    grid = np.stack([gx.ravel(), gy.ravel()], 1)

    def inside(q):  # even-odd rule over all polygons (holes of O, A, B, 8, ...)
        count = np.zeros(len(q), dtype=int)
        for poly in polys:
            count += Path(poly).contains_points(q)
        return count % 2 == 1

    grid = grid[inside(grid)]
    # keep interior points away from the outline so triangles do not straddle it
    if len(grid):
        d = np.min(np.linalg.norm(grid[:, None, :] - outline[None, ::4, :], axis=-1), axis=1)
        grid = grid[d > 0.5 * step]
    p2 = np.unique(np.round(np.concatenate([outline, grid]), 9), axis=0)
    tri = Delaunay(p2)
    f = tri.simplices
    keep = inside(p2[f].mean(1))
    # a triangle can have its centroid inside yet cross a notch: also test edge midpoints
    for i, j in ((0, 1), (1, 2), (2, 0)):
        keep &= inside((p2[f[:, i]] + p2[f[:, j]]) / 2 * 0.999 + p2[f].mean(1) * 0.001)
    f = f[keep]
    e1, e2 = p2[f[:, 1]] - p2[f[:, 0]], p2[f[:, 2]] - p2[f[:, 0]]
    f = f[np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) > 1e-6 * step ** 2]  # no slivers
    centre = (lo + hi) / 2
    v = np.zeros((len(p2), 3))
    v[:, :2] = (p2 - centre) / size  # longest side 1
    used = np.unique(f)
    remap = -np.ones(len(p2), dtype=np.int64)
    remap[used] = np.arange(len(used))
    v, f = v[used], remap[f]
    return v, _facing_minus_z(v, f.astype(np.int64))


def glyph(char: str, size: float = 1.0, resolution: int = 40
          ) -> tuple[np.ndarray, np.ndarray]:
    """A letter or digit from a real font (DejaVu Sans Bold), triangulated, in z = 0 facing
    -z, its longest side ``size``; upright as seen from the wall (y up, x to the right)."""
    if len(char) != 1 or char not in LETTERS + DIGITS:
        raise ValueError(f"glyph: expected one of A-Z, 0-9, got {char!r}")
    v, f = _glyph_cached(char, int(resolution))
    return v * size, f


def box(sx: float = 1.0, sy: float = 1.0, sz: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box, outward normals."""
    c = np.array([[x, y, z] for z in (-.5, .5) for y in (-.5, .5) for x in (-.5, .5)])
    v = c * np.array([sx, sy, sz])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2),
             (1, 3, 7, 5)]
    f = []
    for a, b, c_, d in quads:
        f += [[a, b, c_], [a, c_, d]]
    return v, _outward(v, np.array(f, dtype=np.int64))


def _outward(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Orient the faces of a closed, star-shaped solid outwards from its centroid."""
    centre = v.mean(0)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    inward = ((v[f].mean(1) - centre) * n).sum(1) < 0
    f = f.copy()
    f[inward] = f[inward][:, [0, 2, 1]]
    return f


def uv_sphere(radius: float = 0.5, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere with ``n`` segments around and ``n // 2`` rings."""
    rings = max(3, n // 2)
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n, endpoint=False)
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(tt) * np.cos(pp), np.cos(tt), np.sin(tt) * np.sin(pp)], -1)
    v = np.concatenate([[[0, 1, 0]], ring.reshape(-1, 3), [[0, -1, 0]]]) * radius
    f = []
    top, bottom = 0, len(v) - 1
    for j in range(n):
        j2 = (j + 1) % n
        f.append([top, 1 + j, 1 + j2])
        for i in range(rings - 2):
            a, b = 1 + i * n + j, 1 + i * n + j2
            c, d = 1 + (i + 1) * n + j, 1 + (i + 1) * n + j2
            f += [[a, c, d], [a, d, b]]
        f.append([bottom, 1 + (rings - 2) * n + j2, 1 + (rings - 2) * n + j])
    return v, _outward(v, np.array(f, dtype=np.int64))


def cylinder(radius: float = 0.5, height: float = 1.0, n: int = 24
             ) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder along y."""
    ph = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(ph), np.zeros(n), radius * np.sin(ph)], 1)
    lo, hi = ring + [0, -height / 2, 0], ring + [0, height / 2, 0]
    v = np.concatenate([lo, hi, [[0, -height / 2, 0], [0, height / 2, 0]]])
    f = []
    for j in range(n):
        j2 = (j + 1) % n
        f += [[j, j2, n + j2], [j, n + j2, n + j], [2 * n, j2, j], [2 * n + 1, n + j, n + j2]]
    return v, _outward(v, np.array(f, dtype=np.int64))


def polygon(size: float = 1.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random star-shaped polygon in z = 0 facing -z, its longest side ``size``.

    5-12 vertices at sorted random angles (no gap over 120 degrees) and random radii in
    [0.3, 1] of the largest, so most are concave; fan-triangulated from the centre, which
    sees every edge.
    """
    rng = np.random.default_rng(int(seed))
    n = int(rng.integers(5, 13))
    while True:
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        if np.max(np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))) < 2 * np.pi / 3:
            break
    r = rng.uniform(0.3, 1.0, n)
    r[int(rng.integers(n))] = 1.0
    ring = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros(n)], 1)
    v = np.concatenate([[[0.0, 0.0, 0.0]], ring])
    f = np.array([[0, 1 + j, 1 + (j + 1) % n] for j in range(n)], dtype=np.int64)
    lo, hi = v.min(0), v.max(0)
    v = (v - (lo + hi) / 2) / float((hi - lo)[:2].max())
    return v * size, _facing_minus_z(v, f)


def blob(size: float = 1.0, seed: int = 0, n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A random star-shaped closed solid, outward normals, its largest extent ``size``.

    A UV sphere (``n`` segments) whose radius along each direction ``d`` is
    ``1 + sum_k a_k exp(kappa_k (d . c_k - 1))`` over 2-6 random centres ``c_k`` (amplitudes
    in [-0.5, 1.5], widths ``kappa`` in [3, 25]: bumps and dents), then stretched by random
    factors in [0.35, 1] along three random orthogonal axes. A radial map with a positive
    radius and a positive stretch keep the sphere's outward faces outward.
    """
    rng = np.random.default_rng(int(seed))
    d, f = uv_sphere(1.0, n)
    k = int(rng.integers(2, 7))
    c = rng.normal(size=(k, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    a = rng.uniform(-0.5, 1.5, k)
    kappa = rng.uniform(3.0, 25.0, k)
    r = 1.0 + (a * np.exp(kappa * (d @ c.T - 1.0))).sum(1)
    v = d * np.maximum(r, 0.2)[:, None]
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    v = ((v @ q) * rng.uniform(0.35, 1.0, 3)) @ q.T
    v = v - (v.min(0) + v.max(0)) / 2
    return v / float((v.max(0) - v.min(0)).max()) * size, f


@lru_cache(maxsize=8)
def _pyvista_cached(name: str) -> tuple[np.ndarray, np.ndarray]:
    from pathlib import Path

    import pyvista as pv
    import pyvista.examples as ex

    if name not in PYVISTA_MESHES:
        raise ValueError(f"mesh: expected one of {PYVISTA_MESHES}, got {name!r}")
    path = Path(ex.__file__).parent / f"{name}.ply"
    mesh = pv.read(path).triangulate().clean()
    v = np.asarray(mesh.points, dtype=np.float64)
    f = np.asarray(mesh.faces).reshape(-1, 4)[:, 1:].astype(np.int64)
    v = v - (v.min(0) + v.max(0)) / 2
    v = v / np.abs(v).max() / 2  # fits the unit cube
    return v, f


def pyvista_mesh(name: str, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A surface mesh shipped with pyvista, centred, its largest extent ``size``."""
    v, f = _pyvista_cached(name)
    return v * size, f


def rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Rotation matrix ``Rz(roll) Ry(yaw) Rx(pitch)`` (radians)."""
    cy, sy, cp, sp, cr, sr = (np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch),
                              np.cos(roll), np.sin(roll))
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return rz @ ry @ rx
