"""The command line: subcommands, info on every format, convert round trip, clean errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines import registry
from nlosnet.io import read_capture, write_capture

from conftest import REPO, small_capture
from foreign import write_stanford, write_ytal, write_zaragoza

SUBCOMMANDS = ["info", "convert", "demo", "reconstruct", "export", "infer", "eval", "stress"]


def run(*args, check=False):
    exe = Path(sys.executable).with_name("nlosnet")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "nlosnet.cli"]
    proc = subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_help_lists_subcommands():
    out = run("--help", check=True).stdout
    for sub in SUBCOMMANDS:
        assert sub in out
        assert run(sub, "--help", check=True).stdout.startswith("usage: nlosnet " + sub)


def _square():
    from nlosnet.capture import Capture
    from nlosnet.grids import wall_grid

    tr = np.random.default_rng(0).integers(0, 9, (30, 4, 4)).astype(np.uint16)
    return Capture(transient=tr, kind="confocal", sensor_grid_xyz=wall_grid(0.5, 4),
                   delta_t=1.2e-3)


@pytest.fixture
def files(tmp_path):
    cap = small_capture("confocal", n_bins=160)
    tr = cap.transient.copy()
    tr[60:], tr[:3] = 0, 0  # room for the Zaragoza device legs
    cap = cap.replace(transient=tr)
    out = {"nlosnet": tmp_path / "ours.h5", "ytal": tmp_path / "ytal.hdf5",
           "zaragoza": tmp_path / "zaragoza.hdf5", "stanford": tmp_path / "stanford.mat"}
    write_capture(out["nlosnet"], cap)
    write_ytal(out["ytal"], small_capture("exhaustive"))
    write_zaragoza(out["zaragoza"], cap)
    write_stanford(out["stanford"], _square())
    out["stanford_scene"] = tmp_path / "stanford_scene.mat"
    write_stanford(out["stanford_scene"], _stanford_scene())
    return out


def _stanford_scene():
    """A Stanford-like capture: 4 ps bins, a bright direct-light return in the first 600
    bins (which the reader's gate drops) and a scatterer at z = 0.5 m behind it."""
    import torch

    from baselines import Scan, ThreeBounceOperator, VoxelGrid
    from nlosnet.capture import Capture
    from nlosnet.grids import wall_grid

    grid = wall_grid(0.6, 16)
    vox = VoxelGrid(*(torch.tensor([c], dtype=torch.float64) for c in (0.05, -0.05, 0.5)))
    op = ThreeBounceOperator(Scan("confocal", grid, 1.2e-3, 0.0, 1200), vox)
    y = op.A(torch.ones(1, 1, 1, 1, dtype=torch.float64))[0].numpy()
    y = y / y.max() * 200
    y[20:40] += 3000  # direct light
    return Capture(transient=np.round(y).astype(np.uint16), kind="confocal",
                   sensor_grid_xyz=grid, delta_t=1.2e-3)


@pytest.mark.parametrize("fmt", ["nlosnet", "ytal", "zaragoza", "stanford"])
def test_info_and_convert_every_format(files, tmp_path, fmt):
    src = files[fmt]
    text = run("info", src, check=True).stdout
    for word in ("kind:", "shape:", "bin width:", "time window:", "wall extent:",
                 "total counts:", f"format:        {fmt}"):
        assert word in text
    js = json.loads(run("info", "--json", src, check=True).stdout)
    assert js["format"] == fmt and js["total_counts"] > 0
    dst = tmp_path / f"{fmt}_converted.h5"
    run("convert", src, dst, check=True)
    a, b = read_capture(src), read_capture(dst)
    assert a.transient.tobytes() == b.transient.tobytes(), "convert is lossless"
    assert a.transient.dtype == b.transient.dtype
    np.testing.assert_array_equal(a.sensor_grid_xyz, b.sensor_grid_xyz)
    assert "layout" not in b.metadata, "our file needs no conversion on load"
    # and converting our own file again is bit-identical too
    dst2 = tmp_path / f"{fmt}_again.h5"
    assert "transient unchanged" in run("convert", dst, dst2, check=True).stdout
    assert read_capture(dst2).transient.tobytes() == b.transient.tobytes()


@pytest.mark.parametrize("case", ["missing", "not_hdf5", "truncated", "nan", "negative",
                                  "zero_dt", "grid_mismatch", "missing_field", "directory"])
def test_errors_are_one_clear_line(tmp_path, case, capsys):
    p = tmp_path / "bad.h5"
    cap = small_capture("confocal")
    field = None
    if case == "not_hdf5":
        p.write_text("just text\n")
    elif case == "truncated":
        write_capture(p, cap)
        p.write_bytes(p.read_bytes()[:700])
    elif case in ("nan", "negative"):
        H = cap.transient.transpose(0, 2, 1).copy()
        H[2, 1, 1] = np.nan if case == "nan" else -3
        write_ytal(p, cap, override={"H": H})
        field = "transient"
    elif case == "zero_dt":
        write_ytal(p, cap, override={"delta_t": 0.0})
        field = "delta_t"
    elif case == "grid_mismatch":
        write_ytal(p, cap, override={"sensor_grid_xyz": np.zeros((3, 3, 3))})
        field = "sensor_grid_xyz"
    elif case == "missing_field":
        write_ytal(p, cap, drop=("delta_t",))
        field = "delta_t"
    elif case == "directory":
        p = tmp_path
    from nlosnet.cli import main

    for args in (("info", p), ("convert", p, tmp_path / "out.h5")):
        capsys.readouterr()
        assert main([str(a) for a in args]) == 2
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1, err
        assert "Traceback" not in err
        assert str(p) in lines[0] and "error" in lines[0]
        if field:
            assert f"'{field}'" in lines[0]
    assert not (tmp_path / "out.h5").exists()
    if case == "truncated":  # a process of its own: --debug shows the traceback
        dbg = run("--debug", "info", p)
        assert dbg.returncode != 0 and "Traceback" in dbg.stderr


def test_demo_renders_and_summarises(tmp_path):
    proc = run("demo", "--out", tmp_path / "demo", "--no-report", check=True)
    assert "kind:          confocal" in proc.stdout
    cap = read_capture(tmp_path / "demo" / "default_scene.h5")
    assert cap.transient.shape == (256, 32, 32)
    assert cap.transient.sum(0).mean() == pytest.approx(1e4, rel=1e-4)
    from nlosnet.io.recon import read_reconstruction

    gt = read_reconstruction(tmp_path / "demo" / "default_scene_gt.h5")
    assert gt.mask.any() and gt.method == "ground_truth"
    # the earliest return at a foreground pixel matches the ground-truth depth
    fg = np.argwhere(gt.mask & (gt.depth == gt.depth[gt.mask].min()))
    iy, ix = fg[len(fg) // 2]  # a pixel in front of the nearest object
    first = np.nonzero(cap.transient[:, iy, ix] > 0)[0][0]
    assert abs(first - 2 * gt.depth[iy, ix] / cap.delta_t) <= 1


# ----------------------------------------------------------------------- reconstruct
def _check_recon(path, png, method, shape):
    from nlosnet.io.recon import read_reconstruction

    rec = read_reconstruction(path)
    assert rec.method == method and rec.runtime_s > 0
    assert rec.depth.shape == rec.albedo.shape == rec.mask.shape == shape
    assert rec.mask.any() and np.isfinite(rec.depth).all()
    assert rec.volume.shape[1:] == shape
    assert rec.z.shape == rec.volume[:, 0, 0].shape
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return rec


@pytest.mark.parametrize("fmt,method", [  # the fast lane: our format and a gated Stanford one
    ("nlosnet", "lct"), pytest.param("ytal", "fk", marks=pytest.mark.slow),
    pytest.param("zaragoza", "rsd", marks=pytest.mark.slow), ("stanford_scene", "fbp"),
    pytest.param("stanford_scene", "pf", marks=pytest.mark.slow)])
def test_reconstruct_every_format(files, tmp_path, fmt, method, capsys):
    from nlosnet.cli import main

    out, png = tmp_path / "recon.h5", tmp_path / "recon.png"
    assert main(["reconstruct", str(files[fmt]), "--method", method, "--out", str(out),
                 "--png"]) == 0
    stdout = capsys.readouterr().out
    assert f"{method} in" in stdout and str(out) in stdout
    cap = read_capture(files[fmt])
    rec = _check_recon(out, png, method, cap.sensor_grid_xyz.shape[:2])
    assert rec.metadata["capture_format"] == fmt.split("_")[0]
    if fmt == "stanford_scene":  # gated, and the scatterer found at its depth
        assert rec.metadata["gated_below_path_m"] == pytest.approx(0.72)
        iy, ix = np.unravel_index(np.argmax(rec.albedo), rec.albedo.shape)
        assert abs(rec.depth[iy, ix] - 0.5) < 0.02


@pytest.mark.parametrize("method", registry.names(iterative=False))
def test_reconstruct_every_method_finds_the_scatterer(tmp_path, method):
    """small_capture's brightest scatterer (voxel (1, 2, 3): x = 0.16, y = 0.075, z = 0.45)
    is the reconstruction's brightest pixel, at the right depth (within 2.5 cm)."""
    from nlosnet.cli import main

    cap = small_capture("confocal", n=12, n_bins=120)
    src = tmp_path / "cap.h5"
    write_capture(src, cap)
    out, png = tmp_path / f"{method}.h5", tmp_path / f"{method}.png"
    assert main(["-q", "reconstruct", str(src), "--method", method, "--out", str(out),
                 "--png", "--dtype", "float64", "--zmin", "0.25"]) == 0
    rec = _check_recon(out, png, method, (11, 12))
    iy, ix = np.unravel_index(np.argmax(rec.albedo), rec.albedo.shape)
    x, y = cap.sensor_grid_xyz[iy, ix, :2]
    assert abs(x - 0.16) <= 0.07 and abs(y - 0.075) <= 0.07
    assert abs(rec.depth[iy, ix] - 0.45) <= 0.025
    assert rec.metadata["dtype"] == "float64"


def test_reconstruct_errors_are_one_clear_line(files, tmp_path):
    out = tmp_path / "r.h5"
    proc = run("reconstruct", files["nlosnet"], "--method", "bp", "--snr", "3", "--out", out)
    assert proc.returncode == 2 and "--snr applies to --method lct only" in proc.stderr
    proc = run("reconstruct", files["nlosnet"], "--method", "lct", "--zmin", "0.9",
               "--zmax", "0.3", "--out", out)
    assert proc.returncode == 2 and "zmin" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("shown", [True, False])
@pytest.mark.parametrize(("method", "what"), [("bp", "lasers back-projected"),
                                              ("rsd", "lasers propagated")])
def test_reconstruct_shows_the_lasers_of_an_exhaustive_capture(tmp_path, monkeypatch, capsys,
                                                               shown, method, what):
    """A back-projection or RSD over an exhaustive capture's lasers reports them
    (:mod:`baselines.progress`; RSD a block of lasers at a time); ``nlosnet reconstruct``
    draws them as a bar on stderr (where stderr is a terminal: forced here) unless
    ``--no-progress``."""
    import nlosnet.cli as cli

    src = tmp_path / "exh.h5"
    cap = small_capture("exhaustive")
    write_capture(src, cap)
    monkeypatch.setattr(cli, "progress_wanted", lambda args: not args.no_progress)
    argv = ["reconstruct", str(src), "--method", method, "--out", str(tmp_path / "r.h5")]
    assert cli.main(argv + ([] if shown else ["--no-progress"])) == 0
    err = capsys.readouterr().err
    n = int(np.prod(cap.laser_grid_xyz.shape[:2]))
    assert (f"{what}: 100%" in err and f"{n}/{n}" in err) is shown


@pytest.mark.parametrize("order", ["colors", "space"])
def test_a_zaragoza_exhaustive_capture_reconstructs_with_default_options(tmp_path, monkeypatch,
                                                                         capsys, order):
    """The Zaragoza dataset's exhaustive layout (both axis orders, colours and bounces,
    device legs in its times) through ``nlosnet reconstruct FILE --out R`` and nothing else:
    the default method is named, the lasers are shown, and the brighter scatterer comes
    back at its depth."""
    import nlosnet.cli as cli
    from nlosnet.io.recon import read_reconstruction

    cap = small_capture("exhaustive", n_bins=160)
    tr = cap.transient.copy()
    tr[60:], tr[:3] = 0, 0  # room for the device legs
    src = tmp_path / "zaragoza_exhaustive.hdf5"
    write_zaragoza(src, cap.replace(transient=tr), order=order)
    monkeypatch.setattr(cli, "progress_wanted", lambda args: True)
    out = tmp_path / "r.h5"
    assert cli.main(["reconstruct", str(src), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "method pf (default; exhaustive capture" in captured.out
    n = int(np.prod(cap.laser_grid_xyz.shape[:2]))
    assert "lasers back-projected: 100%" in captured.err and f"{n}/{n}" in captured.err
    rec = read_reconstruction(out)
    assert rec.method == "pf" and rec.metadata["capture_format"] == "zaragoza"
    iy, ix = np.unravel_index(np.argmax(rec.albedo), rec.albedo.shape)
    assert abs(rec.depth[iy, ix] - 0.45) <= 0.03, rec.depth[iy, ix]


def test_back_projection_reports_each_laser_to_a_listener():
    import torch

    from baselines.backprojection import backproject
    from baselines.geometry import VoxelGrid
    from baselines.progress import progress_hook

    cap = small_capture("exhaustive", dtype=np.float64)
    scan = cap.to_scan()
    vox = VoxelGrid.regular((-0.3, 0.3), (-0.2, 0.2), (0.3, 0.6), (3, 3, 3))
    seen = []
    with progress_hook(lambda done, total, what: seen.append((done, total, what))):
        backproject(torch.as_tensor(cap.transient)[None], scan, vox)
    n = int(np.prod(cap.laser_grid_xyz.shape[:2]))
    assert [d for d, _, _ in seen] == list(range(1, n + 1))
    assert {(t, w) for _, t, w in seen} == {(n, "lasers back-projected")}
    backproject(torch.as_tensor(cap.transient)[None], scan, vox)  # nobody listening: fine
