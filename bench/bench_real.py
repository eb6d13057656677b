"""The real captures, which have no ground truth: every method's consistency with its own
measurement, mask size and time, the shipped model beside the classical methods.

Run::

    .venv/bin/python bench/bench_real.py [--data ../shared/data/real] [--methods lct fk ...]

For each capture (``*.mat``, ``*.h5`` in ``--data``): each classical method through
``nlosnet reconstruct``'s defaults (direct light gated, depth range from the signal) and
each model through ``nlosnet infer``'s fitting (rescaled into its frame). Consistency
(:func:`eval.consistency.consistency`) is the normalised correlation between the gated
measurement and the transient the maps predict under the forward model: 1 is a perfect
prediction up to a gain and an offset. Shape: the capture's check of
:mod:`eval.real_checks` on the albedo (the exit sign reads upright left to right, S and U
are two letters, the outdoor S is an S). With ``--lct-bins K ...`` also the LCT of each
capture with every ``K`` of its bins summed, beside the bin width each model is given: what
the physics shows of a capture at a model's time resolution.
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
    ap.add_argument("--methods", nargs="*", default=list(registry.names(iterative=False)),
                    help="classical methods (default: every non-iterative one; none: models only)")
    ap.add_argument("--model", action="append", default=[],
                    help="an exported .onnx, or a checkpoint (.pt) run in torch, "
                         "PATH@KEY=VALUE[,KEY=VALUE] with these inference settings instead "
                         "of its own (e.g. runs/x/best.pt@views=4,refine=0.04); repeat "
                         "(default: the shipped default's .onnx)")
    ap.add_argument("--lct-bins", type=int, nargs="*", default=[], metavar="K",
                    help="also run the LCT on each capture with every K of its bins summed "
                         "(K = 1: its own bins), and print what it reads at each bin width "
                         "beside the bin width each model is given")
    ap.add_argument("--figure", help="also draw every capture's albedo and depth, the first "
                    "model beside the LCT and f-k, into this PNG (docs/img/real_captures.png)")
    args = ap.parse_args()
    from eval.consistency import consistency
    from nlosnet import zoo
    from nlosnet.infer import infer_capture
    from nlosnet.io import read_capture
    from nlosnet.reconstruct import quiet_log, reconstruct_capture

    files = sorted(p for p in Path(args.data).glob("*") if p.suffix in (".mat", ".h5"))
    if not files:
        print(f"no captures in {args.data}", file=sys.stderr)
        return 1
    models = [load_model(p) for p in (args.model or [str(zoo.ZOO / f"{zoo.DEFAULT}.onnx")])]
    shown: dict[str, list] = {}  # capture -> [(label, reconstruction)] for the figure
    print("| capture | method | consistency | shape check | mask pixels | time s |")
    print("|---|---|---|---|---|---|")
    bins = ["| capture | bins summed | bin width mm | LCT consistency | LCT shape check |",
            "|---|---|---|---|---|"]
    for f in files:
        cap = read_capture(f)
        if args.lct_bins:
            bins += bin_widths(f, cap, args.lct_bins, models)
        for m in args.methods:
            with quiet_log():
                r = reconstruct_capture(cap, m)
            print(f"| {f.name} | {m} | {consistency(cap, r):.3f} | {shape_check(f, r)} | "
                  f"{int(r.mask.sum())}/{r.mask.size} | {r.runtime_s:.3f} |", flush=True)
            if m in ("lct", "fk"):
                shown.setdefault(f.stem, []).append((m, r))
        for j, (label, model) in enumerate(models):
            r = infer_capture(cap, model)
            if j == 0:
                shown.setdefault(f.stem, []).insert(0, (Path(model.name).stem, r))
            print(f"| {f.name} | {label} | {consistency(cap, r):.3f} | {shape_check(f, r)} | "
                  f"{int(r.mask.sum())}/{r.mask.size} | {r.runtime_s:.4f} |", flush=True)
    if args.lct_bins:
        print("\n".join(bins))
    if args.figure:
        print(f"figure: {figure(shown, args.figure)}", file=sys.stderr)
    return 0


def shape_check(f: Path, r) -> str:
    """``pass`` / ``fail``: the capture's check of :mod:`eval.real_checks` on ``r``'s albedo
    (``-``: a capture without one)."""
    from eval import real_checks

    if f.stem not in real_checks.CHECKS:
        return "-"
    return "pass" if real_checks.check(f.stem, r.albedo) else "fail"


def bin_widths(f: Path, cap, sums: list[int], models) -> list[str]:
    """What the LCT reads of capture ``cap`` (file ``f``) at coarser bins, as markdown table
    rows: for each ``K`` of ``sums``, the LCT (``nlosnet reconstruct``'s defaults, no
    further binning) of the capture with every ``K`` bins summed (:meth:`~nlosnet.capture.
    Capture.bin_time`), its consistency with the capture at its own bins and its shape
    check; then each model's bin width in the capture's own frame (its bin times the fit's
    depth scale: :func:`nlosnet.infer.fit_capture`), and that of its learned layers'
    sums where its sidecar states ``counts_binning``. A reconstruction given coarser bins
    than the width at which the LCT's check fails is unlikely to pass it
    (``docs/model_card.md``, "What it fails on")."""
    from eval.consistency import consistency
    from nlosnet.infer import fit_capture
    from nlosnet.reconstruct import quiet_log, reconstruct_capture

    rows = []
    for k in sums:
        # the trailing partial group cropped first (bin_time would warn of it)
        ck = cap if k == 1 else cap.crop_bins(0, cap.n_bins // k * k).bin_time(k)
        with quiet_log():
            r = reconstruct_capture(ck, "lct", max_bins=ck.n_bins)
        rows.append(f"| {f.name} | {k} | {1e3 * ck.delta_t:.1f} | "
                    f"{consistency(cap, r):.3f} | {shape_check(f, r)} |")
    for label, model in models:
        fit = fit_capture(cap, model.geometry, source=f)
        width = model.geometry.delta_t * fit.depth_scale
        opts = getattr(model, "sidecar", {}).get("config", {}).get("model", {}).get(
            "options", {})
        cb = opts.get("counts_binning", 1)
        sums_of = f", its learned layers {1e3 * width * cb:.1f}" if cb > 1 else ""
        rows.append(f"| {f.name} | {label}: its bins | {1e3 * width:.1f}{sums_of} | | |")
    return rows


def load_model(spec: str):
    """``(label, model)``: an :class:`~nlosnet.infer.OnnxModel` for a ``.onnx``, else a
    checkpoint in torch (:class:`~nlosnet.models.CheckpointModel`) with the settings of
    ``PATH@KEY=VALUE,...``; the label (what the table prints) is the file's name, with its
    folder and the settings given for a checkpoint."""
    if spec.endswith(".onnx"):
        from nlosnet.infer import OnnxModel

        model = OnnxModel(spec)
        return model.name, model
    from nlosnet.models import CheckpointModel, parse_model_spec

    try:
        path, options = parse_model_spec(spec)
    except ValueError as e:
        raise SystemExit(f"--model: {e}") from None
    model = CheckpointModel(path, options=options)
    return (f"{Path(path).parent.name}/{model.name}"
            + "".join(f" {k}={v}" for k, v in options.items())), model


def figure(shown: dict, path) -> Path:
    """One row per capture: albedo and depth (masked) of each reconstruction in ``shown``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from nlosnet.figures import save_figure

    rows = list(shown)
    cols = max(len(v) for v in shown.values())
    fig, ax = plt.subplots(len(rows), 2 * cols, figsize=(2.1 * 2 * cols, 2.3 * len(rows)),
                           squeeze=False)
    for i, name in enumerate(rows):
        for j, (label, r) in enumerate(shown[name]):
            a = np.asarray(r.albedo, float)
            ax[i, 2 * j].imshow(a / max(a.max(), 1e-12), origin="lower", cmap="gray",
                                vmin=0, vmax=1)
            ax[i, 2 * j].set_title(f"{label}: albedo", fontsize=8)
            d = np.where(r.mask, r.depth, np.nan)
            ax[i, 2 * j + 1].imshow(d, origin="lower", cmap="viridis")
            ax[i, 2 * j + 1].set_title(f"{label}: depth", fontsize=8)
        ax[i, 0].set_ylabel(name, fontsize=9)
    for a in ax.flat:
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    return save_figure(fig, path, dpi=80)


if __name__ == "__main__":
    sys.exit(main())
