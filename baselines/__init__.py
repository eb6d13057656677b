"""Classical NLOS reconstructions and the physics they rest on, in torch.

The physics leaf of the project: it imports torch only (explicit tensors and geometry) and
nothing from :mod:`nlosnet`. Names are imported on first use, so the method registry
(:mod:`baselines.registry`, torch-free) can be read without torch.

- geometry: :class:`Scan` (a capture's grids and time axis), :class:`VoxelGrid`;
- the three-bounce forward model: :class:`ThreeBounceOperator` (``A`` / ``A_adjoint``);
- reconstructions, each a function and an ``nn.Module``: back-projection and filtered BP
  (:class:`BackProjection`, :mod:`baselines.filters`), phasor fields
  (:class:`PhasorBackProjection`, :class:`RSD`), the light-cone transform (:class:`LCT`),
  f-k migration (:class:`FK`), normal moveout for non-confocal data
  (:func:`to_confocal`), and one entry point for all (:class:`Reconstructor`,
  :func:`reconstruct`; the methods are the entries of :mod:`baselines.registry`);
- iterative inversion of the linear model (:mod:`baselines.iterative`: :func:`cgls`,
  :func:`sart`, :func:`admm` with non-negativity, L1 and 3-D TV; as layers in
  :mod:`baselines.iterative_methods`: :class:`IterativeReconstruction` on the light-cone form
  :class:`LightConeOperator` for confocal data or the general operator otherwise);
- maps from a volume: :func:`volume_maps`.
"""

import importlib

_WHERE = {
    "BackProjection": "baselines.backprojection",
    "FK": "baselines.fk",
    "IterativeReconstruction": "baselines.iterative_methods",
    "KINDS": "baselines.registry",
    "LCT": "baselines.lct",
    "LightConeOperator": "baselines.iterative_methods",
    "Maps": "baselines.maps",
    "PhasorBackProjection": "baselines.phasor",
    "RSD": "baselines.phasor",
    "Reconstructor": "baselines.methods",
    "RegularAxes": "baselines.geometry",
    "Scan": "baselines.geometry",
    "SolveInfo": "baselines.iterative",
    "ThreeBounceOperator": "baselines.forward",
    "VoxelGrid": "baselines.geometry",
    "admm": "baselines.iterative",
    "backproject": "baselines.backprojection",
    "bin_centres": "baselines.geometry",
    "cgls": "baselines.iterative",
    "filter_volume": "baselines.filters",
    "fk": "baselines.fk",
    "lct": "baselines.lct",
    "morlet_filter": "baselines.filters",
    "moveout": "baselines.nmo",
    "path_to_bin": "baselines.geometry",
    "phasor_backprojection": "baselines.phasor",
    "pixel_centres": "baselines.geometry",
    "progress_hook": "baselines.progress",
    "reconstruct": "baselines.methods",
    "resample_lateral": "baselines.nmo",
    "rsd": "baselines.phasor",
    "sart": "baselines.iterative",
    "temporal_jitter": "baselines.filters",
    "three_bounce": "baselines.forward",
    "three_bounce_adjoint": "baselines.forward",
    "time_crop": "baselines.geometry",
    "to_confocal": "baselines.nmo",
    "volume_maps": "baselines.maps",
    "wall_grid": "baselines.geometry",
}


def __getattr__(name: str):
    """Import on first use (PEP 562), so that the torch-free :mod:`baselines.registry` can be
    read without importing torch."""
    if name == "METHODS":  # the method names, in registry order
        from baselines.registry import names

        return names()
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'baselines' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_WHERE, "METHODS"])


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
    "progress_hook",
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
