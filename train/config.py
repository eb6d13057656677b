"""Training configs: YAML files merged over :data:`DEFAULT`, with ``key.sub=value`` overrides.

Keys::

    model:  family (unet | physics | unrolled), options (passed to the model), init (null,
            or a checkpoint to start from: fine-tuning; its family and options must be
            these, the inference settings aside (``views``, ``depth_window``,
            ``albedo_in_mask``, ``refine``: :data:`nlosnet.models.INFERENCE_OPTIONS`); a resumed run
            continues from its own checkpoint instead),
            init_scan (false; true: the checkpoint may have been trained on another scan
            density of the same wall, bins and volume: a fully convolutional model's
            weights carry over, e.g. from a 32 x 32 model to a 64 x 64 one)
    data:   train, val (a dataset file, or a list of files of one geometry), photons
            ([min, max] per scan point, drawn log-uniformly per sample and epoch from the
            clean transient; null: use the stored noisy one),
            background ([min, max], fraction of the budget), flips (random wall-axis flips),
            transpose (random x <-> y swaps of a square scan), cache (0, or K: draw K
            photon-budget realisations per scene once and cache the model's parameter-free
            front end, :class:`train.data.PreparedCache`; unet, or physics with features: 0),
            tail_m and tail_fraction (null, or [min, max]: a slow tail of the SPAD's timing
            response drawn per sample, uniformly, on top of the dataset's own;
            :func:`baselines.filters.spad_tail`), retroreflective (the share of samples
            turned into retroreflective captures, confocal only;
            :func:`baselines.filters.retroreflective_gain`), empty_border and
            empty_border_max (the share of samples, after the photon draws, whose scan
            loses a border of 1 to empty_border_max points, zero counts and empty ground
            truth there: the padding of a capture shrunk into a model's depths;
            :class:`train.data.EmptyBorder`)
    optim:  lr, weight_decay, batch_size, epochs, patience (early stopping), time_budget_min,
            fit_budget (with a time budget: after the first epoch, shorten the cosine
            schedule to the epochs that fit the rest of the budget at that epoch's pace, so
            the learning rate reaches zero inside the budget on a slow machine as on a fast
            one; the number is recorded and a resumed run keeps it), channels_last (the
            2-D convolutions' weights and the inputs in NHWC layout, which oneDNN runs
            faster on a CPU, as measured in docs/model_history.md; the same arithmetic up
            to float32 rounding)
    loss:   depth, albedo, mask (weights: masked depth, masked L1 albedo, BCE mask);
            depth_norm (l1 | rmse | mse | huber: the masked depth penalty; rmse is the metric
            the bars are stated in, mse its square (hard batches weigh more), l1 favours the
            MAE), huber_m (the Huber transition, m),
            depth_ce (weight of a cross-entropy on the soft-argmax depth distribution;
            models with a slab head only), albedo_off (weight of the mean albedo off the
            true mask, where the truth is 0)
    seed, threads
"""

from __future__ import annotations

import copy
from pathlib import Path

DEFAULT = {
    "model": {"family": "unet", "options": {}, "init": None, "init_scan": False},
    "data": {"train": None, "val": None, "photons": [100.0, 1e5], "background": [0.0, 1.0],
             "flips": True, "transpose": False, "cache": 0, "tail_m": None,
             "tail_fraction": None, "retroreflective": 0.0, "empty_border": 0.0,
             "empty_border_max": 0},
    "optim": {"lr": 2e-3, "weight_decay": 0.0, "batch_size": 16, "epochs": 40, "patience": 10,
              "time_budget_min": None, "fit_budget": False,
              "channels_last": False},
    "loss": {"depth": 1.0, "albedo": 0.5, "mask": 0.3, "depth_norm": "l1", "huber_m": 0.05,
             "depth_ce": 0.0, "albedo_off": 0.0},
    "seed": 0,
    "threads": None,
}


class TrainConfigError(ValueError):
    """A config or override that cannot be used; names the key."""


def _merge(base: dict, over: dict, path: str = "", free: bool = False) -> dict:
    """``over`` merged into ``base`` key by key; unknown keys are errors except inside
    ``model.options`` (``free``: the model's own keyword arguments), which is merged too, so
    ``model.options.base=32`` changes one option and keeps the file's others."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if k not in base and not free:
            raise TrainConfigError(f"config key '{path}{k}': unknown; expected one of "
                                   f"{sorted(base)}")
        if isinstance(base.get(k), dict) and (k != "options" or isinstance(v, dict)):
            if not isinstance(v, dict):
                raise TrainConfigError(f"config key '{path}{k}': expected a mapping")
            out[k] = _merge(base[k], v, f"{path}{k}.", free or k == "options")
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_override(text: str) -> dict:
    """``'optim.lr=3e-4'`` -> ``{'optim': {'lr': 0.0003}}`` (the value parsed as YAML)."""
    import yaml

    if "=" not in text:
        raise TrainConfigError(f"override {text!r}: expected key.sub=value")
    key, value = text.split("=", 1)
    try:
        val = yaml.safe_load(value)
    except yaml.YAMLError:
        raise TrainConfigError(f"override {text!r}: value is not valid YAML") from None
    if isinstance(val, str):  # YAML 1.1 reads 1e-3 as text: take numbers as numbers
        try:
            val = int(val) if val.strip().lstrip("-").isdigit() else float(val)
        except ValueError:
            pass
    out: dict = {}
    cur = out
    parts = key.strip().split(".")
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = val
    return out


def load(path=None, overrides=()) -> dict:
    """The resolved config: :data:`DEFAULT` <- file <- overrides, checked."""
    import yaml

    cfg = copy.deepcopy(DEFAULT)
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise TrainConfigError(f"{p}: no such config file")
        if p.stat().st_size > 1 << 20:
            raise TrainConfigError(f"{p}: config larger than 1 MiB")
        data = yaml.safe_load(p.read_text()) or {}
        if not isinstance(data, dict):
            raise TrainConfigError(f"{p}: expected a mapping at the top level")
        cfg = _merge(cfg, data)
    for o in overrides:
        cfg = _merge(cfg, parse_override(o))
    check(cfg)
    return cfg


def check(cfg: dict) -> None:
    from nlosnet.models import MODELS

    if cfg["model"]["family"] not in MODELS:
        raise TrainConfigError(f"config key 'model.family': expected one of {sorted(MODELS)}, "
                               f"got {cfg['model']['family']!r}")
    for k in ("train", "val"):
        if not cfg["data"][k]:
            raise TrainConfigError(f"config key 'data.{k}': a dataset file is required")
    o = cfg["optim"]
    for k in ("lr", "weight_decay", "time_budget_min"):
        if isinstance(o[k], str):  # 1e-3 in a YAML file is text (YAML 1.1)
            try:
                o[k] = float(o[k])
            except ValueError:
                raise TrainConfigError(f"config key 'optim.{k}': expected a number, got "
                                       f"{o[k]!r}") from None
    for k in ("lr", "batch_size", "epochs", "patience"):
        if not isinstance(o[k], (int, float)) or o[k] <= 0:
            raise TrainConfigError(f"config key 'optim.{k}': expected a positive number, got "
                                   f"{o[k]!r}")
    for k in ("fit_budget", "channels_last"):
        if not isinstance(o.get(k, False), bool):
            raise TrainConfigError(f"config key 'optim.{k}': expected true or false, got "
                                   f"{o[k]!r}")
    c = cfg["data"].get("cache") or 0
    if isinstance(c, bool) or not isinstance(c, int) or c < 0:
        raise TrainConfigError(f"config key 'data.cache': expected a whole number of "
                               f"realisations >= 0, got {c!r}")
    for k, lo, hi in (("tail_m", 0.0, 1.0), ("tail_fraction", 0.0, 1.0)):
        v = cfg["data"].get(k)
        if v is not None and (not isinstance(v, (list, tuple)) or len(v) != 2
                              or not all(isinstance(x, (int, float)) for x in v)
                              or not lo <= v[0] <= v[1] <= hi):
            raise TrainConfigError(f"config key 'data.{k}': expected null or [min, max] "
                                   f"within [{lo}, {hi}], got {v!r}")
    if (cfg["data"].get("tail_m") is None) != (cfg["data"].get("tail_fraction") is None):
        raise TrainConfigError("config keys 'data.tail_m', 'data.tail_fraction': give both "
                               "or neither")
    r = cfg["data"].get("retroreflective", 0.0)
    if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0 <= r <= 1:
        raise TrainConfigError(f"config key 'data.retroreflective': expected a share in "
                               f"[0, 1], got {r!r}")
    e = cfg["data"].get("empty_border", 0.0)
    if isinstance(e, bool) or not isinstance(e, (int, float)) or not 0 <= e <= 1:
        raise TrainConfigError(f"config key 'data.empty_border': expected a share in [0, 1], "
                               f"got {e!r}")
    em = cfg["data"].get("empty_border_max", 0)
    if isinstance(em, bool) or not isinstance(em, int) or em < 0 or (e > 0 and em < 1):
        raise TrainConfigError(f"config key 'data.empty_border_max': expected a whole number "
                               f"of scan points (>= 1 with data.empty_border), got {em!r}")
    if not isinstance(cfg["model"].get("init_scan", False), bool):
        raise TrainConfigError(f"config key 'model.init_scan': expected true or false, got "
                               f"{cfg['model']['init_scan']!r}")
    init = cfg["model"].get("init")
    if init is not None and not Path(str(init)).is_file():
        raise TrainConfigError(f"config key 'model.init': {init}: no such checkpoint")
    ph = cfg["data"]["photons"]
    if ph is not None and (not isinstance(ph, (list, tuple)) or len(ph) != 2
                           or not 0 < ph[0] <= ph[1]):
        raise TrainConfigError("config key 'data.photons': expected [min, max] > 0 or null")
