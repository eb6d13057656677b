"""Classical NLOS reconstructions and the physics they rest on, in torch.

The physics leaf of the project: it imports torch only (explicit tensors and geometry) and
nothing from :mod:`nlosnet`.
"""

from baselines.forward import ThreeBounceOperator, three_bounce, three_bounce_adjoint
from baselines.geometry import VoxelGrid, bin_centres, path_to_bin, pixel_centres, wall_grid

__all__ = [
    "ThreeBounceOperator",
    "VoxelGrid",
    "bin_centres",
    "path_to_bin",
    "pixel_centres",
    "three_bounce",
    "three_bounce_adjoint",
    "wall_grid",
]
