"""Learned models from transients to depth, albedo and mask.

Families (``MODELS``): ``unet`` (:class:`TransientUNet`, time as channels), ``physics``
(:class:`LCTNet`: learned features -> LCT -> 2-D U-Net) and ``unrolled``
(:class:`UnrolledLCT`). Every model maps ``(B, T, H, W)`` counts to ``(B, 3, H, W)``:
depth (m), albedo in [0, 1] and a foreground logit, and carries the
:class:`CaptureGeometry` it was trained for. The model classes import torch on first use;
:class:`CaptureGeometry` needs numpy only (the torch-free inference path uses it).
"""

from nlosnet.geometry import CaptureGeometry

# The options a model takes at inference only (set at shipping, or on loading; training never
# sees them): a fine-tuning may change them (train.loop.init_weights), and
# load_checkpoint(path, options=...) may override them.
INFERENCE_OPTIONS = ("views", "depth_window", "albedo_in_mask", "refine", "refine_lateral",
                     "refine_fallback", "refine_band", "subscans", "refine_climb")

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


def build_model(family: str, geometry: CaptureGeometry | None = None, **kwargs):
    """A model of one family for a geometry (default: the default capture configuration)."""
    models = __getattr__("MODELS")
    if family not in models:
        raise ValueError(f"model: expected one of {sorted(models)}, got {family!r}")
    return models[family](geometry or CaptureGeometry(), **kwargs)


def load_checkpoint(path, options: dict | None = None):
    """A model from a training checkpoint or a shipped ``.pt`` (``config``, ``geometry`` and
    ``model`` entries; read with ``weights_only=True``), in eval mode. ``options``: inference
    settings (:data:`INFERENCE_OPTIONS`) that replace the checkpoint's own, e.g.
    ``{"refine": 0}`` for a shipped model without its depth refinement."""
    import torch

    return model_from_checkpoint(torch.load(path, weights_only=True, map_location="cpu"),
                                 options)


def model_from_checkpoint(ck: dict, options: dict | None = None):
    """A model from a checkpoint's entries already read (:func:`load_checkpoint`)."""
    import json

    cfg = json.loads(ck["config"])
    geom = CaptureGeometry.from_dict(json.loads(ck["geometry"]))
    opts = dict(cfg["model"].get("options", {}))
    if options:
        bad = sorted(set(options) - set(INFERENCE_OPTIONS))
        if bad:
            raise ValueError(f"options {bad}: only the inference settings "
                             f"{list(INFERENCE_OPTIONS)} can be set on loading")
        opts.update(options)
    model = build_model(cfg["model"]["family"], geom, **opts)
    model.load_state_dict(ck["model"])
    return model.eval()


def parse_model_spec(spec: str) -> tuple[str, dict]:
    """``PATH`` or ``PATH@KEY=VALUE[,KEY=VALUE...]`` -> ``(PATH, {KEY: VALUE})``: a checkpoint
    with inference settings replacing its own (:data:`INFERENCE_OPTIONS`; the benches'
    ``--model``), each value read as JSON where it is JSON (``0``, ``0.04``, ``true``) and
    as a string otherwise.

    >>> parse_model_spec("runs/x/best.pt@views=4,refine=0.04")
    ('runs/x/best.pt', {'views': 4, 'refine': 0.04})
    """
    import json

    path, _, rest = spec.partition("@")
    options = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq or not key or not path:
            raise ValueError(f"model spec {spec!r}: expected PATH@KEY=VALUE[,KEY=VALUE], "
                             f"got {item!r}")
        if key not in INFERENCE_OPTIONS:
            raise ValueError(f"model spec {spec!r}: {key!r} is not an inference setting "
                             f"({', '.join(INFERENCE_OPTIONS)})")
        try:
            options[key] = json.loads(value)
        except ValueError:
            options[key] = value
    return path, options


class CheckpointModel:
    """A checkpoint in torch with the interface of :class:`nlosnet.infer.OnnxModel`
    (``geometry``, ``method``, ``info``, ``run``), so that :func:`nlosnet.infer.
    infer_capture` runs either.

    Parameters
    ----------
    path : path-like
        A training checkpoint or a shipped ``.pt``.
    threads : int, optional
        torch intra-op threads.
    options : dict, optional
        Inference settings replacing the checkpoint's (:func:`load_checkpoint`).
    """

    def __init__(self, path, threads: int | None = None, options: dict | None = None):
        from pathlib import Path

        import torch

        self.path = Path(path)
        self.model = load_checkpoint(self.path, options)
        self.geometry = self.model.geometry
        if threads:
            torch.set_num_threads(int(threads))

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def method(self) -> str:
        return f"torch:{self.name}"

    @property
    def info(self) -> dict:
        return {"model": self.name, "family": self.model.family}

    def run(self, batch):
        """``(B, T, H, W)`` counts -> ``{'depth', 'albedo', 'mask_logit'}`` numpy arrays."""
        import numpy as np
        import torch

        with torch.no_grad():
            p = self.model(torch.as_tensor(np.asarray(batch, np.float32))).numpy()
        return {"depth": p[:, 0], "albedo": p[:, 1], "mask_logit": p[:, 2]}


__all__ = ["INFERENCE_OPTIONS", "MODELS", "LCTNet", "CaptureGeometry", "CheckpointModel",
           "TransientUNet", "UNet2D", "UnrolledLCT", "build_model", "load_checkpoint",
           "model_from_checkpoint", "parse_model_spec"]
