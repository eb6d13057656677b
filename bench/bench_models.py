"""Learned models against the classical methods on a held-out test split.

Run::

    .venv/bin/python bench/bench_models.py --test data/test.h5 --model runs/unet/best.pt \\
        [--model runs/physics/best.pt ...] [--n 100] [--json out.json]

Noise levels: the clean rendered transient (noise-free), and the SPAD model of
docs/concepts.md at 1e4, 1e3 and 1e2 photons per scan point (jitter 60 ps, no background) and
at 1e3 photons with a uniform background as large as the signal (``bg 1``), re-noised from
the clean transient with a fixed seed (``--levels`` picks a subset). Every classical method
runs through ``nlosnet.reconstruct.reconstruct_capture`` with no options (its default mask
threshold); models run on the same transients. Metrics on the ground-truth mask, pooled over
samples: depth RMSE and MAE (mm); mask IoU; albedo PSNR (dB) after one least-squares scale
per sample over the mask (classical albedo is relative; the same fit is applied to the
models); time per capture (s). With models and classical methods, a second table gives each
model's depth RMSE over the best classical method's at each level, and a third splits the
depth RMSE between the scenes with an object of a family held out of training (digits,
meshes) and the others. A model trained at another geometry than the test set's (a 32 x 32
model on a 64 x 64 set) is served as ``nlosnet infer`` serves it (its fitting steps; the
maps repeated back to the set's grid), its time including the fitting.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from baselines import registry

LEVELS = {"noise-free": (None, 0.0), "1e4 photons": (1e4, 0.0), "1e3 photons": (1e3, 0.0),
          "1e2 photons": (1e2, 0.0), "1e3 + bg 1": (1e3, 1.0)}
CLASSICAL = registry.names(iterative=False)


class Acc:
    def __init__(self, held=None):
        self.sq = self.ab = self.n = self.inter = self.union = 0.0
        self.psnr, self.times, self.per_sample, self.bias = [], [], [], []
        self.held = held  # per sample: True where a held-out family is in the scene

    def add(self, depth, albedo, mask, gt_d, gt_a, gt_m, seconds):
        m = gt_m.astype(bool)
        e = (depth - gt_d)[m]
        self.sq += float((e ** 2).sum())
        self.per_sample.append((float((e ** 2).sum()), int(m.sum())))
        self.bias.append(float(e.mean()) if m.any() else float("nan"))
        self.ab += float(np.abs(e).sum())
        self.n += int(m.sum())
        self.inter += float((mask & m).sum())
        self.union += float((mask | m).sum())
        a, g = albedo[m].astype(np.float64), gt_a[m].astype(np.float64)
        s = float((a * g).sum() / max((a * a).sum(), 1e-30))
        mse = float(np.mean((s * a - g) ** 2)) if m.any() else float("nan")
        self.psnr.append(10 * math.log10(1.0 / max(mse, 1e-12)))
        self.times.append(seconds)

    def row(self) -> dict:
        n = max(self.n, 1)
        return {"depth_rmse_mm": 1000 * math.sqrt(self.sq / n),
                "depth_mae_mm": 1000 * self.ab / n,
                "mask_iou": self.inter / max(self.union, 1.0),
                "albedo_psnr_db": float(np.mean(self.psnr)),
                "time_s": float(np.median(self.times)),
                **({} if self.held is None else {
                    "depth_rmse_held_mm": self._rmse(True),
                    "depth_rmse_seen_mm": self._rmse(False)})}

    def _rmse(self, held: bool):
        sel = [q for q, h in zip(self.per_sample, self.held, strict=False) if h == held]
        n = sum(q[1] for q in sel)
        return 1000 * math.sqrt(sum(q[0] for q in sel) / n) if n else None


def _cache_key(clean, gt_d, seed: int, level: str, method: str) -> str:
    """What a classical result depends on: the clean transients and ground truth, the seed,
    the level, the method and the source of ``baselines`` and ``nlosnet.reconstruct``."""
    import hashlib

    h = hashlib.sha256()
    for a in (clean, gt_d):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(f"{seed}|{level}|{method}".encode())
    root = Path(__file__).resolve().parents[1]
    for f in sorted((root / "baselines").glob("*.py")) + [root / "nlosnet" / "reconstruct.py"]:
        h.update(f.read_bytes())
    return h.hexdigest()[:32]


def model_spec(spec: str) -> tuple[str, dict]:
    """``--model``'s ``PATH@KEY=VALUE,...`` (:func:`nlosnet.models.parse_model_spec`), or
    exit with its error."""
    from nlosnet.models import parse_model_spec

    try:
        return parse_model_spec(spec)
    except ValueError as e:
        raise SystemExit(f"--model: {e}") from None


def noisy(clean: np.ndarray, level: tuple, delta_t: float, rng) -> np.ndarray:
    """The clean transient itself (``photons=None``) or SPAD counts."""
    from data_gen.noise import spad_counts

    photons, background = level
    if photons is None:
        return clean
    return spad_counts(clean, delta_t, photons=photons, background=background, rng=rng)[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--test", required=True, help="test-split dataset file")
    ap.add_argument("--model", action="append", default=[],
                    help="checkpoint (.pt); repeat. PATH@KEY=VALUE[,KEY=VALUE]: with these "
                         "inference settings instead of its own (e.g. "
                         "nlosnet/zoo/physics_confocal32.pt@refine=0: without its depth "
                         "refinement; nlosnet.models.INFERENCE_OPTIONS)")
    ap.add_argument("--n", type=int, default=100, help="test samples (default 100)")
    ap.add_argument("--methods", nargs="*", default=list(CLASSICAL))
    ap.add_argument("--levels", nargs="*", default=list(LEVELS), choices=list(LEVELS),
                    metavar="LEVEL", help=f"noise levels (default all: {', '.join(LEVELS)})")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the table as JSON")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace an existing --json file (refused otherwise)")
    ap.add_argument("--cache", help="a folder keeping each classical method's results per "
                    "noise level, keyed by the test data, samples, seed, level, method and "
                    "the baselines' source: a rerun with other models reuses them")
    args = ap.parse_args()
    if args.json and Path(args.json).exists() and not args.overwrite:
        ap.error(f"--json {args.json}: the file exists; refusing to replace it: pass "
                 "--overwrite, or choose another --json")
    import h5py
    import torch

    from nlosnet.infer import infer_capture
    from nlosnet.io.nlosnet_h5 import DatasetFile
    from nlosnet.models import CheckpointModel
    from nlosnet.reconstruct import reconstruct_capture

    torch.set_num_threads(2)
    with DatasetFile(args.test) as ds:
        tmpl = ds.capture(0)
        cfg_scenes = ds.metadata.get("config", {}).get("scenes", {})
        checkset = ds.metadata.get("checkset")  # the independent set: scenes by name
        set_geom = ds.metadata.get("geometry")
    held_fams = set(cfg_scenes.get("held_out", []))  # the families its config holds out
    with h5py.File(args.test, "r") as h5:
        n = min(args.n, h5["transient"].shape[0])
        clean = h5["transient_clean"][:n]
        gt_d, gt_m, gt_a = h5["depth"][:n], h5["mask"][:n], h5["albedo"][:n]
        specs = [json.loads(s) for s in h5["scene_spec"].asstr()[:n]]
    held = [any(o["shape"] in held_fams for o in s["objects"]) for s in specs]
    loaded = {}
    for spec in args.model:
        path, options = model_spec(spec)
        loaded[Path(path).parent.name + "/" + Path(spec).name] = CheckpointModel(path,
                                                                             options=options)
    models = {name: c.model for name, c in loaded.items()}
    # a model trained at another geometry (e.g. a 32 x 32 model on a 64 x 64 set) runs on
    # each capture as nlosnet infer fits it (block sums, rescaling) and its maps go back
    # to the set's grid
    served = {name: c for name, c in loaded.items() if c.geometry.to_dict() != set_geom}
    results, accs = {}, {}
    for level in args.levels:
        photons, background = LEVELS[level]
        rng = np.random.default_rng([args.seed, int(photons or 0), int(1000 * background)])
        taus = [noisy(clean[i], LEVELS[level], tmpl.delta_t, rng) for i in range(n)]
        for method in args.methods:
            acc = Acc(held)
            key = _cache_key(clean, gt_d, args.seed, level, method) if args.cache else None
            if key and (Path(args.cache) / f"{key}.json").exists():
                acc.__dict__.update(json.loads((Path(args.cache) / f"{key}.json").read_text()))
            else:
                for i in range(n):
                    cap = tmpl.replace(transient=taus[i])
                    r = reconstruct_capture(cap, method)
                    acc.add(r.depth, r.albedo, r.mask, gt_d[i], gt_a[i], gt_m[i],
                            r.runtime_s)
                if key:
                    Path(args.cache).mkdir(parents=True, exist_ok=True)
                    tmp = Path(args.cache) / f".{key}.tmp"
                    tmp.write_text(json.dumps(acc.__dict__))
                    tmp.replace(Path(args.cache) / f"{key}.json")
            results[(level, method)] = acc.row()
            accs[(level, method)] = acc
            print(f"  {level:12s} {method:14s} {results[(level, method)]}", file=sys.stderr,
                  flush=True)
        for name, model in models.items():
            acc = Acc(held)
            with torch.no_grad():
                for i in range(n):
                    if name in served:  # another geometry: as nlosnet infer serves it
                        r = infer_capture(tmpl.replace(transient=taus[i]), served[name])
                        acc.add(r.depth, r.albedo, r.mask, gt_d[i], gt_a[i], gt_m[i],
                                r.runtime_s)
                        continue
                    x = torch.as_tensor(taus[i])[None]
                    t0 = time.perf_counter()
                    p = model(x)[0].numpy()
                    dt = time.perf_counter() - t0
                    acc.add(p[0], p[1], p[2] > 0, gt_d[i], gt_a[i], gt_m[i], dt)
            results[(level, name)] = acc.row()
            accs[(level, name)] = acc
            print(f"  {level:12s} {name:14s} {results[(level, name)]}", file=sys.stderr,
                  flush=True)
    print(f"## Test split: {args.test}, {n} samples ({sum(held)} with held-out families)")
    print()
    print(f"| {'noise':12s} | {'method':22s} | {'depth RMSE mm':>13s} | {'MAE mm':>7s} | "
          f"{'mask IoU':>8s} | {'albedo PSNR':>11s} | {'time s':>7s} |")
    print("|" + "|".join("-" * (w + 2) for w in (12, 22, 13, 7, 8, 11, 7)) + "|")
    for (level, method), r in results.items():
        print(f"| {level:12s} | {method:22s} | {r['depth_rmse_mm']:13.1f} | "
              f"{r['depth_mae_mm']:7.1f} | {r['mask_iou']:8.3f} | {r['albedo_psnr_db']:11.1f} | "
              f"{r['time_s']:7.4f} |")
    if models and args.methods:
        print()
        print("## Each model against the best classical method per noise level")
        print()
        print(f"| {'noise':12s} | {'model':22s} | {'best classical':14s} | "
              f"{'RMSE ratio':>10s} | {'IoU (best cl.)':>14s} | {'PSNR (best cl.)':>15s} |")
        print("|" + "|".join("-" * (w + 2) for w in (12, 22, 14, 10, 14, 15)) + "|")
        for level in args.levels:
            cl = {m: results[(level, m)] for m in args.methods}
            best = min(cl, key=lambda m: cl[m]["depth_rmse_mm"])
            iou = max(r["mask_iou"] for r in cl.values())
            psnr = max(r["albedo_psnr_db"] for r in cl.values())
            for name in models:
                r = results[(level, name)]
                ratio = r["depth_rmse_mm"] / cl[best]["depth_rmse_mm"]
                print(f"| {level:12s} | {name:22s} | {best:14s} | {ratio:10.2f} | "
                      f"{r['mask_iou']:5.3f} ({iou:5.3f}) | {r['albedo_psnr_db']:5.1f} "
                      f"({psnr:5.1f})    |")
    print()
    print("## Depth RMSE (mm): scenes with a held-out family / the other scenes")
    print()
    print(f"| {'noise':12s} | {'method':22s} | {'held-out':>8s} | {'seen':>8s} |")
    print("|" + "|".join("-" * (w + 2) for w in (12, 22, 8, 8)) + "|")

    def mm(v):
        return f"{v:8.1f}" if v is not None else f"{'-':>8s}"

    for (level, method), r in results.items():
        print(f"| {level:12s} | {method:22s} | {mm(r['depth_rmse_held_mm'])} | "
              f"{mm(r['depth_rmse_seen_mm'])} |")
    scenes = None
    if checkset:
        scenes = [e["name"] for e in checkset[:n]]
        _scene_rows(scenes, args.levels[0], accs)  # scene by scene at the first level
        for level in args.levels:  # the bias on planes at every level
            _plane_bias(scenes, level, accs)
    if args.json:
        rows = [{"noise": k[0], "method": k[1], **v} for k, v in results.items()]
        if scenes:
            for r in rows:
                a = accs[(r["noise"], r["method"])]
                r["per_scene"] = {name: {"depth_rmse_mm": _scene_rmse(q),
                                         "bias_mm": 1000 * b}
                                  for name, q, b in zip(scenes, a.per_sample, a.bias,
                                                        strict=True)}
        from nlosnet.io.atomic import atomic_path

        with atomic_path(args.json) as tmp:  # a reader never sees half a file
            tmp.write_text(json.dumps(rows, indent=1))
    return 0


def _scene_rmse(q) -> float:
    return 1000 * math.sqrt(q[0] / q[1]) if q[1] else float("nan")


def _methods(level: str, accs: dict) -> tuple[list[str], int]:
    """The methods benched at ``level`` and the width of a column that fits their names."""
    methods = [m for (lv, m) in accs if lv == level]
    return methods, max(12, *(len(m) for m in methods))


def _scene_rows(scenes: list[str], level: str, accs: dict) -> None:
    """The check set scene by scene at one noise level: the depth RMSE (mm) of every
    method and their mean over scenes."""
    methods, w = _methods(level, accs)
    print()
    print(f"## Check set, scene by scene ({level}): depth RMSE mm")
    print()
    print("| scene | " + " | ".join(f"{m:>{w}s}" for m in methods) + " |")
    print("|---|" + "|".join("-" * (w + 2) for _ in methods) + "|")
    per = {m: [_scene_rmse(q) for q in accs[(level, m)].per_sample] for m in methods}
    for i, name in enumerate(scenes):
        print(f"| {name} | " + " | ".join(f"{per[m][i]:{w}.1f}" for m in methods) + " |")
    print("| **mean over scenes** | " + " | ".join(
        f"{float(np.nanmean(per[m])):{w}.1f}" for m in methods) + " |")


def _plane_bias(scenes: list[str], level: str, accs: dict) -> None:
    """The signed depth bias on the check set's fronto-parallel planes at one noise level
    (mean of estimate - truth on the true mask, mm; positive: too deep)."""
    planes = [i for i, name in enumerate(scenes) if name.startswith("plane_")
              and name[6:].replace(".", "", 1).isdigit()]
    if not planes:
        return
    methods, w = _methods(level, accs)
    print()
    print(f"## Check set: depth bias on fronto-parallel planes ({level}), mm "
          f"(estimate - truth; positive: too deep)")
    print()
    print("| plane | " + " | ".join(f"{m:>{w}s}" for m in methods) + " |")
    print("|---|" + "|".join("-" * (w + 2) for _ in methods) + "|")
    for i in planes:
        print(f"| {scenes[i]} | " + " | ".join(
            f"{1000 * accs[(level, m)].bias[i]:{w}.1f}" for m in methods) + " |")


if __name__ == "__main__":
    sys.exit(main())
