"""The default capture configuration and a built-in hidden scene rendered with the forward model.

It is rendered on :data:`nlosnet.geometry.DEFAULT_GEOMETRY`, the default configuration
(``docs/concepts.md``, "Defaults"), unless another :class:`~nlosnet.geometry.CaptureGeometry`
is given.

The built-in scene is a set of Lambertian rectangles parallel to the wall, facing it: a "T"
at z = 0.55 m and a square at z = 0.85 m. It is rendered by the discretised three-bounce model
of :mod:`baselines.forward` (wall and hidden-surface cosines on), with each rectangle sampled
by point voxels on a 1/64 m grid, and its exact ground truth (depth, mask, albedo) is computed
on the scan grid.
"""

from __future__ import annotations

import numpy as np

from nlosnet.capture import Capture
from nlosnet.geometry import DEFAULT_GEOMETRY, CaptureGeometry
from nlosnet.grids import pixel_centres

# (x_min, x_max, y_min, y_max, z, albedo); y up, x to the right, as seen in figures
DEFAULT_SCENE = (
    (-0.30, 0.10, 0.14, 0.26, 0.55, 0.9),   # T: bar
    (-0.16, -0.04, -0.28, 0.14, 0.55, 0.9),  # T: stem
    (0.14, 0.34, -0.32, -0.12, 0.85, 0.6),   # square
)


def scene_ground_truth(rects=DEFAULT_SCENE, config: CaptureGeometry = DEFAULT_GEOMETRY):
    """Depth, mask and albedo ``(H, W)`` of rectangles parallel to the wall.

    The ray from each wall pixel centre along +z hits the nearest rectangle that contains
    the pixel's (x, y).
    """
    xs = pixel_centres(config.wall_size, config.n_points)
    ys = pixel_centres(config.wall_size, config.n_points)
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    depth = np.full(gx.shape, np.inf)
    albedo = np.zeros(gx.shape)
    for x0, x1, y0, y1, z, a in rects:
        hit = (gx >= x0) & (gx < x1) & (gy >= y0) & (gy < y1) & (z < depth)
        depth[hit], albedo[hit] = z, a
    mask = np.isfinite(depth)
    depth[~mask] = 0.0
    return depth.astype(np.float32), mask, albedo.astype(np.float32)


def render_transient(scan, rects=DEFAULT_SCENE, wall_size: float = DEFAULT_GEOMETRY.wall_size,
                     samples_per_m: int = 64, dtype="float64") -> np.ndarray:
    """The noise-free transient ``scan.transient_shape`` (float64, the operator's units) of
    rectangles parallel to the wall, rendered on any :class:`baselines.Scan` (confocal,
    single-laser or exhaustive) with the three-bounce forward model: each rectangle sampled
    by point voxels ``1 / samples_per_m`` apart over the ``wall_size`` region, wall and
    surface cosines on (:func:`render_scene`, which adds a capture around it)."""
    import torch

    from baselines import ThreeBounceOperator, VoxelGrid

    n_xy = int(round(wall_size * samples_per_m))
    zs = sorted({r[4] for r in rects})
    # one voxel plane per rectangle depth, a fine (x, y) grid over the wall region
    vox = VoxelGrid(
        x=torch.as_tensor(pixel_centres(wall_size, n_xy)),
        y=torch.as_tensor(pixel_centres(wall_size, n_xy)),
        z=torch.as_tensor(np.array(zs, dtype=np.float64)),
    )
    cell = (wall_size / n_xy) ** 2
    rho = np.zeros(vox.shape)
    vx, vy = vox.x.numpy(), vox.y.numpy()
    gy, gx = np.meshgrid(vy, vx, indexing="ij")
    covered = np.zeros(gx.shape, bool)
    for x0, x1, y0, y1, z, a in sorted(rects, key=lambda r: r[4]):
        inside = (gx >= x0) & (gx < x1) & (gy >= y0) & (gy < y1) & ~covered
        rho[zs.index(z)][inside] = a * cell
        covered |= inside
    normals = torch.zeros(*vox.shape, 3, dtype=torch.float64)
    normals[..., 2] = -1.0
    op = ThreeBounceOperator(scan, vox, wall_cosines=True, voxel_normals=normals)
    with torch.no_grad():
        return op.A(torch.as_tensor(rho, dtype=getattr(torch, dtype))[None])[0].double().numpy()


def render_scene(rects=DEFAULT_SCENE, config: CaptureGeometry = DEFAULT_GEOMETRY,
                 samples_per_m: int = 64, photons_per_point: float | None = 1e4,
                 dtype="float64") -> Capture:
    """Render rectangles parallel to the wall with the three-bounce forward model.

    Parameters
    ----------
    rects : sequence of tuple
        ``(x_min, x_max, y_min, y_max, z, albedo)`` per rectangle (facing the wall).
    config : CaptureGeometry
        Capture geometry.
    samples_per_m : int
        Point samples per metre along x and y on each rectangle.
    photons_per_point : float, optional
        Scale so that the mean over scan points of the total expected count is this
        (radiometry between points is kept); ``None`` keeps the operator's units.
    dtype : str
        Torch dtype name for the computation.

    Returns
    -------
    Capture
        The noise-free transient (float32), with the scene in ``metadata['scene']``.
    """
    half = config.wall_size / 2
    n_xy = int(round(config.wall_size * samples_per_m))
    tmpl = config.template()
    y = render_transient(tmpl.to_scan(), rects, config.wall_size, samples_per_m, dtype)
    scale = 1.0
    if photons_per_point is not None:
        per_point = y.sum(axis=0).mean()
        scale = photons_per_point / per_point if per_point > 0 else 1.0
        y = y * scale
    meta = {
        "scene": {"rectangles": [list(r) for r in rects], "facing": "-z (towards the wall)"},
        "renderer": "baselines.ThreeBounceOperator (wall and surface cosines)",
        "photons_per_point": photons_per_point,
        "noise": "none",
        "sampling_m": config.wall_size / n_xy,
        "wall_region_m": [[-half, half], [-half, half]],
    }
    return tmpl.replace(transient=y.astype(np.float32), metadata=meta)


#: The demo's scenes (rectangles parallel to the wall, as :data:`DEFAULT_SCENE`): the
#: default scene first, then three more that spread over the depth range.
DEMO_SCENES = {
    "default": DEFAULT_SCENE,
    "bars": ((-0.40, -0.22, -0.35, 0.35, 0.45, 0.8), (-0.08, 0.10, -0.35, 0.35, 0.70, 0.7),
             (0.24, 0.42, -0.35, 0.35, 1.00, 0.9)),
    "letter_l": ((-0.30, -0.14, -0.30, 0.30, 0.90, 0.9), (-0.14, 0.20, -0.30, -0.14, 0.90, 0.9),
                 (0.10, 0.30, 0.10, 0.30, 0.40, 0.5)),
    "far_panel": ((-0.25, 0.25, -0.20, 0.25, 1.10, 1.0),),
}


def write_demo_dataset(path, photons_per_point: float = 1e4, seed: int = 0,
                       config: CaptureGeometry = DEFAULT_GEOMETRY, run: dict | None = None):
    """The demo's scenes as a dataset file (stacked layout of ``docs/concepts.md``).

    Each scene of :data:`DEMO_SCENES` is rendered by :func:`render_scene` (noise-free, scaled
    to ``photons_per_point`` expected counts per scan point) into ``transient_clean``;
    ``transient`` holds Poisson counts of it (``numpy.random.default_rng(seed)``), and the
    exact ground truth comes from :func:`scene_ground_truth`. ``run`` (a
    :func:`nlosnet.io.outputs.run_record`) is stored in the metadata.

    Returns
    -------
    pathlib.Path
    """
    from nlosnet.io.nlosnet_h5 import write_dataset

    rng = np.random.default_rng(seed)
    clean, noisy, gts, specs = [], [], [], []
    for name, rects in DEMO_SCENES.items():
        cap = render_scene(rects, config, photons_per_point=photons_per_point)
        clean.append(cap.transient)
        noisy.append(rng.poisson(np.clip(cap.transient, 0, None)).astype(np.float32))
        gts.append(scene_ground_truth(rects, config))
        specs.append({"name": name, "rectangles": [list(r) for r in rects]})
    depth, mask, albedo = (np.stack(a) for a in zip(*gts, strict=True))
    return write_dataset(
        path, config.template(), np.stack(noisy), depth, mask, albedo,
        seeds=[seed] * len(specs), scene_specs=specs,
        extra={"transient_clean": np.stack(clean)},
        metadata={"made_by": "nlosnet.default_scene.write_demo_dataset", "seed": seed,
                  "photons_per_point": photons_per_point,
                  "noise": "Poisson counts of the rendered transient (no jitter, no "
                           "background)", **({"run": run} if run else {})})
