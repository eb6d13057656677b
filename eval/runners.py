"""Run one method (classical or a model file) on a capture with one setting.

Every runner maps a :class:`~nlosnet.capture.Capture` to depth, albedo and mask maps on the
capture's own grid, and times the whole way from the capture in memory to the maps
(pre-binning, the reconstruction's set-up and run, or fitting the capture to a model and the
model's forward pass). Classical methods go through
:func:`nlosnet.reconstruct.reconstruct_capture` exactly as ``nlosnet reconstruct`` runs them;
models through onnxruntime (``.onnx``, as ``nlosnet infer``) or torch (``.pt``).
"""

from __future__ import annotations

import time
from pathlib import Path

from eval.settings import SettingsError, classical, is_model
from nlosnet.result import Reconstruction

SHIPPED = "shipped"  # alias of the shipped default model's ONNX file


def resolve_method(name: str) -> str:
    """A method name as given on the command line: a classical name, a model file, or
    ``shipped`` (the shipped default model's ``.onnx``)."""
    if name == SHIPPED:
        from nlosnet import zoo

        return str(zoo.ZOO / f"{zoo.DEFAULT}.onnx")
    if name in classical():
        return name
    if is_model(name):
        if not Path(name).is_file():
            raise SettingsError(f"{name}: no such model file")
        return str(Path(name))
    raise SettingsError(f"unknown method {name!r}; expected one of {classical()}, "
                        f"{SHIPPED!r} or a model file (.onnx, .pt)")


def method_key(method: str) -> str:
    """How a method is keyed in results: its name, or a model by its file name."""
    return Path(method).name if is_model(method) else method


def _pre_bin(cap, setting: dict):
    """Apply ``time_binning`` / ``space_binning``; returns the capture and the space factor."""
    k = int(setting.get("time_binning", 1))
    f = int(setting.get("space_binning", 1))
    if k > 1:
        cap = cap.bin_time(k)
    if f > 1:
        h, w = cap.grid_shape
        if h < 2 * f or w < 2 * f:
            raise SettingsError(f"space_binning {f}: the {h}x{w} scan is too small")
        cap = cap.bin_space(f)
    return cap, f


class ClassicalRunner:
    """A classical or iterative method (an entry of :mod:`baselines.registry`) through
    ``reconstruct_capture``."""

    kind = "classical"

    def __init__(self, method: str):
        if method not in classical():
            raise SettingsError(f"unknown classical method {method!r}")
        self.method = self.key = method

    def __call__(self, cap, setting: dict) -> Reconstruction:
        from nlosnet.reconstruct import reconstruct_capture

        opts = {k: v for k, v in setting.items() if k not in ("space_binning", "time_binning")}
        shape = cap.grid_shape
        t0 = time.perf_counter()
        c, f = _pre_bin(cap, setting)
        res = reconstruct_capture(c, self.method, **opts)
        out = res.repeated(f, shape)
        out.runtime_s, out.z = time.perf_counter() - t0, res.z
        return out


class ModelRunner:
    """A model file: ``.onnx`` in onnxruntime (torch-free) or a ``.pt`` checkpoint in torch.

    The capture is fitted to the model's geometry by :func:`nlosnet.infer.fit_capture`
    (crop, bin, block-sum or interleave, rescale) or refused with a
    :class:`~nlosnet.errors.CaptureError`.
    """

    kind = "model"

    def __init__(self, path: str, threads: int | None = None):
        self.path = Path(path)
        self.key = method_key(str(path))
        self.threads = threads
        if self.path.suffix == ".onnx":
            from nlosnet.infer import OnnxModel

            self.model = OnnxModel(self.path, threads=threads)
        else:
            from nlosnet.models import CheckpointModel

            self.model = CheckpointModel(self.path, threads=threads)
        self.geometry = self.model.geometry

    def __call__(self, cap, setting: dict) -> Reconstruction:
        from nlosnet.infer import infer_capture

        if setting.get("threads") not in (None, self.threads):
            raise SettingsError(f"{self.key}: threads is fixed when the model is loaded")
        shape = cap.grid_shape
        t0 = time.perf_counter()
        c, f = _pre_bin(cap, setting)
        out = infer_capture(c, self.model).repeated(f, shape)
        out.runtime_s = time.perf_counter() - t0
        return out


def make_runner(method: str, setting: dict | None = None):
    """The runner of a resolved method name (models are loaded once per ``threads``)."""
    if is_model(method):
        return ModelRunner(method, threads=(setting or {}).get("threads"))
    return ClassicalRunner(method)
