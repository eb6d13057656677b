"""ONNX export of trained models (imports torch and onnx).

:func:`export_onnx` writes ``MODEL.onnx`` (input ``transient (batch, T, H, W)``: raw counts
per bin; outputs ``depth``, ``albedo``, ``mask_logit``, each ``(batch, H, W)``; dynamic batch
axis) and its sidecar ``MODEL.onnx.json`` (see :mod:`nlosnet.io.sidecar`): the input
geometry, the normalisation the graph applies, the model family, the training config and its
hash, the package version and the sha256 of the ``.onnx`` bytes. Both files are written to
temporary names, checked (``onnx.checker`` full check, and onnxruntime against torch when
onnxruntime is installed), and only then renamed into place: a failed export leaves no file.

Light-cone layers (:class:`baselines.lct.LCT`) are switched to their ``'matmul'`` form
(dense resampling and real DFT matrices, equal to the FFT form to rounding) before export:
ONNX Runtime's ``DFT`` operator is over an order of magnitude slower on a CPU than the same
transform as ``MatMul`` nodes.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import re
import warnings
from pathlib import Path

from nlosnet._version import __version__
from nlosnet.errors import NlosError
from nlosnet.io.atomic import atomic_path
from nlosnet.io.sidecar import FORMAT, INPUT, OUTPUTS, sha256_file, sidecar_path

log = logging.getLogger(__name__)

OPSET = 20  # the newest opset of torch's TorchScript-based exporter


class ExportError(NlosError):
    """A model that cannot be exported; names the operator when the exporter does."""


def config_hash(config: dict) -> str:
    """sha256 of the resolved training config as canonical JSON (sorted keys)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def set_lct_impl(model, impl: str):
    """Switch every :class:`baselines.lct.LCT` layer of ``model`` to ``impl``; returns the
    previous implementations (to restore with :func:`restore_lct_impl`)."""
    from baselines.lct import LCT

    prev = []
    for m in model.modules():
        if isinstance(m, LCT):
            prev.append((m, m.impl))
            m.set_impl(impl)
    return prev


def restore_lct_impl(prev) -> None:
    for m, impl in prev:
        m.set_impl(impl)


def _maps_wrapper(model):
    import torch

    class Maps(torch.nn.Module):
        """``(B, T, H, W) -> depth, albedo, mask_logit (B, H, W)``."""

        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, transient):
            out = self.net(transient)
            return out[:, 0], out[:, 1], out[:, 2]

    return Maps(model).eval()


def normalisation(model) -> dict:
    """What the exported graph does to its input before the learned layers (for the sidecar:
    the input is raw counts, nothing is to be done to them outside the graph)."""
    k_bg = int(getattr(model, "k_bg", 0))
    fb = int(getattr(model, "front_binning", 1))
    steps = [f"counts summed over each {fb} consecutive bins"] if fb > 1 else []
    s = int(getattr(model, "subscans", 1))
    if s > 1:
        n = model.net_geometry.n_points
        steps.append(f"the {n * s}x{n * s} scan split into {s * s} interleaved {n}x{n} "
                     f"sub-scans (one point in {s} along both axes from each offset), run "
                     f"as one batch, their maps interleaved back, the depth refined on the "
                     f"dense scan")
    if k_bg:
        steps.append(f"per-point background: mean of the first {k_bg} bins subtracted")
    steps.append("learned layers: log1p(counts / mean count per bin of the capture)")
    if model.family != "unet":
        steps.append("LCT layers: counts / mean count per bin of the capture (linear)")
    return {"input": "raw counts per bin (expected photon counts or detections, >= 0), "
                     "float32", "inside_graph": steps, "background_bins": k_bg,
            "photon_budget_invariant": True}


def _operator_of(exc: BaseException) -> str | None:
    m = re.search(r"(aten|prim|onnx)::[A-Za-z_0-9.]+", str(exc))
    return m.group(0) if m else None


def unsupported_ops(module, example, opset: int) -> list[str]:
    """The aten operators a forward pass of ``module`` on ``example`` calls that the
    TorchScript exporter has no ONNX conversion for at ``opset`` (and operators called on
    sparse tensors, which it cannot embed), in call order, without repeats."""
    import importlib

    import torch
    from torch.onnx._internal.torchscript_exporter.registration import registry
    from torch.overrides import TorchFunctionMode
    from torch.utils._pytree import tree_leaves

    for v in range(7, opset + 1):  # the symbolic functions register themselves on import
        with contextlib.suppress(ImportError):
            importlib.import_module(f"torch.onnx._internal.torchscript_exporter."
                                    f"symbolic_opset{v}")
    found: list[str] = []

    class Record(TorchFunctionMode):
        def __torch_function__(self, func, types, args=(), kwargs=None):
            raw = getattr(func, "__name__", "")
            name = raw.strip("_")
            if raw != "__get__" and name and hasattr(torch.ops.aten, name):
                op = f"aten::{name}"
                sparse = any(isinstance(a, torch.Tensor) and a.is_sparse
                             for a in tree_leaves((args, kwargs or {})))
                bad = f"{op} (on a sparse tensor)" if sparse else (
                    None if registry.is_registered_op(op, opset) else op)
                if bad and bad not in found:
                    found.append(bad)
            return func(*args, **(kwargs or {}))

    with torch.no_grad():
        module(example)  # builds the layers' cached matrices outside the record
        with Record():
            module(example)
    return found


def _export_graph(wrapper, example, path: Path, opset: int) -> None:
    import torch

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer warnings on Python-int shapes
            torch.onnx.export(wrapper, (example,), str(path), input_names=[INPUT],
                              output_names=list(OUTPUTS), opset_version=opset,
                              dynamic_axes={n: {0: "batch"} for n in (INPUT, *OUTPUTS)},
                              do_constant_folding=True, dynamo=False)
    except Exception as exc:  # the exporter raises many types; name the operator
        op = _operator_of(exc)
        if op is None:
            try:
                ops = unsupported_ops(wrapper, example, opset)
            except Exception:  # the diagnosis is best effort; the export error stands
                ops = []
            op = ", ".join(ops) or None
        what = f"operator {op}" if op else type(exc).__name__
        raise ExportError(f"cannot export to ONNX opset {opset}: {what} is not supported "
                          f"({str(exc).splitlines()[0][:300]})") from exc


def export_run(checkpoint, opset: int) -> dict:
    """The run record of an export (:func:`nlosnet.io.outputs.run_record`): the checkpoint's
    bytes (sha256) and the opset."""
    from nlosnet.io.outputs import run_record

    return run_record("export", checkpoint_sha256=sha256_file(checkpoint), opset=int(opset))


def export_onnx(checkpoint, out, *, opset: int = OPSET, verify: bool = True,
                seed: int = 0, overwrite: bool = False) -> dict:
    """Export a training checkpoint or shipped ``.pt`` to ``out`` (``.onnx``) + sidecar.

    Parameters
    ----------
    checkpoint : path-like
        A ``best.pt`` / ``last.pt`` of ``nlosnet train`` or a shipped ``nlosnet/zoo/*.pt``.
    out : path-like
        The ``.onnx`` file; the sidecar is ``out + '.json'``.
    opset : int
        ONNX opset (default :data:`OPSET`).
    verify : bool
        Run onnxruntime on a random input (seeded by ``seed``) and record the largest
        difference from torch, relative to the output range, in the sidecar; raise if it
        exceeds 1e-4.
    overwrite : bool
        Replace an ``out`` that holds another export (another checkpoint or opset) or a
        file nlosnet did not write; without it such an ``out`` is refused before any work.

    Returns
    -------
    dict
        The sidecar.
    """
    import onnx
    import torch

    from nlosnet.models import model_from_checkpoint

    ck_path = Path(checkpoint)
    if not ck_path.is_file():
        raise ExportError(f"{ck_path}: no such checkpoint")
    out = Path(out)
    if out.suffix != ".onnx":
        raise ExportError(f"{out}: expected a .onnx output file")
    from nlosnet.io.outputs import check_paths, claim

    check_paths({"--out": out, "sidecar": sidecar_path(out)}, {"CHECKPOINT": ck_path})
    run = export_run(ck_path, opset)
    for path in (out, sidecar_path(out)):
        claim(path, run, overwrite=overwrite, label="--out")
    try:
        ck = torch.load(ck_path, weights_only=True, map_location="cpu")
        config = json.loads(ck["config"])
        model = model_from_checkpoint(ck)  # one read of the file
    except (KeyError, RuntimeError, ValueError, OSError) as exc:
        raise ExportError(f"{ck_path}: not a readable nlosnet checkpoint ({exc})") from exc
    meta = _training_record(ck_path)
    g = model.geometry
    gen = torch.Generator().manual_seed(seed)
    example = torch.rand(2, g.n_bins, g.n_points, g.n_points, generator=gen) * 4.0
    prev = set_lct_impl(model, "matmul")
    wrapper = _maps_wrapper(model)
    try:
        with torch.no_grad():
            ref = torch.stack(wrapper(example), 1).numpy()  # builds the layers' caches
        side = {
            "format": FORMAT,
            "format_version": 1,
            "file": out.name,
            "sha256": None,
            "family": model.family,
            "geometry": g.to_dict(),
            "input": {"name": INPUT, "shape": ["batch", g.n_bins, g.n_points, g.n_points],
                      "dtype": "float32", "layout": "(batch, T, H, W), image order"},
            "outputs": {"names": list(OUTPUTS), "shape": ["batch", g.n_points, g.n_points],
                        "depth": "m", "albedo": "[0, 1]",
                        "mask_logit": "foreground where > 0"},
            "normalisation": normalisation(model),
            "config": config,
            "config_sha256": config_hash(config),
            "checkpoint": ck_path.name,
            "training": meta,
            "opset": int(opset),
            "run": run,
            "package_version": __version__,
            "torch_version": torch.__version__,
            "onnx_version": onnx.__version__,
        }
        out.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.ExitStack() as stack:
            # entered in this order, the .onnx is renamed into place before its sidecar
            tmp_side = stack.enter_context(atomic_path(sidecar_path(out)))
            tmp = stack.enter_context(atomic_path(out))
            _export_graph(wrapper, example, tmp, opset)
            proto = onnx.load(str(tmp))
            for key, val in (("nlosnet.format", FORMAT), ("nlosnet.family", model.family),
                             ("nlosnet.geometry", json.dumps(g.to_dict())),
                             ("nlosnet.normalisation", json.dumps(side["normalisation"])),
                             ("nlosnet.config_sha256", side["config_sha256"]),
                             ("nlosnet.package_version", __version__)):
                proto.metadata_props.add(key=key, value=val)
            _dedupe_constants(proto)
            _pad_conv_channels(proto)
            proto.producer_name, proto.producer_version = "nlosnet", __version__
            proto.doc_string = (f"nlosnet {model.family} model: transient (batch, "
                                f"{g.n_bins}, {g.n_points}, {g.n_points}) counts -> depth, "
                                f"albedo, mask_logit (batch, {g.n_points}, {g.n_points})")
            onnx.save(proto, str(tmp))
            try:
                onnx.checker.check_model(str(tmp), full_check=True)
            except Exception as exc:
                raise ExportError(f"{out}: the exported graph fails onnx.checker: "
                                  f"{str(exc).splitlines()[0][:300]}") from exc
            if verify:
                side["parity"] = _verify(tmp, example.numpy(), ref)
            side["sha256"] = sha256_file(tmp)
            side["bytes"] = tmp.stat().st_size
            tmp_side.write_text(json.dumps(side, indent=1, allow_nan=False))
    finally:
        restore_lct_impl(prev)
    log.info("exported %s (%s, %.1f MB) -> %s", ck_path, model.family,
             side["bytes"] / 1e6, out)
    return side


def _dedupe_constants(proto) -> int:
    """Merge ``Constant`` nodes that hold the same tensor (the tracer writes a copy of a
    cached matrix at each use: the LCT's spectrum would be stored four times per layer);
    returns the number removed."""
    graph = proto.graph
    first: dict[str, str] = {}
    rename: dict[str, str] = {}
    keep = []
    for node in graph.node:
        if node.op_type == "Constant" and len(node.attribute) == 1 and node.attribute[0].t:
            t = type(node.attribute[0].t)()
            t.CopyFrom(node.attribute[0].t)
            t.name = ""
            key = hashlib.sha256(t.SerializeToString(deterministic=True)).hexdigest()
            if key in first and t.ByteSize() > 1024:
                rename[node.output[0]] = first[key]
                continue
            first.setdefault(key, node.output[0])
        keep.append(node)
    if not rename:
        return 0
    for node in keep:
        for i, name in enumerate(node.input):
            if name in rename:
                node.input[i] = rename[name]
    del graph.node[:]
    graph.node.extend(keep)
    return len(rename)


CHANNEL_MULTIPLE = 8  # onnxruntime's blocked (NCHWc) convolutions on x86 take C % 8 == 0


def _pad_conv_channels(proto, multiple: int = CHANNEL_MULTIPLE) -> int:
    """Pad the input channels of each ungrouped ``Conv`` to a multiple of ``multiple`` with
    zeros: one ``Pad`` of the input (shared by the convolutions that read it) and zero
    columns in the weights, the same function to rounding. onnxruntime runs a convolution
    whose channels are not a multiple of its block width on a slower unblocked kernel (the
    physics models' first U-Net layer, 78 channels: 1.7 ms a call where 80 take 0.7;
    docs/model_history.md, "The 64 x 64 model's refining LCT on 2 x 2 means"). Returns the
    number of inputs padded."""
    import numpy as np
    from onnx import TensorProto, helper, numpy_helper

    graph = proto.graph
    inits = {t.name: t for t in graph.initializer}
    readers: dict[str, list] = {}
    for node in graph.node:
        grouped = any(a.name == "group" and a.i != 1 for a in node.attribute)
        if node.op_type != "Conv" or grouped or node.input[1] not in inits:
            continue
        if inits[node.input[1]].dims[1] % multiple:
            readers.setdefault(node.input[0], []).append(node)
    pads, padded = {}, set()
    for name, convs in readers.items():
        dims = inits[convs[0].input[1]].dims  # (C_out, C_in, kernel...)
        extra, nd = -dims[1] % multiple, len(dims)
        widths = helper.make_tensor(f"{name}/channel_pads", TensorProto.INT64, [2 * nd],
                                    [0] * nd + [0, extra] + [0] * (nd - 2))
        graph.initializer.append(widths)
        pads[convs[0].output[0]] = helper.make_node(
            "Pad", [name, widths.name], [f"{name}/channel_padded"], name=f"{name}/ChannelPad")
        for conv in convs:
            conv.input[0] = f"{name}/channel_padded"
            if conv.input[1] in padded:  # a weight shared by two readers
                continue
            padded.add(conv.input[1])
            w = numpy_helper.to_array(inits[conv.input[1]])
            zeros = np.zeros((w.shape[0], extra, *w.shape[2:]), w.dtype)
            inits[conv.input[1]].CopyFrom(numpy_helper.from_array(
                np.concatenate([w, zeros], 1), conv.input[1]))
    if pads:
        nodes = []
        for node in graph.node:  # each Pad just before the first convolution that reads it
            if node.output[0] in pads:
                nodes.append(pads[node.output[0]])
            nodes.append(node)
        del graph.node[:]
        graph.node.extend(nodes)
    return len(pads)


def _training_record(ck_path: Path) -> dict:
    """Seed, git hash, datasets and epoch from the JSON beside a checkpoint (``best.json``
    of a run, or a shipped model's card), where there is one."""
    side = ck_path.with_suffix(".json")
    try:
        rec = json.loads(side.read_text()) if side.is_file() else {}
    except (OSError, ValueError):
        return {}
    if isinstance(rec.get("trained"), dict):  # a shipped model's card
        rec = {**rec["trained"], **rec}
    keys = ("git", "seed", "datasets", "epoch", "world_size", "minutes")
    return {k: rec[k] for k in keys if k in rec}


def _verify(path: Path, x, ref) -> dict:
    """onnxruntime vs torch on ``x``: max |difference| relative to each output's range."""
    try:
        import onnxruntime as ort
    except ImportError:
        log.warning("onnxruntime not installed: parity not verified")
        return {"verified": False}
    import numpy as np

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = np.stack(sess.run(list(OUTPUTS), {INPUT: x}), 1)
    rel = {}
    for i, name in enumerate(OUTPUTS):
        rng = float(np.ptp(ref[:, i])) or 1.0
        rel[name] = float(np.abs(got[:, i] - ref[:, i]).max() / rng)
    worst = max(rel.values())
    if not worst <= 1e-4:
        raise ExportError(f"{path.name}: onnxruntime differs from torch by {worst:.3g} of the "
                          f"output range (limit 1e-4): {rel}")
    return {"verified": True, "max_rel_diff": rel, "batch": int(x.shape[0])}
