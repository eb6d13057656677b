"""The ``nlosnet`` command line.

Errors in the user's input (a bad file, a missing field, a wrong shape) are printed as one
line naming the file and the field, and the command exits with status 2; ``--debug`` shows the
traceback instead. Logs go to stderr through :mod:`logging` (``-v`` for more, ``-q`` for less).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from nlosnet._version import __version__
from nlosnet.errors import NlosError

log = logging.getLogger("nlosnet")

EXIT_USAGE = 2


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

    fmt = detect_format(args.file)
    if fmt == "nlosnet-dataset":
        with DatasetFile(args.file) as ds:
            summary = ds.summary()
            cap = ds.capture(args.index)
        if args.json:
            print(json.dumps({"file": str(args.file), "format": fmt, "dataset": summary,
                              "sample": cap.summary()}, indent=2))
        else:
            print(f"dataset:       {summary['n_samples']} samples, fields "
                  f"{', '.join(summary['fields'])}")
            print(format_summary(args.file, fmt, cap.summary()) + f"\n(sample {args.index})")
        return 0
    cap = read_capture(args.file)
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


def cmd_convert(args) -> int:
    from nlosnet.io import detect_format, read_capture, write_capture

    src, dst = Path(args.input), Path(args.output)
    if src.resolve() == dst.resolve():
        raise NlosError(f"{dst}: output would overwrite the input")
    fmt = detect_format(src)
    cap = read_capture(src, index=args.index)
    layout = cap.metadata.get("layout")
    cap.metadata["converted_from"] = {"file": src.name, "format": fmt, "on_load": layout}
    write_capture(dst, cap)
    what = f" (on load: {json.dumps(layout)})" if layout else " (transient unchanged)"
    log.info("wrote %s from %s file %s%s", dst, fmt, src, what)
    print(f"{src} ({fmt}) -> {dst} (nlosnet){what}")
    return 0


def cmd_demo(args) -> int:
    import time

    from nlosnet.default_scene import DEFAULT_CONFIG, render_scene, scene_ground_truth
    from nlosnet.io import write_capture
    from nlosnet.io.recon import write_reconstruction

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cap = render_scene(photons_per_point=args.photons)
    log.info("rendered the built-in scene in %.2f s", time.perf_counter() - t0)
    cap_path = write_capture(out / "default_scene.h5", cap)
    depth, mask, albedo = scene_ground_truth()
    write_reconstruction(out / "default_scene_gt.h5", depth, mask, albedo,
                         method="ground_truth", runtime_s=None,
                         metadata={"scene": cap.metadata["scene"]})
    print(f"demo: rendered the built-in hidden scene ({DEFAULT_CONFIG.n_points}x"
          f"{DEFAULT_CONFIG.n_points} confocal scan, {DEFAULT_CONFIG.n_bins} bins) -> "
          f"{cap_path}")
    print(f"demo: ground truth -> {out / 'default_scene_gt.h5'}")
    print()
    status = cmd_info(argparse.Namespace(file=str(cap_path), json=False, index=0))
    if not args.no_reconstruct:
        _demo_reconstruct(cap, out, depth, mask)
    return status


def _demo_reconstruct(cap, out: Path, depth, mask) -> None:
    """LCT and, when one is shipped, the default model on the demo capture."""
    import numpy as np

    from nlosnet.figures import reconstruction_figure
    from nlosnet.reconstruct import reconstruct_capture, write_result

    def rmse(d):
        return 1000 * float(np.sqrt(np.mean((d[mask] - depth[mask]) ** 2)))

    res = reconstruct_capture(cap, "lct")
    write_result(out / "default_scene_lct.h5", res)
    reconstruction_figure(out / "default_scene_lct.png", res.volume, res.z, res.depth,
                          res.albedo, res.mask, cap.sensor_grid_xyz, title="demo: lct")
    print(f"\ndemo: lct in {res.runtime_s:.3f} s, depth RMSE on the true mask "
          f"{rmse(res.depth):.1f} mm -> {out / 'default_scene_lct.h5'}")
    from nlosnet import zoo

    if zoo.DEFAULT not in zoo.available():
        return
    import time

    import torch

    from nlosnet.io.recon import write_reconstruction

    model = zoo.load()
    model.geometry.check(cap)
    with torch.no_grad():
        t0 = time.perf_counter()
        pred = model(cap.to_tensor(batch=True))[0].numpy()
        dt = time.perf_counter() - t0
    write_reconstruction(out / "default_scene_model.h5", pred[0], pred[2] > 0, pred[1],
                         method=f"model:{zoo.DEFAULT}", runtime_s=dt)
    print(f"demo: model {zoo.DEFAULT} in {dt:.3f} s, depth RMSE on the true mask "
          f"{rmse(pred[0]):.1f} mm -> {out / 'default_scene_model.h5'}")


def _method_options(args) -> dict:
    opts = {}
    m = args.method
    if args.snr is not None:
        if m != "lct":
            raise NlosError("--snr applies to --method lct only")
        opts["snr"] = args.snr
    if args.filter is not None:
        if m != "fbp":
            raise NlosError("--filter applies to --method fbp only")
        opts["filter"] = args.filter
    if args.wavelength is not None:
        if m not in ("pf", "rsd"):
            raise NlosError("--wavelength applies to --method pf and rsd only")
        opts["wavelength"] = args.wavelength
    return opts


def cmd_reconstruct(args) -> int:
    from nlosnet.io import read_capture
    from nlosnet.reconstruct import reconstruct_capture, write_result

    cap = read_capture(args.capture, index=args.index)
    res = reconstruct_capture(cap, args.method, zmin=args.zmin, zmax=args.zmax,
                              depth_planes=args.depth_planes, dtype=args.dtype,
                              mask_fraction=args.mask_fraction, **_method_options(args))
    extra = {"capture": Path(args.capture).name,
             "capture_format": cap.metadata.get("format")}
    out = write_result(args.out, res, with_volume=not args.no_volume, extra=extra)
    print(f"{args.capture}: {args.method} in {res.runtime_s:.3f} s, "
          f"{len(res.z)} planes over [{res.z[0]:.3g}, {res.z[-1]:.3g}] m, "
          f"{int(res.mask.sum())}/{res.mask.size} pixels on the mask -> {out}")
    if args.png:
        from nlosnet.figures import reconstruction_figure

        reconstruction_figure(args.png, res.volume, res.z, res.depth, res.albedo, res.mask,
                              cap.sensor_grid_xyz,
                              title=f"{Path(args.capture).name}: {args.method} "
                                    f"({res.runtime_s:.2f} s)")
        print(f"figure -> {args.png}")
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

    p = sub.add_parser("info", help="summarise a capture or dataset file",
                       description="Print kind, shape, bin width, time window, wall extent and "
                                   "total counts of a capture in any supported format.")
    p.add_argument("file", help="capture file (nlosnet, y-tal, Zaragoza HDF5, Stanford .mat)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--index", type=int, default=0, help="sample of a dataset file (default 0)")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("convert", help="convert a capture to nlosnet's HDF5 format",
                       description="Read a capture in any supported format and write it in "
                                   "nlosnet's HDF5 format (atomically).")
    p.add_argument("input", help="capture file in any supported format")
    p.add_argument("output", help="output .h5 file")
    p.add_argument("--index", type=int, default=0, help="sample of a dataset file (default 0)")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("demo", help="render the built-in default scene and summarise it",
                       description="Render the built-in hidden scene with the three-bounce "
                                   "forward model to a capture file (default configuration), "
                                   "write its ground truth, and summarise the capture.")
    p.add_argument("--out", default="demo", help="output folder (default: demo)")
    p.add_argument("--photons", type=float, default=1e4,
                   help="mean expected counts per scan point (default 1e4)")
    p.add_argument("--no-reconstruct", action="store_true",
                   help="only render: skip the LCT and model reconstructions")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("reconstruct", help="classical reconstruction of a capture",
                       description="Reconstruct a capture with a classical method and write "
                                   "depth, mask, albedo (and the volume) to an HDF5 file. "
                                   "Direct light is gated and the depth range chosen from "
                                   "the capture when not given.")
    p.add_argument("capture", help="capture file in any supported format")
    p.add_argument("--method", required=True, choices=("bp", "fbp", "pf", "rsd", "lct", "fk"),
                   help="bp back-projection, fbp filtered BP, pf phasor (Morlet) BP, rsd fast "
                        "phasor RSD, lct light-cone transform, fk f-k migration")
    p.add_argument("--zmin", type=float, help="nearest depth (m; default from the capture)")
    p.add_argument("--zmax", type=float, help="farthest depth (m; default: what the time "
                                              "window reaches)")
    p.add_argument("--depth-planes", type=int, help="number of depth planes")
    p.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    p.add_argument("--mask-fraction", type=float, default=0.25,
                   help="mask: albedo above this fraction of its peak (default 0.25)")
    p.add_argument("--snr", type=float, help="lct: Wiener SNR (default 10)")
    p.add_argument("--filter", choices=("laplacian_z", "laplacian", "log"),
                   help="fbp: volume filter (default laplacian)")
    p.add_argument("--wavelength", type=float, help="pf/rsd: wavelength (m; default twice "
                                                   "the scan spacing)")
    p.add_argument("--index", type=int, default=0, help="sample of a dataset file (default 0)")
    p.add_argument("--no-volume", action="store_true", help="do not store the volume")
    p.add_argument("--out", required=True, help="output reconstruction .h5")
    p.add_argument("--png", help="also write a figure (front, top, depth)")
    p.set_defaults(func=cmd_reconstruct)
    _plugin_commands(sub)
    return parser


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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nlosnet`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet)
    func: Callable = args.func
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print("nlosnet: interrupted", file=sys.stderr)
        return 130
    except (NlosError, OSError, ValueError) as exc:
        if args.debug:
            raise
        msg = str(exc).replace("\n", " ")
        print(f"nlosnet {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
