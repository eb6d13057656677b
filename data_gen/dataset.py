"""Datasets of simulated captures: generation that resumes after a kill, shards and merging.

``generate(cfg, n, out)`` renders samples ``0 .. n-1`` of one split. Each sample is
independent and deterministic: its scene, render seed and noise seed come from
``SeedSequence([seed, split, index, stream])``, so a sample is the same whichever process,
shard or run renders it, and the splits draw from disjoint streams. Each finished sample is
written atomically to ``<out>.parts/sample_<index>.npz``; a killed run (even ``kill -9``)
leaves only whole part files behind, and the same command renders the missing ones, then
assembles ``<out>`` atomically (one sample per HDF5 chunk, ``nlosnet.io.nlosnet_h5``) and
removes the parts. ``--shard I/N`` renders the indices ``i`` with ``i % N == I`` into a
shard file; :func:`merge` joins shard files into one dataset, checking that they come from
the same run and that every index is there exactly once.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from data_gen.config import SPLITS, ConfigError, load_config, random_scene

log = logging.getLogger(__name__)
SPLIT_CODE = {"train": 0, "val": 1, "test": 2}
PART_KEYS = ("transient", "transient_clean", "depth", "mask", "albedo", "render_seed",
             "spec", "noise", "render_s")


def run_id(cfg: dict, n: int, seed: int, split: str) -> str:
    """Hash of what determines a dataset's content."""
    text = json.dumps({"cfg": cfg, "n": int(n), "seed": int(seed), "split": split},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def sample_seeds(seed: int, split: str, index: int) -> tuple[np.random.Generator, int,
                                                             np.random.Generator]:
    """Scene generator, render seed and noise generator of one sample."""
    base = [int(seed), SPLIT_CODE[split], int(index)]
    scene_rng = np.random.default_rng(np.random.SeedSequence(base + [0]))
    render_seed = int(np.random.SeedSequence(base + [1]).generate_state(1)[0])
    noise_rng = np.random.default_rng(np.random.SeedSequence(base + [2]))
    return scene_rng, render_seed, noise_rng


def render_sample(cfg: dict, seed: int, split: str, index: int) -> dict:
    """Render one sample: scene, clean and noisy transient, ground truth."""
    from data_gen.noise import noisy
    from data_gen.render import render

    scene_rng, render_seed, noise_rng = sample_seeds(seed, split, index)
    spec = random_scene(cfg, scene_rng, split)
    spec["seed"] = {"base": int(seed), "split": split, "index": int(index),
                    "render": render_seed}
    res = render(spec, seed=render_seed)
    counts, nparams = noisy(res["transient"], float(cfg["capture"]["delta_t"]), cfg["noise"],
                            noise_rng)
    return {"transient": counts, "transient_clean": res["transient"], "depth": res["depth"],
            "mask": res["mask"], "albedo": res["albedo"], "render_seed": render_seed,
            "spec": json.dumps(res["spec"], sort_keys=True), "noise": json.dumps(nparams),
            "render_s": res["render_s"], "_result": res}


def _write_part(path: Path, sample: dict) -> None:
    from nlosnet.io.atomic import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **{k: np.asarray(sample[k]) for k in PART_KEYS})


def _read_part(path: Path, shape: tuple) -> dict | None:
    """A part file's arrays, or ``None`` if it is not a whole, valid sample."""
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in PART_KEYS}
    except Exception:  # truncated, not a zip, missing keys: render it again
        return None
    if out["transient"].shape != shape or out["transient_clean"].shape != shape:
        return None
    if not (np.isfinite(out["transient"]).all() and np.isfinite(out["transient_clean"]).all()):
        return None
    return out


def _worker(args):
    cfg, seed, split, index, parts, threads = args
    if threads:
        try:
            import mitransient

            mitransient.utils.set_thread_count(threads)
        except Exception:  # noqa: BLE001 - thread count is a hint
            pass
    sample = render_sample(cfg, seed, split, index)
    _write_part(parts / f"sample_{index:07d}.npz", sample)
    return index, sample["render_s"]


def _existing_run(out: Path) -> tuple[dict | None, str]:
    """The metadata of the dataset at ``out`` and a description of it for a refusal."""
    from nlosnet.io.nlosnet_h5 import DatasetFile

    try:
        with DatasetFile(out) as ds:
            meta, n = ds.metadata, len(ds)
    except Exception:  # noqa: BLE001 - any unreadable file is described as such
        return None, "a file that is not an nlosnet dataset"
    what = ", ".join(f"{k} {meta[k]}" for k in ("split", "seed", "shard") if k in meta)
    return meta, f"a dataset of another run ({n} samples; {what or 'no run recorded'})"


def _refusal(label: str, out: Path, what: str):
    from nlosnet.io.outputs import OutputError

    return OutputError(f"{label} {out}: already holds {what}; refusing to replace it: pass "
                       f"--overwrite to replace it, or choose another {label}")


def generate(cfg: dict | None, n: int, out, *, seed: int = 0, split: str = "train",
             shard: tuple[int, int] = (0, 1), workers: int = 1, progress: bool = True,
             source=None, overwrite: bool = False) -> Path:
    """Render (or resume) one split of ``n`` samples into ``out`` (see module docstring).

    Before any rendering, ``out`` is checked (:mod:`nlosnet.io.outputs`): it must not be the
    config file or a folder, and a file there that holds another run's dataset (another
    config, number of samples, seed, split or shard), or is no dataset at all, is refused
    unless ``overwrite``; the same run's finished file is reported and left as it is.
    """
    from nlosnet.io.outputs import OutputError, check_paths

    cfg = load_config(cfg, source=source)
    if cfg["capture"]["kind"] == "exhaustive":
        raise ConfigError("datasets hold confocal or single-laser captures", field="capture.kind")
    if split not in SPLITS:
        raise ConfigError(f"expected one of {SPLITS}, got {split!r}", field="split")
    if int(n) != n or n < 1:
        raise ConfigError(f"expected a positive number of samples, got {n}", field="n")
    i_sh, n_sh = shard
    if not (0 <= i_sh < n_sh):
        raise ConfigError(f"expected I/N with 0 <= I < N, got {i_sh}/{n_sh}", field="shard")
    out = Path(out)
    parts = out.with_name(out.name + ".parts")
    check_paths({"--out": out}, {"--config": source})
    if parts.exists() and not parts.is_dir():
        raise OutputError(f"--out {out}: {parts} (where the samples are rendered) is a file")
    rid = run_id(cfg, n, seed, split)
    mine = [i for i in range(int(n)) if i % n_sh == i_sh]
    if out.exists():
        meta, what = _existing_run(out)
        if meta is not None and meta.get("run_id") == rid and meta.get("shard") == [i_sh, n_sh]:
            log.info("%s: already complete (%d samples)", out, len(mine))
            return out
        if not overwrite:
            raise _refusal("--out", out, what)
        log.info("%s: replacing %s (--overwrite)", out, what)
    manifest = parts / "run.json"
    info = {"run_id": rid, "n": int(n), "seed": int(seed), "split": split,
            "shard": [i_sh, n_sh]}
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text())
        except ValueError:
            old = None
        if old != info:
            if not overwrite:
                raise OutputError(f"--out {out}: {parts} holds the rendered samples of "
                                  f"another run ({old}); pass --overwrite to discard them, "
                                  f"or choose another --out")
            log.info("%s: discarding the samples of another run (--overwrite)", parts)
            shutil.rmtree(parts)
    parts.mkdir(parents=True, exist_ok=True)
    if not manifest.exists():
        from nlosnet.io.atomic import atomic_path

        with atomic_path(manifest) as tmp:
            tmp.write_text(json.dumps(info))
    c = cfg["capture"]
    shape = (int(c["n_bins"]), int(c["n_points"]), int(c["n_points"]))
    todo = [i for i in mine if _read_part(parts / f"sample_{i:07d}.npz", shape) is None]
    if len(todo) < len(mine):
        log.info("%s: resuming, %d of %d samples already rendered", out,
                 len(mine) - len(todo), len(mine))
    _render_all(cfg, seed, split, todo, parts, workers, progress, len(mine))
    _assemble(out, parts, mine, cfg, info, shape)
    shutil.rmtree(parts, ignore_errors=True)
    return out


def _render_all(cfg, seed, split, todo, parts, workers, progress, total):
    from tqdm import tqdm

    bar = tqdm(total=total, initial=total - len(todo), unit="capture", file=sys.stderr,
               disable=not progress, desc="data-gen", dynamic_ncols=True)
    t0, done = time.perf_counter(), 0

    def tick():
        nonlocal done
        done += 1
        bar.update(1)
        bar.set_postfix_str(f"{60 * done / max(time.perf_counter() - t0, 1e-9):.0f}/min")

    try:
        if workers <= 1 or len(todo) <= 1:
            for i in todo:
                _worker((cfg, seed, split, i, parts, 0))
                tick()
        else:
            import multiprocessing as mp

            threads = max(1, (os.cpu_count() or 1) // workers)
            ctx = mp.get_context("spawn")
            with ctx.Pool(workers) as pool:
                args = [(cfg, seed, split, i, parts, threads) for i in todo]
                for _ in pool.imap_unordered(_worker, args):
                    tick()
    finally:
        bar.close()


def _versions() -> dict:
    try:
        from data_gen.render import versions

        return versions()
    except Exception:  # noqa: BLE001
        return {}


def _assemble(out: Path, parts: Path, indices, cfg, info, shape, block: int = 64) -> None:
    """Write the parts of ``indices`` into ``out`` a block at a time (bounded memory: a split
    of 6000 scenes is 12 GB of transients in float32)."""
    from data_gen.render import wall_points
    from nlosnet.capture import Capture
    from nlosnet.io.nlosnet_h5 import DatasetWriter

    c, vol = cfg["capture"], cfg["volume"]
    hw = float(vol["half_width"])
    laser = None
    if c["kind"] == "single_laser":
        laser = np.array([[[*map(float, c["laser_spot"]), 0.0]]])
    template = Capture(
        transient=np.zeros(shape, np.float32), kind=c["kind"],
        sensor_grid_xyz=wall_points(c), laser_grid_xyz=laser, delta_t=float(c["delta_t"]),
        t_start=float(c["t_start"]), sensor_xyz=np.asarray(c["device"], float),
        laser_xyz=np.asarray(c["device"], float),
        volume_bounds=np.array([[-hw, -hw, vol["z_min"]], [hw, hw, vol["z_max"]]]))
    indices = list(indices)
    small = {k: [] for k in ("spec", "noise", "render_s", "render_seed")}
    with DatasetWriter(out, template, len(indices)) as w:
        for b0 in range(0, len(indices), block):
            data = {k: [] for k in PART_KEYS}
            for i in indices[b0:b0 + block]:
                p = _read_part(parts / f"sample_{i:07d}.npz", shape)
                if p is None:
                    raise RuntimeError(f"{parts}: sample {i} missing after rendering")
                for k in PART_KEYS:
                    data[k].append(p[k])
            for k in small:
                small[k] += data[k]
            w.append(np.stack(data["transient"]), np.stack(data["depth"]),
                     np.stack(data["mask"]), np.stack(data["albedo"]),
                     transient_clean=np.stack(data["transient_clean"]),
                     index=np.asarray(indices[b0:b0 + block], dtype=np.int64))
        meta = {**info, "config": cfg, "renderer": _versions(),
                "noise_model": "counts ~ Poisson(s (tau * jitter) + b), docs/concepts.md",
                "noise": [json.loads(str(s)) for s in small["noise"]],
                "laser_falloff_divided_out": c["kind"] == "confocal",
                "held_out_families": (cfg["scenes"]["held_out"] if info["split"] != "test"
                                      else []),
                "render_s_mean": float(np.mean([float(x) for x in small["render_s"]]))}
        w.finish(seeds=[int(x) for x in small["render_seed"]],
                 scene_specs=[json.loads(str(s)) for s in small["spec"]], metadata=meta)
    log.info("%s: %d samples written", out, len(indices))


def merge(inputs, out, block: int = 64, overwrite: bool = False) -> Path:
    """Join shard files of one run into a dataset with every index exactly once.

    The shards' small fields are read first and checked (one run, each index once, none
    missing); the transients and maps are then copied a block of output samples at a time,
    so memory is bounded by a block, not by the dataset. ``out`` may not be one of the
    shards, and an ``out`` that holds another run's dataset is refused unless
    ``overwrite``.
    """
    import h5py

    from nlosnet.io.nlosnet_h5 import DatasetFile, DatasetWriter
    from nlosnet.io.outputs import check_paths

    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise ConfigError("no shard files given", field="inputs")
    out = Path(out)
    check_paths({"OUT": out}, {f"shard {i}": p for i, p in enumerate(inputs)})
    big = ("transient", "depth", "mask", "albedo", "transient_clean")
    metas, idx, seeds, specs, template = [], [], [], [], None
    for p in inputs:
        with DatasetFile(p) as ds:
            metas.append(ds.metadata)
            if template is None:
                template = ds.capture(0)
        with h5py.File(p, "r") as h5:
            for k in (*big, "index", "seed"):
                if k not in h5:
                    raise ConfigError(f"{p}: missing dataset {k!r}: not a data-gen shard",
                                      field=k)
            idx.append(h5["index"][()])
            seeds.append(h5["seed"][()])
            specs += [json.loads(s) for s in h5["scene_spec"].asstr()[()]]
    rid = {m.get("run_id") for m in metas}
    if len(rid) != 1 or None in rid:
        raise ConfigError(f"shards come from different runs: {sorted(map(str, rid))}",
                          field="run_id")
    n = metas[0]["n"]
    if out.exists():
        old, what = _existing_run(out)
        same = old is not None and old.get("run_id") in rid and old.get("shard") == [0, 1]
        if not same and not overwrite:
            raise _refusal("OUT", out, what)
    src = np.concatenate([np.stack([np.full(len(x), f), np.arange(len(x))], 1)
                          for f, x in enumerate(idx)])  # (file, row) of each shard sample
    idx = np.concatenate(idx)
    uniq, counts = np.unique(idx, return_counts=True)
    if (counts > 1).any():
        raise ConfigError(f"indices {uniq[counts > 1][:8].tolist()} appear in more than one "
                          f"shard", field="index")
    missing = sorted(set(range(n)) - set(uniq.tolist()))
    if missing:
        raise ConfigError(f"{len(missing)} of {n} samples missing (e.g. {missing[:8]}); "
                          f"render the remaining shards", field="index")
    order = np.argsort(idx)
    noise = sum((m["noise"] for m in metas), [])
    meta = {**metas[0], "shard": [0, 1], "merged_from": [str(p.name) for p in inputs],
            "noise": [noise[i] for i in order]}
    with contextlib.ExitStack() as files, DatasetWriter(out, template, len(order)) as w:
        h5s = [files.enter_context(h5py.File(p, "r")) for p in inputs]
        for b0 in range(0, len(order), block):
            rows = src[order[b0:b0 + block]]
            blk = {k: np.stack([h5s[f][k][r] for f, r in rows]) for k in big}
            w.append(blk["transient"], blk["depth"], blk["mask"], blk["albedo"],
                     transient_clean=blk["transient_clean"],
                     index=idx[order[b0:b0 + block]].astype(np.int64))
        w.finish(seeds=np.concatenate(seeds)[order].tolist(),
                 scene_specs=[specs[i] for i in order], metadata=meta)
    return Path(out)
