"""Models and training: shapes, a step lowers the loss, overfitting one batch, exact resume,
geometry refusal, config errors, DDP with two processes.

Datasets here are tiny (8 x 8 scans, 64 bins) and rendered with the forward model, so the file
needs no Mitsuba and runs in well under a minute.
"""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from nlosnet.models import MODELS, CaptureGeometry, build_model

from conftest import REPO

GEOM = CaptureGeometry(wall_size=0.8, n_points=8, n_bins=64, delta_t=0.03, z_min=0.3,
                     z_max=0.9)
TINY = {"unet": {"base": 8, "levels": 2}, "physics": {"base": 8, "levels": 2, "planes": 8},
        "unrolled": {"base": 8, "levels": 2, "planes": 8, "iterations": 2}}


def _dataset(path, n, seed):
    """Rectangles at random depths rendered by the forward model, with ground truth."""
    from baselines import Scan, ThreeBounceOperator, VoxelGrid
    from nlosnet.capture import Capture
    from nlosnet.grids import wall_grid
    from nlosnet.io.nlosnet_h5 import write_dataset

    rng = np.random.default_rng(seed)
    grid = wall_grid(GEOM.wall_size, GEOM.n_points)
    c = grid[0, :, 0]
    zs = np.linspace(0.35, 0.85, 11)
    vox = VoxelGrid(torch.as_tensor(c), torch.as_tensor(c), torch.as_tensor(zs))
    op = ThreeBounceOperator(Scan("confocal", grid, GEOM.delta_t, 0.0, GEOM.n_bins), vox)
    clean, depth, mask, albedo, specs = [], [], [], [], []
    for _ in range(n):
        rho = np.zeros((11, 8, 8))
        iz = int(rng.integers(0, 11))
        y0, x0 = rng.integers(0, 5, 2)
        h, w = rng.integers(2, 4, 2)
        a = float(rng.uniform(0.3, 1.0))
        rho[iz, y0:y0 + h, x0:x0 + w] = a
        y = op.A(torch.as_tensor(rho)[None])[0].numpy()
        clean.append(y / max(y.sum(0).mean(), 1e-30) * 1e3)
        m = rho.max(0) > 0
        mask.append(m)
        depth.append(np.where(m, zs[iz], 0.0))
        albedo.append(np.where(m, a, 0.0))
        specs.append({"iz": iz})
    clean = np.stack(clean).astype(np.float32)
    noisy = np.random.default_rng(seed + 1).poisson(clean).astype(np.float32)
    tmpl = Capture(transient=clean[0], kind="confocal", sensor_grid_xyz=grid,
                   delta_t=GEOM.delta_t,
                   volume_bounds=np.array([[-0.4, -0.4, GEOM.z_min], [0.4, 0.4, GEOM.z_max]]))
    write_dataset(path, tmpl, noisy, np.stack(depth), np.stack(mask), np.stack(albedo),
                  seeds=list(range(n)), scene_specs=specs,
                  extra={"transient_clean": clean})
    return path


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("train_data")
    return _dataset(d / "train.h5", 32, 0), _dataset(d / "val.h5", 8, 100)


def _cfg(data, family="unet", **optim):
    from train.config import load

    tr, va = data
    over = [f"data.train={tr}", f"data.val={va}", f"model.family={family}",
            f"model.options={json.dumps(TINY[family])}", "optim.batch_size=8",
            "optim.epochs=3", "threads=1"]
    over += [f"optim.{k}={v}" for k, v in optim.items()]
    return load(None, over)


def _interrupt_and_resume(cfg, tmp_path, full: str):
    """Train ``cfg`` in ``tmp_path / "cut"``, "interrupted" after epoch 1 (as a kill after that
    checkpoint would), then resumed: its last weights must equal those of the uninterrupted
    run in ``tmp_path / full`` exactly."""
    from train.loop import train

    short = {**cfg, "optim": {**cfg["optim"], "time_budget_min": 1e-9}}
    train(short, tmp_path / "cut", progress=False)
    assert json.loads((tmp_path / "cut" / "last.json").read_text())["epoch"] == 1
    train(cfg, tmp_path / "cut", resume=True, progress=False)
    a = torch.load(tmp_path / full / "last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    return a


def _assert_steps_lower_the_loss(model, pred, tau, d, a, m, cfg, steps=3):
    """A few Adam steps on one batch lower the loss below that of ``pred``."""
    from train.loop import losses

    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = losses(pred, d, a, m, cfg["loss"]).item()
    for _ in range(steps):
        loss = losses(model(tau), d, a, m, cfg["loss"])
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert losses(model(tau), d, a, m, cfg["loss"]).item() < before


@pytest.mark.parametrize("family", sorted(MODELS))
def test_models_map_transients_to_maps_and_a_step_lowers_the_loss(family, data):
    from train.data import DatasetArrays, batches

    torch.manual_seed(0)
    model = build_model(family, GEOM, **TINY[family])
    cfg = _cfg(data, family)
    ds = DatasetArrays(data[0])
    tau, d, a, m = next(batches(ds, cfg, 1, train=True))
    pred = model(tau)
    assert pred.shape == (8, 3, 8, 8)
    assert ((pred[:, 0] >= GEOM.z_min) & (pred[:, 0] <= GEOM.z_max)).all()
    assert ((pred[:, 1] >= 0) & (pred[:, 1] <= 1)).all()
    _assert_steps_lower_the_loss(model, pred, tau, d, a, m, cfg)
    # counts from 1e2 to 1e8 per point: the normalised input makes the output scale-free
    with torch.no_grad():
        torch.testing.assert_close(model(tau * 1e5), model(tau), atol=2e-3, rtol=2e-3)


@pytest.mark.parametrize("options", [
    {"encoder": "mlp"}, {"encoder": "spatial", "falloff": True}, {"encoder": "conv"},
    {"depth_bins": 8}, {"depth_bins": 8, "encoder": "spatial"}])
def test_unet_options_give_maps_in_range_and_learn(options, data):
    from train.data import DatasetArrays, batches

    torch.manual_seed(0)
    model = build_model("unet", GEOM, **TINY["unet"], **options)
    cfg = _cfg(data)
    tau, d, a, m = next(batches(DatasetArrays(data[0]), cfg, 1, train=True))
    pred = model(tau)
    assert pred.shape == (8, 3, 8, 8) and torch.isfinite(pred).all()
    assert ((pred[:, 0] >= GEOM.z_min) & (pred[:, 0] <= GEOM.z_max)).all()
    _assert_steps_lower_the_loss(model, pred, tau, d, a, m, cfg)
    with pytest.raises(ValueError, match="encoder"):
        build_model("unet", GEOM, encoder="transformer")


@pytest.mark.parametrize("options", [{"counts_binning": 2},
                                     {"counts_binning": 4, "features": 0},
                                     {"residual": True, "features": 0, "norm": "batch"}])
def test_physics_options_give_maps_in_range_and_learn(options, data):
    from train.data import DatasetArrays, batches

    torch.manual_seed(0)
    model = build_model("physics", GEOM, **{**TINY["physics"], **options})
    cfg = _cfg(data, "physics")
    tau, d, a, m = next(batches(DatasetArrays(data[0]), cfg, 1, train=True))
    pred = model(tau)
    assert pred.shape == (8, 3, 8, 8) and torch.isfinite(pred).all()
    assert ((pred[:, 0] >= GEOM.z_min) & (pred[:, 0] <= GEOM.z_max)).all()
    assert model.encode.net[0].in_channels == GEOM.n_bins // options.get("counts_binning", 1)
    _assert_steps_lower_the_loss(model, pred, tau, d, a, m, cfg)
    with torch.no_grad():  # still free of the photon budget's scale
        torch.testing.assert_close(model(tau * 1e5), model(tau), atol=2e-3, rtol=2e-3)


def test_residual_blocks_add_their_shortcut():
    """A :class:`ResBlock` whose body outputs zero is SiLU of its shortcut: the input itself
    when the channels stay, its 1x1 convolution when they change; the U-Net uses them only
    when asked."""
    from nlosnet.models.unet import ResBlock, UNet2D

    torch.manual_seed(0)
    x = torch.randn(2, 6, 8, 8)
    for cin, cout in ((6, 6), (6, 10)):
        blk = ResBlock(cin, cout, "batch").eval()
        with torch.no_grad():
            blk.body[-1].weight.zero_()
            blk.body[-1].bias.zero_()
        want = F.silu(x if cin == cout else blk.skip(x))
        torch.testing.assert_close(blk(x), want)
        assert isinstance(blk.skip, torch.nn.Identity) == (cin == cout)
    assert not any(isinstance(m, ResBlock) for m in UNet2D(6, 3, 8, 2).modules())
    assert sum(isinstance(m, ResBlock) for m in UNet2D(6, 3, 8, 2, residual=True).modules()) == 5


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_heads_logistic_matches_torch_and_has_finite_gradients(dtype):
    from nlosnet.models.unet import sigmoid

    lo = -87.0 if dtype == torch.float32 else -700.0  # where exp underflows to 0
    x = torch.linspace(lo, 60.0, 20001, dtype=dtype)
    ref = torch.sigmoid(x.double())
    tol = 1e-6 if dtype == torch.float32 else 1e-14
    assert ((sigmoid(x).double() - ref).abs() / ref).max() <= tol
    x = torch.tensor([-1e4, -100.0, -1.0, 0.0, 2.0, 1e4], dtype=dtype, requires_grad=True)
    sigmoid(x).sum().backward()
    assert torch.isfinite(x.grad).all()
    assert torch.allclose(x.grad, torch.sigmoid(x) * torch.sigmoid(-x))
    if dtype == torch.float64:
        assert torch.autograd.gradcheck(sigmoid, (torch.randn(12, dtype=dtype,
                                                              requires_grad=True) * 5,))


def test_the_mean_over_all_eight_views_is_equivariant_for_any_map():
    from nlosnet.models.unet import SYMMETRIES, apply_symmetry, symmetric_mean

    torch.manual_seed(0)
    conv = torch.nn.Conv2d(3, 2, 3, padding=1)  # an arbitrary, asymmetric map
    x = torch.randn(2, 3, 6, 6)
    with torch.no_grad():
        assert torch.equal(symmetric_mean(conv, [x], 1), conv(x))
        mean8 = symmetric_mean(conv, [x], 8)
        assert not torch.allclose(mean8, conv(x), atol=1e-3)
        for sym in SYMMETRIES:
            torch.testing.assert_close(symmetric_mean(conv, [apply_symmetry(x, *sym)], 8),
                                       apply_symmetry(mean8, *sym), rtol=1e-5, atol=1e-6)
        # a map that commutes with every symmetry is its own mean
        torch.testing.assert_close(symmetric_mean(torch.tanh, [x], 4), torch.tanh(x))
    for bad in (3, 0, True, 2.5):
        with pytest.raises(ValueError, match="views"):
            symmetric_mean(conv, [x], bad)
    with pytest.raises(ValueError, match="square"):
        symmetric_mean(conv, [torch.randn(1, 3, 4, 6)], 2)


@pytest.mark.parametrize("family", sorted(MODELS))
def test_views_average_the_models_maps_in_eval_mode_only(family, data):
    from nlosnet.models.unet import SYMMETRIES, apply_symmetry, undo_symmetry
    from train.data import DatasetArrays
    from train.loop import geometry_of

    geom = geometry_of(DatasetArrays(data[1]))
    torch.manual_seed(0)
    one = build_model(family, geom, **TINY[family]).eval()
    four = build_model(family, geom, **TINY[family], views=4)
    four.load_state_dict(one.state_dict())
    tau = torch.poisson(torch.full((2, geom.n_bins, geom.n_points, geom.n_points), 0.5))
    with torch.no_grad():
        four.train()  # training runs one view (BatchNorm aside: tiny models have none)
        torch.testing.assert_close(four(tau), one.train()(tau))
        one.eval(), four.eval()
        ref = torch.stack([undo_symmetry(one(apply_symmetry(tau, *s)), *s)
                           for s in SYMMETRIES[:4]]).mean(0)
        torch.testing.assert_close(four(tau), ref, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="views"):
        build_model(family, geom, **TINY[family], views=3)


def test_depth_norms_and_a_soft_argmax_head():
    from nlosnet.models.unet import MapsHead
    from train.loop import losses

    depth = torch.full((1, 4, 4), 0.5)
    mask = torch.zeros(1, 4, 4, dtype=torch.bool)
    mask[0, :2] = True
    pred = torch.zeros(1, 3, 4, 4)
    pred[:, 0] = 0.5
    pred[0, 0, 0] = 0.9  # 4 of the 8 masked pixels off by 0.4 m
    w = {"depth": 1.0, "albedo": 0.0, "mask": 0.0, "huber_m": 0.05}
    assert losses(pred, depth, depth, mask, {**w, "depth_norm": "l1"}).item() == \
        pytest.approx(0.2, abs=1e-6)
    assert losses(pred, depth, depth, mask, {**w, "depth_norm": "rmse"}).item() == \
        pytest.approx((0.16 / 2) ** 0.5, abs=1e-6)
    assert losses(pred, depth, depth, mask, {**w, "depth_norm": "mse"}).item() == \
        pytest.approx(0.16 / 2, abs=1e-6)
    assert losses(pred, depth, depth, mask, {**w, "depth_norm": "huber"}).item() == \
        pytest.approx(0.05 * (0.4 - 0.025) / 2, abs=1e-6)
    with pytest.raises(ValueError, match="depth_norm"):
        losses(pred, depth, depth, mask, {**w, "depth_norm": "l3"})
    # the albedo off the true mask, pulled to 0 with its own weight; on the mask unchanged
    lit = pred.clone()
    lit[:, 1] = 0.3  # 0.3 everywhere: on the 8 masked pixels it is the truth
    base = {**w, "depth": 0.0, "albedo": 1.0, "depth_norm": "l1"}
    assert losses(lit, depth, torch.full((1, 4, 4), 0.3), mask, base).item() == \
        pytest.approx(0.0, abs=1e-7)
    assert losses(lit, depth, torch.full((1, 4, 4), 0.3), mask,
                  {**base, "albedo_off": 2.0}).item() == pytest.approx(2.0 * 0.3, abs=1e-6)
    head = MapsHead(0.3, 0.9, depth_bins=6)  # slab centres 0.35, 0.45, ... 0.85
    raw = torch.zeros(1, 8, 1, 1)
    raw[0, 2] = 50.0  # all the weight on the third slab
    assert head(raw)[0, 0].item() == pytest.approx(0.55, abs=1e-6)
    assert head(torch.zeros(1, 8, 1, 1))[0, 0].item() == pytest.approx(0.6, abs=1e-6)


def test_a_local_soft_argmax_ignores_far_probability_mass():
    """``window``: a surface with 2 % of the softmax mass spread ten slabs behind it
    comes back at the surface, where the mean over all slabs is pulled deep (the bias of a
    soft argmax on fronto-parallel planes); the window still interpolates between its
    neighbouring slabs, and the gradient reaches the logits inside the window only."""
    from nlosnet.models.unet import MapsHead

    full = MapsHead(0.3, 1.2, depth_bins=45)  # 2-cm slabs, centres 0.31, 0.33, ...
    local = MapsHead(0.3, 1.2, depth_bins=45, window=2)
    raw = torch.full((1, 47, 1, 1), -30.0)
    raw[0, 27] = 0.0  # the surface: slab 27 at 0.85 m
    raw[0, 28] = 0.0  # half the weight on 0.87 m: the depth lies between them
    raw[0, 37:42] = torch.log(torch.tensor(0.02 / 0.98 * 2 / 5))  # 2 % at 1.05-1.13 m
    raw = raw.requires_grad_(True)
    d_full, d_local = full(raw)[0, 0, 0, 0], local(raw)[0, 0, 0, 0]
    assert d_local.item() == pytest.approx(0.86, abs=1e-6)
    assert d_full.item() - 0.86 > 4e-3  # 2 % of the mass ~0.23 m behind: +4.7 mm
    d_local.backward()
    g = raw.grad[0, :45, 0, 0]
    assert g[37:42].abs().max() == 0 and g[27].abs() > 0
    with pytest.raises(ValueError, match="depth_window"):
        MapsHead(0.3, 1.2, depth_bins=45, window=-1)
    with pytest.raises(ValueError, match="depth_window"):
        MapsHead(0.3, 1.2, depth_bins=0, window=2)


def test_photon_resampling_does_not_depend_on_the_thread_count(data):
    from train.data import DatasetArrays, batches

    ds = DatasetArrays(data[0])
    one = [b[0] for b in batches(ds, _cfg(data), 2, train=True)]
    two = [b[0] for b in batches(ds, {**_cfg(data), "threads": 2}, 2, train=True)]
    assert all(torch.equal(x, y) for x, y in zip(one, two, strict=True))
    assert not torch.equal(one[0], next(batches(ds, _cfg(data), 3, train=True))[0])
    assert (one[0] >= 0).all() and torch.equal(one[0], one[0].round())


def test_a_tiny_model_overfits_one_batch(data):
    from train.data import DatasetArrays, batches
    from train.loop import losses, map_metrics

    torch.manual_seed(0)
    model = build_model("unet", GEOM, **TINY["unet"])
    cfg = _cfg(data)
    tau, d, a, m = next(batches(DatasetArrays(data[0]), cfg, 1, train=True))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(300):
        loss = losses(model(tau), d, a, m, cfg["loss"])
        first = first or loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    mm = map_metrics(model(tau), d, a, m)
    assert loss.item() < first / 5
    assert np.sqrt(mm["sq"] / mm["n"]) < 0.03  # depth RMSE under 3 cm on the batch
    assert mm["inter"] / mm["union"] > 0.6


def test_resume_after_an_interruption_gives_the_same_weights(data, tmp_path):
    from train.loop import train

    cfg = _cfg(data, epochs=3)
    train(cfg, tmp_path / "full", progress=False)
    _interrupt_and_resume(cfg, tmp_path, "full")
    rows = (tmp_path / "cut" / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 4 and rows[0].startswith("epoch,train_loss,val_loss")
    side = json.loads((tmp_path / "full" / "best.json").read_text())
    assert side["seed"] == 0 and side["geometry"]["n_points"] == 8
    assert side["datasets"]["train"]["n"] == 32
    assert (tmp_path / "full" / "config.yaml").exists()


def test_fit_budget_ends_the_schedule_inside_the_budget_and_a_resume_keeps_it(data,
                                                                             tmp_path):
    from train.loop import fit_horizon, train

    assert fit_horizon(10, 100.0, 40.0, 10.0) == 6  # 1 run + floor(60 / 10.5) more
    assert fit_horizon(10, 1000.0, 40.0, 10.0) == 10 and fit_horizon(10, 10.0, 40.0, 10.0) == 1

    def rows(run):
        lines = (tmp_path / run / "metrics.csv").read_text().strip().splitlines()[1:]
        return [{"epoch": int(r.split(",")[0]), "lr": float(r.split(",")[7])} for r in lines]

    # a budget spent by the first epoch: a plain run stops with its schedule cut short, a
    # fit_budget run shortens the schedule to that one epoch and ends at a zero rate
    train(_cfg(data, epochs=3, time_budget_min=1e-9), tmp_path / "cut", progress=False)
    assert [r["epoch"] for r in rows("cut")] == [1] and rows("cut")[0]["lr"] > 0
    fit = _cfg(data, epochs=3, time_budget_min=1e-9, fit_budget=True)
    train(fit, tmp_path / "fit", progress=False)
    assert [r["epoch"] for r in rows("fit")] == [1] and rows("fit")[0]["lr"] == 0
    ck = torch.load(tmp_path / "fit" / "last.pt", weights_only=True)
    assert ck["scheduler"]["T_max"] == 1  # the horizon, recorded
    train(fit, tmp_path / "fit", resume=True, progress=False)  # the horizon is kept
    assert [r["epoch"] for r in rows("fit")] == [1]
    # a budget that holds the whole schedule: the same run, bit for bit
    train(_cfg(data, epochs=2), tmp_path / "plain", progress=False)
    train(_cfg(data, epochs=2, time_budget_min=60, fit_budget=True), tmp_path / "roomy",
          progress=False)
    a = torch.load(tmp_path / "plain" / "last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "roomy" / "last.pt", weights_only=True)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


def test_early_stopping_and_config_errors(data, tmp_path):
    from train.config import TrainConfigError, load
    from train.loop import train

    cfg = _cfg(data, epochs=30, patience=1, lr=1e-12)  # a learning rate that cannot improve
    train(cfg, tmp_path / "stop", progress=False)
    n_rows = len((tmp_path / "stop" / "metrics.csv").read_text().strip().splitlines()) - 1
    assert n_rows < 30
    with pytest.raises(TrainConfigError, match="'optim.lrr'"):
        load(None, ["optim.lrr=1", f"data.train={data[0]}", f"data.val={data[1]}"])
    with pytest.raises(TrainConfigError, match="'model.family'"):
        load(None, ["model.family=transformer", f"data.train={data[0]}",
                    f"data.val={data[1]}"])
    with pytest.raises(TrainConfigError, match="key.sub=value"):
        load(None, ["optim.lr"])


def test_an_option_override_keeps_the_files_other_options(data):
    from train.config import load

    path = REPO / "train" / "configs" / "physics_confocal32.yaml"
    base = load(path)["model"]["options"]
    cfg = load(path, ["model.options.base=8", "model.options.norm=batch",
                      f"data.train={data[0]}"])
    assert cfg["model"]["options"] == {**base, "base": 8, "norm": "batch"}
    assert load(path, ['model.options={"planes": 8}'])["model"]["options"] == {**base,
                                                                              "planes": 8}


@pytest.mark.parametrize("path", sorted((REPO / "train" / "configs").glob("*.yaml")),
                         ids=lambda p: p.stem)
def test_every_committed_config_passes_the_config_check(path):
    """Each recipe under train/configs still parses and passes :func:`train.config.check`
    (its model builds from the options it names), so that none rots as the keys change. A
    later stage starts from an earlier stage's run (``model.init`` under ``runs/``), which
    a clean clone does not have: it is checked with that key cleared."""
    import yaml

    from train.config import load

    init = (yaml.safe_load(path.read_text()).get("model") or {}).get("init")
    later_stage = isinstance(init, str) and init.startswith("runs/")
    cfg = load(path, ["model.init=null"] if later_stage else ())
    build_model(cfg["model"]["family"], CaptureGeometry(), **cfg["model"]["options"])
    if init and not later_stage:  # a committed checkpoint: the zoo's
        assert (REPO / init).is_file()


def test_a_model_refuses_a_capture_of_another_geometry():
    from nlosnet.capture import Capture
    from nlosnet.errors import CaptureError
    from nlosnet.grids import wall_grid

    g = CaptureGeometry()
    ok = Capture(transient=np.zeros((256, 32, 32), np.float32), kind="confocal",
                 sensor_grid_xyz=wall_grid(1.0, 32), delta_t=0.01)
    g.check(ok)
    with pytest.raises(CaptureError, match=r"field 'transient'.*\(T, H, W\) = \(256, 32, 32\)"):
        g.check(ok.replace(transient=np.zeros((200, 32, 32), np.float32)))
    with pytest.raises(CaptureError, match="delta_t"):
        g.check(ok.replace(delta_t=0.012))
    with pytest.raises(CaptureError, match="sensor_grid_xyz"):
        g.check(ok.replace(sensor_grid_xyz=wall_grid(2.0, 32)))
    with pytest.raises(CaptureError, match="confocal"):
        g.check(Capture(transient=ok.transient, kind="single_laser",
                        sensor_grid_xyz=ok.sensor_grid_xyz, delta_t=0.01,
                        laser_grid_xyz=np.zeros((1, 1, 3))))


def _two_rank_reference(cfg: dict) -> tuple[dict, dict]:
    """What two DDP ranks must end with, computed in one process: the same seed and model,
    and at every step the mean of the gradients of rank 0's and rank 1's batches (DDP's
    all-reduce), then one Adam step; the cosine schedule steps once per epoch."""
    from train.data import DatasetArrays, batches
    from train.loop import _build_cache, _build_run, _network, _slab_head, geometry_of, losses

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(int(cfg["seed"]))
        tr = DatasetArrays(cfg["data"]["train"], noisy=cfg["data"]["photons"] is None)
        run = _build_run(cfg, geometry_of(tr))
        head = _slab_head(run.model, cfg)
        cache = _build_cache(run.model, tr, cfg, False, 0, 1)
        net = _network(run, cache, 1)
        start = {k: v.detach().clone() for k, v in run.model.named_parameters()}
        extra = (lambda: (head.logits, head.z)) if head is not None else (lambda: ())
        for ep in range(1, run.epochs + 1):
            shares = [batches(tr, cfg, ep, train=True, rank=r, world=2, cache=cache)
                      for r in (0, 1)]
            for pair in zip(*shares, strict=True):
                run.opt.zero_grad(set_to_none=True)
                for tau, d, a, m in pair:
                    (losses(net(tau), d, a, m, cfg["loss"], *extra()) / 2).backward()
                run.opt.step()
            run.sched.step()
    finally:
        torch.set_num_threads(threads)
    return start, {k: v.detach() for k, v in run.model.named_parameters()}


@pytest.mark.slow  # two torchrun processes each: CI only
@pytest.mark.parametrize("family", ["unet", "physics"])
def test_ddp_with_two_processes_matches_the_batches_it_sees(data, tmp_path, family):
    """torchrun --nproc_per_node 2 (gloo): the two ranks train on alternate batches, and
    their weights are those of one process that averages the gradients of the same two
    batches at every step; rank 0 writes the checkpoints and the sidecar records the world
    size. ``physics`` is the shipped family's path: a cached front end, and an LCT whose
    sparse resampling buffers gloo cannot broadcast (DDP must leave them out)."""
    from train.config import load

    torchrun = os.path.join(os.path.dirname(sys.executable), "torchrun")
    if not os.path.exists(torchrun):
        pytest.skip("torchrun not installed")
    tr, va = data
    out = tmp_path / "ddp"
    opts = TINY["unet"] if family == "unet" else FIXED
    port = {"unet": "29517", "physics": "29518"}[family]
    over = [f"data.train={tr}", f"data.val={va}", f"model.family={family}",
            f"model.options={json.dumps(opts)}", "optim.batch_size=4",
            f"data.cache={int(family == 'physics')}", "optim.epochs=2", "threads=1",
            "optim.time_budget_min=60", "optim.fit_budget=true"]  # both ranks on one clock
    cmd = [torchrun, "--nproc_per_node", "2", "--master_port", port, "-m", "nlosnet.cli",
           "-q", "train", *over, "--out", str(out), "--no-progress"]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    side = json.loads((out / "last.json").read_text())
    assert side["world_size"] == 2 and side["epoch"] == 2
    ck = torch.load(out / "last.pt", weights_only=True)
    assert ck["scheduler"]["T_max"] == 2  # the budget kept both epochs
    start, want = _two_rank_reference(load(None, over))
    assert want and set(want) <= set(ck["model"])
    worst = 0.0
    for name, w in want.items():
        got = ck["model"][name]
        assert torch.isfinite(got).all()
        err = float((got - w).abs().max()) / (1 + float(w.abs().max()))
        worst = max(worst, err)
        assert err <= 1e-6, (name, err)  # bitwise equal here; float32 rounding allowed
    # not trivially: training moved the weights far more than the two runs differ
    moved = max(float((want[n] - start[n]).abs().max()) for n in want)
    assert moved > 100 * max(worst, 1e-7)


def test_the_shipped_models_load_and_describe_themselves():
    from nlosnet import zoo

    assert zoo.DEFAULT in zoo.available() and len(zoo.available()) >= 2
    for name in zoo.available():
        card = zoo.card(name)
        n = card["geometry"]["n_points"]
        assert n in (32, 64) and card["geometry"]["n_bins"] == 256
        assert "nlosnet train" in card["reproduce"] and card["test_table"]
        assert card["parameters"] < 5_000_000
        model = zoo.load(name)
        assert model.family == card["family"] and model.geometry.n_points == n
        with torch.no_grad():
            out = model(torch.poisson(torch.full((2, 256, n, n), 0.1)))
        assert out.shape == (2, 3, n, n) and torch.isfinite(out).all()
        g = model.geometry
        assert ((out[:, 0] >= g.z_min) & (out[:, 0] <= g.z_max)).all()


def test_input_helpers_keep_the_transient_linear_and_find_each_points_peak():
    from nlosnet.models.normalise import (
        bin_mean,
        early_bins,
        lct_inputs,
        normalise_counts,
        scale_counts,
        subtract_background,
    )
    from nlosnet.models.unet import MapsHead, add_evidence, evidence_gain, point_profiles

    g = CaptureGeometry()  # 2 z_min = 0.6 m of path, less 0.06 m: bins [0, 54) are empty
    assert early_bins(g) == 54 and early_bins(GEOM) == 18
    gen = torch.Generator().manual_seed(0)
    signal = torch.rand(2, 64, 3, 3, generator=gen, dtype=torch.float64)
    signal[:, :18] = 0
    bg = torch.rand(2, 1, 3, 3, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(subtract_background(signal + bg, 18), signal)
    torch.testing.assert_close(subtract_background(signal + bg, 4), signal + bg)  # too few
    torch.testing.assert_close(scale_counts(7.0 * signal), scale_counts(signal))
    torch.testing.assert_close(scale_counts(signal) * signal.mean((1, 2, 3), keepdim=True),
                               signal)
    noisy = subtract_background(signal + bg, 8)  # some values below zero
    log_counts, binned = lct_inputs(noisy, 4)  # the models' one-pass form of the two inputs
    torch.testing.assert_close(log_counts, normalise_counts(noisy))
    torch.testing.assert_close(binned, bin_mean(scale_counts(noisy), 4))
    vol = torch.rand(2, 5, 3, 3, generator=gen, dtype=torch.float64)
    vol[0, :, 0, 0] = 0  # an empty point: zero profile, finite brightness
    prof, bright = point_profiles(-vol)
    assert prof.shape == vol.shape and bright.shape == (2, 1, 3, 3)
    torch.testing.assert_close(prof.amax(1)[1], torch.ones(3, 3, dtype=torch.float64))
    assert prof[0, :, 0, 0].abs().sum() == 0 and torch.isfinite(bright).all()
    assert (bright <= 1e-6).all() and bright.flatten(1).amax(1).sub(1e-6).abs().max() < 1e-9
    # a unit profile peaked at slab 3 of 6, with gain 50, puts the soft argmax on slab 3
    head = MapsHead(0.3, 0.9, depth_bins=6)
    prof = torch.zeros(1, 6, 1, 1)
    prof[0, 3] = 1.0
    raw = add_evidence(torch.zeros(1, 8, 1, 1), prof, evidence_gain(6, 50.0))
    assert head(raw)[0, 0].item() == pytest.approx(0.65, abs=1e-6)
    assert torch.equal(add_evidence(raw, prof, None), raw)
    with pytest.raises(ValueError, match="gain"):
        evidence_gain(6, 0.0)


@pytest.mark.parametrize("family", ["physics", "unrolled"])
def test_an_untrained_lct_model_starts_at_the_lct_depth_of_a_plane(family, data):
    """The evidence shortcut: before any training, a rectangle rendered by the forward
    model comes back within one depth plane of its depth at most of its pixels."""
    import h5py

    torch.manual_seed(0)
    model = build_model(family, GEOM, **TINY[family]).eval()
    with h5py.File(data[0], "r") as h5:
        clean = torch.as_tensor(h5["transient_clean"][:8])
        depth, mask = h5["depth"][:8], h5["mask"][:8].astype(bool)
    with torch.no_grad():
        pred = model(clean)[:, 0].numpy()
    err = np.abs(pred - depth)[mask]
    assert np.median(err) < (GEOM.z_max - GEOM.z_min) / 8, np.median(err)


def test_a_dataset_of_several_files_concatenates_them_and_refuses_another_geometry(
        data, tmp_path):
    from nlosnet.io.nlosnet_h5 import write_dataset
    from train.config import load
    from train.data import DatasetArrays

    tr, va = data
    both = DatasetArrays([tr, va])
    one, two = DatasetArrays(tr), DatasetArrays(va)
    assert len(both) == len(one) + len(two)
    torch.testing.assert_close(both.clean, torch.cat([one.clean, two.clean]))
    torch.testing.assert_close(both.per_point, torch.cat([one.per_point, two.per_point]))
    assert torch.equal(both.mask, torch.cat([one.mask, two.mask]))
    # a list in the config (a YAML flow sequence on the command line) is taken as it is
    cfg = load(None, [f"data.train=[{tr}, {va}]", f"data.val={va}"])
    assert cfg["data"]["train"] == [str(tr), str(va)]
    # another bin width: refused, naming the file and the field
    import h5py

    with h5py.File(va, "r") as h5:
        t = h5["transient"][()]
        grid = h5["sensor_grid_xyz"][()]
        d, m, a = h5["depth"][()], h5["mask"][()], h5["albedo"][()]
    from nlosnet.capture import Capture

    other = tmp_path / "other.h5"
    write_dataset(other, Capture(transient=t[0], kind="confocal", sensor_grid_xyz=grid,
                                 delta_t=2 * GEOM.delta_t), t, d, m, a,
                  seeds=list(range(len(t))), scene_specs=[{}] * len(t),
                  extra={"transient_clean": t})
    with pytest.raises(ValueError, match=r"other\.h5: field 'delta_t'"):
        DatasetArrays([tr, other])


def test_transpose_augmentation_swaps_transient_and_maps_together(data):
    from baselines import Scan, ThreeBounceOperator, VoxelGrid
    from nlosnet.grids import wall_grid
    from train.data import DatasetArrays, batches

    # the symmetry it relies on: on a square confocal grid, A(rho^T) = A(rho)^T
    grid = wall_grid(GEOM.wall_size, GEOM.n_points)
    c = torch.as_tensor(grid[0, :, 0])
    vox = VoxelGrid(c, c, torch.linspace(0.35, 0.85, 5, dtype=torch.float64))
    op = ThreeBounceOperator(Scan("confocal", grid, GEOM.delta_t, 0.0, GEOM.n_bins), vox)
    rho = torch.rand(1, 5, 8, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    rho[..., :4] *= 0.1  # not symmetric itself
    swapped_scene, swapped_data = op.A(rho.transpose(-1, -2)), op.A(rho).transpose(-1, -2)
    # the same light per point; arrival times equal up to a path on a bin edge landing in
    # the neighbouring bin (cumulative counts within 5 %; untransposed they differ by ~50 %)
    torch.testing.assert_close(swapped_scene.sum(1), swapped_data.sum(1))
    cum = swapped_scene.cumsum(1)
    assert (cum - swapped_data.cumsum(1)).abs().max() < 0.05 * cum.abs().max()
    assert (cum - op.A(rho).cumsum(1)).abs().max() > 0.3 * cum.abs().max()
    ds = DatasetArrays(data[0])
    plain = _cfg(data, **{"batch_size": 8})
    plain["data"]["flips"] = False
    swap = {**plain, "data": {**plain["data"], "transpose": True}}
    swapped = 0
    for (t0, d0, a0, m0), (t1, d1, a1, m1) in zip(batches(ds, plain, 1, train=True),
                                                  batches(ds, swap, 1, train=True),
                                                  strict=True):
        if torch.equal(t0, t1):
            assert torch.equal(d0, d1) and torch.equal(m0, m1)
            continue
        swapped += 1
        for x0, x1 in ((t0, t1), (d0, d1), (a0, a1), (m0, m1)):
            assert torch.equal(x0.transpose(-1, -2), x1)
    assert swapped >= 1


def test_depth_distribution_targets_have_the_depth_as_mean_and_the_loss_trains(data):
    from train.loop import _slab_head, depth_distribution_loss, depth_targets, losses

    z = torch.linspace(0.3, 0.9, 7, dtype=torch.float64)
    depth = torch.tensor([[[0.3, 0.41], [0.65, 0.9]]], dtype=torch.float64)
    q = depth_targets(depth, z)
    assert q.shape == (1, 7, 2, 2)
    torch.testing.assert_close(q.sum(1), torch.ones_like(depth))
    torch.testing.assert_close((q * z.view(1, -1, 1, 1)).sum(1), depth)
    assert (q > 0).sum(1).max() <= 2  # two neighbouring slabs at most
    # the loss is smallest at the target itself and off the mask it is not counted
    logits = torch.log(q.clamp_min(1e-9))
    m = torch.ones_like(depth, dtype=torch.bool)
    best = depth_distribution_loss(logits, z, depth, m)
    assert best < depth_distribution_loss(torch.zeros_like(logits), z, depth, m)
    assert depth_distribution_loss(torch.zeros_like(logits), z, depth, ~m) == 0
    # in a model: the slab logits are kept and a few steps lower the combined loss
    torch.manual_seed(0)
    model = build_model("physics", GEOM, **TINY["physics"])
    cfg = _cfg(data, "physics")
    cfg["loss"]["depth_ce"] = 0.05
    head = _slab_head(model, cfg)
    from train.data import DatasetArrays, batches

    tau, d, a, mm = next(batches(DatasetArrays(data[0]), cfg, 1, train=True))
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    first = None
    for _ in range(4):
        loss = losses(model(tau), d, a, mm, cfg["loss"], head.logits, head.z)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert head.logits.shape == (8, TINY["physics"]["planes"], 8, 8)
    assert losses(model(tau), d, a, mm, cfg["loss"], head.logits, head.z).item() < first
    with pytest.raises(ValueError, match="loss.depth_ce"):
        _slab_head(build_model("unet", GEOM, **TINY["unet"]), cfg)


FIXED = {**TINY["physics"], "features": 0}  # a physics model with a parameter-free front end


def _physics_cfg(data, **data_over):
    cfg = _cfg(data, family="physics")
    cfg["model"]["options"] = dict(FIXED)
    cfg["data"].update(data_over)
    return cfg


def test_the_prepared_front_end_gives_the_same_maps_and_flips_with_the_scan(data):
    from train.data import DatasetArrays

    torch.manual_seed(0)
    model = build_model("physics", GEOM, **FIXED).eval()
    assert model.has_fixed_front
    tau = DatasetArrays(data[0]).noisy[:4]
    with torch.no_grad():
        z = model.prepare(tau)
        assert z.shape == (4, 8 + 1 + GEOM.n_bins, 8, 8)
        torch.testing.assert_close(model.forward_prepared(z), model(tau), rtol=0, atol=0)
        # the symmetric scan: the front end of a flipped / transposed transient is the
        # flipped / transposed front end (what lets the cache flip prepared inputs)
        for op in (lambda x: x.flip(-1), lambda x: x.flip(-2), lambda x: x.transpose(-1, -2)):
            torch.testing.assert_close(model.prepare(op(tau)), op(z), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="features = 0"):
        build_model("physics", GEOM, **TINY["physics"]).prepare(tau)  # features 1
    for options in ({}, {"falloff": True, "depth_bins": 6, "evidence": True}):
        unet = build_model("unet", GEOM, **{**TINY["unet"], **options}).eval()
        with torch.no_grad():
            torch.testing.assert_close(unet.forward_prepared(unet.prepare(tau)), unet(tau),
                                       rtol=0, atol=0)


def test_the_realisation_cache_holds_the_front_end_of_seeded_photon_draws(data):
    from train.data import DatasetArrays, PreparedCache, batches, spad_resample
    from train.data import _generator as key

    torch.manual_seed(0)
    model = build_model("physics", GEOM, **FIXED).eval()
    ds = DatasetArrays(data[0])
    cfg = _physics_cfg(data, cache=2)
    cache = PreparedCache(ds, model.prepare, 2, cfg["data"]["photons"],
                          cfg["data"]["background"], seed=0)
    assert cache.inputs.shape == (2, 32, 8 + 1 + GEOM.n_bins, 8, 8)
    assert cache.inputs.dtype == torch.float16
    # realisation 1, first chunk: the same draws as spad_resample with the cache's keys
    idx = torch.arange(0, 32)
    tau = spad_resample(ds.clean[idx], ds.per_point[idx], cfg["data"]["photons"],
                        cfg["data"]["background"], key(0, 7, 1, 0),
                        [key(0, 7, 1, 0, q) for q in range(32)])
    with torch.no_grad():
        want = model.prepare(tau)
    torch.testing.assert_close(cache.inputs[1].float(), want, rtol=2e-3, atol=2e-3)
    assert not torch.equal(cache.inputs[0], cache.inputs[1])  # two different draws
    again = PreparedCache(ds, model.prepare, 2, cfg["data"]["photons"],
                          cfg["data"]["background"], seed=0)
    assert torch.equal(again.inputs, cache.inputs)  # the seed fixes the cache
    # batches come from the cache, with the maps flipped together with the inputs
    plain = _physics_cfg(data, cache=2, flips=False)
    for (z0, d0, _, _), (z1, d1, _, _) in zip(batches(ds, plain, 1, train=True, cache=cache),
                                              batches(ds, cfg, 1, train=True, cache=cache),
                                              strict=True):
        assert z0.dtype == torch.float32 and z0.shape[1] == 8 + 1 + GEOM.n_bins
        flipped = [op for op in (lambda x: x, lambda x: x.flip(-1), lambda x: x.flip(-2),
                                 lambda x: x.flip((-2, -1))) if torch.equal(op(z0), z1)]
        assert len(flipped) >= 1 and torch.equal(flipped[0](d0), d1)

    # gather: the values of advanced indexing, then the flips and the swap, contiguous
    r = torch.tensor([1, 0, 1, 1, 0])
    idx = torch.tensor([3, 3, 0, 31, 17])
    for dims in ([], [-1], [-2], [-2, -1]):
        for swap in (False, True):
            want = cache.inputs[r, idx].float()
            want = want.flip(dims) if dims else want
            want = want.transpose(-1, -2) if swap else want
            got = cache.gather(r, idx, dims, swap)
            assert got.is_contiguous() and got.dtype == torch.float32
            assert torch.equal(got, want), (dims, swap)


def test_counts_binning_makes_the_model_a_function_of_bin_sums_and_the_cache_draws_them(
        data):
    """``counts_binning = c``: the physics model sees only sums of ``c`` bins (its log counts
    too), so transients with the same sums give the same maps, and the realisation cache
    draws the Poisson counts of the sums directly (``binning = c``)."""
    from nlosnet.models.normalise import bin_sum
    from train.data import DatasetArrays, PreparedCache, spad_resample
    from train.data import _generator as key
    from train.loop import _build_cache

    torch.manual_seed(0)
    model = build_model("physics", GEOM, **FIXED, counts_binning=2).eval()
    assert model.front_binning == 2 and model.k_bg == 18  # early_bins(GEOM): 9 whole sums
    ds = DatasetArrays(data[0])
    tau = ds.noisy[:4]
    moved = torch.zeros_like(tau)  # each pair's counts all in its first bin: same sums
    moved[:, 0::2] = tau[:, 0::2] + tau[:, 1::2]
    assert not torch.equal(moved, tau)
    with torch.no_grad():
        z = model.prepare(tau)
        assert z.shape == (4, 8 + 1 + GEOM.n_bins // 2, 8, 8)
        torch.testing.assert_close(model.prepare_binned(bin_sum(tau, 2)), z, rtol=0, atol=0)
        torch.testing.assert_close(model.forward_prepared(z), model(tau), rtol=0, atol=0)
        torch.testing.assert_close(model(moved), model(tau), rtol=0, atol=0)
        # not a function of the sums without it: the full-resolution model tells them apart
        full = build_model("physics", GEOM, **FIXED).eval()
        assert not torch.equal(full(moved), full(tau))
    for bad in (3, 8, 0):  # must divide time_binning (4) and n_bins
        with pytest.raises(ValueError, match="counts_binning"):
            build_model("physics", GEOM, **FIXED, counts_binning=bad)
    # the cache: the counts of the sums, drawn with the cache's keys
    cfg = _physics_cfg(data, cache=1)
    cache = _build_cache(model, ds, cfg, False)  # the binning comes from the model
    assert cache.inputs.shape == (1, 32, 8 + 1 + GEOM.n_bins // 2, 8, 8)
    idx = torch.arange(0, 32)
    lam = bin_sum(ds.clean[idx], 2)
    counts = spad_resample(lam, ds.per_point[idx], cfg["data"]["photons"],
                           cfg["data"]["background"], key(0, 7, 0, 0),
                           [key(0, 7, 0, 0, q) for q in range(32)])
    assert torch.equal(counts, counts.round()) and counts.shape[1] == GEOM.n_bins // 2
    with torch.no_grad():
        want = model.prepare_binned(counts)
    torch.testing.assert_close(cache.inputs[0].float(), want, rtol=2e-3, atol=2e-3)
    again = PreparedCache(ds, model.prepare_binned, 1, cfg["data"]["photons"],
                          cfg["data"]["background"], seed=0, binning=2)
    assert torch.equal(again.inputs, cache.inputs)
    # drawn for sums, the background is spread per sum: twice the per-bin rate
    gen = key(5)
    many = torch.stack([spad_resample(lam[:1], ds.per_point[:1], [1e4, 1e4], [0.5, 0.5],
                                      gen, [key(5, q)]) for q in range(200)])
    scale = 1e4 / float(ds.per_point[0])
    want_mean = lam[:1] * scale + 2 * 0.5 * 1e4 / GEOM.n_bins
    err = (many.mean(0) - want_mean).abs().max() / want_mean.max()
    assert err < 0.05, err


def test_the_cache_reads_the_clean_transients_a_chunk_at_a_time_with_the_same_result(
        data, tmp_path):
    """PreparedCache reads the clean transients from the files a chunk at a time (a cached
    run never holds them all); the values, and so the cache, are those of the whole array
    loaded at once; a file whose clean transients have the wrong shape is refused."""
    from train.data import DatasetArrays, PreparedCache

    model = build_model("physics", GEOM, **FIXED).eval()
    cfg = _physics_cfg(data, cache=2)
    args = (model.prepare, 2, cfg["data"]["photons"], cfg["data"]["background"])
    lazy = DatasetArrays([data[0], data[1]])
    streamed = PreparedCache(lazy, *args, seed=0)
    assert lazy._clean is None  # never loaded whole
    loaded = DatasetArrays([data[0], data[1]])
    whole = loaded.clean  # read on first use
    assert whole.shape == (len(loaded), GEOM.n_bins, 8, 8)
    c, pp = lazy.clean_range(30, 37)  # across the two files' boundary
    assert torch.equal(c, whole[30:37]) and torch.equal(pp, loaded.per_point[30:37])
    assert torch.equal(PreparedCache(loaded, *args, seed=0).inputs, streamed.inputs)
    loaded.clean = None  # released, and not read again
    assert loaded.clean is None and loaded.per_point is None
    with pytest.raises(ValueError, match="only None"):
        loaded.clean = whole
    import h5py

    bad = tmp_path / "bad.h5"
    import shutil

    shutil.copy(data[0], bad)
    with h5py.File(bad, "a") as h5:
        t = h5["transient_clean"][()]
        del h5["transient_clean"]
        h5["transient_clean"] = t[:, :-1]
    with pytest.raises(ValueError, match=r"bad\.h5: field 'transient_clean' has shape"):
        DatasetArrays(bad)


_SHARDED_CACHE = """
import sys
import torch
import torch.distributed as dist
from nlosnet.models import CaptureGeometry, build_model
from train.data import DatasetArrays, PreparedCache

dist.init_process_group("gloo")
rank, world = dist.get_rank(), dist.get_world_size()
geom = CaptureGeometry(**{geom!r})
model = build_model("physics", geom, **{options!r}).eval()
cache = PreparedCache(DatasetArrays({train!r}), model.prepare, 3, {photons!r}, {background!r},
                      seed=0, rank=rank, world=world)
torch.save(cache.inputs, sys.argv[1] + f"/rank{{rank}}.pt")
dist.destroy_process_group()
"""


@pytest.mark.slow
def test_under_ddp_each_process_builds_a_share_of_the_cache_and_all_get_all_of_it(data,
                                                                                   tmp_path):
    """torchrun --nproc_per_node 2: the ranks build alternate chunks and exchange them; both
    end with the cache a single process builds, bit for bit."""
    from train.data import DatasetArrays, PreparedCache

    torchrun = os.path.join(os.path.dirname(sys.executable), "torchrun")
    if not os.path.exists(torchrun):
        pytest.skip("torchrun not installed")
    cfg = _physics_cfg(data, cache=3)
    script = tmp_path / "sharded_cache.py"
    script.write_text(_SHARDED_CACHE.format(
        geom=GEOM.to_dict(), options=FIXED, train=str(data[0]),
        photons=cfg["data"]["photons"], background=cfg["data"]["background"]))
    proc = subprocess.run([torchrun, "--nproc_per_node", "2", "--master_port", "29518",
                           str(script), str(tmp_path)], cwd=REPO, capture_output=True,
                          text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    model = build_model("physics", GEOM, **FIXED).eval()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as each rank: the front end's rounding depends on the threads
    try:
        single = PreparedCache(DatasetArrays(data[0]), model.prepare, 3,
                               cfg["data"]["photons"], cfg["data"]["background"], seed=0)
    finally:
        torch.set_num_threads(threads)
    for rank in (0, 1):
        got = torch.load(tmp_path / f"rank{rank}.pt", weights_only=True)
        assert torch.equal(got, single.inputs), rank
    with pytest.raises(ValueError, match="rank"):
        PreparedCache(DatasetArrays(data[0]), model.prepare, 1, cfg["data"]["photons"],
                      cfg["data"]["background"], rank=2, world=2)


def test_training_from_the_cache_learns_resumes_exactly_and_refuses_other_models(data,
                                                                                tmp_path):
    from train.config import TrainConfigError, load
    from train.loop import train

    cfg = _physics_cfg(data, cache=2)
    cfg["optim"]["epochs"] = 3
    best = train(cfg, tmp_path / "full", progress=False)
    rows = [r.split(",") for r in
            (tmp_path / "full" / "metrics.csv").read_text().strip().splitlines()[1:]]
    assert float(rows[-1][1]) < float(rows[0][1])  # the training loss falls
    assert np.isfinite(best["val_depth_rmse_m"])
    _interrupt_and_resume(cfg, tmp_path, "full")
    unrolled = _cfg(data, family="unrolled")
    with pytest.raises(TrainConfigError, match="'data.cache'"):
        train(unrolled | {"data": {**unrolled["data"], "cache": 2}}, tmp_path / "unrolled",
              progress=False)
    with pytest.raises(TrainConfigError, match="'data.cache'"):
        load(None, [f"data.train={data[0]}", f"data.val={data[1]}", "data.cache=-1"])


def test_channels_last_training_matches_the_default_layout_and_resumes_exactly(data,
                                                                             tmp_path):
    from train.loop import train

    def losses_of(run):
        lines = (tmp_path / run / "metrics.csv").read_text().strip().splitlines()[1:]
        return np.array([[float(v) for v in r.split(",")[1:3]] for r in lines])

    cfg = _physics_cfg(data, cache=1)
    cfg["optim"]["epochs"] = 2
    nhwc = {**cfg, "optim": {**cfg["optim"], "channels_last": True}}
    train(cfg, tmp_path / "nchw", progress=False)
    train(nhwc, tmp_path / "nhwc", progress=False)
    # the same training up to float32 rounding (oneDNN's kernels differ by layout)
    np.testing.assert_allclose(losses_of("nhwc"), losses_of("nchw"), rtol=1e-3)
    a = _interrupt_and_resume(nhwc, tmp_path, "nhwc")
    convs = [v for v in a.values() if v.dim() == 4 and v.shape[-1] > 1]
    assert convs and all(v.is_contiguous(memory_format=torch.channels_last) and
                         not v.is_contiguous() for v in convs)
    from nlosnet.models import build_model
    from train.data import DatasetArrays
    from train.loop import geometry_of

    model = build_model("physics", geometry_of(DatasetArrays(data[1])), **FIXED)
    model.load_state_dict(a)  # a checkpoint in NHWC loads into a default-layout model
    assert all(p.is_contiguous() for p in model.parameters())


def test_ship_can_set_the_views_of_the_shipped_model(data, tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from nlosnet.models import load_checkpoint
    from train import ship as shipping
    from train.loop import train

    cfg = _physics_cfg(data)
    cfg["optim"]["epochs"] = 1
    train(cfg, tmp_path / "run", progress=False)
    monkeypatch.setattr(shipping, "ZOO", tmp_path / "zoo")
    path = shipping.ship(tmp_path / "run", "tiny", "by a test", views=4)
    model = load_checkpoint(path)
    assert model.views == 4
    card = json.loads((tmp_path / "zoo" / "tiny.json").read_text())
    assert card["config"]["model"]["options"]["views"] == 4
    assert "views" not in card["trained"]["options"]  # the run's own options
    ref = load_checkpoint(tmp_path / "run" / "best.pt")
    assert ref.views == 1
    torch.testing.assert_close(model.state_dict(), ref.state_dict(), rtol=0, atol=0)
    with pytest.raises(ValueError, match="views"):
        shipping.ship(tmp_path / "run", "tiny", "by a test", views=3)
    # the albedo gated by the mask's probability: eval only, the weights and the other
    # maps unchanged
    gated = load_checkpoint(shipping.ship(tmp_path / "run", "tiny", "by a test",
                                          albedo_in_mask=True))
    assert gated.albedo_in_mask and not ref.albedo_in_mask
    tau = torch.poisson(torch.full((2, GEOM.n_bins, GEOM.n_points, GEOM.n_points), 0.5))
    with torch.no_grad():
        want, got = ref(tau), gated(tau)
        torch.testing.assert_close(got[:, 0::2], want[:, 0::2])
        torch.testing.assert_close(got[:, 1], want[:, 1] * torch.sigmoid(want[:, 2]))
        assert (got[:, 1] < want[:, 1]).any()  # not trivially: some albedo is dimmed
        gated.train(), ref.train()
        torch.testing.assert_close(gated(tau), ref(tau))  # training never sees it
    assert json.loads((tmp_path / "zoo" / "tiny.json").read_text())[
        "config"]["model"]["options"]["albedo_in_mask"] is True
    # shipped again from the zoo alone (the run's folder gone): other inference settings,
    # the same weights and record
    before = json.loads((tmp_path / "zoo" / "tiny.json").read_text())
    shutil.rmtree(tmp_path / "run")
    again = load_checkpoint(shipping.reship("tiny", refine=0.04))
    assert again.refiner is not None and again.refiner.window == 0.04 and again.albedo_in_mask
    torch.testing.assert_close(again.state_dict(), ref.state_dict(), rtol=0, atol=0)
    after = json.loads((tmp_path / "zoo" / "tiny.json").read_text())
    assert after["config"]["model"]["options"]["refine"] == 0.04
    assert {k: v for k, v in after.items() if k != "config"} == {
        k: v for k, v in before.items() if k != "config"}
    with torch.no_grad():
        torch.testing.assert_close(again(tau)[:, 1:], gated.eval()(tau)[:, 1:])  # depth moves
    off = load_checkpoint(shipping.reship("tiny", albedo_in_mask=False))  # and back off
    assert not off.albedo_in_mask and off.refiner is not None
    with torch.no_grad():
        torch.testing.assert_close(off(tau)[:, 1], ref(tau)[:, 1])
    with pytest.raises(ValueError, match="refine"):
        shipping.reship("tiny", refine=-1.0)
    n = ref.geometry.n_points
    blocks = load_checkpoint(shipping.reship("tiny", refine_lateral=2))  # the 2 x 2 means
    assert blocks.refiner.lateral == 2 and blocks.refiner.lct.hw == (n // 2, n // 2)
    with pytest.raises(ValueError, match="refine_lateral"):
        shipping.reship("tiny", refine_lateral=n + 1)
    falls = load_checkpoint(shipping.reship("tiny", refine_fallback=0.1))
    assert falls.refiner.fallback == 0.1 and falls.refiner.lateral == 2  # the rest kept
    with pytest.raises(ValueError, match="refine_fallback"):
        shipping.reship("tiny", refine_fallback=1.0)
    climbs = load_checkpoint(shipping.reship("tiny", refine_climb=0.3))
    assert climbs.refiner.climb == 0.3 and climbs.refiner.fallback == 0.1
    with pytest.raises(ValueError, match="refine_climb"):
        shipping.reship("tiny", refine_climb=1.0)
    banded = load_checkpoint(shipping.reship("tiny", refine_band=0.5))
    assert banded.refiner.lct.band == 0.5 and banded.refiner.fallback == 0.1
    with pytest.raises(ValueError, match="refine_band"):
        shipping.reship("tiny", refine_band=0.0)
    # the same weights under another name, serving scans of twice the points per side
    # (refine_lateral then counts the dense scan's points); the source left as it was
    source = (tmp_path / "zoo" / "tiny.json").read_text()
    dense = load_checkpoint(shipping.reship("tiny", as_name="tiny2", subscans=2))
    assert dense.geometry.n_points == 2 * n and dense.net_geometry == ref.geometry
    assert dense.refiner.lct.hw == (n, n)  # 2 x 2 means of the 2n x 2n scan
    torch.testing.assert_close(dense.state_dict(), ref.state_dict(), rtol=0, atol=0)
    card2 = json.loads((tmp_path / "zoo" / "tiny2.json").read_text())
    assert card2["served_from"] == "tiny" and card2["geometry"]["n_points"] == 2 * n
    assert card2["name"] == "tiny2" and "--zoo tiny --as tiny2" in card2["reproduce"]
    assert (tmp_path / "zoo" / "tiny.json").read_text() == source
    with pytest.raises(ValueError, match="subscans"):
        shipping.reship("tiny", as_name="tiny3", subscans=0)
    with pytest.raises(FileExistsError, match="--overwrite"):  # another shipped model
        shipping.reship("tiny", as_name="tiny2", subscans=2)
    shipping.reship("tiny", as_name="tiny2", subscans=2, overwrite=True)
    with pytest.raises(ValueError, match="not inference settings"):
        shipping.reship("tiny", refine_window=0.04)
    with pytest.raises(FileNotFoundError, match="no shipped model"):
        shipping.reship("nothing_here", refine=0.04)


def test_shipping_refuses_physics_settings_on_another_family_naming_them():
    """``train.ship``'s settings are :data:`nlosnet.models.INFERENCE_OPTIONS`, each checked by
    one function; the physics family's own are refused on another family's checkpoint, the
    error naming those given."""
    from nlosnet.models import INFERENCE_OPTIONS
    from train import ship as shipping

    assert set(shipping._CHECKS) == set(INFERENCE_OPTIONS)
    ck = {"config": json.dumps({"model": {"family": "unet", "options": {}}}),
          "geometry": json.dumps({"n_points": 8})}
    with pytest.raises(ValueError, match=r"^refine, refine_band: physics-family options; "
                                         r"x.pt is a unet model"):
        shipping.config_with_options(ck, "x.pt", refine_band=0.5, refine=0.04, views=None)
    cfg = json.loads(shipping.config_with_options(ck, "x.pt", views=4, refine=None))
    assert cfg["model"]["options"] == {"views": 4}


@pytest.mark.parametrize("family", sorted(MODELS))
def test_a_capture_without_counts_shows_no_object(family, data):
    from train.data import DatasetArrays

    torch.manual_seed(0)
    model = build_model(family, GEOM, **TINY[family]).eval()
    tau = DatasetArrays(data[0]).noisy[:3]
    with torch.no_grad():
        out = model(torch.cat([tau, torch.zeros_like(tau[:1])]))
        ref = model(tau)
    assert (out[3, 2] < -10).all()  # the zero capture: no pixel in the mask
    torch.testing.assert_close(out[:3], ref, rtol=0, atol=0)  # the others unchanged


def test_training_noise_draws_the_data_gen_spad_model():
    """data_gen.noise (numpy, what datasets store) and train.data.spad_resample (torch, what
    training redraws every epoch) are one SPAD model (docs/concepts.md): per bin, the same
    mean (signal scaled to the photon budget per point, jitter, background) and a Poisson
    variance."""
    from baselines.filters import JITTER_FWHM_M, temporal_jitter
    from data_gen.noise import spad_counts
    from train.data import DatasetArrays, spad_resample

    rng = np.random.default_rng(0)
    t, dt, photons, bg, n = 40, 0.03, 300.0, 0.5, 4000
    clean = np.zeros((t, 2, 3))
    for i in range(2):
        for j in range(3):  # a return per point, at its own bin and strength
            clean[8 + 3 * i + 2 * j, i, j] = 1.0 + i + j
    ours = np.stack([spad_counts(clean, dt, photons=photons, background=bg, rng=rng)[0]
                     for _ in range(n)]).astype(np.float64)
    jit = temporal_jitter(torch.as_tensor(clean, dtype=torch.float32)[None], dt,
                          JITTER_FWHM_M)[0].clamp_min(0)
    per_point = DatasetArrays._per_point_of(jit[None])
    gens = [torch.Generator().manual_seed(k) for k in range(n)]
    theirs = spad_resample(jit[None].expand(n, -1, -1, -1).contiguous(), per_point.expand(n),
                           (photons, photons), (bg, bg), torch.Generator().manual_seed(0),
                           gens).double().numpy()
    # the expected counts: budget per point over the jitter-blurred signal, plus background
    lam = (jit.double().numpy() * photons / float(per_point)) + bg * photons / t
    assert lam.reshape(t, -1).sum(0).mean() == pytest.approx(photons * (1 + bg), rel=1e-4)
    for draws in (ours, theirs):
        mean, var = draws.mean(0), draws.var(0)
        tol = 5 * np.sqrt(lam / n) + 1e-6
        assert np.all(np.abs(mean - lam) < tol)
        assert np.all(np.abs(var - lam) < 6 * np.sqrt(2 * lam ** 2 / n) + tol)
    assert np.all(np.abs(ours.mean(0) - theirs.mean(0)) < 5 * np.sqrt(2 * lam / n) + 1e-6)


def test_fine_tuning_starts_from_the_given_weights_and_refuses_another_model(data,
                                                                             tmp_path):
    from train.config import TrainConfigError
    from train.loop import init_weights, train

    cfg = _physics_cfg(data)
    cfg["optim"]["epochs"] = 1
    train(cfg, tmp_path / "first", progress=False)
    ck = tmp_path / "first" / "last.pt"
    start = torch.load(ck, weights_only=True)["model"]
    model = build_model("physics", GEOM, **FIXED)
    tuned = {**cfg, "model": {**cfg["model"], "init": str(ck)}}
    sha = init_weights(model, tuned, GEOM)
    assert len(sha) == 64
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, start[k], rtol=0, atol=0, msg=k)
    best = train(tuned, tmp_path / "tuned", progress=False)
    assert np.isfinite(best["val_depth_rmse_m"])
    rec = json.loads((tmp_path / "tuned" / "last.json").read_text())
    assert rec["init"]["sha256"] == sha
    other = {**tuned, "model": {**tuned["model"],
                                "options": {**tuned["model"]["options"], "base": 4}}}
    with pytest.raises(TrainConfigError, match="'model.init'.*options"):
        init_weights(build_model("physics", GEOM, **other["model"]["options"]), other, GEOM)
    with pytest.raises(TrainConfigError, match="'model.init'.*no such checkpoint"):
        from train.config import check

        check({**cfg, "model": {**cfg["model"], "init": str(tmp_path / "none.pt")}})
    # another scan density of the same wall, bins and volume: refused unless init_scan
    import dataclasses

    dense = dataclasses.replace(GEOM, n_points=2 * GEOM.n_points)
    with pytest.raises(TrainConfigError, match="'model.init'.*geometry"):
        init_weights(build_model("physics", dense, **FIXED), tuned, dense)
    across = {**tuned, "model": {**tuned["model"], "init_scan": True}}
    big = build_model("physics", dense, **FIXED)
    init_weights(big, across, dense)
    for k, v in big.state_dict().items():
        torch.testing.assert_close(v, start[k], rtol=0, atol=0, msg=k)
    out = big.eval()(torch.rand(1, GEOM.n_bins, dense.n_points, dense.n_points))
    assert out.shape[-2:] == (dense.n_points, dense.n_points)
    longer = dataclasses.replace(dense, n_bins=2 * GEOM.n_bins)  # the bins must still match
    with pytest.raises(TrainConfigError, match="'model.init'.*geometry"):
        init_weights(build_model("physics", longer, **FIXED), across, longer)
    from train.config import check as check_cfg

    with pytest.raises(TrainConfigError, match="'model.init_scan'"):
        check_cfg({**cfg, "model": {**cfg["model"], "init_scan": "yes"}})


def test_sensor_augment_makes_retroreflective_and_tailed_samples_reproducibly(data):
    from baselines.filters import retroreflective_gain, spad_tail
    from train.config import TrainConfigError, check
    from train.data import DatasetArrays, SensorAugment

    clean = DatasetArrays(data[0]).clean[:8]
    off = SensorAugment({}, GEOM.delta_t, 0.0, GEOM.n_bins)
    assert not off.active and off(clean, torch.Generator().manual_seed(0)) is clean
    retro = SensorAugment({"retroreflective": 1.0}, GEOM.delta_t, 0.0, GEOM.n_bins)
    out = retro(clean, torch.Generator().manual_seed(0))
    g = retroreflective_gain(GEOM.n_bins, GEOM.delta_t).view(1, -1, 1, 1)
    torch.testing.assert_close(out, clean * g)
    half = SensorAugment({"retroreflective": 0.5}, GEOM.delta_t, 0.0, GEOM.n_bins)
    a = half(clean, torch.Generator().manual_seed(3))
    changed = [not torch.equal(a[i], clean[i]) for i in range(8)]
    assert 0 < sum(changed) < 8  # some samples, not all
    torch.testing.assert_close(a, half(clean, torch.Generator().manual_seed(3)))
    tail = SensorAugment({"tail_m": [0.06, 0.06], "tail_fraction": [0.3, 0.3]},
                         GEOM.delta_t, 0.0, GEOM.n_bins)
    torch.testing.assert_close(tail(clean, torch.Generator()),
                               spad_tail(clean, GEOM.delta_t, 0.06, 0.3))
    cfg = _physics_cfg(data)
    for over, key in (({"tail_m": [0.1, 0.05], "tail_fraction": [0, 0.1]}, "tail_m"),
                      ({"retroreflective": 2.0}, "retroreflective"),
                      ({"tail_m": [0.05, 0.1]}, "tail_fraction")):
        with pytest.raises(TrainConfigError, match=f"'data.{key}'"):
            check({**cfg, "data": {**cfg["data"], **over}})


def test_the_cache_draws_the_sensor_variations_and_changes_the_inputs(data):
    from train.data import DatasetArrays, PreparedCache, SensorAugment

    d = DatasetArrays(data[0])
    model = build_model("physics", GEOM, **FIXED).eval()
    plain = PreparedCache(d, model.prepare, 1, [1e3, 1e3], [0.0, 0.0], seed=0)
    aug = SensorAugment({"retroreflective": 1.0, "tail_m": [0.05, 0.1],
                         "tail_fraction": [0.2, 0.4]}, GEOM.delta_t, 0.0, GEOM.n_bins)
    varied = PreparedCache(d, model.prepare, 1, [1e3, 1e3], [0.0, 0.0], seed=0, augment=aug)
    again = PreparedCache(d, model.prepare, 1, [1e3, 1e3], [0.0, 0.0], seed=0, augment=aug)
    assert not torch.equal(plain.inputs, varied.inputs)
    assert torch.equal(varied.inputs, again.inputs)
    off = PreparedCache(d, model.prepare, 1, [1e3, 1e3], [0.0, 0.0], seed=0,
                        augment=SensorAugment({}, GEOM.delta_t, 0.0, GEOM.n_bins))
    assert torch.equal(plain.inputs, off.inputs)  # inactive: the same draws exactly


def test_an_empty_border_zeroes_the_counts_and_empties_the_truth_under_it(data):
    """data.empty_border: a share of the samples lose a border of scan points (zero counts,
    nothing to reconstruct there), reproducibly from the seed, the same under every wall
    symmetry; in the cache the widths are kept per realisation and applied to the truth of
    the batches drawn from it."""
    from nlosnet.models.unet import apply_symmetry
    from train.config import TrainConfigError, check
    from train.data import DatasetArrays, EmptyBorder, PreparedCache, batches

    off = EmptyBorder({})
    assert not off.active and (off.draw(5, torch.Generator()) == 0).all()
    eb = EmptyBorder({"empty_border": 0.5, "empty_border_max": 2})
    w = eb.draw(64, torch.Generator().manual_seed(1))
    assert torch.equal(w, eb.draw(64, torch.Generator().manual_seed(1)))
    assert 0 < int((w > 0).sum()) < 64 and set(w.tolist()) <= {0, 1, 2}
    for wd in (1, 2, 3):
        ring = EmptyBorder.ring(wd, 8, 8)
        assert int(ring.sum()) == 64 - (8 - 2 * wd) ** 2
        for dims, swap in (([-1], False), ([-2, -1], True), ([], True)):
            assert torch.equal(apply_symmetry(ring, dims, swap), ring)
    ds = DatasetArrays(data[0])
    tau = ds.clean[:4] + 1.0
    wd = torch.tensor([0, 1, 2, 0])
    out = eb.counts(tau, wd)
    assert torch.equal(out[0], tau[0]) and torch.equal(out[3], tau[3])
    assert (out[2][:, EmptyBorder.ring(2, 8, 8)] == 0).all()
    assert torch.equal(out[2][:, 2:6, 2:6], tau[2][:, 2:6, 2:6])
    d, a, m = eb.targets(ds.depth[:4], ds.albedo[:4], ds.mask[:4], wd)
    assert not m[1][EmptyBorder.ring(1, 8, 8)].any() and (d[1][EmptyBorder.ring(1, 8, 8)]
                                                          == 0).all()
    assert torch.equal(m[0], ds.mask[0]) and torch.equal(m[1, 1:7, 1:7], ds.mask[1, 1:7, 1:7])

    model = build_model("physics", GEOM, **FIXED).eval()
    eb = EmptyBorder({"empty_border": 1.0, "empty_border_max": 2})
    cache = PreparedCache(ds, model.prepare, 2, [1e3, 1e3], [0.0, 0.0], seed=0, border=eb)
    plain = PreparedCache(ds, model.prepare, 2, [1e3, 1e3], [0.0, 0.0], seed=0)
    assert (cache.border > 0).all() and not (plain.border > 0).any()
    assert not torch.equal(cache.inputs, plain.inputs)
    cfg = {**_physics_cfg(data), "data": {**_physics_cfg(data)["data"], "empty_border": 1.0,
                                          "empty_border_max": 2}}
    seen = 0
    for _, d, _, m in batches(ds, cfg, 0, train=True, cache=cache, border=eb):
        seen += 1
        edge = EmptyBorder.ring(1, 8, 8)  # every sample has a border: nothing there
        assert not m[:, edge].any() and (d[:, edge] == 0).all()
    assert seen > 0
    for over in ({"empty_border": 1.5}, {"empty_border": 0.5, "empty_border_max": 0},
                 {"empty_border_max": 2.5}):
        with pytest.raises(TrainConfigError, match="'data.empty_border"):
            check({**cfg, "data": {**cfg["data"], **over}})
