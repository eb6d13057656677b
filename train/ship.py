"""Ship a trained model with the package: ``python -m train.ship RUN --name NAME``.

Writes ``nlosnet/zoo/NAME.pt`` (the best checkpoint's weights, config and geometry; no
optimizer state; loadable with ``torch.load(..., weights_only=True)``) and ``NAME.json``
(family, geometry, the resolved config, the run's sidecar, its per-epoch metrics and how to
reproduce it). :func:`nlosnet.zoo.load` reads them back. With ``--onnx`` (the default model
ships this way) it also exports ``NAME.onnx`` + ``NAME.onnx.json``
(:func:`nlosnet.export.export_onnx`), which ``nlosnet infer`` and the demo run without torch.
``python -m train.ship --zoo NAME --refine 0.04 --onnx`` ships a shipped model again with
other inference settings (:func:`reship`), ``--as OTHER`` under another name (the same
weights served another way, e.g. ``--subscans 2`` for scans of twice its points per side).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import torch

from nlosnet.models import INFERENCE_OPTIONS
from nlosnet.models.refine import (
    check_band,
    check_climb,
    check_fallback,
    check_lateral,
    check_refine,
)
from nlosnet.models.subscans import check_subscans
from nlosnet.models.unet import VIEWS, check_views, check_window
from train.loop import _atomic_bytes, save_torch

ZOO = Path(__file__).resolve().parent.parent / "nlosnet" / "zoo"


# the inference settings of the physics family only, and how each is checked (the names are
# nlosnet.models.INFERENCE_OPTIONS; n: the scan's points per side)
PHYSICS_ONLY = ("albedo_in_mask", "refine", "refine_lateral", "refine_fallback", "refine_band",
                "subscans", "refine_climb")
_CHECKS = {"views": lambda v, n: check_views(v),
           "depth_window": lambda v, n: check_window(v, 1),  # the build checks slabs
           "albedo_in_mask": lambda v, n: bool(v),
           "refine": lambda v, n: check_refine(v),
           "refine_lateral": check_lateral,
           "refine_fallback": lambda v, n: check_fallback(v),
           "refine_band": lambda v, n: check_band(v),
           "subscans": lambda v, n: check_subscans(v),
           "refine_climb": lambda v, n: check_climb(v)}
assert set(_CHECKS) == set(INFERENCE_OPTIONS) and set(PHYSICS_ONLY) <= set(_CHECKS)


def config_with_options(ck: dict, source, **options) -> str:
    """The checkpoint's config (JSON) with the inference settings given (not None;
    :data:`nlosnet.models.INFERENCE_OPTIONS`) set in ``model.options``, each checked;
    ``source`` names the checkpoint in errors."""
    unknown = sorted(set(options) - set(_CHECKS))
    if unknown:
        raise ValueError(f"{unknown}: not inference settings ({', '.join(_CHECKS)})")
    given = {k: v for k, v in options.items() if v is not None}
    cfg = json.loads(ck["config"])
    opts = cfg["model"].setdefault("options", {})
    physics = [k for k in PHYSICS_ONLY if k in given]
    if physics and cfg["model"]["family"] != "physics":
        raise ValueError(f"{', '.join(physics)}: physics-family options; {source} is a "
                         f"{cfg['model']['family']} model")
    # the served scan's points (refine_lateral counts them): the trained scan's, times the
    # sub-scans per axis
    n_points = json.loads(ck["geometry"])["n_points"] * check_subscans(
        given.get("subscans", opts.get("subscans", 1)))
    for key, value in given.items():
        opts[key] = _CHECKS[key](value, n_points)
    return json.dumps(cfg)


def ship(run, name: str, reproduce: str, test_table: str | None = None,
         onnx: bool = False, **options) -> Path:
    """Ship a training run's best checkpoint as ``name``. ``options``: inference settings
    (:data:`nlosnet.models.INFERENCE_OPTIONS`, None: the run's own) set in the shipped
    config, the weights the run's, each chosen on validation: ``views`` (the maps averaged
    over that many symmetries of the scan), ``depth_window`` (the slabs of the local soft
    argmax; 0: the mean over all; :class:`~nlosnet.models.unet.MapsHead`), and for the
    physics family (:class:`~nlosnet.models.physics.LCTNet`) ``albedo_in_mask`` (the albedo
    multiplied by the mask's probability), ``refine`` (the depth moved to the LCT's peak
    within that many metres), ``refine_lateral`` (that LCT on means of so many points per
    side), ``refine_fallback`` (the whole profile searched where the window holds less than
    that share of a pixel's strongest return), ``refine_climb`` (that return taken past the
    window's end where the profile past its other end holds less than that share of it) and
    ``refine_band`` (the share of that LCT's frequencies along v kept). The card's
    ``config`` is the shipped one and ``trained.options`` the run's own."""
    run = Path(run)
    ck = torch.load(run / "best.pt", weights_only=True, map_location="cpu")
    slim = {k: ck[k] for k in ("model", "config", "geometry", "metrics")}
    slim["config"] = config_with_options(ck, run, **options)
    side = json.loads((run / "best.json").read_text())
    with open(run / "metrics.csv") as fh:
        curve = list(csv.DictReader(fh))
    card = {"name": name, "family": side["family"], "geometry": side["geometry"],
            "config": json.loads(slim["config"]), "trained": side, "curve": curve,
            "reproduce": reproduce, "test_table": test_table,
            "parameters": int(sum(v.numel() for v in ck["model"].values()))}
    return _write(name, slim, card, onnx)


def reship(name: str, test_table: str | None = None, onnx: bool = False,
           as_name: str | None = None, overwrite: bool = False, **options) -> Path:
    """A shipped model shipped again with other inference settings (``options``, as
    :func:`ship`, and ``subscans``: scans of that many times its points per side served as
    interleaved sub-scans): its weights, training record, curve and recipe unchanged, its
    config's options and (when given) its test table replaced. For settings chosen after the
    run's folder is gone (runs are regenerated, not kept). ``as_name``: shipped under that
    name instead (the card's ``served_from`` names the source, its ``geometry`` is the one
    served, its recipe gains the command), the source left as it is; a shipped model of
    that name is replaced only with ``overwrite``."""
    pt, card_path = ZOO / f"{name}.pt", ZOO / f"{name}.json"
    if not pt.exists() or not card_path.exists():
        raise FileNotFoundError(f"{pt}: no shipped model of that name (nlosnet/zoo)")
    renamed = bool(as_name) and as_name != name
    if renamed and (ZOO / f"{as_name}.pt").exists() and not overwrite:
        raise FileExistsError(f"{ZOO / as_name}.pt: a shipped model of that name exists; "
                              f"--overwrite replaces it")
    ck = torch.load(pt, weights_only=True, map_location="cpu")
    slim = dict(ck)
    slim["config"] = config_with_options(ck, pt, **options)
    card = json.loads(card_path.read_text())
    card["config"] = json.loads(slim["config"])
    if test_table is not None:
        card["test_table"] = test_table
    if renamed:
        from nlosnet.models import model_from_checkpoint

        given = " ".join([f"--{k.replace('_', '-')} {v}" for k, v in options.items()
                          if v is not None] + ["--onnx"] * onnx + ["--test-table TABLE.md"] *
                         (test_table is not None) + ["--overwrite"] * overwrite)
        card.update(name=as_name, served_from=name,
                    geometry=model_from_checkpoint(slim).geometry.to_dict(),
                    reproduce=f"{card.get('reproduce', '')}\npython -m train.ship --zoo "
                              f"{name} --as {as_name} {given}".strip())
        name = as_name
    return _write(name, slim, card, onnx)


def _write(name: str, slim: dict, card: dict, onnx: bool) -> Path:
    ZOO.mkdir(parents=True, exist_ok=True)
    save_torch(ZOO / f"{name}.pt", slim)
    _atomic_bytes(ZOO / f"{name}.json", json.dumps(card, indent=1).encode())
    _curve_figure(ZOO / f"{name}_curve.png", card["curve"], name)
    if onnx:
        from nlosnet.export import export_onnx

        export_onnx(ZOO / f"{name}.pt", ZOO / f"{name}.onnx", overwrite=True)  # ship replaces
    return ZOO / f"{name}.pt"


def _curve_figure(path: Path, curve: list[dict], name: str) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [int(r["epoch"]) for r in curve]
    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3))
    a.plot(ep, [float(r["train_loss"]) for r in curve], label="train")
    a.plot(ep, [float(r["val_loss"]) for r in curve], label="validation")
    a.set(xlabel="epoch", ylabel="loss", title=f"{name}: loss")
    a.legend()
    b.plot(ep, [1000 * float(r["val_depth_rmse_m"]) for r in curve], color="C2")
    b.set(xlabel="epoch", ylabel="depth RMSE on the mask (mm)", title="validation depth")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    _atomic_bytes(path, buf.getvalue())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("run", nargs="?", help="the training run's folder")
    src.add_argument("--zoo", metavar="NAME", help="ship the shipped model NAME again with "
                     "the inference settings given (its run's folder need not exist)")
    ap.add_argument("--name", help="the shipped name (required with RUN)")
    ap.add_argument("--as", dest="as_name", metavar="OTHER",
                    help="with --zoo: ship it under the name OTHER, the source unchanged")
    ap.add_argument("--overwrite", action="store_true",
                    help="with --as: replace a shipped model of the name OTHER")
    ap.add_argument("--reproduce", help="the commands that made the run (required with RUN)")
    ap.add_argument("--test-table", help="a file with the held-out table to embed")
    ap.add_argument("--onnx", action="store_true", help="also export NAME.onnx (+ .json)")
    ap.add_argument("--views", type=int, choices=VIEWS,
                    help="average the maps over this many symmetries of the scan at "
                         "inference (model.options.views; default: the run's)")
    ap.add_argument("--depth-window", type=int,
                    help="slabs either side of the most likely one in the depth's soft "
                         "argmax (model.options.depth_window; 0: all; default: the run's)")
    ap.add_argument("--albedo-in-mask", action=argparse.BooleanOptionalAction, default=None,
                    help="multiply the albedo by the mask's probability at inference, or "
                         "not (model.options.albedo_in_mask; physics family; default: the "
                         "run's)")
    ap.add_argument("--refine", type=float, metavar="M",
                    help="move each pixel's depth to the LCT's peak within M metres, "
                         "kept where the map is flat or the move short "
                         "(model.options.refine; 0: off; physics family)")
    ap.add_argument("--refine-lateral", type=int, metavar="R",
                    help="run that refinement's LCT on means of R x R scan points "
                         "(model.options.refine_lateral; 1: every point; physics family)")
    ap.add_argument("--refine-fallback", type=float, metavar="A",
                    help="search a pixel's whole LCT profile where the refinement's window "
                         "holds less than A of its strongest return (model.options."
                         "refine_fallback; 0: never; physics family)")
    ap.add_argument("--refine-climb", type=float, metavar="C",
                    help="take a pixel's strongest LCT return past the refinement's window "
                         "where the window's best cell is at its end on that return's rising "
                         "flank and the profile past the other end holds less than C of it "
                         "(model.options.refine_climb; 0: never; physics family)")
    ap.add_argument("--subscans", type=int, metavar="S",
                    help="serve a scan of S times the trained points per side as S x S "
                         "interleaved sub-scans in one run, refined once on the dense scan "
                         "(model.options.subscans; 1: off; physics family)")
    ap.add_argument("--refine-band", type=float, metavar="B",
                    help="keep the share B of that LCT's frequencies along its squared-"
                         "distance axis (model.options.refine_band; 1: all; about B times "
                         "its cost; physics family)")
    args = ap.parse_args()
    table = Path(args.test_table).read_text() if args.test_table else None
    opts = {k: getattr(args, k) for k in INFERENCE_OPTIONS}  # one flag per setting
    if args.zoo:
        if args.name or args.reproduce:
            ap.error("--name and --reproduce are a run's: --zoo keeps the shipped model's")
        print(reship(args.zoo, table, onnx=args.onnx, as_name=args.as_name,
                     overwrite=args.overwrite, **opts))
        return 0
    if args.as_name or args.overwrite:
        ap.error("--as and --overwrite are for a shipped model shipped again (--zoo); RUN "
                 "takes --name")
    if not args.name or not args.reproduce:
        ap.error("RUN needs --name and --reproduce")
    print(ship(args.run, args.name, args.reproduce, table, onnx=args.onnx, **opts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
