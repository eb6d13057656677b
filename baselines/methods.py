"""One entry point for every classical method: :class:`Reconstructor` and :func:`reconstruct`.

Method names (``docs/concepts.md``): ``bp`` plain back-projection, ``fbp``
Laplacian / LoG-filtered BP with attenuation compensation, ``pf`` Morlet (phasor)-filtered
BP, ``rsd`` fast phasor-field RSD, ``lct`` light-cone transform, ``fk`` f-k migration, and
the iterative solvers of the linear model ``cgls``, ``sart`` and ``admm``
(:mod:`baselines.iterative_methods`: the light-cone form for confocal captures, the general
three-bounce operator otherwise).

Every method maps a batched transient to a volume ``(B, Z, H', W')`` on depth planes
:attr:`Reconstructor.z`, on the capture's own sensor grid (``H' = H``, ``W' = W``) unless
``xy_upsample > 1`` asks the voxel methods for a finer lateral grid. Confocal-only methods
accept single-laser and exhaustive captures through normal moveout
(:mod:`baselines.nmo`); their volumes are brought back to the sensor grid. Time is cropped
to the paths the volume can produce, and voxels outside ``z_range`` are never computed.
"""

from __future__ import annotations

import torch
from torch import nn

from baselines.backprojection import BackProjection
from baselines.filters import VOLUME_FILTERS, filter_volume
from baselines.fk import FK
from baselines.geometry import RegularAxes, Scan, VoxelGrid
from baselines.iterative_methods import DEFAULTS as ITERATIVE_DEFAULTS
from baselines.iterative_methods import SOLVERS, IterativeReconstruction
from baselines.lct import LCT
from baselines.nmo import resample_lateral, to_confocal
from baselines.phasor import RSD, PhasorBackProjection

METHODS = ("bp", "fbp", "pf", "rsd", "lct", "fk", *SOLVERS)
VOXEL_METHODS = ("bp", "fbp", "pf")  # the full three-bounce geometry, for every kind


def uses_moveout(method: str, kind: str) -> bool:
    """Whether ``method`` sees a capture of ``kind`` through normal moveout (a virtual
    confocal scan at the laser-sensor midpoints, imaging only the region in front of them):
    ``lct`` and ``fk`` for single-laser captures, all but the voxel methods for exhaustive
    ones (the solvers take single-laser captures with the general three-bounce operator)."""
    if kind == "exhaustive":
        return method not in VOXEL_METHODS
    return kind == "single_laser" and method in ("lct", "fk")

#: The options each method takes (``Reconstructor(method, scan, **options)``).
METHOD_OPTIONS = {
    "bp": {"weighting", "wall_cosines", "skip_empty"},
    "fbp": {"filter", "sigma", "wall_cosines", "skip_empty"},
    "pf": {"wavelength", "cycles", "weighting", "skip_empty"},
    "rsd": {"wavelength", "cycles", "pad"},
    "lct": {"snr", "lct_method", "oversample"},
    "fk": {"amplitude"},
    **{m: set(ITERATIVE_DEFAULTS[m]) for m in SOLVERS},
}


def default_depth_planes(z_range: tuple[float, float], delta_t: float) -> int:
    """Planes one bin width apart (``delta_t`` of path is ``delta_t / 2`` of confocal depth,
    so this is half the native depth resolution), between 16 and 128 (the voxel methods'
    cost grows with the number of planes)."""
    return int(min(128, max(16, round((z_range[1] - z_range[0]) / delta_t))))


def plane_centres(z_range: tuple[float, float], n: int) -> torch.Tensor:
    """``(n,)`` centres of ``n`` equal slabs tiling ``z_range``."""
    z0, z1 = z_range
    return z0 + (torch.arange(n, dtype=torch.float64) + 0.5) * (z1 - z0) / n


def lateral_voxels(scan: Scan, z: torch.Tensor, xy_upsample: int = 1) -> VoxelGrid:
    """Voxels under the scan: at the sensor positions (``xy_upsample`` times denser)."""
    axes = scan.axes
    h, w = scan.grid_shape
    if axes is not None:
        f = int(xy_upsample)
        xs = axes.x0 - axes.dx / 2 + (torch.arange(w * f, dtype=torch.float64) + 0.5) * (
            axes.dx / f)
        ys = axes.y0 - axes.dy / 2 + (torch.arange(h * f, dtype=torch.float64) + 0.5) * (
            axes.dy / f)
        return VoxelGrid(xs, ys, z)
    g = scan.sensor_grid.reshape(-1, 3)
    lo, hi = g.min(0).values, g.max(0).values
    f = int(xy_upsample)
    xs = torch.linspace(float(lo[0]), float(hi[0]), w * f, dtype=torch.float64)
    ys = torch.linspace(float(lo[1]), float(hi[1]), h * f, dtype=torch.float64)
    return VoxelGrid(xs, ys, z)


class Reconstructor(nn.Module):
    """A classical reconstruction as a layer: ``forward(tau) -> (B, Z, H', W')``.

    Parameters
    ----------
    method : {'bp', 'fbp', 'pf', 'rsd', 'lct', 'fk'}
    scan : Scan
        The capture's geometry.
    z_range : (float, float), optional
        Depths to reconstruct (m); default :meth:`Scan.default_z_range`.
    depth_planes : int, optional
        Number of planes; default one per bin width for the voxel methods (bp, fbp, pf,
        rsd) and the native ``delta_t / 2`` spacing for lct and fk.
    radiometry : {'diffuse', 'retroreflective'}
        Fall-off the data follow (fbp's attenuation compensation, lct's power of ``v``).
    xy_upsample : int
        Lateral voxel density of bp/fbp/pf relative to the scan (1: voxels under the scan
        points).
    **options
        Method options: bp ``weighting``, ``wall_cosines``; fbp ``filter`` (one of
        ``'laplacian_z', 'laplacian', 'log'``), ``sigma``, ``wall_cosines``; pf
        ``wavelength``, ``cycles``, ``weighting``; bp, fbp and pf ``skip_empty`` (skip scan
        points without counts, default True; exact); rsd ``wavelength``, ``cycles``, ``pad``;
        lct ``snr``, ``lct_method`` (``'wiener'`` or ``'bp'``), ``oversample``; fk
        ``amplitude``.
    """

    def __init__(self, method: str, scan: Scan, z_range=None, *, depth_planes: int | None = None,
                 radiometry: str = "diffuse", xy_upsample: int = 1, **options):
        super().__init__()
        if method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
        unknown = set(options) - METHOD_OPTIONS[method]
        if unknown:
            raise ValueError(f"{method}: unknown option(s) {sorted(unknown)}; expected some of "
                             f"{sorted(METHOD_OPTIONS[method])}")
        if radiometry not in ("diffuse", "retroreflective"):
            raise ValueError(f"radiometry: expected 'diffuse' or 'retroreflective', got "
                             f"{radiometry!r}")
        if int(xy_upsample) != xy_upsample or xy_upsample < 1:
            raise ValueError(f"xy_upsample: expected a positive integer, got {xy_upsample}")
        self.method, self.scan, self.radiometry = method, scan, radiometry
        zr = scan.default_z_range() if z_range is None else tuple(map(float, z_range))
        if not (0 < zr[0] < zr[1]):
            raise ValueError(f"z_range: expected 0 < zmin < zmax, got {zr}")
        self.z_range = zr
        if depth_planes is not None and (int(depth_planes) != depth_planes or depth_planes < 2):
            raise ValueError(f"depth_planes: expected an integer >= 2, got {depth_planes}")
        self.options = dict(options)
        self.nmo = False
        self.xy_upsample = int(xy_upsample)
        if method in ("bp", "fbp", "pf"):
            n = depth_planes or default_depth_planes(zr, scan.delta_t)
            z = plane_centres(zr, n)
            self.voxels = lateral_voxels(scan, z, self.xy_upsample)
            if method == "bp":
                self.core = BackProjection(scan, self.voxels,
                                           weighting=options.get("weighting", "none"),
                                           wall_cosines=options.get("wall_cosines", False),
                                           skip_empty=options.get("skip_empty", True))
            elif method == "fbp":
                flt = options.get("filter", "laplacian")
                if flt not in VOLUME_FILTERS:
                    raise ValueError(f"filter: expected one of {VOLUME_FILTERS}, got {flt!r}")
                self.core = BackProjection(scan, self.voxels, weighting=radiometry,
                                           wall_cosines=options.get("wall_cosines", False),
                                           skip_empty=options.get("skip_empty", True))
            else:
                self.core = PhasorBackProjection(
                    scan, self.voxels, wavelength=options.get("wavelength"),
                    cycles=options.get("cycles", 4.0),
                    weighting=options.get("weighting", "none"),
                    skip_empty=options.get("skip_empty", True))
            self.register_buffer("z", z, persistent=False)
            return
        if self.xy_upsample != 1:
            raise ValueError(f"xy_upsample: {method} reconstructs on the scan grid; use 1")
        if method in SOLVERS and scan.kind == "single_laser":
            # the general three-bounce operator on voxels under the scan points
            n = depth_planes or default_depth_planes(zr, scan.delta_t)
            self.voxels = lateral_voxels(scan, plane_centres(zr, n))
            self.core = IterativeReconstruction(method, scan, zr, voxels=self.voxels,
                                                radiometry=radiometry, **options)
            self.register_buffer("z", self.core.z.clone(), persistent=False)
            return
        conf = scan
        if uses_moveout(method, scan.kind):
            # crop time to the paths the volume can produce before the moveout (which
            # accumulates along time), then the geometry of the virtual confocal scan
            self.nmo_bins = scan.bin_window(zr)
            self.nmo_scan = scan.crop(*self.nmo_bins)
            probe = torch.zeros(1, *self.nmo_scan.transient_shape, dtype=torch.float64)
            _, conf = to_confocal(probe, self.nmo_scan)
            self.nmo = True
        z = None if depth_planes is None else plane_centres(zr, depth_planes)
        if method == "rsd":
            n = depth_planes or default_depth_planes(zr, scan.delta_t)
            z = plane_centres(zr, n)
            self.core = RSD(conf, z, wavelength=options.get("wavelength"),
                            cycles=options.get("cycles", 4.0), pad=options.get("pad", 2))
        elif method in SOLVERS:  # confocal (or exhaustive through NMO): light-cone form
            self.core = IterativeReconstruction(method, conf, zr, z=z, radiometry=radiometry,
                                                **options)
        elif method == "lct":
            self.core = LCT(conf, zr, z=z, snr=options.get("snr", 10.0), radiometry=radiometry,
                            method=options.get("lct_method", "wiener"),
                            oversample=options.get("oversample"))
        else:
            self.core = FK(conf, zr, z=z, amplitude=options.get("amplitude", "sqrt"))
        self.conf_scan = conf
        self.register_buffer("z", self.core.z.clone(), persistent=False)

    @property
    def output_axes(self) -> RegularAxes | None:
        """Lateral axes of the output volume (``None`` for an irregular scan grid)."""
        axes = self.scan.axes
        if axes is None or self.xy_upsample == 1:
            return axes
        f = self.xy_upsample
        v = self.voxels
        return RegularAxes(float(v.x[0]), axes.dx / f, float(v.y[0]), axes.dy / f,
                           (axes.shape[0] * f, axes.shape[1] * f))

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        tau = self.scan.check(tau)
        if self.method == "fbp":
            vol = self.core(tau)
            return filter_volume(vol, self.options.get("filter", "laplacian"),
                                 self.options.get("sigma", 1.0))
        if self.nmo:
            k0, k1 = self.nmo_bins
            conf_tau, conf = to_confocal(tau[:, k0:k1], self.nmo_scan)
            vol = self.core(conf_tau)
            return resample_lateral(vol, conf.axes, self.scan.sensor_grid)
        return self.core(tau)


def reconstruct(tau: torch.Tensor, scan: Scan, method: str, z_range=None,
                **kwargs) -> tuple[torch.Tensor, torch.Tensor]:
    """Reconstruct with one method; returns ``(volume (B, Z, H', W'), z (Z,))``.

    Parameters are those of :class:`Reconstructor`.
    """
    rec = Reconstructor(method, scan, z_range, **kwargs)
    return rec(tau), rec.z
