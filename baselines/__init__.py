"""Classical NLOS reconstructions and the physics they rest on, in torch.

The physics leaf of the project: it imports torch only (explicit tensors and geometry) and
nothing from :mod:`nlosnet`.

- geometry: :class:`Scan` (a capture's grids and time axis), :class:`VoxelGrid`;
- the three-bounce forward model: :class:`ThreeBounceOperator` (``A`` / ``A_adjoint``);
- reconstructions, each a function and an ``nn.Module``: back-projection and filtered BP
  (:class:`BackProjection`, :mod:`baselines.filters`), phasor fields
  (:class:`PhasorBackProjection`, :class:`RSD`), the light-cone transform (:class:`LCT`),
  f-k migration (:class:`FK`), normal moveout for non-confocal data
  (:func:`to_confocal`), and one entry point for all (:class:`Reconstructor`,
  :func:`reconstruct`, method names in :data:`METHODS`);
- iterative inversion of the linear model (:mod:`baselines.iterative`: :func:`cgls`,
  :func:`sart`, :func:`admm` with non-negativity, L1 and 3-D TV; as layers in
  :mod:`baselines.iterative_methods`: :class:`IterativeReconstruction` on the light-cone form
  :class:`LightConeOperator` for confocal data or the general operator otherwise);
- maps from a volume: :func:`volume_maps`.
"""

from baselines.backprojection import BackProjection, backproject
from baselines.filters import filter_volume, morlet_filter, temporal_jitter
from baselines.fk import FK, fk
from baselines.forward import ThreeBounceOperator, three_bounce, three_bounce_adjoint
from baselines.geometry import (
    KINDS,
    RegularAxes,
    Scan,
    VoxelGrid,
    bin_centres,
    path_to_bin,
    pixel_centres,
    time_crop,
    wall_grid,
)
from baselines.iterative import SolveInfo, admm, cgls, sart
from baselines.iterative_methods import IterativeReconstruction, LightConeOperator
from baselines.lct import LCT, lct
from baselines.maps import Maps, volume_maps
from baselines.methods import METHODS, Reconstructor, reconstruct
from baselines.nmo import moveout, resample_lateral, to_confocal
from baselines.phasor import RSD, PhasorBackProjection, phasor_backprojection, rsd

__all__ = [
    "FK",
    "KINDS",
    "IterativeReconstruction",
    "LightConeOperator",
    "SolveInfo",
    "admm",
    "cgls",
    "sart",
    "LCT",
    "METHODS",
    "RSD",
    "BackProjection",
    "Maps",
    "PhasorBackProjection",
    "Reconstructor",
    "RegularAxes",
    "Scan",
    "ThreeBounceOperator",
    "VoxelGrid",
    "backproject",
    "bin_centres",
    "filter_volume",
    "fk",
    "lct",
    "morlet_filter",
    "moveout",
    "path_to_bin",
    "phasor_backprojection",
    "pixel_centres",
    "reconstruct",
    "resample_lateral",
    "rsd",
    "temporal_jitter",
    "three_bounce",
    "three_bounce_adjoint",
    "time_crop",
    "to_confocal",
    "volume_maps",
    "wall_grid",
]
