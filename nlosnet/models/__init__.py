"""Learned models from transients to depth, albedo and mask.

Families (``MODELS``): ``unet`` (:class:`TransientUNet`, time as channels), ``physics``
(:class:`LCTNet`: learned features -> LCT -> 2-D U-Net) and ``unrolled``
(:class:`UnrolledLCT`). Every model maps ``(B, T, H, W)`` counts to ``(B, 3, H, W)``:
depth (m), albedo in [0, 1] and a foreground logit, and carries the
:class:`ModelGeometry` it was trained for. The model classes import torch on first use;
:class:`ModelGeometry` needs numpy only (the torch-free inference path uses it).
"""

from nlosnet.models.geometry import ModelGeometry

_LAZY = {"LCTNet": "physics", "UnrolledLCT": "physics", "TransientUNet": "unet",
         "UNet2D": "unet"}


def __getattr__(name):  # PEP 562: the torch modules load on first use, so that
    # nlosnet.models.geometry (numpy only) serves the torch-free inference path
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"nlosnet.models.{_LAZY[name]}"), name)
    if name == "MODELS":
        from nlosnet.models.physics import LCTNet, UnrolledLCT
        from nlosnet.models.unet import TransientUNet

        return {"unet": TransientUNet, "physics": LCTNet, "unrolled": UnrolledLCT}
    raise AttributeError(f"module 'nlosnet.models' has no attribute {name!r}")


def build_model(family: str, geometry: ModelGeometry | None = None, **kwargs):
    """A model of one family for a geometry (default: the default capture configuration)."""
    models = __getattr__("MODELS")
    if family not in models:
        raise ValueError(f"model: expected one of {sorted(models)}, got {family!r}")
    return models[family](geometry or ModelGeometry(), **kwargs)


def load_checkpoint(path):
    """A model from a training checkpoint or a shipped ``.pt`` (``config``, ``geometry`` and
    ``model`` entries; read with ``weights_only=True``), in eval mode."""
    import json

    import torch

    ck = torch.load(path, weights_only=True, map_location="cpu")
    cfg = json.loads(ck["config"])
    geom = ModelGeometry.from_dict(json.loads(ck["geometry"]))
    model = build_model(cfg["model"]["family"], geom, **cfg["model"].get("options", {}))
    model.load_state_dict(ck["model"])
    return model.eval()


__all__ = ["MODELS", "LCTNet", "ModelGeometry", "TransientUNet", "UNet2D", "UnrolledLCT",
           "build_model", "load_checkpoint"]
