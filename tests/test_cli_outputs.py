"""The command line never destroys data, fails before it works, and does what its help says.

Each test pins one rule of ``docs/usage.md`` ("Outputs", "Defaults") and failed on the code
before the rule was kept.
"""

import json
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nlosnet.cli import build_parser, main
from nlosnet.io import read_capture, write_capture
from nlosnet.io.recon import read_reconstruction

from conftest import REPO, small_capture

ZOO = REPO / "nlosnet" / "zoo"


def _exe() -> list[str]:
    exe = Path(sys.executable).with_name("nlosnet")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "nlosnet.cli"]


def _cli(capsys, *args) -> tuple[int, str, str]:
    status = main([str(a) for a in args])
    out = capsys.readouterr()
    return status, out.out, out.err


@pytest.fixture
def cap_file(tmp_path):
    path = tmp_path / "cap.h5"
    write_capture(path, small_capture("confocal", n=8, n_bins=64))
    return path


@pytest.fixture
def dataset_file(tmp_path):
    from nlosnet.io.nlosnet_h5 import write_dataset

    cap = small_capture("confocal", n=6, n_bins=48)
    tr = np.stack([cap.transient] * 3)
    h, w = cap.grid_shape
    path = tmp_path / "ds.h5"
    write_dataset(path, cap, tr, np.zeros((3, h, w)), np.zeros((3, h, w), bool),
                  np.zeros((3, h, w)), seeds=[0, 1, 2], scene_specs=[{}] * 3,
                  metadata={"run_id": "0123456789abcdef", "split": "train", "seed": 5,
                            "shard": [0, 1]})
    return path


def _sha(path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ----------------------------------------------------------------- 1. inputs are never outputs
def test_reconstruct_refuses_its_input_as_output(cap_file, capsys):
    before = _sha(cap_file)
    status, _, err = _cli(capsys, "reconstruct", cap_file, "--method", "lct", "--out", cap_file)
    assert status == 2 and "is the input CAPTURE" in err and str(cap_file) in err
    assert _sha(cap_file) == before
    # the same file under another name (a hard link) is the same inode
    link = cap_file.with_name("link.h5")
    os.link(cap_file, link)
    status, _, err = _cli(capsys, "reconstruct", cap_file, "--out", link)
    assert status == 2 and "is the input" in err and _sha(cap_file) == before


def test_two_outputs_of_one_command_may_not_coincide(cap_file, tmp_path, capsys):
    out = tmp_path / "x.png"  # --png writes OUT with .png: the same file as --out
    status, _, err = _cli(capsys, "reconstruct", cap_file, "--out", out, "--png")
    assert status == 2 and "are the same file" in err and not out.exists()


def test_convert_and_infer_refuse_their_inputs(cap_file, tmp_path, capsys):
    status, _, err = _cli(capsys, "convert", cap_file, cap_file.with_name("./cap.h5"))
    assert status == 2 and "is the input" in err
    status, _, err = _cli(capsys, "infer", ZOO / "physics_confocal32.onnx", cap_file,
                          "--out", tmp_path, "--no-progress")
    assert status == 2 and "is the input" in err and read_capture(cap_file).n_bins == 64


def test_data_merge_refuses_a_shard_as_its_output(dataset_file, capsys):
    before = _sha(dataset_file)
    status, _, err = _cli(capsys, "data-merge", dataset_file, dataset_file)
    assert status == 2 and "is the input shard 0" in err and _sha(dataset_file) == before


# ------------------------------------------------------------- 2. another run's results
def test_reconstruct_refuses_another_runs_output_and_replaces_its_own(cap_file, tmp_path,
                                                                      capsys):
    out = tmp_path / "r.h5"
    assert _cli(capsys, "reconstruct", cap_file, "--method", "lct", "--out", out)[0] == 0
    first = _sha(out)
    status, _, err = _cli(capsys, "reconstruct", cap_file, "--method", "fk", "--out", out)
    assert status == 2 and "another run" in err and "--overwrite" in err
    assert _sha(out) == first and read_reconstruction(out).method == "lct"
    # the same run again replaces its own output; --overwrite replaces another's
    assert _cli(capsys, "reconstruct", cap_file, "--method", "lct", "--out", out)[0] == 0
    assert _cli(capsys, "reconstruct", cap_file, "--method", "fk", "--out", out,
                "--overwrite")[0] == 0
    assert read_reconstruction(out).method == "fk"
    # a file nlosnet did not write is somebody's data too
    other = tmp_path / "notes.h5"
    other.write_text("my notes")
    status, _, err = _cli(capsys, "reconstruct", cap_file, "--out", other)
    assert status == 2 and "did not write" in err and other.read_text() == "my notes"


def test_data_gen_refuses_another_runs_dataset_before_rendering(dataset_file, capsys):
    before = _sha(dataset_file)
    status, _, err = _cli(capsys, "data-gen", "--n", "4", "--split", "val", "--out",
                          dataset_file, "--no-progress")
    assert status == 2 and "another run" in err and "3 samples" in err
    assert "--overwrite" in err and _sha(dataset_file) == before
    assert not dataset_file.with_name(dataset_file.name + ".parts").exists()


def _train_data(tmp_path):
    from test_train import _dataset

    return _dataset(tmp_path / "tr.h5", 8, 0), _dataset(tmp_path / "va.h5", 8, 1)


def _train_args(tr, va, out, *extra):
    over = [e for e in extra if not e.startswith("--")]
    flags = [e for e in extra if e.startswith("--")]
    return ["train", f"data.train={tr}", f"data.val={va}", "model.options={base: 4, levels: 1}",
            "optim.batch_size=8", "optim.epochs=1", "threads=1", "data.photons=null", *over,
            "--out", str(out), "--no-progress", *flags]


def test_train_refuses_a_run_folder_of_another_run(tmp_path, capsys):
    tr, va = _train_data(tmp_path)
    out = tmp_path / "runs" / "quick"
    assert main(_train_args(tr, va, out)) == 0
    (out / "model.onnx").write_bytes(b"onnx of the old run")
    best = _sha(out / "best.pt")
    # another config, without and with --resume: refused, nothing touched
    for extra in ([], ["--resume"]):
        status = main(_train_args(tr, va, out, "optim.lr=1e-4", *extra))
        err = capsys.readouterr().err
        assert status == 2 and "another config" in err and "optim.lr" in err
        assert _sha(out / "best.pt") == best
    # the same config without --resume: offered --resume
    assert main(_train_args(tr, va, out)) == 2
    assert "--resume" in capsys.readouterr().err
    # --overwrite discards the old run, its exported model included
    assert main(_train_args(tr, va, out, "optim.lr=1e-4", "--overwrite")) == 0
    assert not (out / "model.onnx").exists()
    assert json.loads((out / "best.json").read_text())["epoch"] == 1


def test_export_refuses_another_export_and_replaces_its_own(tmp_path, capsys):
    out = tmp_path / "m.onnx"
    args = ["export", ZOO / "unet_confocal32.pt", "--out", out, "--no-verify"]
    assert _cli(capsys, *args)[0] == 0
    side = json.loads((tmp_path / "m.onnx.json").read_text())
    assert side["run"]["command"] == "export"
    assert _cli(capsys, *args)[0] == 0  # the same export again
    status, _, err = _cli(capsys, "export", ZOO / "physics_confocal32.pt", "--out", out,
                          "--no-verify")
    assert status == 2 and "another run" in err
    assert json.loads((tmp_path / "m.onnx.json").read_text())["family"] == side["family"]


# ------------------------------------------------------------------------ 3. file modes
@pytest.mark.parametrize("mask,mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_outputs_get_the_mode_of_a_plain_open(tmp_path, mask, mode):
    from nlosnet.io.atomic import atomic_path

    old = os.umask(mask)
    try:
        with atomic_path(tmp_path / "a.bin") as tmp:
            tmp.write_bytes(b"x")
        write_capture(tmp_path / "c.h5", small_capture())
        with open(tmp_path / "plain", "w") as fh:
            fh.write("x")
    finally:
        os.umask(old)
    for name in ("a.bin", "c.h5", "plain"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode, name


# ----------------------------------------------------------------- 4. sample index range
@pytest.mark.parametrize("command", ["info", "reconstruct", "convert"])
@pytest.mark.parametrize("index", ["3", "99", "-1"])
def test_dataset_index_out_of_range_is_a_clear_error(dataset_file, tmp_path, capsys, command,
                                                     index):
    args = {"info": ["info", dataset_file],
            "reconstruct": ["reconstruct", dataset_file, "--out", tmp_path / "r.h5"],
            "convert": ["convert", dataset_file, tmp_path / "c.h5"]}[command]
    status, _, err = _cli(capsys, *args, "--index", index)
    assert status == 2
    assert f"from 0 to 2 (the file holds 3 samples), got {index}" in err
    assert "Traceback" not in err and not list(tmp_path.glob("[rc].h5"))


def test_index_of_a_single_capture_file_is_refused(cap_file, capsys):
    status, _, err = _cli(capsys, "info", cap_file, "--index", "2")
    assert status == 2 and "dataset files only" in err


# ----------------------------------------------------- 5. outputs checked before any work
def test_output_paths_are_checked_before_the_work(cap_file, tmp_path, capsys):
    (tmp_path / "adir").mkdir()
    status, _, err = _cli(capsys, "data-gen", "--n", "2", "--out", tmp_path / "adir",
                          "--no-progress")
    assert status == 2 and "is a folder; expected a file path" in err
    assert not (tmp_path / "adir.parts").exists() and not list((tmp_path / "adir").iterdir())
    # reconstruct --png onto a folder: refused before the .h5 is written
    (tmp_path / "fig.png").mkdir()
    status, _, err = _cli(capsys, "reconstruct", cap_file, "--out", tmp_path / "fig.h5",
                          "--png")
    assert status == 2 and "fig.png: is a folder" in err and not (tmp_path / "fig.h5").exists()
    # a parent that is a file
    status, _, err = _cli(capsys, "reconstruct", cap_file, "--out", cap_file / "r.h5")
    assert status == 2 and "is not a folder" in err


def test_a_failed_write_leaves_neither_output(cap_file, tmp_path, capsys, monkeypatch):
    import nlosnet.figures

    def broken(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(nlosnet.figures, "reconstruction_figure", broken)
    status, _, err = _cli(capsys, "reconstruct", cap_file, "--out", tmp_path / "r.h5",
                          "--png")
    assert status == 2 and "disk full" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap.h5"]  # no .h5, no .tmp


def test_sigterm_removes_the_temporary_file(tmp_path, capsys, monkeypatch):
    import nlosnet.cli as cli
    from nlosnet.io.atomic import atomic_path

    def slow_writer(args):
        with atomic_path(tmp_path / "out.h5") as tmp:
            tmp.write_bytes(b"half")
            os.kill(os.getpid(), signal.SIGTERM)  # as `kill PID` during the write
            raise AssertionError("SIGTERM did not stop the command")

    monkeypatch.setattr(cli, "cmd_info", slow_writer)
    assert main(["info", "x"]) == 128 + signal.SIGTERM
    assert list(tmp_path.iterdir()) == []
    assert signal.getsignal(signal.SIGTERM) is not cli._on_sigterm  # restored


def test_a_killed_writers_leftover_goes_with_the_next_write(tmp_path):
    from nlosnet.io.atomic import atomic_path

    dead = 2 ** 22 + 12345  # above the default pid_max: no process has it
    stale = tmp_path / f".r.h5.p{dead}.abcd1234.tmp"
    stale.write_bytes(b"")
    live = tmp_path / f".r.h5.p{os.getppid()}.abcd1234.tmp"  # a running writer's: kept
    live.write_bytes(b"")
    with atomic_path(tmp_path / "r.h5") as tmp:
        tmp.write_bytes(b"x")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, "r.h5"])


# --------------------------------------------------------------------- 6. a closed pipe
def test_a_closed_pipe_ends_quietly(dataset_file):
    proc = subprocess.Popen([*_exe(), "info", "--json", str(dataset_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    proc.stdout.close()  # as `| head -0`: the reader is gone before the first line
    err = proc.stderr.read().decode()
    assert proc.wait() == 128 + signal.SIGPIPE
    assert "Broken pipe" not in err and "Traceback" not in err and "error" not in err


# ------------------------------------------------------------------------------ 7. eval
def test_eval_exits_non_zero_when_a_run_failed(cap_file, tmp_path, capsys):
    # the shipped model's geometry (32 x 32 x 256) refuses this 8 x 7 x 64 capture
    status, out, err = _cli(capsys, "eval", "--data", cap_file, "--methods", "lct,shipped",
                            "--defaults-only", "--noise-n", "0", "--no-memory", "--out",
                            tmp_path / "rep", "--no-progress")
    assert status == 1 and "runs failed" in err
    assert (tmp_path / "rep" / "report.html").exists()  # the report is still written
    assert "1 of 1 captures have no ground truth" in err and "cap.h5" in err


# ------------------------------------------------------------- 8. no empty output folders
def test_refused_captures_and_missing_data_leave_no_folder(cap_file, tmp_path, capsys):
    status, _, err = _cli(capsys, "infer", ZOO / "physics_confocal32.onnx", cap_file,
                          "--out", tmp_path / "recon", "--no-progress")
    assert status == 2 and "refused" in err and not (tmp_path / "recon").exists()
    status, _, err = _cli(capsys, "train", f"data.train={tmp_path / 'no.h5'}",
                          f"data.val={tmp_path / 'no.h5'}", "--out", tmp_path / "run",
                          "--no-progress")
    assert status == 2 and "no.h5" in err and not (tmp_path / "run").exists()


# ----------------------------------------------------------------- 9. infer takes ONNX
def test_infer_given_a_checkpoint_says_how_to_export(cap_file, tmp_path, capsys):
    status, _, err = _cli(capsys, "infer", ZOO / "physics_confocal32.pt", cap_file, "--out",
                          tmp_path / "o")
    assert status == 2 and "not an ONNX model" in err and "nlosnet export" in err
    assert ".pt.json" not in err


# ------------------------------------------------------------------ 10. default method
def test_reconstruct_without_method_picks_one_for_the_kind(tmp_path, capsys):
    for kind, method in (("confocal", "lct"), ("single_laser", "rsd"), ("exhaustive", "pf")):
        src = tmp_path / f"{kind}.h5"
        write_capture(src, small_capture(kind, n=8, n_bins=64))
        status, out, _ = _cli(capsys, "reconstruct", src, "--out", tmp_path / f"{kind}_r.h5")
        assert status == 0 and f"method {method} (default; {kind.replace('_', '-')}" in out
        rec = read_reconstruction(tmp_path / f"{kind}_r.h5")
        assert rec.method == method
        assert rec.metadata["method_chosen"].startswith("default: ")


# --------------------------------------------------------- 11. no time structure, no object
@pytest.mark.parametrize("value", [0.0, 5.0, 1e9, 1e30])
def test_a_capture_without_time_structure_has_an_empty_mask(tmp_path, capsys, value):
    cap = small_capture("confocal", n=8, n_bins=64)
    src = tmp_path / "flat.h5"
    write_capture(src, cap.replace(transient=np.full_like(cap.transient, value)))
    for method in ("lct", "fbp"):
        out = tmp_path / f"{method}.h5"
        status, text, _ = _cli(capsys, "reconstruct", src, "--method", method, "--out", out)
        assert status == 0 and "no signal" in text
        rec = read_reconstruction(out)
        assert not rec.mask.any() and np.isfinite(rec.depth).all()
        assert "no_signal" in rec.metadata


# ----------------------------------------------------------- 12. moveout images a region
def test_lct_on_a_single_laser_capture_warns(tmp_path, capsys):
    src = tmp_path / "sl.h5"
    write_capture(src, small_capture("single_laser", n=8, n_bins=64))
    status, _, err = _cli(capsys, "-q", "reconstruct", src, "--method", "lct", "--out",
                          tmp_path / "r.h5")
    assert status == 0
    warned = [line for line in err.splitlines() if line.startswith("WARNING")]
    assert any("midpoints" in w and "pf" in w and "bp" in w for w in warned), err
    assert "midpoints" in read_reconstruction(tmp_path / "r.h5").metadata["warning"]
    status, _, err = _cli(capsys, "reconstruct", src, "--method", "pf", "--out",
                          tmp_path / "p.h5")
    assert status == 0 and "midpoints" not in err


# ------------------------------------------------------------------------ 13. demo
def test_demo_help_says_what_it_does_and_how_long(capsys, monkeypatch):
    import nlosnet.cli as cli

    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    text = capsys.readouterr().out
    assert "minutes" in text and "report" in text and "--no-progress" in text
    args = build_parser().parse_args(["demo"])
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert cli.progress_wanted(args)
    assert not cli.progress_wanted(build_parser().parse_args(["demo", "--no-progress"]))
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)
    assert not cli.progress_wanted(args)


# -------------------------------------------------------------------- 14. help and logs
def _options(parser, name):
    sub = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"][0]
    return sub.choices[name]


@pytest.mark.parametrize("name", ["stress", "train", "eval", "data-gen", "reconstruct",
                                  "infer", "info", "convert", "export", "demo", "simulate"])
def test_every_option_has_help(name):
    p = _options(build_parser(), name)
    missing = [a.option_strings for a in p._actions if a.option_strings and not a.help]
    assert not missing
    assert "conventions." not in p.format_help()  # a file outside the repository


def test_help_names_every_method_and_one_png_convention():
    parser = build_parser()
    text = _options(parser, "eval").format_help()
    for m in ("cgls", "sart", "admm", "lct", "fk"):
        assert m in text
    for name in ("reconstruct", "infer", "info"):
        png = [a for a in _options(parser, name)._actions if "--png" in a.option_strings][0]
        assert png.nargs == 0 and "beside" in png.help  # a switch: the figure beside the output


def test_debug_after_the_subcommand(tmp_path, capsys):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 64)
    assert main(["info", str(bad)]) == 2
    with pytest.raises(Exception):  # noqa: B017 - --debug shows the exception itself
        main(["info", str(bad), "--debug"])


def test_stress_without_progress_prints_no_log_lines(capsys):
    status, out, err = _cli(capsys, "stress", "--methods", "lct,fbp", "--cases", "all_zero",
                            "few_photons", "--no-progress")
    assert status in (0, 1) and "all_zero" in out
    assert [line for line in err.splitlines() if line.startswith("INFO")] == []
    # the log lines are still there for who asks for them
    status, _, err = _cli(capsys, "-vv", "stress", "--methods", "lct", "--cases", "all_zero",
                          "--no-progress")
    assert "stress lct all_zero" in err


# ------------------------------------------------------------- 17. reconstruction files
def test_info_summarises_and_draws_a_reconstruction(cap_file, tmp_path, capsys):
    out = tmp_path / "r.h5"
    assert _cli(capsys, "reconstruct", cap_file, "--method", "lct", "--out", out)[0] == 0
    status, text, _ = _cli(capsys, "info", out)
    assert status == 0 and "method:        lct" in text and "pixels" in text
    status, text, _ = _cli(capsys, "info", out, "--json")
    s = json.loads(text)
    assert s["format"] == "nlosnet-reconstruction" and s["volume_shape"][1:] == [7, 8]
    status, text, _ = _cli(capsys, "info", out, "--png")
    assert status == 0 and (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    status, _, err = _cli(capsys, "info", cap_file, "--png")
    assert status == 2 and "reconstruction files" in err


# ---------------------------------------------------- 18. the near end from the signal
def test_the_depth_range_starts_at_the_earliest_return():
    from nlosnet.default_scene import render_scene
    from nlosnet.reconstruct import prepare, reconstruct_capture, timing_margin

    # the nearest surface at 0.45 m: earliest return at 0.9 m of path
    rects = ((-0.3, 0.3, -0.3, 0.0, 0.45, 0.8), (-0.3, 0.3, 0.0, 0.3, 0.95, 0.8))
    cap = render_scene(rects, photons_per_point=None)
    cap = cap.replace(volume_bounds=None, metadata={})
    _, (lo, hi), notes, _ = prepare(cap)
    assert 0.45 - 0.05 <= lo < 0.45 and notes["zmin_from_signal_support"] == lo
    assert lo <= 0.45 - timing_margin(cap) / 2
    _, (lo_old, _), _, _ = prepare(cap, near_from_support=False)
    assert lo_old < 0.01
    res = reconstruct_capture(cap, "pf")
    assert res.metadata["zmin_from_signal_support"] == lo
    from nlosnet.default_scene import scene_ground_truth

    depth, mask, _ = scene_ground_truth(rects)
    far = mask & (depth > 0.9)
    assert np.median(np.abs(res.depth[far] - 0.95)) < 0.03  # the far plane at its depth


def test_nearest_depth_of_non_confocal_scans():
    import torch

    from baselines.geometry import Scan, wall_grid

    grid = wall_grid(1.0, 8)
    conf = Scan("confocal", grid, 0.01, 0.0, 10)
    assert conf.nearest_depth(0.9) == pytest.approx(0.45)
    laser = torch.tensor([[[0.2, 0.0, 0.0]]], dtype=torch.float64)
    sl = Scan("single_laser", grid, 0.01, 0.0, 10, laser)
    z = sl.nearest_depth(1.2)
    # the voxel farthest from the laser at depth z answers exactly at 1.2 m
    s = grid.reshape(-1, 3)
    d = torch.linalg.norm(s[:, :2] - laser.reshape(3)[:2], dim=1).max()
    assert float(torch.sqrt(d ** 2 + z ** 2) + z) == pytest.approx(1.2)
    assert sl.nearest_depth(0.1) == 0.0
