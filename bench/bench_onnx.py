"""onnxruntime against torch eager on the same input, batch 1 and batch 16.

Run::

    .venv/bin/python bench/bench_onnx.py                       # the shipped default model
    .venv/bin/python bench/bench_onnx.py --model unet_confocal32 --model runs/x/best.pt
    .venv/bin/python bench/bench_onnx.py --onnx-only --batch 1 --model old.onnx \
        --model physics_confocal64                              # two files side by side

Each ``--model`` is a shipped model's name (its ``nlosnet/zoo/NAME.onnx`` is used when it
exists), a checkpoint (exported to a temporary folder first) or an exported ``.onnx`` file
(with its sidecar; onnxruntime only); a name or checkpoint may carry inference settings,
``NAME@KEY=VALUE[,KEY=VALUE]`` as in ``bench/bench_models.py`` (exported with them), so
that what a setting saves is timed beside the model as shipped, e.g. ``--model
physics_confocal32@refine_band=1 --model physics_confocal32``. Input: the built-in demo scene
rendered by the forward model at the model's own geometry (32 x 32 or 64 x 64 points) at 1e4
photons per scan point (Poisson counts), repeated to the batch. torch runs the model as
trained (``torch.no_grad``, FFT light-cone layers); onnxruntime runs the exported graph
(matrix-product light-cone layers) with ``--threads`` intra-op threads (torch gets the same
number). Rounds go through every model and runtime in turn so that all see the same load;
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


def _resolve(spec: str, tmp: Path, index: int = 0):
    """``(checkpoint or None, .onnx)`` for a shipped name, a checkpoint (exported first) or
    an exported ``.onnx`` file (run as it is, in onnxruntime only). ``NAME@KEY=VALUE,...``
    or ``PATH@...``: the shipped model or checkpoint with these inference settings in place
    of its own (:func:`nlosnet.models.parse_model_spec`; the checkpoint rewritten into
    ``tmp`` and exported), so that a setting's cost is timed beside the model as shipped,
    e.g. ``physics_confocal32@refine_band=1`` against ``physics_confocal32``."""
    import torch

    from nlosnet import zoo
    from nlosnet.export import export_onnx
    from nlosnet.models import parse_model_spec
    from train.ship import config_with_options

    try:
        name, options = parse_model_spec(spec) if "@" in spec else (spec, {})
    except ValueError as e:
        raise SystemExit(f"--model: {e}") from None
    if name.endswith(".onnx"):
        if options:
            raise SystemExit(f"--model {spec}: settings need a checkpoint or a shipped name, "
                             f"not an exported .onnx")
        return None, Path(name)
    if name in zoo.available():
        pt, onnx_path = zoo.ZOO / f"{name}.pt", zoo.ZOO / f"{name}.onnx"
        if onnx_path.exists() and not options:
            return pt, onnx_path
    else:
        pt = Path(name)
    stem = f"{index}_{pt.parent.name}_{pt.stem}"
    if options:  # the checkpoint with these settings (the weights as they are), each
        # checked as train.ship checks them
        ck = torch.load(pt, weights_only=True, map_location="cpu")
        try:
            config = config_with_options(ck, pt, **options)
        except ValueError as e:
            raise SystemExit(f"--model {spec}: {e}") from None
        pt = tmp / f"{stem}.pt"
        torch.save({**ck, "config": config}, pt)
    onnx_path = tmp / f"{stem}.onnx"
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
          photons: float = 1e4, onnx_only: bool = False) -> list[dict]:
    """Time every model at every batch size; within a batch size the rounds go through
    every (model, runtime) in turn, so that all see the same load (this machine's speed
    drifts within minutes). ``onnx_only``: no torch runs."""
    import torch

    from nlosnet.infer import OnnxModel
    from nlosnet.models import load_checkpoint

    torch.set_num_threads(threads)
    rows = []
    with tempfile.TemporaryDirectory() as td:
        entries = []
        for i, spec in enumerate(specs):
            pt, onnx_path = _resolve(spec, Path(td), i)
            sess = OnnxModel(onnx_path, threads=threads)
            model = None if pt is None or onnx_only else load_checkpoint(pt)
            x1 = _capture(photons, sess.geometry)  # the scene at the model's own geometry
            entries.append((str(spec), model, sess, x1))
        for b in batches:
            n = max(3, reps // b)
            runs = []  # (position, model, runtime, fn): a model named twice keeps two rows
            for i, (spec, model, sess, x1) in enumerate(entries):
                xb = np.repeat(x1[None], b, 0)
                if model is not None:
                    xt = torch.from_numpy(xb)

                    def run_torch(xt=xt, model=model):
                        with torch.no_grad():
                            model(xt)
                    runs.append((i, spec, "torch eager", run_torch))

                def run_ort(xb=xb, sess=sess):
                    sess.run(xb)
                runs.append((i, spec, "onnxruntime", run_ort))
            times = {(i, spec, name): [] for i, spec, name, _ in runs}
            for *_, fn in runs:
                fn()  # warm-up
            for _ in range(rounds):
                for i, spec, name, fn in runs:
                    times[i, spec, name] += _time(fn, n)
            for (_, spec, name), ts in times.items():
                med = statistics.median(ts)
                rows.append({"model": spec, "runtime": name, "batch": b,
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
    p.add_argument("--model", action="append", help="shipped model name, checkpoint or "
                                                    "exported .onnx (onnxruntime only; "
                                                    "repeatable; default: the shipped "
                                                    "default model); NAME@KEY=VALUE,...: "
                                                    "with these inference settings")
    p.add_argument("--onnx-only", action="store_true", help="onnxruntime only, no torch")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--reps", type=int, default=20, help="calls per round at batch 1")
    p.add_argument("--batch", type=int, action="append", help="batch sizes (default 1, 16)")
    args = p.parse_args(argv)
    rows = bench(args.model or [zoo.DEFAULT], tuple(args.batch or (1, 16)), args.threads,
                 args.rounds, args.reps, onnx_only=args.onnx_only)
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
