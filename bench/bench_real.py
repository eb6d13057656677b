"""The real captures, which have no ground truth: every method's consistency with its own
measurement, mask size and time, the shipped model beside the classical methods.

Run::

    .venv/bin/python bench/bench_real.py [--data ../shared/data/real] [--methods lct fk ...]

For each capture (``*.mat``, ``*.h5`` in ``--data``): each classical method through
``nlosnet reconstruct``'s defaults (direct light gated, depth range from the signal) and
each model through ``nlosnet infer``'s fitting (rescaled into its frame). Consistency
(:func:`eval.consistency.consistency`) is the normalised correlation between the gated
measurement and the transient the maps predict under the forward model: 1 is a perfect
prediction up to a gain and an offset.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from baselines import registry

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "real"))
    ap.add_argument("--methods", nargs="+", default=list(registry.names(iterative=False)))
    ap.add_argument("--model", action="append", default=[],
                    help="an exported .onnx (default: the shipped default)")
    args = ap.parse_args()
    from eval.consistency import consistency
    from nlosnet import zoo
    from nlosnet.infer import OnnxModel, infer_capture
    from nlosnet.io import read_capture
    from nlosnet.reconstruct import quiet_log, reconstruct_capture

    files = sorted(p for p in Path(args.data).glob("*") if p.suffix in (".mat", ".h5"))
    if not files:
        print(f"no captures in {args.data}", file=sys.stderr)
        return 1
    models = [OnnxModel(p) for p in (args.model or [zoo.ZOO / f"{zoo.DEFAULT}.onnx"])]
    print("| capture | method | consistency | mask pixels | time s |")
    print("|---|---|---|---|---|")
    for f in files:
        cap = read_capture(f)
        for m in args.methods:
            with quiet_log():
                r = reconstruct_capture(cap, m)
            c = consistency(cap, r)
            print(f"| {f.name} | {m} | {c:.3f} | {int(r.mask.sum())}/{r.mask.size} | "
                  f"{r.runtime_s:.3f} |", flush=True)
        for model in models:
            r = infer_capture(cap, model)
            print(f"| {f.name} | {model.name} | {consistency(cap, r):.3f} | "
                  f"{int(r.mask.sum())}/{r.mask.size} | {r.runtime_s:.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
