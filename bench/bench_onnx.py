"""onnxruntime against torch eager on the same input, batch 1 and batch 16.

Run::

    .venv/bin/python bench/bench_onnx.py                       # the shipped default model
    .venv/bin/python bench/bench_onnx.py --model unet_confocal32 --model runs/x/best.pt

Each ``--model`` is a shipped model's name (its ``nlosnet/zoo/NAME.onnx`` is used when it
exists) or a checkpoint (exported to a temporary folder first). Input: the built-in demo scene
rendered by the forward model at the model's own geometry (32 x 32 or 64 x 64 points) at 1e4
photons per scan point (Poisson counts), repeated to the batch. torch runs the model as
trained (``torch.no_grad``, FFT light-cone layers); onnxruntime runs the exported graph
(matrix-product light-cone layers) with ``--threads`` intra-op threads (torch gets the same
number). Rounds alternate between the two so that both see the same load;
the table gives the median time per call, per capture, and captures per second.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _capture(photons: float, geometry, seed: int = 0) -> np.ndarray:
    from nlosnet.default_scene import render_scene

    cap = render_scene(config=geometry, photons_per_point=photons)
    rng = np.random.default_rng(seed)
    return rng.poisson(np.clip(cap.transient, 0, None)).astype(np.float32)


def _resolve(spec: str, tmp: Path):
    from nlosnet import zoo
    from nlosnet.export import export_onnx

    if spec in zoo.available():
        pt, onnx_path = zoo.ZOO / f"{spec}.pt", zoo.ZOO / f"{spec}.onnx"
        if onnx_path.exists():
            return pt, onnx_path
    else:
        pt = Path(spec)
    onnx_path = tmp / f"{pt.parent.name}_{pt.stem}.onnx"
    export_onnx(pt, onnx_path)
    return pt, onnx_path


def _time(fn, reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def bench(specs, batches=(1, 16), threads: int = 2, rounds: int = 5, reps: int = 20,
          photons: float = 1e4) -> list[dict]:
    import torch

    from nlosnet.infer import OnnxModel
    from nlosnet.models import load_checkpoint

    torch.set_num_threads(threads)
    rows = []
    with tempfile.TemporaryDirectory() as td:
        for spec in specs:
            pt, onnx_path = _resolve(spec, Path(td))
            model = load_checkpoint(pt)
            x1 = _capture(photons, model.geometry)  # the scene at the model's own geometry
            sess = OnnxModel(onnx_path, threads=threads)
            for b in batches:
                xb = np.repeat(x1[None], b, 0)
                xt = torch.from_numpy(xb)
                n = max(3, reps // b)

                def run_torch(xt=xt, model=model):
                    with torch.no_grad():
                        model(xt)

                def run_ort(xb=xb, sess=sess):
                    sess.run(xb)

                run_torch()
                run_ort()
                t_torch, t_ort = [], []
                for _ in range(rounds):
                    t_torch += _time(run_torch, n)
                    t_ort += _time(run_ort, n)
                for name, ts in (("torch eager", t_torch), ("onnxruntime", t_ort)):
                    med = statistics.median(ts)
                    rows.append({"model": str(spec), "runtime": name, "batch": b,
                                 "ms_per_call": 1e3 * med, "ms_per_capture": 1e3 * med / b,
                                 "captures_per_s": b / med, "calls": len(ts)})
    return rows


def table(rows) -> str:
    lines = ["| model | runtime | batch | ms / call | ms / capture | captures / s |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['model']} | {r['runtime']} | {r['batch']} | "
                     f"{r['ms_per_call']:.2f} | {r['ms_per_capture']:.2f} | "
                     f"{r['captures_per_s']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from nlosnet import zoo

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", action="append", help="shipped model name or checkpoint "
                                                    "(repeatable; default: the shipped "
                                                    "default model)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--reps", type=int, default=20, help="calls per round at batch 1")
    p.add_argument("--batch", type=int, action="append", help="batch sizes (default 1, 16)")
    args = p.parse_args(argv)
    rows = bench(args.model or [zoo.DEFAULT], tuple(args.batch or (1, 16)), args.threads,
                 args.rounds, args.reps)
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
