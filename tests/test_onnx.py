"""ONNX export and onnxruntime inference: parity with torch for every family, the sidecar,
clear errors (corrupted file, hash mismatch, wrong geometry), captures fitted to the model's
geometry and maps back on their own grid, and an inference path that never imports torch.

Models here are tiny (8 x 8 scans, 64 bins, untrained), except the shipped-model checks.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from nlosnet.models import MODELS, CaptureGeometry, build_model

from conftest import REAL_DATA, REPO

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

GEOM = CaptureGeometry(wall_size=0.8, n_points=8, n_bins=64, delta_t=0.03, z_min=0.3,
                     z_max=0.9)
TINY = {"unet": {"base": 8, "levels": 2, "depth_bins": 8, "evidence": True},
        "physics": {"base": 8, "levels": 2, "planes": 8, "norm": "batch"},
        "unrolled": {"base": 8, "levels": 2, "planes": 8, "iterations": 2}}
PARITY = 1e-4  # max |onnxruntime - torch| relative to each output's range (float32)


def _checkpoint(path, family, seed=0, geometry=GEOM, options=None):
    options = TINY[family] if options is None else options
    torch.manual_seed(seed)
    model = build_model(family, geometry, **options).eval()
    if family == "physics":  # non-trivial BatchNorm statistics, as after training
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    cfg = {"model": {"family": family, "options": options}, "seed": seed}
    torch.save({"model": model.state_dict(), "config": json.dumps(cfg),
                "geometry": json.dumps(geometry.to_dict())}, path)
    return model


def _capture(geometry=GEOM, factor=1, bin_div=1, extra_bins=0, seed=0):
    """A confocal capture of two patches rendered by the forward model, Poisson noise; a scan
    ``factor`` times finer, bins ``bin_div`` times narrower, ``extra_bins`` more bins."""
    from baselines import Scan, ThreeBounceOperator, VoxelGrid
    from nlosnet.capture import Capture
    from nlosnet.grids import wall_grid

    g = geometry
    n = g.n_points * factor
    grid = wall_grid(g.wall_size, n)
    c = grid[0, :, 0]
    zs = np.linspace(g.z_min + 0.05, g.z_max - 0.05, 6)
    vox = VoxelGrid(torch.as_tensor(c), torch.as_tensor(c), torch.as_tensor(zs))
    rho = torch.zeros(1, 6, n, n, dtype=torch.float64)
    rho[0, 1, n // 4:n // 2, n // 4:n // 2] = 1.0
    rho[0, 4, n // 2:3 * n // 4, n // 2:n] = 0.6
    dt = g.delta_t / bin_div
    op = ThreeBounceOperator(Scan("confocal", grid, dt, 0.0, g.n_bins * bin_div + extra_bins),
                             vox)
    y = op.A(rho)[0].numpy()
    y = y / y.sum(0).mean() * 1e3 + 0.01
    counts = np.random.default_rng(seed).poisson(y).astype(np.float32)
    return Capture(transient=counts, kind="confocal", sensor_grid_xyz=grid, delta_t=dt)


def _rel_diff(ref: np.ndarray, got: np.ndarray) -> float:
    rng = float(np.ptp(ref)) or 1.0
    return float(np.abs(got - ref).max() / rng)


def _run_cli(*args, env=None):
    cmd = [sys.executable, "-m", "nlosnet.cli", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, "PYTHONWARNINGS": "ignore", **(env or {})})


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """family -> (torch model, .onnx path, sidecar), exported through the CLI."""
    d = tmp_path_factory.mktemp("onnx")
    out = {}
    for family in sorted(MODELS):
        model = _checkpoint(d / f"{family}.pt", family)
        proc = _run_cli("export", d / f"{family}.pt", "--out", d / f"{family}.onnx")
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "onnxruntime vs torch" in proc.stdout
        side = json.loads((d / f"{family}.onnx.json").read_text())
        out[family] = (model, d / f"{family}.onnx", side)
    return out


@pytest.mark.parametrize("family", sorted(MODELS))
def test_export_matches_torch_in_onnxruntime(exported, family):
    from nlosnet.export import OUTPUTS, sha256_file

    model, path, side = exported[family]
    onnx.checker.check_model(str(path), full_check=True)
    proto = onnx.load(str(path))
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["nlosnet.family"] == family
    assert json.loads(meta["nlosnet.geometry"]) == GEOM.to_dict()
    assert proto.opset_import[0].version >= 18
    assert side["sha256"] == sha256_file(path) and side["family"] == family
    assert side["geometry"] == GEOM.to_dict() and len(side["config_sha256"]) == 64
    assert side["parity"]["verified"] and side["package_version"]
    assert side["normalisation"]["background_bins"] == 18
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["transient"]
    assert [o.name for o in sess.get_outputs()] == list(OUTPUTS)
    gen = torch.Generator().manual_seed(1)
    inputs = {"random": torch.rand(3, 64, 8, 8, generator=gen) * 5,  # a batch of 3: dynamic
              "rendered": torch.from_numpy(np.stack([_capture(seed=s).transient
                                                     for s in range(2)]))}
    for what, x in inputs.items():
        with torch.no_grad():
            ref = model(x).numpy()
        got = sess.run(None, {"transient": x.numpy()})
        for i, name in enumerate(OUTPUTS):
            assert got[i].shape == (x.shape[0], 8, 8)
            assert _rel_diff(ref[:, i], got[i]) <= PARITY, (what, name)


def _export_with_parity(pt, model, x):
    """Export the checkpoint ``pt`` through the CLI and check onnxruntime's maps on ``x``
    against ``model``'s (computed first); returns the sidecar."""
    onnx = pt.with_suffix(".onnx")
    proc = _run_cli("export", pt, "--out", onnx)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with torch.no_grad():
        ref = model(x).numpy()
    sess = ort.InferenceSession(str(onnx), providers=["CPUExecutionProvider"])
    got = sess.run(None, {"transient": x.numpy()})
    for i in range(3):
        assert _rel_diff(ref[:, i], got[i]) <= PARITY, i
    return json.loads(onnx.with_name(onnx.name + ".json").read_text())


@pytest.mark.parametrize("family,views", [
    ("physics", 2), pytest.param("physics", 8, marks=pytest.mark.slow),
    pytest.param("unet", 4, marks=pytest.mark.slow)])
def test_a_model_averaging_views_exports_with_parity(tmp_path, family, views):
    """``views``: the turned copies, their batch and the turning back are in the graph."""
    model = _checkpoint(tmp_path / "v.pt", family, options={**TINY[family], "views": views})
    x = torch.from_numpy(np.stack([_capture(seed=s).transient for s in range(3)]))
    _export_with_parity(tmp_path / "v.pt", model, x)
    with torch.no_grad():
        one = build_model(family, GEOM, **TINY[family]).eval()
        one.load_state_dict(model.state_dict())
        assert not np.allclose(one(x).numpy()[:, 2], model(x).numpy()[:, 2],
                               atol=1e-4)  # views matter


def test_the_views_and_refinement_export_without_shape_arithmetic(tmp_path):
    """Every size but the batch is a constant of the graph: no Shape (nor the ops computing
    from it, a few microseconds a node in onnxruntime) in a physics model with learned
    features, views and the refinement; the batch still varies (1 and 3 captures, the same
    maps)."""
    from nlosnet.export import export_onnx

    opts = {**TINY["physics"], "views": 4, "refine": 0.04, "refine_fallback": 0.05}
    model = _checkpoint(tmp_path / "s.pt", "physics", options=opts)
    export_onnx(tmp_path / "s.pt", tmp_path / "s.onnx")
    ops = {n.op_type for n in onnx.load(str(tmp_path / "s.onnx")).graph.node}
    assert not ops & {"Shape", "Size"}, sorted(ops)  # where shape arithmetic starts
    x = torch.from_numpy(np.stack([_capture(seed=s).transient for s in range(3)]))
    sess = ort.InferenceSession(str(tmp_path / "s.onnx"), providers=["CPUExecutionProvider"])
    with torch.no_grad():
        ref = model(x).numpy()
    three = sess.run(None, {"transient": x.numpy()})
    one = sess.run(None, {"transient": x[1:2].numpy()})
    for i in range(3):
        assert _rel_diff(ref[:, i], three[i]) <= PARITY, i
        np.testing.assert_allclose(one[i], three[i][1:2], rtol=1e-5, atol=1e-5)


def test_a_model_served_on_interleaved_sub_scans_exports_with_parity(tmp_path):
    """``subscans = 2``: the graph takes the scan of twice the trained points per side
    (its sidecar's geometry), splits it, runs the learned layers on the four sub-scans,
    interleaves their maps and refines the depth on the dense scan, with no shape
    arithmetic; onnxruntime matches torch."""
    from nlosnet.export import export_onnx
    from nlosnet.infer import OnnxModel

    opts = {**TINY["physics"], "views": 4, "refine": 0.04, "refine_lateral": 2,
            "subscans": 2}
    model = _checkpoint(tmp_path / "d.pt", "physics", options=opts)
    assert model.geometry.n_points == 2 * GEOM.n_points
    export_onnx(tmp_path / "d.pt", tmp_path / "d.onnx")
    ops = {n.op_type for n in onnx.load(str(tmp_path / "d.onnx")).graph.node}
    assert not ops & {"Shape", "Size"}, sorted(ops)
    served = OnnxModel(tmp_path / "d.onnx")
    assert served.geometry == model.geometry
    assert any("4 interleaved 8x8 sub-scans" in step
               for step in served.sidecar["normalisation"]["inside_graph"])
    x = torch.from_numpy(np.stack([_capture(factor=2, seed=s).transient for s in range(2)]))
    assert x.shape[-1] == 2 * GEOM.n_points
    with torch.no_grad():
        ref = model(x).numpy()
    got = served.run(x.numpy())
    for i, out in enumerate(("albedo", "mask_logit"), 1):
        assert _rel_diff(ref[:, i], got[out]) <= PARITY, out
    _assert_depth_parity(ref[:, 0], got["depth"], 0.04)


def test_a_local_soft_argmax_exports_with_parity(tmp_path):
    """``depth_window``: the argmax and the window around it are in the graph."""
    model = _checkpoint(tmp_path / "w.pt", "physics",
                        options={**TINY["physics"], "depth_window": 1})
    x = torch.from_numpy(np.stack([_capture(seed=s).transient for s in range(2)]))
    _export_with_parity(tmp_path / "w.pt", model, x)
    with torch.no_grad():
        ref = model(x).numpy()
        model.head.window = 0
        assert not np.allclose(model(x).numpy()[:, 0], ref[:, 0], atol=1e-5)  # it matters


@pytest.mark.parametrize("lateral", [1, 2])
def test_the_depth_refinement_and_the_albedo_gate_export_with_parity(tmp_path, lateral):
    """``refine`` (a second LCT, the peak search: rounding, gathers, an argmax; with
    ``refine_lateral = 2`` on 2 x 2 means, interpolated back bilinearly, the whole profile
    searched below half its strongest return, ``refine_fallback``, its LCT on half its
    frequencies along v, ``refine_band``, and a lone return past the window's end taken,
    ``refine_climb``) and
    ``albedo_in_mask`` (the mask's probability, written with ``nlosnet.models.unet.sigmoid``:
    with ``torch.sigmoid``, onnxruntime's own kernel, the shipped default gated this way
    was 1.2e-4 of the albedo's range off, past the limit) are in the graph, to float32
    rounding."""
    opts = {**TINY["physics"], "refine": 0.06, "albedo_in_mask": True,
            "refine_lateral": lateral, "refine_fallback": 0.5 * (lateral - 1),
            "refine_band": 1.0 - 0.5 * (lateral - 1), "refine_climb": 0.3 * (lateral - 1)}
    model = _checkpoint(tmp_path / "r.pt", "physics", options=opts)
    x = torch.from_numpy(np.stack([_capture(seed=s).transient for s in range(3)]))
    _export_with_parity(tmp_path / "r.pt", model, x)
    proto = onnx.load(str(tmp_path / "r.onnx"))
    inits = {t.name: t for t in proto.graph.initializer}
    convs = [n for n in proto.graph.node if n.op_type == "Conv" and n.input[1] in inits]
    assert convs and all(inits[n.input[1]].dims[1] % 8 == 0 for n in convs)  # whole blocks
    with torch.no_grad():
        plain = build_model("physics", GEOM, **TINY["physics"]).eval()
        plain.load_state_dict(model.state_dict())
        ref, got = plain(x).numpy(), model(x).numpy()
    assert not np.allclose(got[:, 0], ref[:, 0], atol=1e-5)  # the refinement moved depth
    assert not np.allclose(got[:, 1], ref[:, 1], atol=1e-5)  # the gate dimmed albedo


def test_bench_onnx_times_a_checkpoint_with_other_inference_settings(tmp_path):
    """``bench/bench_onnx.py --model PATH@KEY=VALUE``: the checkpoint is exported with those
    settings in place of its own (the weights as they are), so a setting's cost is timed
    beside the model as shipped; settings on an exported file, or names that are not
    inference settings, are refused before any work."""
    import importlib.util
    from pathlib import Path

    from nlosnet.models import load_checkpoint

    spec = importlib.util.spec_from_file_location("bench_onnx",
                                                  REPO / "bench" / "bench_onnx.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    opts = {**TINY["physics"], "refine": 0.06}
    model = _checkpoint(tmp_path / "r.pt", "physics", options=opts)
    out = tmp_path / "out"
    out.mkdir()
    pt, onnx_path = bench._resolve(f"{tmp_path / 'r.pt'}@refine_band=0.5,views=2", out, 3)
    assert pt.parent == out and onnx_path.exists() and onnx_path.parent == out
    again = load_checkpoint(pt)
    assert again.refiner.lct.band == 0.5 and again.views == 2
    assert load_checkpoint(tmp_path / "r.pt").refiner.lct.band == 1.0  # left as it was
    torch.testing.assert_close(again.state_dict(), model.state_dict(), rtol=0, atol=0)
    assert Path(f"{onnx_path}.json").exists()  # exported with its parity checked
    with pytest.raises(SystemExit, match="checkpoint or a shipped name"):
        bench._resolve(f"{onnx_path}@refine=0", out)
    with pytest.raises(SystemExit, match="not an inference setting"):
        bench._resolve(f"{tmp_path / 'r.pt'}@planes=4", out)


def test_convolutions_get_whole_channel_blocks_and_the_same_function(tmp_path):
    """:func:`nlosnet.export._pad_conv_channels`: a convolution whose input channels are not
    a multiple of 8 reads its input padded with zero channels (one Pad for two readers),
    and onnxruntime's outputs are the graph's before the pass, to float32 rounding."""
    from nlosnet.export import _pad_conv_channels

    class Two(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.a, self.b = torch.nn.Conv2d(5, 4, 3, padding=1), torch.nn.Conv2d(5, 3, 1)
            self.c = torch.nn.Conv2d(7, 2, 1)  # reads a 7-channel concatenation

        def forward(self, x):
            y = torch.cat([self.a(x), self.b(x)], 1)
            return self.c(y)

    x = torch.randn(2, 5, 6, 6)
    path = tmp_path / "two.onnx"
    torch.onnx.export(Two(), (x,), str(path), input_names=["x"], dynamo=False)
    proto = onnx.load(str(path))
    before = ort.InferenceSession(proto.SerializeToString()).run(None, {"x": x.numpy()})[0]
    assert _pad_conv_channels(proto) == 2
    onnx.checker.check_model(proto, full_check=True)
    inits = {t.name: t for t in proto.graph.initializer}
    convs = [n for n in proto.graph.node if n.op_type == "Conv"]
    assert all(inits[n.input[1]].dims[1] % 8 == 0 for n in convs)
    assert [n.op_type for n in proto.graph.node].count("Pad") == 2
    after = ort.InferenceSession(proto.SerializeToString()).run(None, {"x": x.numpy()})[0]
    np.testing.assert_allclose(after, before, rtol=1e-5, atol=1e-6)
    assert _pad_conv_channels(proto) == 0  # nothing left to pad


@pytest.mark.parametrize("residual", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_a_model_on_bin_sums_exports_with_parity_and_says_so(tmp_path, residual):
    """``counts_binning``: the sums are taken inside the graph, which matches torch (also
    with the U-Net's residual blocks, whose BatchNorms onnxruntime folds into the
    convolutions before the shortcut's addition)."""
    model = _checkpoint(tmp_path / "cb.pt", "physics",
                        options={**TINY["physics"], "counts_binning": 2,
                                 "residual": residual})
    x = torch.from_numpy(np.stack([_capture(seed=s).transient for s in range(2)]))
    side = _export_with_parity(tmp_path / "cb.pt", model, x)
    assert side["normalisation"]["inside_graph"][0] == "counts summed over each 2 " \
        "consecutive bins"
    assert side["normalisation"]["background_bins"] == 18


@pytest.mark.parametrize("depth_bins", [0, 6])
def test_maps_keep_their_relative_precision_near_zero_in_onnxruntime(tmp_path, depth_bins):
    """Albedo (and the sigmoid depth) of strongly negative logits, as a model gives on a
    capture it sees nothing in: onnxruntime's own Sigmoid is off by ~6e-8 absolute, which is
    all of an albedo of 1e-7; the head's written-out logistic keeps both runtimes within a
    few float32 ulps of each other, relative to the value itself."""
    from nlosnet.export import OPSET, _export_graph, _maps_wrapper
    from nlosnet.models.unet import MapsHead

    head = MapsHead(0.3, 0.9, depth_bins=depth_bins).eval()
    c = head.channels
    raw = torch.linspace(-85.0, 30.0, 16 * 16).view(1, 1, 16, 16).repeat(1, c, 1, 1)
    path = tmp_path / "head.onnx"
    _export_graph(_maps_wrapper(head), raw, path, OPSET)  # as the models are exported
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {"transient": raw.numpy()})
    with torch.no_grad():
        ref = head(raw).numpy()
    exact = torch.sigmoid(raw[:, c - 2].double()).numpy()  # the albedo channel's logits
    for albedo in (ref[:, 1], got[1]):
        rel = np.abs(albedo - exact) / exact
        assert rel.max() <= 1e-5, rel.max()
    assert np.abs(got[0] - ref[:, 0]).max() <= 1e-6
    assert got[0].min() >= 0.3  # the sigmoid depth never falls below z_min


def test_export_fails_naming_the_operator_and_writes_nothing(tmp_path, monkeypatch):
    """An LCT layer left in its FFT form cannot go through the TorchScript exporter: the
    error names the operator, and neither the .onnx nor its sidecar is left behind."""
    from nlosnet import export
    from nlosnet.export import ExportError, export_onnx

    _checkpoint(tmp_path / "p.pt", "physics")
    monkeypatch.setattr(export, "set_lct_impl", lambda model, impl: [])
    with pytest.raises(ExportError, match=r"operator .*aten::fft_rfftn.* is not supported"):
        export_onnx(tmp_path / "p.pt", tmp_path / "p.onnx")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.pt"]
    proc = _run_cli("export", tmp_path / "missing.pt", "--out", tmp_path / "m.onnx")
    assert proc.returncode == 2 and "missing.pt: no such checkpoint" in proc.stderr


def test_infer_fits_captures_and_writes_maps_on_their_own_grid(exported, tmp_path):
    """A capture scanned twice as finely, with bins half as wide and a longer window is
    cropped and binned (each step reported), and its maps come back at 16 x 16; folders,
    globs, dataset files and --batch work; the maps equal a direct onnxruntime run."""
    from nlosnet.infer import OnnxModel, fit_capture
    from nlosnet.io import write_capture
    from nlosnet.io.nlosnet_h5 import write_dataset
    from nlosnet.io.recon import read_reconstruction

    _, path, _ = exported["physics"]
    src = tmp_path / "in"
    fine = _capture(factor=2, bin_div=2, extra_bins=20)
    write_capture(src / "fine.h5", fine)
    write_capture(src / "plain.h5", _capture(seed=3))
    cap = _capture(seed=4)
    n = 3
    write_dataset(tmp_path / "set.h5", cap, np.stack([cap.transient] * n),
                  np.zeros((n, 8, 8)), np.zeros((n, 8, 8), bool), np.zeros((n, 8, 8)),
                  seeds=list(range(n)), scene_specs=[{}] * n)
    out = tmp_path / "out"
    proc = _run_cli("infer", path, src, str(tmp_path / "se*.h5"), "--out", out, "--png",
                    "--batch", "2", "--threads", "1", "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "time cropped to bins [0, 128) of 148" in proc.stdout
    assert "2 bins of 0.015 m summed" in proc.stdout
    assert "served at 2x the model's density" in proc.stdout  # 1e3 counts a point
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["fine.h5", "fine.png", "plain.h5", "plain.png",
                            *[f"set_{i:05d}{e}" for i in range(n) for e in (".h5", ".png")]])
    rec = read_reconstruction(out / "fine.h5")
    assert rec.depth.shape == rec.mask.shape == (16, 16)
    assert rec.method == "onnx:physics.onnx" and rec.runtime_s > 0
    assert rec.metadata["fitted"] and rec.metadata["model_sha256"]
    model = OnnxModel(path)
    fit = fit_capture(fine, model.geometry)
    assert fit.phases == 2 and fit.transient.shape == (model.geometry.n_bins, 16, 16)
    direct = model.run(fit.inputs())["depth"]  # the four interleaved 8 x 8 sub-scans
    for j, (a, b) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
        np.testing.assert_allclose(rec.depth[a::2, b::2], direct[j], atol=1e-6)
    assert not np.array_equal(rec.depth[::2, ::2], rec.depth[1::2, 1::2])  # not 2 x 2 blocks
    # with few counts a point the blocks are summed, and the maps repeated back over them
    sparse = fit_capture(fine.replace(transient=np.floor(fine.transient / 16)), model.geometry)
    assert sparse.phases == 1 and sparse.transient.shape == (model.geometry.n_bins, 8, 8)
    assert any("summed in blocks" in s and "counts above background" in s
               for s in sparse.steps), sparse.steps
    same = [read_reconstruction(out / f"set_{i:05d}.h5").depth for i in range(n)]
    np.testing.assert_allclose(same[0], same[2], atol=1e-6)  # batch of 2, then of 1


def test_infer_errors_are_clear_and_exit_non_zero(exported, tmp_path):
    import shutil

    from nlosnet.io import write_capture

    _, path, side = exported["unet"]
    good = tmp_path / "good.h5"
    write_capture(good, _capture())
    cases = {}
    # a corrupted model with a sidecar that matches it: onnxruntime refuses the bytes
    bad = tmp_path / "corrupt.onnx"
    data = bytearray(path.read_bytes())
    data[len(data) // 3:len(data) // 3 + 4096] = b"\xff" * 4096
    bad.write_bytes(bytes(data[: len(data) // 2]))
    from nlosnet.export import sha256_file

    (tmp_path / "corrupt.onnx.json").write_text(json.dumps({**side,
                                                            "sha256": sha256_file(bad)}))
    cases["corrupt"] = (bad, good, "corrupt.onnx: not a loadable ONNX model")
    # a model whose bytes do not match its sidecar's sha256
    swapped = tmp_path / "swapped.onnx"
    shutil.copy(exported["physics"][1], swapped)
    shutil.copy(str(path) + ".json", str(swapped) + ".json")
    cases["hash"] = (swapped, good, "does not match its sidecar's field 'sha256'")
    nosc = tmp_path / "nosidecar.onnx"
    shutil.copy(path, nosc)
    cases["sidecar"] = (nosc, good, "nosidecar.onnx.json: missing")
    # a capture of another wall region, and one whose window is too short
    wide = tmp_path / "wide.h5"
    from nlosnet.grids import wall_grid

    cap = _capture()
    write_capture(wide, cap.replace(sensor_grid_xyz=wall_grid(2.0, 8)))
    cases["geometry"] = (path, wide, "field 'sensor_grid_xyz': this model takes a 0.8 m")
    short = tmp_path / "short.h5"
    write_capture(short, cap.replace(transient=cap.transient[:40]))
    cases["window"] = (path, short, "field 't_start': time window [0, 1.2) m")
    odd = tmp_path / "odd.h5"
    write_capture(odd, cap.replace(delta_t=0.02))
    cases["bins"] = (path, odd, "field 'delta_t': bin width 0.02 m")
    for name, (model, capture, message) in cases.items():
        proc = _run_cli("infer", model, capture, "--out", tmp_path / name, "--no-progress")
        assert proc.returncode == 2, (name, proc.stderr)
        assert message in proc.stderr, (name, proc.stderr)
        assert "Traceback" not in proc.stderr
        assert not (tmp_path / name / f"{capture.stem}.h5").exists()
    # one refused capture among good ones: the good ones are written, the exit is non-zero
    proc = _run_cli("infer", path, good, wide, "--out", tmp_path / "mixed", "--no-progress")
    assert proc.returncode == 2 and "1 of 2 captures refused, 1 written" in proc.stderr
    assert (tmp_path / "mixed" / "good.h5").exists()
    assert not (tmp_path / "mixed" / "wide.h5").exists()


def test_inference_never_imports_torch(exported, tmp_path):
    """nlosnet infer with torch made unimportable: it runs, and torch is never loaded."""
    from nlosnet.io import write_capture

    _, path, _ = exported["unrolled"]
    write_capture(tmp_path / "c.h5", _capture())
    code = ("import sys; sys.modules['torch'] = None\n"  # any 'import torch' raises
            "from nlosnet.cli import main\n"
            f"rc = main(['infer', {str(path)!r}, {str(tmp_path / 'c.h5')!r}, '--out', "
            f"{str(tmp_path / 'out')!r}, '--no-progress'])\n"
            "heavy = [m for m in ('torch', 'kornia', 'scipy', 'skimage') "
            "if sys.modules.get(m) is not None]\n"
            "heavy += [m for m in sys.modules if m.startswith('baselines.') "
            "and m != 'baselines.registry']\n"
            "print('imported:', heavy); sys.exit(rc or (1 if heavy else 0))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-2000:]
    assert "imported: []" in proc.stdout
    assert (tmp_path / "out" / "c.h5").exists()


@pytest.mark.parametrize("name", ["physics_confocal32",
                                  pytest.param("physics_confocal64", marks=pytest.mark.slow)])
def test_the_shipped_onnx_model_matches_its_checkpoint(name):
    """nlosnet/zoo/<name>.onnx (the default, and the 64 x 64 model): its sidecar's hash,
    and parity with the .pt on random counts and on the demo scene at the model's
    geometry (and on the real captures, when present)."""
    from nlosnet import zoo
    from nlosnet.default_scene import render_scene
    from nlosnet.infer import OnnxModel

    model = OnnxModel(zoo.ZOO / f"{name}.onnx", threads=2)
    torch_model = zoo.load(name)
    g = torch_model.geometry
    assert model.geometry == g
    assert model.sidecar["family"] == torch_model.family
    n = g.n_points
    inputs = [torch.poisson(torch.full((2, 256, n, n), 0.2)),
              render_scene(config=g, photons_per_point=1e3).to_tensor(batch=True)]
    inputs += _real_inputs(n)
    window = torch_model.refiner.window if torch_model.refiner is not None else 0.0
    for x in inputs:
        with torch.no_grad():
            ref = torch_model(x).numpy()
        got = model.run(x.numpy())
        for i, out in enumerate(("albedo", "mask_logit"), 1):
            assert _rel_diff(ref[:, i], got[out]) <= PARITY, out
        _assert_depth_parity(ref[:, 0], got["depth"], window)


def _assert_depth_parity(ref: np.ndarray, got: np.ndarray, window: float) -> None:
    """Depth parity to :data:`PARITY` of the range; with the LCT peak refinement
    (``window`` > 0 m), whose argmax and flatness test are discontinuous in their input,
    on all but 1 % of the pixels (near-ties decided the other way by float32 rounding),
    the rest within two windows and a cell (two peaks, each within the window of the same
    model depth and moved by up to half a cell of the refining LCT's grid)."""
    bad = np.abs(got - ref) > PARITY * (float(np.ptp(ref)) or 1.0)
    if not window:
        assert not bad.any(), float(np.abs(got - ref).max())
        return
    assert bad.mean() <= 0.01, float(bad.mean())
    assert float(np.abs(got - ref).max()) <= 2 * window + 0.01


def _real_inputs(n: int = 32):
    """The real Stanford captures' counts binned to n x n x 256 (as model inputs: their
    geometry differs, so this checks the numerics on real count statistics only; captures
    of fewer points than n are left out)."""
    if not REAL_DATA.is_dir():
        return []
    from nlosnet.io import read_capture

    out = []
    for p in sorted(REAL_DATA.glob("*.mat")):
        cap = read_capture(p)
        tr = np.asarray(cap.transient, np.float64)
        t, h, w = tr.shape
        fy, fx = h // n, w // n
        if not fy or not fx:
            continue
        tr = tr[:, :n * fy, :n * fx].reshape(t, n, fy, n, fx).sum((2, 4))
        ft = max(1, t // 256)
        tr = tr[:256 * ft].reshape(-1, ft, n, n).sum(1)[:256]
        tr = np.pad(tr, ((0, 256 - tr.shape[0]), (0, 0), (0, 0)))
        out.append(torch.from_numpy(tr.astype(np.float32))[None])
    return out
