"""``nlosnet data-gen``, ``nlosnet data-merge`` and ``nlosnet simulate``.

Registered with the ``nlosnet`` command line through the ``nlosnet.commands`` entry point
(pyproject.toml), so that :mod:`nlosnet` never imports :mod:`data_gen`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _load_yaml(path):
    import yaml

    from data_gen.config import ConfigError

    p = Path(path)
    if not p.is_file():
        raise ConfigError("no such file", source=p)
    if p.stat().st_size > 1 << 20:
        raise ConfigError("config larger than 1 MiB", source=p)
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"not valid YAML ({str(exc).splitlines()[0]})", source=p) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError("expected a mapping at the top level", source=p)
    return data


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N, got {text!r}") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"expected 0 <= I < N, got {text!r}")
    return i, n


def cmd_data_gen(args) -> int:
    from data_gen.dataset import generate

    cfg = _load_yaml(args.config) if args.config else None
    out = generate(cfg, args.n, args.out, seed=args.seed, split=args.split, shard=args.shard,
                   workers=args.workers, progress=not args.no_progress, source=args.config,
                   overwrite=args.overwrite)
    print(f"data-gen: {out} ({args.split}, seed {args.seed}, shard {args.shard[0]}/"
          f"{args.shard[1]})")
    return 0


def cmd_data_merge(args) -> int:
    from data_gen.dataset import merge

    out = merge(args.shards, args.out, overwrite=args.overwrite)
    print(f"data-merge: {len(args.shards)} shards -> {out}")
    return 0


def cmd_simulate(args) -> int:
    import numpy as np

    from data_gen.config import check_scene
    from data_gen.noise import spad_counts
    from data_gen.render import render, to_capture
    from nlosnet.io import write_capture
    from nlosnet.io.outputs import check_paths, claim, run_record
    from nlosnet.io.recon import write_reconstruction

    out = Path(args.out)
    gt = out.with_name(out.stem + "_gt.h5")
    check_paths({"--out": out, "ground truth": gt}, {"SCENE": args.scene})
    spec = check_scene(_load_yaml(args.scene), source=args.scene)
    run = run_record("simulate", scene=spec, seed=args.seed, spp=args.spp,
                     photons=args.photons, background=args.background,
                     noise_seed=args.noise_seed)
    for label, path in (("--out", out), ("--out (its ground truth)", gt)):
        claim(path, run, overwrite=args.overwrite, label=label)
    res = render(spec, seed=args.seed, spp=args.spp)
    transient = res["transient"]
    note = {"noise": "none (clean)"}
    if args.photons is not None:
        transient, note = spad_counts(transient, float(spec["capture"]["delta_t"]),
                                      photons=args.photons, background=args.background,
                                      rng=np.random.default_rng(args.noise_seed))
        note["noise_seed"] = args.noise_seed
    cap = to_capture(res, transient)
    cap = cap.replace(metadata={**cap.metadata, **note, "run": run})
    import contextlib

    from nlosnet.io.atomic import atomic_path

    with contextlib.ExitStack() as stack:  # the capture and its ground truth, or neither
        tmp_gt = stack.enter_context(atomic_path(gt))
        tmp_out = stack.enter_context(atomic_path(out))
        write_capture(tmp_out, cap)
        write_reconstruction(tmp_gt, res["depth"], res["mask"], res["albedo"],
                             method="ground_truth", runtime_s=None,
                             metadata={"scene": json.loads(json.dumps(spec)), "run": run},
                             sensor_grid=cap.sensor_grid_xyz)
    print(f"simulate: {cap.kind} {cap.transient.shape} in {res['render_s']:.2f} s -> {out}; "
          f"ground truth -> {gt}")
    return 0


def cmd_checkset(args) -> int:
    from data_gen.checkset import SCENES, load_scenes, write_checkset
    from nlosnet.geometry import DEFAULT_GEOMETRY

    geometry = DEFAULT_GEOMETRY
    if args.model:
        from nlosnet import zoo
        from nlosnet.geometry import CaptureGeometry

        geometry = CaptureGeometry.from_dict(zoo.card(args.model)["geometry"])
    scenes = args.scenes or SCENES
    out = write_checkset(args.out, geometry, scenes=scenes, spp=args.spp, seed=args.seed,
                         progress=not args.no_progress, overwrite=args.overwrite)
    n = len(load_scenes(scenes))
    print(f"checkset: {n} scenes at {geometry.n_points}x{geometry.n_points}x"
          f"{geometry.n_bins} ({geometry.delta_t * 100:g} cm bins) -> {out}")
    return 0


def register(sub) -> None:
    """Add the data-gen, data-merge and simulate subcommands to ``nlosnet``'s parser."""
    p = sub.add_parser("data-gen", help="render a dataset split with Mitsuba + mitransient",
                       description="Render N random scenes (confocal or single-laser) with "
                                   "ground truth and SPAD noise into one dataset file. "
                                   "Resumes after being killed; --shard renders a subset.")
    p.add_argument("--config", help="dataset config YAML (default: the default "
                                    "configuration of docs/concepts.md)")
    p.add_argument("--n", type=int, required=True, help="number of samples")
    p.add_argument("--out", required=True, help="output dataset .h5")
    p.add_argument("--split", default="train", choices=("train", "val", "test"),
                   help="which split's scene draw (the test split adds the held-out "
                        "families; default train)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--workers", type=int, default=1, help="render processes (default 1)")
    p.add_argument("--shard", type=_shard, default=(0, 1), metavar="I/N",
                   help="render the samples i with i %% N == I (default 0/1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an --out that holds another run's dataset (an interrupted "
                        "run of the same command resumes without it)")
    p.set_defaults(func=cmd_data_gen)

    p = sub.add_parser("data-merge", help="merge data-gen shard files",
                       description="Join the shard files of one data-gen run into a dataset "
                                   "with every sample exactly once.")
    p.add_argument("out", help="output dataset .h5")
    p.add_argument("shards", nargs="+", help="shard files")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an OUT that holds another run's dataset")
    p.set_defaults(func=cmd_data_merge)

    p = sub.add_parser("simulate", help="render one scene spec to a capture file",
                       description="Render a scene spec (YAML) with Mitsuba + mitransient to "
                                   "a capture file, and its ground truth next to it "
                                   "(<out stem>_gt.h5).")
    p.add_argument("scene", help="scene spec YAML")
    p.add_argument("--out", required=True, help="output capture .h5")
    p.add_argument("--spp", type=int, help="samples per scan point (default: the spec's)")
    p.add_argument("--seed", type=int, default=0, help="render seed (default 0)")
    p.add_argument("--photons", type=float, help="apply SPAD noise with this photon budget "
                                                 "per scan point")
    p.add_argument("--background", type=float, default=0.0,
                   help="background as a fraction of the photon budget (with --photons)")
    p.add_argument("--noise-seed", type=int, default=0, help="seed of the SPAD noise "
                                                             "(default 0)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an --out (or its ground truth) of another run")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("checkset", help="render the independent check set of hand-placed "
                                        "scenes",
                       description="Render the hand-placed scenes of the independent check "
                                   "set (data_gen/checkset/scenes.yaml: planes at stated "
                                   "depths, tilted planes, steps, glyphs, solids, an occluder, "
                                   "a back wall) noise-free at a model's geometry, into a "
                                   "dataset file that bench/bench_models.py --test re-noises. "
                                   "For reporting, never for choosing between runs.")
    p.add_argument("--out", required=True, help="output dataset .h5")
    p.add_argument("--model", help="render at this shipped model's geometry (default: the "
                                   "default geometry)")
    p.add_argument("--scenes", help="scene list YAML (default: the package's check set)")
    p.add_argument("--spp", type=int, help="samples per scan point (default 1024)")
    p.add_argument("--seed", type=int, default=0, help="render seed of the first scene "
                                                       "(default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an --out of another run")
    p.set_defaults(func=cmd_checkset)
