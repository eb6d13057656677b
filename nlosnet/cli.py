"""The ``nlosnet`` command line.

Errors in the user's input (a bad file, a missing field, a wrong shape) are printed as one
line naming the file and the field, and the command exits with status 2; ``--debug`` shows the
traceback instead. Logs go to stderr through :mod:`logging` (``-v`` for more, ``-q`` for less);
``--debug``, ``-v`` and ``-q`` are taken before or after the subcommand. Every command checks
its outputs before it works (:mod:`nlosnet.io.outputs`): none may be one of its inputs or
hold another run's results (``--overwrite`` replaces those). ``SIGTERM`` is turned into an
exception so that a killed command removes its temporary files; a closed output pipe
(``nlosnet info X | head -1``) ends the command quietly.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from nlosnet._version import __version__
from nlosnet.errors import NlosError

log = logging.getLogger("nlosnet")

EXIT_USAGE = 2
EXIT_SIGPIPE = 128 + signal.SIGPIPE  # what a shell reports for a tool killed by a closed pipe
EXIT_SIGTERM = 128 + signal.SIGTERM


class Terminated(BaseException):
    """``SIGTERM`` as an exception, so that ``finally`` blocks and temporary files clean up."""


def _on_sigterm(signum, frame):  # pragma: no cover - exercised in a subprocess test
    raise Terminated()


# ---------------------------------------------------------------------- commands
def _fmt_range(lo: float, hi: float, unit: str = "m") -> str:
    return f"[{lo:.4g}, {hi:.4g}] {unit}"


def format_summary(path: str, fmt: str, s: dict) -> str:
    """Human-readable text of :meth:`Capture.summary`."""
    ext = s["wall_extent_m"]
    lines = [
        f"file:          {path}",
        f"format:        {fmt}",
        f"kind:          {s['kind']}",
        f"shape:         {tuple(s['shape'])}  ({s['dtype']})",
        f"bin width:     {s['delta_t_m'] * 1e3:.4g} mm of path ({s['delta_t_ps']:.4g} ps)",
        f"time window:   {_fmt_range(*s['time_window_m'])} of path, {s['n_bins']} bins",
    ]
    if "depth_window_m" in s:
        lines.append(f"depth window:  {_fmt_range(*s['depth_window_m'])} (confocal, path / 2)")
    lines += [
        f"wall extent:   x {_fmt_range(*ext['x'])}, y {_fmt_range(*ext['y'])}, "
        f"z {_fmt_range(*ext['z'])}",
        f"total counts:  {s['total_counts']:.6g}",
    ]
    if s.get("volume_bounds_m") is not None:
        lo, hi = s["volume_bounds_m"]
        lines.append("hidden volume: " + ", ".join(
            f"{a} {_fmt_range(lo[i], hi[i])}" for i, a in enumerate("xyz")))
    return "\n".join(lines)


def cmd_info(args) -> int:
    from nlosnet.io import DatasetFile, detect_format, read_capture
    from nlosnet.io.recon import is_reconstruction

    if is_reconstruction(args.file):
        return _info_reconstruction(args)
    if args.png:
        raise NlosError(f"--png draws reconstruction files; {args.file} is a capture (use "
                        f"nlosnet reconstruct CAPTURE --out R.h5 --png)")
    fmt = detect_format(args.file)
    if fmt == "nlosnet-dataset":
        with DatasetFile(args.file) as ds:
            index = ds.check_index(args.index if args.index is not None else 0)
            summary = ds.summary()
            cap = ds.capture(index)
        if args.json:
            print(json.dumps({"file": str(args.file), "format": fmt, "dataset": summary,
                              "sample": cap.summary()}, indent=2))
        else:
            print(f"dataset:       {summary['n_samples']} samples, fields "
                  f"{', '.join(summary['fields'])}")
            print(format_summary(args.file, fmt, cap.summary()) + f"\n(sample {index})")
        return 0
    cap = read_capture(args.file, index=args.index)
    summary = cap.summary()
    if args.json:
        print(json.dumps({"file": str(args.file), "format": fmt, **summary,
                          "layout": cap.metadata.get("layout")}, indent=2))
    else:
        print(format_summary(args.file, fmt, summary))
        layout = cap.metadata.get("layout")
        if layout:
            print(f"on load:       {json.dumps(layout)}")
    return 0


def _info_reconstruction(args) -> int:
    """``nlosnet info`` of a reconstruction file: its maps in numbers, and with ``--png`` the
    figure ``reconstruct --png`` draws (front, top and depth views from the stored volume;
    the three maps when it stores none)."""
    from nlosnet.io.outputs import check_paths, claim, run_record
    from nlosnet.io.recon import read_reconstruction, summarise_reconstruction

    if args.index not in (None, 0):
        raise NlosError(f"{args.file}: a reconstruction file holds one result; --index "
                        f"applies to dataset files only")
    png = Path(args.file).with_suffix(".png") if args.png else None
    if png:
        check_paths({"--png": png}, {"file": args.file})
        run = run_record("info --png", file=str(Path(args.file).resolve()))
        claim(png, run, overwrite=args.overwrite, label="--png")
    rec = read_reconstruction(args.file)
    s = summarise_reconstruction(rec)
    if args.json:
        print(json.dumps({"file": str(args.file), "format": "nlosnet-reconstruction", **s},
                         indent=2))
    else:
        print(format_reconstruction(args.file, s))
    if png:
        from nlosnet.figures import figure_of_reconstruction

        figure_of_reconstruction(png, rec, title=f"{Path(args.file).name}: {s['method']}",
                                 run=run)
        print(f"figure -> {png}")
    return 0


def format_reconstruction(path, s: dict) -> str:
    """Human-readable text of :func:`nlosnet.io.recon.summarise_reconstruction`."""
    lines = [f"file:          {path}", "format:        nlosnet reconstruction",
             f"method:        {s['method']}"]
    if s.get("capture"):
        lines.append(f"capture:       {s['capture']}")
    rt = s.get("runtime_s")
    lines += [f"runtime:       {'-' if rt is None else f'{rt:.4g} s'}",
              f"maps:          {tuple(s['shape'])} (H, W)",
              f"mask:          {s['mask_pixels']}/{s['pixels']} pixels"]
    if s.get("depth_m_on_mask"):
        lo, med, hi = s["depth_m_on_mask"]
        lines.append(f"depth on mask: {lo:.4g} / {med:.4g} / {hi:.4g} m (min / median / max)")
    if s.get("albedo_max") is not None:
        lines.append(f"albedo:        max {s['albedo_max']:.4g}")
    if s.get("volume_shape"):
        zr = s.get("volume_z_range_m")
        lines.append(f"volume:        {tuple(s['volume_shape'])} (Z, H, W)"
                     + (f" over {_fmt_range(*zr)}" if zr else ""))
    for key in ("no_signal", "default_method"):
        if s.get(key):
            lines.append(f"{key.replace('_', ' ') + ':':15s}{s[key]}")
    return "\n".join(lines)


def cmd_convert(args) -> int:
    from nlosnet.io import detect_format, read_capture, write_capture
    from nlosnet.io.outputs import check_paths, claim, run_record

    src, dst = Path(args.input), Path(args.output)
    check_paths({"OUTPUT": dst}, {"INPUT": src})
    run = run_record("convert", input=str(src.resolve()), index=args.index)
    claim(dst, run, overwrite=args.overwrite, label="OUTPUT")
    fmt = detect_format(src)
    cap = read_capture(src, index=args.index)
    layout = cap.metadata.get("layout")
    cap.metadata["converted_from"] = {"file": src.name, "format": fmt, "on_load": layout}
    cap.metadata["run"] = run
    write_capture(dst, cap)
    what = f" (on load: {json.dumps(layout)})" if layout else " (transient unchanged)"
    log.info("wrote %s from %s file %s%s", dst, fmt, src, what)
    print(f"{src} ({fmt}) -> {dst} (nlosnet){what}")
    return 0


DEMO_FILES = ("default_scene.h5", "default_scene_gt.h5", "default_scene_lct.h5",
              "default_scene_lct.png", "model/default_scene.h5", "model/default_scene.png",
              "demo_scenes.h5")


def progress_wanted(args) -> bool:
    """Progress bars: on when stderr is a terminal, off with ``--no-progress``."""
    return not getattr(args, "no_progress", False) and sys.stderr.isatty()


def cmd_demo(args) -> int:
    import time

    from nlosnet.default_scene import render_scene, scene_ground_truth
    from nlosnet.geometry import DEFAULT_GEOMETRY
    from nlosnet.io import write_capture
    from nlosnet.io.outputs import check_paths, claim, run_record
    from nlosnet.result import Reconstruction

    out = Path(args.out)
    check_paths({}, folders={"--out": out})
    run = run_record("demo", photons=float(args.photons))
    for name in DEMO_FILES:  # before any work: nothing of another run is replaced
        claim(out / name, run, overwrite=args.overwrite, label="--out", hint="--overwrite")
    t0 = time.perf_counter()
    cap = render_scene(photons_per_point=args.photons)
    cap.metadata["run"] = run
    log.info("rendered the built-in scene in %.2f s", time.perf_counter() - t0)
    cap_path = write_capture(out / "default_scene.h5", cap)
    depth, mask, albedo = scene_ground_truth()
    Reconstruction("ground_truth", depth, albedo, mask,
                   metadata={"scene": cap.metadata["scene"], "run": run}).write(
        out / "default_scene_gt.h5")
    print(f"demo: rendered the built-in hidden scene ({DEFAULT_GEOMETRY.n_points}x"
          f"{DEFAULT_GEOMETRY.n_points} confocal scan, {DEFAULT_GEOMETRY.n_bins} bins) -> "
          f"{cap_path}")
    print(f"demo: ground truth -> {out / 'default_scene_gt.h5'}")
    print()
    status = cmd_info(argparse.Namespace(file=str(cap_path), json=False, index=None, png=False,
                                         overwrite=False))
    if not args.no_reconstruct:
        _demo_reconstruct(cap, out, depth, mask, run, args)
    if not args.no_reconstruct and not args.no_report:
        status = status or _demo_report(out, run, args)
    return status


def _demo_report(out: Path, run: dict, args) -> int:
    """The demo's closing report: ``nlosnet eval`` (registered by the ``eval`` package
    through the ``nlosnet.commands`` entry point, so nlosnet does not import it) on the
    demo scenes, every classical method and the shipped model with default settings."""
    from nlosnet.default_scene import DEMO_SCENES, write_demo_dataset

    parser = build_parser()
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs or "eval" not in subs[0].choices:  # pragma: no cover - eval not installed
        print("demo: no report (the eval subcommand is not installed)")
        return 0
    argv = ["eval", "--data", str(out / "demo_scenes.h5"), "--out", str(out / "report"),
            "--defaults-only", "--noise-n", "2", "--photons", "1e2,1e4,1e6", "--jitter",
            "0,240", "--figures", str(len(DEMO_SCENES)), "--fresh"]
    if not progress_wanted(args):
        argv.append("--no-progress")
    eval_args = parser.parse_args(argv)
    path = write_demo_dataset(out / "demo_scenes.h5", run=run)
    print(f"\ndemo: report on the {len(DEMO_SCENES)} demo scenes ({path}): every classical "
          f"method and the shipped model, default settings"
          + ("" if progress_wanted(args) else " (2-4 minutes on 2 cores; no progress bar)"))
    return int(eval_args.func(eval_args) or 0)


def _demo_reconstruct(cap, out: Path, depth, mask, run: dict, args) -> None:
    """LCT and, when one is shipped, the default model on the demo capture."""
    import numpy as np

    from nlosnet.figures import reconstruction_figure
    from nlosnet.reconstruct import reconstruct_capture

    def rmse(d):
        return 1000 * float(np.sqrt(np.mean((d[mask] - depth[mask]) ** 2)))

    res = reconstruct_capture(cap, "lct")
    res.write(out / "default_scene_lct.h5", extra={"run": run})
    reconstruction_figure(out / "default_scene_lct.png", res.volume, res.z, res.depth,
                          res.albedo, res.mask, cap.sensor_grid_xyz, title="demo: lct",
                          run=run)
    print(f"\ndemo: lct in {res.runtime_s:.3f} s, depth RMSE on the true mask "
          f"{rmse(res.depth):.1f} mm -> {out / 'default_scene_lct.h5'}")
    from nlosnet import zoo

    onnx_path = zoo.ZOO / f"{zoo.DEFAULT}.onnx"
    if not onnx_path.exists():
        return
    try:
        from nlosnet.infer import OnnxModel, infer_capture
    except ImportError as exc:  # pragma: no cover - onnxruntime is a core extra
        print(f"demo: skipping the shipped model ({exc})")
        return
    from nlosnet.figures import maps_figure

    model = OnnxModel(onnx_path)
    pred = infer_capture(cap, model)  # in memory; scored, then written
    target = out / "model" / "default_scene.h5"
    target.parent.mkdir(parents=True, exist_ok=True)
    pred.write(target, extra={"capture": "default_scene.h5", "run": run})
    g = model.geometry
    maps_figure(target.with_suffix(".png"), pred.depth, pred.albedo, pred.mask,
                cap.sensor_grid_xyz, (g.z_min, g.z_max),
                title=f"default_scene: {model.name} ({pred.runtime_s * 1e3:.1f} ms)", run=run)
    print(f"demo: shipped model {onnx_path.name} (onnxruntime) in "
          f"{pred.runtime_s * 1e3:.1f} ms, depth RMSE on the true mask "
          f"{rmse(pred.depth):.1f} mm -> {target} (+ .png)")


def _add_method_options(p) -> None:
    """One flag per option of the registered methods (:mod:`baselines.registry`), with the
    methods that take it and their defaults in its help."""
    import argparse

    from baselines import registry

    for name, users in registry.option_names().items():
        opts = [registry.METHODS[m].option(name) for m in users]
        flag = "--" + name.replace("_", "-")
        if opts[0].type is bool:
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=None,
                           dest=f"opt_{name}", help=registry.option_help(name))
            continue
        choices = None
        if all(o.choices for o in opts):
            choices = tuple(dict.fromkeys(c for o in opts for c in o.choices))
        p.add_argument(flag, type=opts[0].type, choices=choices, default=None,
                       dest=f"opt_{name}", metavar=name.upper(),
                       help=registry.option_help(name))


def _method_options(args) -> dict:
    """The method options given on the command line; an option of another method is an
    error that says which methods take it."""
    from baselines import registry

    entry = registry.get(args.method)
    opts = {}
    for name, users in registry.option_names().items():
        val = getattr(args, f"opt_{name}", None)
        if val is None:
            continue
        if args.method not in users:
            raise NlosError(f"--{name.replace('_', '-')} applies to --method "
                            f"{', '.join(users)} only, not {entry.name}")
        opts[name] = val
    return opts


def cmd_reconstruct(args) -> int:
    import contextlib

    from nlosnet.io import read_capture
    from nlosnet.io.atomic import atomic_path
    from nlosnet.io.outputs import check_paths, claim, run_record
    from nlosnet.reconstruct import (
        default_method,
        moveout_warning,
        reconstruct_capture,
    )

    out = Path(args.out)
    png = out.with_suffix(".png") if args.png else None
    check_paths({"--out": out, "--png": png}, {"CAPTURE": args.capture})
    cap = read_capture(args.capture, index=args.index)
    method, reason = args.method, None
    if method is None:
        method, reason = default_method(cap)
    args.method = method
    opts = _method_options(args)
    run = run_record("reconstruct", capture=str(Path(args.capture).resolve()),
                     index=args.index, method=method, options=opts, zmin=args.zmin,
                     zmax=args.zmax, depth_planes=args.depth_planes, dtype=args.dtype,
                     mask_fraction=args.mask_fraction, volume=not args.no_volume)
    claim(out, run, overwrite=args.overwrite, label="--out")
    if png is not None:
        claim(png, run, overwrite=args.overwrite, label="--png")
    if reason:
        print(f"{args.capture}: method {method} (default; {reason}; --method chooses "
              f"another)")
    warning = moveout_warning(cap, method)
    if warning:
        log.warning("%s", warning)
    from baselines.progress import progress_hook
    from nlosnet.infer import progress_bar

    bars: dict = {}  # a bar per kind of block a method reports (the lasers of a BP)

    def shown(done: int, total: int, what: str) -> None:
        if what not in bars:
            bars[what] = progress_bar(total, progress_wanted(args), what)
        bars[what].update(done - bars[what].n)  # a report may finish several blocks

    try:
        with progress_hook(shown):
            res = reconstruct_capture(cap, method, zmin=args.zmin, zmax=args.zmax,
                                      depth_planes=args.depth_planes, dtype=args.dtype,
                                      mask_fraction=args.mask_fraction, **opts)
    finally:
        for bar in bars.values():
            bar.close()
    extra = {"capture": Path(args.capture).name,
             "capture_format": cap.metadata.get("format"), "run": run,
             "method_chosen": "default: " + reason if reason else "--method"}
    if warning:
        extra["warning"] = warning
    with contextlib.ExitStack() as stack:  # both files, or neither
        tmp_png = stack.enter_context(atomic_path(png)) if png is not None else None
        tmp_out = stack.enter_context(atomic_path(out))
        res.write(tmp_out, with_volume=not args.no_volume, extra=extra)
        if tmp_png is not None:
            from nlosnet.figures import reconstruction_figure

            reconstruction_figure(tmp_png, res.volume, res.z, res.depth, res.albedo,
                                  res.mask, cap.sensor_grid_xyz,
                                  title=f"{Path(args.capture).name}: {method} "
                                        f"({res.runtime_s:.2f} s)", run=run)
    if res.metadata.get("no_signal"):
        print(f"{args.capture}: no signal: {res.metadata['no_signal']}; the mask is empty")
    print(f"{args.capture}: {method} in {res.runtime_s:.3f} s, "
          f"{len(res.z)} planes over [{res.z[0]:.3g}, {res.z[-1]:.3g}] m, "
          f"{int(res.mask.sum())}/{res.mask.size} pixels on the mask -> {out}")
    if png is not None:
        print(f"figure -> {png}")
    return 0


def cmd_export(args) -> int:
    from nlosnet import zoo
    from nlosnet.export import export_onnx

    ck = Path(args.checkpoint)
    if not ck.exists() and args.checkpoint in zoo.available():
        ck = zoo.ZOO / f"{args.checkpoint}.pt"
    side = export_onnx(ck, args.out, opset=args.opset, verify=not args.no_verify,
                       overwrite=args.overwrite)
    par = side.get("parity", {})
    worst = max(par["max_rel_diff"].values()) if par.get("verified") else None
    print(f"{ck} ({side['family']}) -> {args.out} ({side['bytes'] / 1e6:.2f} MB, opset "
          f"{side['opset']}, sha256 {side['sha256'][:12]}) + {args.out}.json"
          + (f"; onnxruntime vs torch: max difference {worst:.2g} of the output range"
             if worst is not None else ""))
    return 0


def cmd_infer(args) -> int:
    from nlosnet.infer import InferError, OnnxModel, infer_files

    if args.png:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise NlosError("--png needs matplotlib (pip install matplotlib)") from None
    model = OnnxModel(args.model, threads=args.threads)
    failed = None
    try:
        records = infer_files(model, args.captures, args.out, batch=args.batch, png=args.png,
                              progress=not args.no_progress, overwrite=args.overwrite)
    except InferError as exc:
        records, failed = exc.records, exc
    for r in records:
        steps, index = r.metadata["fitted"], r.metadata["capture_index"]
        what = "; ".join(steps) if steps else "geometry as the model's"
        cap = r.metadata["capture_path"] + (f"[{index}]" if index is not None else "")
        print(f"{cap}: {r.runtime_s * 1e3:.1f} ms ({what}) -> {r.path}")
    if failed is not None:
        raise failed
    return 0


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nlosnet",
        description="Non-line-of-sight imaging: captures, simulation, reconstruction, models.")
    parser.add_argument("--version", action="version", version=f"nlosnet {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("info", help="summarise a capture, dataset or reconstruction file",
                       description="Print kind, shape, bin width, time window, wall extent and "
                                   "total counts of a capture in any supported format (one "
                                   "sample of a dataset file); for a reconstruction file its "
                                   "method, maps, mask and depths, and with --png its figure.")
    p.add_argument("file", help="capture file (nlosnet, y-tal, Zaragoza HDF5, Stanford .mat), "
                                "dataset file or reconstruction file")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--index", type=int, help="sample of a dataset file (default 0)")
    p.add_argument("--png", action="store_true",
                   help="reconstruction files: also draw the figure, beside FILE as FILE.png")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a --png that holds another run's figure")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("convert", help="convert a capture to nlosnet's HDF5 format",
                       description="Read a capture in any supported format and write it in "
                                   "nlosnet's HDF5 format (atomically).")
    p.add_argument("input", help="capture file in any supported format")
    p.add_argument("output", help="output .h5 file")
    p.add_argument("--index", type=int, help="sample of a dataset file (default 0)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an OUTPUT that holds another run's result")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("demo", help="render the built-in scene, reconstruct it, report "
                                    "(a few minutes)",
                       description="Render the built-in hidden scene with the three-bounce "
                                   "forward model to OUT/default_scene.h5 (default "
                                   "configuration), write its ground truth, summarise the "
                                   "capture, reconstruct it with the LCT and with the shipped "
                                   "model in onnxruntime (each one's depth error and time), "
                                   "then write an evaluation report of every method on the "
                                   "four demo scenes (OUT/report/report.html). About 2-4 "
                                   "minutes on 2 CPU cores, nearly all of it the report "
                                   "(--no-report: about 10 seconds). Progress bars show "
                                   "when stderr is a terminal.")
    p.add_argument("--out", default="demo", help="output folder (default: demo)")
    p.add_argument("--photons", type=float, default=1e4,
                   help="mean expected counts per scan point (default 1e4)")
    p.add_argument("--no-report", action="store_true",
                   help="skip the closing evaluation report (nlosnet eval on the demo scenes)")
    p.add_argument("--no-reconstruct", action="store_true",
                   help="only render: skip the LCT and model reconstructions")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars (they show only when stderr is a terminal)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files of a demo run with other options in OUT")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("reconstruct", help="classical reconstruction of a capture",
                       description="Reconstruct a capture with a classical method and write "
                                   "depth, mask, albedo (and the volume) to an HDF5 file. "
                                   "Direct light is gated and the depth range chosen from "
                                   "the capture's signal when not given; without --method, "
                                   "the fastest accurate method for the capture's kind (lct "
                                   "for confocal, rsd for single-laser, pf for exhaustive) is "
                                   "used and named.")
    p.add_argument("capture", help="capture file in any supported format")
    from baselines import registry  # torch-free

    p.add_argument("--method", choices=registry.names(),
                   help="default: lct for confocal captures, rsd for single-laser ones, pf "
                        "for exhaustive ones. " + "; ".join(
                            f"{m.name} {m.summary}" for m in registry.METHODS.values()))
    p.add_argument("--zmin", type=float, help="nearest depth (m; default from the capture)")
    p.add_argument("--zmax", type=float, help="farthest depth (m; default: what the time "
                                              "window reaches)")
    p.add_argument("--depth-planes", type=int, help="number of depth planes")
    p.add_argument("--dtype", default="float32", choices=("float32", "float64"),
                   help="precision of the reconstruction (default float32)")
    p.add_argument("--mask-fraction", type=float, default=0.25,
                   help="mask: albedo above this fraction of its peak (default 0.25)")
    _add_method_options(p.add_argument_group(
        "method options", "each applies to the methods it names; defaults from the method "
                          "registry"))
    p.add_argument("--index", type=int, help="sample of a dataset file (default 0)")
    p.add_argument("--no-volume", action="store_true", help="do not store the volume")
    p.add_argument("--out", required=True, help="output reconstruction .h5")
    p.add_argument("--png", action="store_true",
                   help="also write a figure (front, top, depth) beside --out, as OUT.png")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an --out (or its .png) that holds another run's result")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (a back-projection over an exhaustive capture's "
                        "lasers shows one when stderr is a terminal)")
    p.set_defaults(func=cmd_reconstruct)

    p = sub.add_parser("export", help="export a trained model to ONNX (needs torch, onnx)",
                       description="Export a training checkpoint (or a shipped model's name) "
                                   "to MODEL.onnx (opset 20, dynamic batch axis, inputs "
                                   "'transient', outputs 'depth', 'albedo', 'mask_logit') "
                                   "and the sidecar MODEL.onnx.json (geometry, "
                                   "normalisation, family, config hash, version, sha256); "
                                   "checked with onnx.checker and against torch in "
                                   "onnxruntime; written atomically.")
    p.add_argument("checkpoint", help="best.pt / last.pt of a run, a .pt of nlosnet/zoo, or "
                                      "a shipped model's name")
    p.add_argument("--out", required=True, help="output .onnx (sidecar: OUT.json)")
    p.add_argument("--opset", type=int, default=20, help="ONNX opset (default 20)")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the onnxruntime-vs-torch check")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an --out that holds another export")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("infer", help="run an ONNX model on captures (onnxruntime, no torch)",
                       description="Run an exported model on captures in any supported "
                                   "format (files, folders, globs; a dataset file gives one "
                                   "output per sample). A compatible capture is cropped and "
                                   "binned to the model's geometry (each step is reported); "
                                   "others are refused. Writes OUT/<capture stem>.h5 (depth, "
                                   "mask, albedo on the capture's own grid, runtime_s).")
    p.add_argument("model", help="MODEL.onnx (with MODEL.onnx.json beside it; nlosnet export "
                                 "makes both from a checkpoint)")
    p.add_argument("captures", nargs="+", help="capture files, folders or glob patterns")
    p.add_argument("--out", required=True, help="output folder (made when the first output "
                                                "is written)")
    p.add_argument("--png", action="store_true",
                   help="also write a figure beside each output, as OUT/<stem>.png")
    p.add_argument("--overwrite", action="store_true",
                   help="replace outputs that hold another run's results")
    p.add_argument("--threads", type=int, help="onnxruntime threads (default: one per core)")
    p.add_argument("--batch", type=int, default=1, help="captures per onnxruntime call")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_infer)
    _plugin_commands(sub)
    for name, subparser in sub.choices.items():  # the common options after the subcommand too
        _common_options(subparser, name)
    return parser


def _common_options(p: argparse.ArgumentParser, name: str) -> None:
    """``--debug``, ``-v`` and ``-q`` on a subcommand's parser (they keep the top-level
    value when not given after the subcommand: ``default=SUPPRESS``)."""
    have = {s for a in p._actions for s in a.option_strings}
    if "--debug" not in have:
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show tracebacks on errors")
    if "--verbose" not in have and "-v" not in have:
        p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                       help="more logging")
    if "--quiet" not in have and "-q" not in have:
        p.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                       help="warnings and errors only")


def _plugin_commands(sub) -> None:
    """Subcommands registered by the packages that build on nlosnet (entry point group
    ``nlosnet.commands``: a callable taking the subparsers), e.g. data_gen's data-gen."""
    from importlib.metadata import entry_points

    for ep in sorted(entry_points(group="nlosnet.commands"), key=lambda e: e.name):
        try:
            register = ep.load()
        except ImportError as exc:  # an optional package that is not installed
            log.debug("subcommands of %s unavailable: %s", ep.name, exc)
            continue
        register(sub)


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s",
                        stream=sys.stderr, force=True)


def _quiet_closed_pipe() -> int:
    """Stop writing to a closed stdout without another error at exit (as ``cat`` or
    ``grep`` end when ``head`` has read enough)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return EXIT_SIGPIPE


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nlosnet`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet)
    func: Callable = args.func
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (an embedding program): leave it alone
        pass
    try:
        status = int(func(args) or 0)
        sys.stdout.flush()
        return status
    except BrokenPipeError:
        return _quiet_closed_pipe()
    except KeyboardInterrupt:
        print("nlosnet: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("nlosnet: terminated", file=sys.stderr)
        return EXIT_SIGTERM
    except ImportError as exc:  # an optional dependency missing (a torch-free install)
        if args.debug:
            raise
        print(f"nlosnet {args.command}: error: {exc}: this command needs the full install "
              f"(pip install nlosnet, or bash scripts/setup.sh)", file=sys.stderr)
        return EXIT_USAGE
    except (NlosError, OSError, ValueError) as exc:
        if args.debug:
            raise
        msg = str(exc).replace("\n", " ")
        print(f"nlosnet {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
