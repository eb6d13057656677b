"""The training loop: losses, validation metrics, atomic checkpoints, exact resume, DDP.

A run folder holds ``config.yaml`` (the resolved config), ``metrics.csv`` (one row per epoch),
``last.pt`` / ``best.pt`` (``torch.save`` of plain tensors and numbers, loadable with
``weights_only=True``) and ``last.json`` / ``best.json`` sidecars (git hash, geometry,
datasets, seed, epoch, metrics). Every file is written to a temporary name and renamed.
Checkpoints are taken at epoch ends; data order and noise come from ``(seed, epoch, batch)``,
so ``--resume`` after a kill repeats the interrupted epoch exactly as an uninterrupted run
would. Under ``torchrun`` (``WORLD_SIZE > 1``) the model is wrapped in
``DistributedDataParallel`` with the gloo backend and each rank takes every N-th batch.

A run folder belongs to one config (:func:`claim_run_folder`; the time budget, patience and
threads aside): ``--out`` holding a run of another config is refused, with or without
``--resume``, and one holding a run of the same config is continued with ``--resume``;
``--overwrite`` discards the old run's files (its exported ``*.onnx`` too) first. The folder
is made once the data files have been read.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F

from nlosnet.models import INFERENCE_OPTIONS
from train.data import DatasetArrays, EmptyBorder, PreparedCache, SensorAugment, batches

log = logging.getLogger(__name__)
RUN_FILES = ("config.yaml", "metrics.csv", "best.pt", "last.pt", "best.json", "last.json")
METRIC_FIELDS = ("epoch", "train_loss", "val_loss", "val_depth_rmse_m", "val_depth_mae_m",
                 "val_mask_iou", "val_albedo_psnr_db", "lr", "seconds")


def _atomic_bytes(path: Path, data: bytes) -> None:
    from nlosnet.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def save_torch(path: Path, obj) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    _atomic_bytes(path, buf.getvalue())


def git_hash() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=10)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def depth_targets(depth: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """``(B, H, W)`` depths -> ``(B, K, H, W)`` targets over the slab centres ``z (K,)``
    (increasing): each depth split linearly between its two neighbouring centres, so that the
    target's mean is the depth itself (clamped to ``[z_0, z_{K-1}]``)."""
    k = z.numel()
    d = depth.clamp(float(z[0]), float(z[-1]))
    i = torch.searchsorted(z.contiguous(), d.contiguous()).clamp(1, k - 1)
    lo, hi = z[i - 1], z[i]
    w_hi = ((d - lo) / (hi - lo)).clamp(0, 1)
    q = torch.zeros(depth.shape[0], k, *depth.shape[1:], dtype=depth.dtype,
                    device=depth.device)
    q.scatter_(1, (i - 1).unsqueeze(1), (1 - w_hi).unsqueeze(1))
    q.scatter_add_(1, i.unsqueeze(1), w_hi.unsqueeze(1))
    return q


def depth_distribution_loss(logits: torch.Tensor, z: torch.Tensor, depth, mask):
    """Masked cross-entropy of the slab softmax ``logits (B, K, H, W)`` against
    :func:`depth_targets`: a proper scoring rule, so the softmax learns a calibrated
    distribution whose mean (the soft-argmax depth) is the squared-error optimum; it
    supervises every slab logit, not only their mean (as in stereo matching with soft
    argmax heads, e.g. Zhang et al., "Adaptive unimodal cost volume filtering", AAAI 2020)."""
    m = mask.float()
    q = depth_targets(depth, z.to(depth.dtype).flatten())
    ce = -(q * torch.log_softmax(logits, 1)).sum(1)
    return (ce * m).sum() / m.sum().clamp_min(1.0)


def losses(pred: torch.Tensor, depth, albedo, mask, weights: dict,
           logits: torch.Tensor | None = None, z: torch.Tensor | None = None
           ) -> torch.Tensor:
    """Masked depth (L1, RMSE or Huber, in m) + masked L1 albedo + BCE mask (weights and the
    depth norm from the config's ``loss`` section), plus ``albedo_off`` times the mean
    albedo off the true mask (the truth there is 0: no surface) and ``depth_ce`` times
    :func:`depth_distribution_loss` when the model's slab ``logits`` and centres ``z`` are
    given."""
    m = mask.float()
    denom = m.sum().clamp_min(1.0)
    err = pred[:, 0] - depth
    norm = weights.get("depth_norm", "l1")
    if norm == "l1":
        pen = err.abs()
    elif norm in ("rmse", "mse"):  # rmse: root of the masked mean square, in m like L1
        pen = err ** 2
    elif norm == "huber":
        pen = F.huber_loss(pred[:, 0], depth, reduction="none", delta=float(weights["huber_m"]))
    else:
        raise ValueError(f"loss.depth_norm: expected l1, rmse, mse or huber, got {norm!r}")
    l_depth = (pen * m).sum() / denom
    if norm == "rmse":
        l_depth = (l_depth + 1e-12).sqrt()
    l_alb = ((pred[:, 1] - albedo).abs() * m).sum() / denom
    l_mask = F.binary_cross_entropy_with_logits(pred[:, 2], m)
    total = weights["depth"] * l_depth + weights["albedo"] * l_alb + weights["mask"] * l_mask
    w_off = float(weights.get("albedo_off") or 0.0)
    if w_off:
        off = 1.0 - m
        total = total + w_off * (pred[:, 1].abs() * off).sum() / off.sum().clamp_min(1.0)
    w_ce = float(weights.get("depth_ce") or 0.0)
    if w_ce and logits is not None:
        total = total + w_ce * depth_distribution_loss(logits, z, depth, mask)
    return total


def _slab_head(model, cfg: dict):
    """The model's soft-argmax head when ``loss.depth_ce`` asks for it (its logits kept)."""
    if not float(cfg["loss"].get("depth_ce") or 0.0):
        return None
    head = getattr(model, "head", None)
    if head is None or not getattr(head, "depth_bins", 0):
        from train.config import TrainConfigError

        raise TrainConfigError("config key 'loss.depth_ce': needs a model whose depth is a "
                               "soft argmax over slabs (physics, unrolled, or unet with "
                               "depth_bins > 0)")
    head.keep_logits = True
    return head


class _Prepared(torch.nn.Module):
    """``model.forward_prepared`` as a module's forward (for DDP around cached inputs)."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, z):
        return self.model.forward_prepared(z)


def derived_buffers(module: torch.nn.Module) -> list[str]:
    """Names of the buffers of ``module`` that are not in its state dict (non-persistent):
    constants every process builds from the geometry, such as the LCT's sparse resampling
    matrices. DDP must not broadcast them (gloo has no sparse broadcast, and they are equal
    everywhere by construction); the learned state (parameters, BatchNorm statistics) is
    still synchronised."""
    kept = set(module.state_dict())
    return [name for name, _ in module.named_buffers() if name not in kept]


def _build_cache(model, data: DatasetArrays, cfg: dict, progress: bool, rank: int = 0,
                 world: int = 1):
    """The :class:`train.data.PreparedCache` that ``data.cache`` asks for, or None."""
    from train.config import TrainConfigError

    k = int(cfg["data"].get("cache") or 0)
    if not k:
        return None
    if not getattr(model, "has_fixed_front", False):
        raise TrainConfigError("config key 'data.cache': needs a model with a parameter-free "
                               "front end (family unet, or physics with features: 0)")
    if cfg["data"]["photons"] is None:  # PreparedCache names a file without clean transients
        raise TrainConfigError("config key 'data.cache': needs data.photons (it caches "
                               "photon-budget draws)")
    threads = max(1, int(cfg.get("threads") or torch.get_num_threads()))
    fb = int(getattr(model, "front_binning", 1))  # counts drawn for bin sums where it can
    return PreparedCache(data, model.prepare_binned if fb > 1 else model.prepare, k,
                         cfg["data"]["photons"], cfg["data"]["background"], int(cfg["seed"]),
                         threads, progress, rank=rank, world=world, binning=fb,
                         augment=sensor_augment(data, cfg), border=EmptyBorder(cfg["data"]))


def sensor_augment(data: DatasetArrays, cfg: dict) -> SensorAugment:
    """The training data's :class:`train.data.SensorAugment` (``data.tail_*``,
    ``data.retroreflective``) on its capture geometry."""
    cap = data.geometry_capture
    return SensorAugment(cfg["data"], cap.delta_t, cap.t_start, cap.n_bins, cap.kind)


def map_metrics(pred: torch.Tensor, depth, albedo, mask) -> dict:
    """Depth RMSE / MAE on the true mask (m), mask IoU, albedo PSNR on the true mask (dB)."""
    pred = pred.detach()
    m = mask.bool()
    err = (pred[:, 0] - depth)[m]
    pm = pred[:, 2] > 0
    inter, union = (pm & m).sum().item(), (pm | m).sum().item()
    mse = ((pred[:, 1] - albedo)[m] ** 2).mean().item() if m.any() else float("nan")
    return {"sq": float((err ** 2).sum()), "abs": float(err.abs().sum()), "n": int(m.sum()),
            "inter": inter, "union": union, "mse_sum": mse * int(m.sum())}


def _finish(acc: dict) -> dict:
    n = max(acc["n"], 1)
    return {"val_depth_rmse_m": math.sqrt(acc["sq"] / n), "val_depth_mae_m": acc["abs"] / n,
            "val_mask_iou": acc["inter"] / max(acc["union"], 1),
            "val_albedo_psnr_db": 10 * math.log10(1.0 / max(acc["mse_sum"] / n, 1e-12))}


def geometry_of(data: DatasetArrays):
    from nlosnet.models import CaptureGeometry

    cap = data.geometry_capture
    grid = cap.sensor_grid_xyz
    n = grid.shape[0]
    spacing = float(grid[0, 1, 0] - grid[0, 0, 0])
    vb = cap.volume_bounds
    z0, z1 = (0.3, 1.2) if vb is None else (float(vb[0][2]), float(vb[1][2]))
    return CaptureGeometry(wall_size=spacing * n, n_points=n, n_bins=cap.n_bins,
                         delta_t=float(cap.delta_t), t_start=float(cap.t_start), z_min=z0,
                         z_max=z1, kind=cap.kind)


def evaluate(model, data: DatasetArrays, cfg: dict) -> tuple[float, dict]:
    model.eval()
    acc = {"sq": 0.0, "abs": 0.0, "n": 0, "inter": 0, "union": 0, "mse_sum": 0.0}
    total, count = 0.0, 0
    with torch.no_grad():
        for tau, d, a, m in batches(data, cfg, 0, train=False):
            pred = model(tau)
            total += float(losses(pred, d, a, m, cfg["loss"])) * tau.shape[0]
            count += tau.shape[0]
            for k, v in map_metrics(pred, d, a, m).items():
                acc[k] += v
    model.train()
    return total / max(count, 1), _finish(acc)


def _dist():
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("gloo")
    return dist.get_rank(), dist.get_world_size()


def _slowest(*values: float) -> list[float]:
    """Each value's maximum over the processes of a DDP run (all-reduce, float64)."""
    import torch.distributed as dist

    t = torch.tensor(values, dtype=torch.float64)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return t.tolist()


def fit_horizon(epochs: int, budget_s: float, elapsed_s: float, epoch_s: float,
                margin: float = 1.05) -> int:
    """Epochs of a schedule that fit a time budget (``optim.fit_budget``): the first one
    (already run, ``elapsed_s`` spent in all) plus as many more of ``epoch_s * margin``
    seconds as the rest of ``budget_s`` holds; at least 1, at most ``epochs``."""
    more = math.floor(max(0.0, budget_s - elapsed_s) / max(epoch_s * margin, 1e-9))
    return int(max(1, min(int(epochs), 1 + more)))


def _flat(d, prefix: str = "") -> dict:
    out = {}
    for k, v in (d or {}).items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


RUN_LENGTH_KEYS = ("threads", "optim.time_budget_min", "optim.patience")
"""Config keys that say how long or on how many threads a run goes, not what it computes:
a run may be resumed with other values of them (a longer budget, say)."""


def run_identity(cfg: dict) -> dict:
    """The flattened config without :data:`RUN_LENGTH_KEYS`: what makes two runs the same."""
    flat = _flat(json.loads(json.dumps(cfg)))
    return {k: v for k, v in flat.items() if k not in RUN_LENGTH_KEYS}


def run_files(out: Path) -> list[Path]:
    """The files of a run in ``out``: :data:`RUN_FILES` and exported ``*.onnx`` (+ sidecar)."""
    if not out.is_dir():
        return []
    found = [out / f for f in RUN_FILES if (out / f).exists()]
    found += sorted(p for p in out.iterdir() if p.name.endswith((".onnx", ".onnx.json")))
    return found


def claim_run_folder(out, cfg: dict, *, resume: bool, overwrite: bool,
                     remove: bool = True) -> str:
    """Check, before any work, that ``out`` may hold this run (module docstring).

    Returns
    -------
    str
        ``'new'`` (nothing there, or discarded with ``overwrite``: the old files are
        removed when ``remove``, which only one DDP process does) or ``'resume'``.

    Raises
    ------
    nlosnet.io.outputs.OutputError
        ``out`` is a file, or holds a run of another config, or holds a run of this config
        and neither ``resume`` nor ``overwrite`` is given: says what is there and which
        flag to pass.
    """
    import yaml

    from nlosnet.io.outputs import OutputError, check_paths

    out = Path(out)
    data = {}
    for k in ("train", "val"):
        files = cfg["data"].get(k)
        for i, p in enumerate(files if isinstance(files, list) else [files]):
            data[f"data.{k}[{i}]"] = p
    check_paths({}, data, folders={"--out": out})
    present = run_files(out)
    if not present:
        return "new"
    old = None
    if (out / "config.yaml").is_file() and (out / "config.yaml").stat().st_size < 1 << 20:
        try:
            old = yaml.safe_load((out / "config.yaml").read_text())
        except yaml.YAMLError:
            old = None
    epoch = None
    if (out / "last.json").is_file():
        try:
            epoch = json.loads((out / "last.json").read_text()).get("epoch")
        except ValueError:
            pass
    at = f", after epoch {epoch}" if epoch is not None else ""
    if isinstance(old, dict) and run_identity(old) == run_identity(cfg):
        if resume:
            return "resume"
        what, flag = f"a run of this config{at}", "pass --resume to continue it"
    else:
        fo, fn = run_identity(old if isinstance(old, dict) else {}), run_identity(cfg)
        diff = sorted(k for k in set(fo) | set(fn) if fo.get(k) != fn.get(k))
        shown = ", ".join(diff[:5]) + (" ..." if len(diff) > 5 else "")
        what = (f"a run of another config (differs in {shown}){at}" if isinstance(old, dict)
                else f"files of a run without a readable config.yaml "
                     f"({', '.join(p.name for p in present[:4])})")
        flag = "--resume continues only a run of the same config"
    if not overwrite:
        raise OutputError(f"--out {out}: holds {what}; {flag}; pass --overwrite to discard "
                          f"it and start afresh, or choose another --out")
    for p in present if remove else ():
        log.info("%s: removing %s of the previous run (--overwrite)", out, p.name)
        p.unlink(missing_ok=True)
    return "new"


@dataclass
class _Run:
    """What one training run carries from epoch to epoch."""

    model: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    epochs: int
    state: dict = field(default_factory=lambda: {"epoch": 0, "best": math.inf,
                                                 "bad_epochs": 0, "elapsed": 0.0})
    rows: list = field(default_factory=list)


def _build_run(cfg: dict, geom) -> _Run:
    """Step 1: the model (NHWC weights if asked, before Adam makes its state), Adam and the
    cosine schedule over ``optim.epochs``."""
    from nlosnet.models import build_model

    model = build_model(cfg["model"]["family"], geom, **cfg["model"].get("options", {}))
    if cfg["optim"].get("channels_last"):  # 4-D weights only (Conv3d's stay as they are)
        model.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=float(cfg["optim"]["lr"]),
                           weight_decay=float(cfg["optim"]["weight_decay"]))
    epochs = int(cfg["optim"]["epochs"])
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    return _Run(model, opt, sched, epochs)


def init_weights(model: torch.nn.Module, cfg: dict, geom) -> str:
    """Fine-tuning: load ``model.init`` (a training checkpoint or a shipped ``.pt``, read
    with ``weights_only=True``) into ``model``; its family, options (the inference
    settings of :data:`nlosnet.models.INFERENCE_OPTIONS` aside) and geometry must be the run's
    (``model.init_scan``: all but the number of scan points, for a fully convolutional
    model). Returns the file's SHA-256, which the run records."""
    import hashlib

    from train.config import TrainConfigError

    path = Path(cfg["model"]["init"])
    ck = torch.load(path, weights_only=True, map_location="cpu")
    try:
        their = json.loads(ck["config"])["model"]
        their_geom = json.loads(ck["geometry"])
        state = ck["model"]
    except (KeyError, TypeError, ValueError) as exc:
        raise TrainConfigError(f"config key 'model.init': {path}: not a checkpoint "
                               f"(missing {exc})") from None
    mine = cfg["model"]

    def opts(o):
        return {k: v for k, v in (o.get("options") or {}).items()
                if k not in INFERENCE_OPTIONS}

    if their["family"] != mine["family"] or opts(their) != opts(mine):
        raise TrainConfigError(f"config key 'model.init': {path} is a {their['family']} "
                               f"model with options {opts(their)}; this run builds "
                               f"{mine['family']} with {opts(mine)}")
    mine_geom = geom.to_dict()
    if mine.get("init_scan"):  # another scan density of the same wall, bins and volume
        their_geom = {k: v for k, v in their_geom.items() if k != "n_points"}
        mine_geom = {k: v for k, v in mine_geom.items() if k != "n_points"}
    if set(their_geom) != set(mine_geom) or any(
            not (math.isclose(a, mine_geom[k], rel_tol=1e-9, abs_tol=1e-12)
                 if isinstance(a, float) else a == mine_geom[k])
            for k, a in their_geom.items()):
        raise TrainConfigError(f"config key 'model.init': {path} was trained at geometry "
                               f"{their_geom}, the training data are {geom.to_dict()}")
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:  # e.g. a scan-dependent layer under model.init_scan
        raise TrainConfigError(f"config key 'model.init': {path}: its weights do not fit "
                               f"this run's model: {exc}") from None
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _resume(run: _Run, out: Path, cfg: dict) -> None:
    """Step 2: continue from ``out/last.pt`` (weights, optimiser, schedule, counters, rows;
    the horizon ``fit_budget`` chose after epoch 1)."""
    if not (out / "last.pt").exists():
        log.info("%s: nothing to resume; starting afresh", out)
        return
    ck = torch.load(out / "last.pt", weights_only=True, map_location="cpu")
    run.model.load_state_dict(ck["model"])
    run.opt.load_state_dict(ck["optimizer"])
    run.sched.load_state_dict(ck["scheduler"])
    run.state = {k: ck["state"][k] for k in run.state}
    if cfg["optim"].get("fit_budget"):
        run.epochs = int(run.sched.T_max)
    run.rows = json.loads(ck["metrics"])
    log.info("%s: resuming after epoch %d", out, run.state["epoch"])


def _network(run: _Run, cache, world: int):
    """Step 3: what the batches go through: the model, or its learned part when the
    front end is cached; wrapped in DDP across processes."""
    net = run.model if cache is None else _Prepared(run.model)
    if world > 1:
        ddp = torch.nn.parallel.DistributedDataParallel
        ddp._set_params_and_buffers_to_ignore_for_model(net, derived_buffers(net))
        net = ddp(net)
    return net


def _train_epoch(run: _Run, net, head, tr_data, cfg: dict, ep: int, cache, *, rank: int,
                 world: int, progress: bool) -> float:
    """One pass over this process's share of the training batches; the mean loss."""
    from tqdm import tqdm

    n_batches = len(tr_data) // int(cfg["optim"]["batch_size"])
    bar = tqdm(total=math.ceil(n_batches / world), desc=f"epoch {ep}/{run.epochs}",
               file=sys.stderr, disable=not progress or rank != 0, dynamic_ncols=True)
    nhwc = bool(cfg["optim"].get("channels_last"))
    total, count = 0.0, 0
    augment = None if cache is not None else sensor_augment(tr_data, cfg)
    for tau, d, a, m in batches(tr_data, cfg, ep, train=True, rank=rank, world=world,
                                cache=cache, augment=augment, border=EmptyBorder(cfg["data"])):
        if nhwc:  # batches are (B, C, H, W)
            tau = tau.contiguous(memory_format=torch.channels_last)
        pred = net(tau)
        loss = losses(pred, d, a, m, cfg["loss"],
                      *((head.logits, head.z) if head is not None else ()))
        run.opt.zero_grad(set_to_none=True)
        loss.backward()
        run.opt.step()
        total += loss.item() * tau.shape[0]
        count += tau.shape[0]
        bar.update(1)
        bar.set_postfix_str(f"loss {total / count:.4f}")
    bar.close()
    return total / max(count, 1)


def _write_epoch(run: _Run, out: Path, cfg: dict, geom, record: dict, improved: bool) -> None:
    """Rank 0's files after an epoch, each atomic: ``last.pt`` / ``last.json``, ``best.pt``
    / ``best.json`` when it improved, ``metrics.csv``."""
    row = run.rows[-1]
    ck = {"model": run.model.state_dict(), "optimizer": run.opt.state_dict(),
          "scheduler": run.sched.state_dict(), "state": dict(run.state),
          "metrics": json.dumps(run.rows), "config": json.dumps(cfg),
          "geometry": json.dumps(geom.to_dict())}
    summary = json.dumps({**record, "epoch": row["epoch"], "metrics": row}, indent=1).encode()
    if improved:
        save_torch(out / "best.pt", ck)
        _atomic_bytes(out / "best.json", summary)
    save_torch(out / "last.pt", ck)
    _atomic_bytes(out / "last.json", summary)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=METRIC_FIELDS)
    w.writeheader()
    for r in run.rows:
        w.writerow({k: r[k] for k in METRIC_FIELDS})
    _atomic_bytes(out / "metrics.csv", buf.getvalue().encode())


def _should_stop(run: _Run, cfg: dict, ep: int) -> bool:
    """Early stopping (``optim.patience``) or the time budget."""
    budget = cfg["optim"]["time_budget_min"]
    if run.state["bad_epochs"] >= int(cfg["optim"]["patience"]):
        log.info("early stop after epoch %d (no improvement for %d epochs)", ep,
                 run.state["bad_epochs"])
        return True
    if budget is not None and run.state["elapsed"] >= 60 * float(budget):
        log.info("time budget of %s min reached after epoch %d", budget, ep)
        return True
    return False


def train(cfg: dict, out, *, resume: bool = False, progress: bool = True,
          overwrite: bool = False) -> dict:
    """Train one model; returns the best validation metrics.

    ``out`` is claimed first (:func:`claim_run_folder`: ``resume`` continues a run of the
    same config, ``overwrite`` discards another one); it is made once the data are read.
    Then: build the model and optimiser, resume, cache the front end, and run epochs
    (train, validate, fit the horizon to the budget after the first, checkpoint) until the
    schedule ends, patience runs out or the budget is spent.
    """
    import yaml

    rank, world = _dist()
    out = Path(out)
    mode = claim_run_folder(out, cfg, resume=resume, overwrite=overwrite, remove=rank == 0)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    seed = int(cfg["seed"])
    torch.manual_seed(seed)
    tr_data = DatasetArrays(cfg["data"]["train"], noisy=cfg["data"]["photons"] is None)
    va_data = DatasetArrays(cfg["data"]["val"])
    if rank == 0:  # only now that the data are there: a failed start leaves no empty folder
        out.mkdir(parents=True, exist_ok=True)
    geom = geometry_of(tr_data)
    run = _build_run(cfg, geom)
    init_sha = None
    if cfg["model"].get("init"):  # a resumed run then overwrites these with its own
        init_sha = init_weights(run.model, cfg, geom)
        log.info("model.init: starting from %s", cfg["model"]["init"])
    if mode == "resume":
        _resume(run, out, cfg)
    head = _slab_head(run.model, cfg)
    cache = _build_cache(run.model, tr_data, cfg, progress and rank == 0, rank, world)
    if cache is not None:
        run.state["elapsed"] += cache.seconds  # the budget covers the cache
        log.info("realisation cache: %d x %d scenes in %.1f s", cache.k, len(tr_data),
                 cache.seconds)
        tr_data.clean = None  # the cache replaces it: free the memory
    net = _network(run, cache, world)
    if rank == 0:
        _atomic_bytes(out / "config.yaml", yaml.safe_dump(cfg, sort_keys=False).encode())
    budget = cfg["optim"]["time_budget_min"]
    record = {"git": git_hash(), "geometry": geom.to_dict(), "family": cfg["model"]["family"],
              "options": cfg["model"].get("options", {}), "seed": seed,
              "datasets": {k: {"path": cfg["data"][k], "n": len(d)} for k, d in
                           (("train", tr_data), ("val", va_data))},
              "world_size": world, "torch": torch.__version__,
              **({"init": {"path": str(cfg["model"]["init"]), "sha256": init_sha}}
                 if init_sha else {})}
    state = run.state
    while state["epoch"] < run.epochs:
        ep = state["epoch"] + 1
        t0 = time.perf_counter()
        train_loss = _train_epoch(run, net, head, tr_data, cfg, ep, cache, rank=rank,
                                  world=world, progress=progress)
        val_loss, metrics = evaluate(run.model, va_data, cfg)
        secs = time.perf_counter() - t0
        state["elapsed"] += secs
        if world > 1:  # every process decides on the slowest one's clock: stop together
            secs, state["elapsed"] = _slowest(secs, state["elapsed"])
        if ep == 1 and budget is not None and cfg["optim"].get("fit_budget"):
            run.epochs = fit_horizon(run.epochs, 60 * float(budget), state["elapsed"], secs)
            run.sched.T_max = run.epochs  # before the first step: an exact cosine
            if rank == 0:
                log.info("fit_budget: %d epochs fit the %s-min budget (%.1f s spent, %.1f s "
                         "per epoch)", run.epochs, budget, state["elapsed"], secs)
        run.sched.step()
        state["epoch"] = ep
        row = {"epoch": ep, "train_loss": train_loss, "val_loss": val_loss,
               **metrics, "lr": run.opt.param_groups[0]["lr"], "seconds": secs}
        run.rows.append(row)
        improved = val_loss < state["best"]
        if improved:
            state["best"], state["bad_epochs"] = val_loss, 0
        else:
            state["bad_epochs"] += 1
        if rank == 0:
            log.info("epoch %d: train %.4f val %.4f depth RMSE %.1f mm IoU %.3f (%.1f s)", ep,
                     train_loss, val_loss, 1000 * metrics["val_depth_rmse_m"],
                     metrics["val_mask_iou"], secs)
            _write_epoch(run, out, cfg, geom, record, improved)
        if _should_stop(run, cfg, ep):
            break
    return min(run.rows, key=lambda r: r["val_loss"]) if run.rows else {}


def load_model(path):
    """A model from a checkpoint (``best.pt`` / ``last.pt``), in eval mode
    (:func:`nlosnet.models.load_checkpoint`)."""
    from nlosnet.models import load_checkpoint

    return load_checkpoint(path)
