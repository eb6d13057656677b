"""The command line: subcommands, info on every format, convert round trip, clean errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nlosnet.io import read_capture, write_capture

from conftest import REPO, small_capture
from foreign import write_stanford, write_ytal, write_zaragoza

SUBCOMMANDS = ["info", "convert", "demo"]


def run(*args, check=False):
    exe = Path(sys.executable).with_name("nlosnet")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "nlosnet.cli"]
    proc = subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"}, timeout=300)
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
    return out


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
def test_errors_are_one_clear_line(tmp_path, case):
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
    for args in (("info", p), ("convert", p, tmp_path / "out.h5")):
        proc = run(*args)
        assert proc.returncode == 2, proc
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1, proc.stderr
        assert "Traceback" not in proc.stderr
        assert str(p) in lines[0] and "error" in lines[0]
        if field:
            assert f"'{field}'" in lines[0]
    assert not (tmp_path / "out.h5").exists()
    dbg = run("--debug", "info", p)
    assert dbg.returncode != 0 and "Traceback" in dbg.stderr


def test_demo_renders_and_summarises(tmp_path):
    proc = run("demo", "--out", tmp_path / "demo", check=True)
    assert "kind:          confocal" in proc.stdout
    cap = read_capture(tmp_path / "demo" / "default_scene.h5")
    assert cap.transient.shape == (256, 32, 32)
    assert cap.transient.sum(0).mean() == pytest.approx(1e4, rel=1e-4)
    from nlosnet.io.recon import read_reconstruction

    gt = read_reconstruction(tmp_path / "demo" / "default_scene_gt.h5")
    assert gt["mask"].any() and gt["method"] == "ground_truth"
    # the earliest return at a foreground pixel matches the ground-truth depth
    fg = np.argwhere(gt["mask"] & (gt["depth"] == gt["depth"][gt["mask"]].min()))
    iy, ix = fg[len(fg) // 2]  # a pixel in front of the nearest object
    first = np.nonzero(cap.transient[:, iy, ix] > 0)[0][0]
    assert abs(first - 2 * gt["depth"][iy, ix] / cap.delta_t) <= 1
