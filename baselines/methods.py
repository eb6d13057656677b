"""One entry point for every method of the registry: :class:`Reconstructor` and
:func:`reconstruct`.

The methods, their options and defaults, the capture kinds each takes and how, are entries
of :mod:`baselines.registry` (the docs' method table, ``docs/concepts.md``, is made from
it). Every method maps a batched transient to a volume ``(B, Z, H', W')`` on depth planes
:attr:`Reconstructor.z`, on the capture's own sensor grid (``H' = H``, ``W' = W``) unless
``xy_upsample > 1`` asks a voxel method for a finer lateral grid. A method that sees a
capture's kind through normal moveout (:mod:`baselines.nmo`) gets the virtual confocal scan
and its volume is brought back to the sensor grid. Time is cropped to the paths the volume
can produce, and voxels outside ``z_range`` are never computed.
"""

from __future__ import annotations

import torch
from torch import nn

from baselines import registry
from baselines.geometry import RegularAxes, Scan
from baselines.nmo import NormalMoveout, resample_lateral

METHODS = registry.names()
RADIOMETRIES = ("diffuse", "retroreflective")


def uses_moveout(method: str, kind: str) -> bool:
    """Whether ``method`` sees a capture of ``kind`` through normal moveout (a virtual
    confocal scan at the laser-sensor midpoints, imaging only the region in front of them);
    the registry entry says (:meth:`baselines.registry.Method.uses_moveout`)."""
    return registry.get(method).uses_moveout(kind)


class Reconstructor(nn.Module):
    """A registered method as a layer: ``forward(tau (B, T, ...)) -> (B, Z, H', W')``.

    Parameters
    ----------
    method : str
        A name of :mod:`baselines.registry` (``registry.names()``).
    scan : Scan
        The capture's geometry.
    z_range : (float, float), optional
        Depths to reconstruct (m); default :meth:`Scan.default_z_range`.
    depth_planes : int, optional
        Number of planes; default one per bin width for the voxel methods and rsd, the
        native ``delta_t / 2`` spacing for lct, fk and the solvers on confocal scans.
    radiometry : {'diffuse', 'retroreflective'}
        Fall-off the data follow (fbp's attenuation compensation, lct's power of ``v``).
    xy_upsample : int
        Lateral voxel density of a method with its own lateral voxels, relative to the scan
        (1: voxels under the scan points).
    **options
        The method's options (its registry entry; every one has a default there).

    Examples
    --------
    >>> import torch
    >>> from baselines.geometry import Scan
    >>> scan = Scan.confocal_wall(1.0, 8, n_bins=128, delta_t=0.02)
    >>> rec = Reconstructor("lct", scan, (0.3, 1.0), snr=5.0)
    >>> rec(torch.rand(2, 128, 8, 8)).shape[0], rec.z.shape == (rec(torch.rand(1, 128, 8, 8))
    ...                                                          .shape[1],)
    (2, True)
    """

    def __init__(self, method: str, scan: Scan, z_range=None, *, depth_planes: int | None = None,
                 radiometry: str = "diffuse", xy_upsample: int = 1, **options):
        super().__init__()
        entry = registry.get(method)
        self.options = entry.resolve(options)
        if radiometry not in RADIOMETRIES:
            raise ValueError(f"radiometry: expected one of {RADIOMETRIES}, got {radiometry!r}")
        if int(xy_upsample) != xy_upsample or xy_upsample < 1:
            raise ValueError(f"xy_upsample: expected a positive integer, got {xy_upsample}")
        if xy_upsample != 1 and not entry.lateral_voxels:
            raise ValueError(f"xy_upsample: {method} reconstructs on the scan grid; use 1")
        if not entry.takes(scan.kind):
            raise ValueError(f"{method}: takes {sorted(entry.kinds)} captures, not "
                             f"{scan.kind}")
        if depth_planes is not None and (int(depth_planes) != depth_planes or depth_planes < 2):
            raise ValueError(f"depth_planes: expected an integer >= 2, got {depth_planes}")
        zr = scan.default_z_range() if z_range is None else tuple(map(float, z_range))
        if not (0 < zr[0] < zr[1]):
            raise ValueError(f"z_range: expected 0 < zmin < zmax, got {zr}")
        self.method, self.entry, self.scan, self.radiometry = method, entry, scan, radiometry
        self.z_range, self.xy_upsample = zr, int(xy_upsample)
        self.nmo = entry.uses_moveout(scan.kind)
        seen = scan
        if self.nmo:
            # crop time to the paths the volume can produce before the moveout (which
            # accumulates along time), then the geometry of the virtual confocal scan
            self.nmo_bins = scan.bin_window(zr)
            self.nmo_scan = scan.crop(*self.nmo_bins)
            self.moveout = NormalMoveout(self.nmo_scan)  # its geometry, once
            seen = self.moveout.scan
        self.seen_scan = seen
        self.core = entry.load_builder()(seen, zr, depth_planes=depth_planes,
                                         radiometry=radiometry, xy_upsample=self.xy_upsample,
                                         **self.options)
        self.voxels = getattr(self.core, "voxels", None)
        z = getattr(self.core, "z", None)
        z = self.voxels.z if z is None else z
        self.register_buffer("z", torch.as_tensor(z).detach().clone(), persistent=False)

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
        if self.nmo:
            k0, k1 = self.nmo_bins
            conf_tau = self.moveout(tau[:, k0:k1])
            return resample_lateral(self.core(conf_tau), self.moveout.scan.axes,
                                    self.scan.sensor_grid)
        return self.core(tau)


def reconstruct(tau: torch.Tensor, scan: Scan, method: str, z_range=None,
                **kwargs) -> tuple[torch.Tensor, torch.Tensor]:
    """Reconstruct with one method; returns ``(volume (B, Z, H', W'), z (Z,))``.

    Parameters are those of :class:`Reconstructor`.
    """
    rec = Reconstructor(method, scan, z_range, **kwargs)
    return rec(tau), rec.z
