"""Iterative solvers (CGLS, SART, ADMM) and their operators: adjoints, convergence as
documented, recovery, batching, gradients, the reconstruction entry points."""

import numpy as np
import pytest
import torch

from baselines import Scan, ThreeBounceOperator, VoxelGrid
from baselines.iterative import admm, cgls, sart
from baselines.iterative_methods import IterativeReconstruction, LightConeOperator
from baselines.maps import volume_maps
from baselines.methods import Reconstructor
from nlosnet.grids import wall_grid

from conftest import small_capture

TOL = {torch.float64: 1e-10, torch.float32: 1e-4}


def _dot(a, b):
    return float((a.double() * b.double()).sum())


@pytest.fixture(scope="module")
def scene():
    """A 12 x 12 confocal scan of two patches rendered by the three-bounce model."""
    n, t, dt = 12, 96, 0.025
    grid = torch.as_tensor(wall_grid(0.8, n))
    scan = Scan("confocal", grid, dt, 0.0, t)
    op = LightConeOperator(scan, (0.3, 1.1))
    z = op.z
    vox = VoxelGrid(grid[0, :, 0].clone(), grid[:, 0, 1].clone(), z.clone())
    rho = torch.zeros(1, len(z), n, n, dtype=torch.float64)
    i1, i2 = int(len(z) * 0.2), int(len(z) * 0.6)
    rho[0, i1, 3:7, 4:8] = 1.0
    rho[0, i2, 7:10, 1:4] = 0.8
    tau = ThreeBounceOperator(Scan("confocal", grid, dt, 0.0, t), vox).A(rho)
    mask = rho[0].amax(0) > 0
    depth = z[rho[0].argmax(0)]
    return scan, op, tau, mask, depth


def _normalised(op):
    s = op.norm()
    return (lambda v: op.A(v) / s), (lambda r: op.A_adjoint(r) / s)


def test_cgls_objective_and_residual_decrease_monotonically(scene):
    _, op, tau, _, _ = scene
    A, At = _normalised(op)
    b = op.data(tau)
    b = b / b.abs().max()
    for damp in (0.0, 1e-2):
        _, info = cgls(A, At, b, damp=damp, iterations=40, tol=None)
        obj = np.array(info.objective)
        assert (np.diff(obj) <= 1e-12 * obj[0]).all(), damp
        if damp == 0:
            res = np.array(info.residual)
            assert (np.diff(res) <= 1e-12).all()
        assert info.iterations == 40 and info.stop[-1] < info.stop[0]


def test_cgls_recovers_a_volume_of_its_own_model(scene):
    """Noise-free data made by the light-cone operator itself: the relative error of the
    volume falls with the iterations (measured: 0.33 after 20, 0.12 after 200, 0.05 after
    1000) and is below 0.15 after 200 (the kernel's near-null space at high spatial
    frequencies is what converges last), and the depth map is exact."""
    _, op, _, _, _ = scene
    m, (h, w) = op.lct.m, op.lct.hw
    xt = torch.zeros(1, m, h, w, dtype=torch.float64)
    xt[0, m // 4, 3:7, 4:8] = 1.0
    xt[0, m // 2, 7:10, 1:4] = 0.5
    A, At = _normalised(op)
    b = A(xt)
    errs = []
    for its in (20, 200):
        x, info = cgls(A, At, b, iterations=its, tol=None)
        errs.append(float((x - xt).norm() / xt.norm()))
    assert errs[1] < errs[0] and errs[1] < 0.15, errs
    assert info.residual[-1] < 1e-2
    assert torch.equal(x[0].argmax(0)[xt[0].amax(0) > 0], xt[0].argmax(0)[xt[0].amax(0) > 0])


def test_sart_residual_decreases_and_stays_non_negative(scene):
    _, op, tau, _, _ = scene
    A, At = _normalised(op)
    b = op.data(tau)
    x, info = sart(A, At, b, iterations=30, tol=None)
    res = np.array(info.residual)
    assert (np.diff(res) <= 1e-9).all() and res[-1] < 0.8 * res[0]
    assert float(x.min()) >= 0


def test_admm_converges_as_documented(scene):
    _, op, tau, _, _ = scene
    A, At = _normalised(op)
    b = op.data(tau)
    b = b / b.abs().max()
    lmax = float(At(b).abs().max())
    x, info = admm(A, At, b, l1=1e-2 * lmax, tv=1e-2 * lmax, rho=0.1 * lmax, iterations=40,
                   tol=None)
    assert float(x.min()) >= 0
    assert info.stop[-1] < 0.1 * info.stop[1]  # primal residual -> 0
    assert info.objective[-1] < info.objective[0]


@pytest.mark.parametrize("method", ["cgls", "sart", "admm"])
def test_rendered_patches_come_back_at_the_right_depth(scene, method):
    scan, op, tau, mask, depth = scene
    rec = IterativeReconstruction(method, scan, (0.3, 1.1))
    vol = rec(tau)
    assert vol.shape == (1, len(op.z), 12, 12) and torch.isfinite(vol).all()
    maps = volume_maps(vol, rec.z)
    dz = float(op.z[1] - op.z[0])
    err = (maps.depth[0] - depth)[mask].abs()
    assert float(err.median()) <= dz + 1e-9, (method, err)
    assert rec.info.iterations >= 1 and len(rec.info.residual) == rec.info.iterations + 1


def test_batched_solve_matches_single_items(scene):
    scan, _, tau, _, _ = scene
    g = torch.Generator().manual_seed(3)
    batch = torch.cat([tau, tau * 3 + torch.rand(tau.shape, generator=g, dtype=tau.dtype)])
    rec = IterativeReconstruction("cgls", scan, (0.3, 1.1), tol=None, iterations=8)
    both = rec(batch)
    for i in range(2):
        one = rec(batch[i:i + 1])
        assert torch.allclose(both[i], one[0], rtol=1e-8, atol=1e-10 * float(one.abs().max()))


def test_warm_starts_begin_closer(scene):
    scan, _, tau, _, _ = scene
    first = {}
    for ws in ("none", "lct", "fk"):
        rec = IterativeReconstruction("cgls", scan, (0.3, 1.1), warm_start=ws, iterations=2)
        rec(tau)
        first[ws] = rec.info.residual[0]
    assert first["lct"] < first["none"] and first["fk"] < first["none"]


def test_gradients_flow_through_an_unrolled_solve():
    """float64 gradcheck of a fixed-iteration CGLS and ADMM (no data-dependent stopping)."""
    g = torch.Generator().manual_seed(0)
    M = torch.rand(12, 2 * 3 * 2, generator=g, dtype=torch.float64)

    def A(x):
        return (x.reshape(x.shape[0], -1) @ M.T).reshape(x.shape[0], 12)

    def At(r):
        return (r @ M).reshape(r.shape[0], 2, 3, 2)

    b = torch.rand(1, 12, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda b: cgls(A, At, b, damp=0.1, iterations=3, tol=None)[0], (b,))

    b2 = torch.rand(1, 12, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda b: admm(A, At, b, x0=torch.full((1, 2, 3, 2), 0.5, dtype=torch.float64),
                       l1=0.0, tv=1e-3, rho=1.0, iterations=2, inner=2, tol=None,
                       nonneg=False)[0], (b2,))


def test_single_laser_through_the_general_operator():
    cap = small_capture("single_laser", n=6, n_bins=48)
    scan = Scan("single_laser", torch.as_tensor(cap.sensor_grid_xyz), cap.delta_t, 0.0,
                cap.n_bins, torch.as_tensor(cap.laser_grid_xyz))
    tau = torch.as_tensor(cap.transient, dtype=torch.float64)[None]
    for method in ("cgls", "sart", "admm"):
        rec = Reconstructor(method, scan, (0.3, 0.6), depth_planes=4)
        vol = rec(tau)
        assert vol.shape == (1, 4, 5, 6) and torch.isfinite(vol).all(), method
        r = rec.core.info.residual
        assert r[-1] < r[0], method
    # the brightest voxel is the strong scatterer's depth plane (z = 0.45 m of 0.3..0.6)
    rec = Reconstructor("sart", scan, (0.3, 0.6), depth_planes=4)
    vol = rec(tau)
    iz = int(vol[0].flatten(1).amax(1).argmax())
    assert abs(float(rec.z[iz]) - 0.45) <= 0.0751


def test_options_are_checked():
    scan = Scan("confocal", torch.as_tensor(wall_grid(0.8, 6)), 0.03, 0.0, 48)
    with pytest.raises(ValueError, match="cgls: unknown option.*'snr'"):
        IterativeReconstruction("cgls", scan, snr=3)
    with pytest.raises(ValueError, match="warm_start: expected one of"):
        IterativeReconstruction("sart", scan, warm_start="bp")
    with pytest.raises(ValueError, match="iterations: expected a positive integer"):
        IterativeReconstruction("cgls", scan, iterations=0)(torch.rand(1, 48, 6, 6))
    with pytest.raises(ValueError, match="relax: expected a value in"):
        IterativeReconstruction("sart", scan, relax=2.5)(torch.rand(1, 48, 6, 6))


def test_reconstruct_cli_runs_the_solvers(tmp_path):
    from nlosnet.cli import main
    from nlosnet.io import write_capture
    from nlosnet.io.recon import read_reconstruction

    p = write_capture(tmp_path / "c.h5", small_capture("confocal", n=8, n_bins=64))
    for method in ("cgls", "sart", "admm"):
        out = tmp_path / f"{method}.h5"
        assert main(["reconstruct", str(p), "--method", method, "--iterations", "5",
                     "--out", str(out)]) == 0
        rec = read_reconstruction(out)
        assert rec.method == method and np.isfinite(rec.depth).all()
        assert rec.metadata["method_options"] == {"iterations": 5}
    assert main(["reconstruct", str(p), "--method", "lct", "--iterations", "5", "--out",
                 str(tmp_path / "x.h5")]) == 2
