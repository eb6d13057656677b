"""The three-bounce forward model: adjointness, geometry, linearity, gradients, dtypes."""

import math

import pytest
import torch

from baselines import Scan, ThreeBounceOperator, VoxelGrid, registry, wall_grid

KINDS = list(registry.KINDS)


def make_op(kind, wall_cosines=False, normals=False, n=4, T=40, dt=0.04, skip=True):
    grid = wall_grid(0.8, n, 0.6, n - 1)
    vox = VoxelGrid.regular((-0.4, 0.4), (-0.3, 0.3), (0.3, 0.7), (3, 3, 4))
    laser = None
    if kind == "single_laser":
        laser = torch.tensor([[[0.1, -0.1, 0.0]]], dtype=torch.float64)
    elif kind == "exhaustive":
        laser = wall_grid(0.4, 2, 0.3, 2)
    vn = None
    if normals:
        vn = torch.randn(*vox.shape, 3, generator=torch.Generator().manual_seed(0),
                         dtype=torch.float64)
        vn[..., 2] = -vn[..., 2].abs() - 0.5  # mostly facing the wall
        vn = vn / vn.norm(dim=-1, keepdim=True)
    return ThreeBounceOperator(Scan(kind, grid, dt, 0.1, T, laser), vox,
                               wall_cosines=wall_cosines, voxel_normals=vn, skip_zeros=skip,
                               chunk_elements=64)  # tiny chunks exercise the chunking


@pytest.mark.parametrize("kind", KINDS)
def test_single_voxel_lands_in_predicted_bin_at_every_scan_point(kind):
    op = make_op(kind, T=100, dt=0.0213)  # no path falls on a bin edge
    z, y, x = 1, 2, 0
    rho = torch.zeros(1, *op.volume_shape, dtype=torch.float64)
    rho[0, z, y, x] = 1.0
    out = op.A(rho)[0].reshape(op.n_bins, -1)
    p = op.v_pts.reshape(*op.volume_shape, 3)[z, y, x]
    path = (p - op.l_pts).norm(dim=-1) + (p - op.s_pts).norm(dim=-1)
    k = torch.floor((path - op.t_start) / op.delta_t).long()
    assert ((path - op.t_start) / op.delta_t - k).min() > 1e-6, "no path on a bin edge"
    inside = (k >= 0) & (k < op.n_bins)
    assert inside.all()
    assert torch.equal(out.argmax(0), k), "each pair's only return is at its predicted bin"
    assert torch.count_nonzero(out) == out.shape[1]
    g = 1 / ((p - op.l_pts).norm(dim=-1) ** 2 * (p - op.s_pts).norm(dim=-1) ** 2)
    torch.testing.assert_close(out.max(0).values, g)


def test_confocal_point_returns_at_twice_its_depth():
    grid = wall_grid(1.0, 8)
    vox = VoxelGrid.regular((-0.5, 0.5), (-0.5, 0.5), (0.5, 0.6), (1, 8, 8))
    op = ThreeBounceOperator(Scan("confocal", grid, 0.01, 0.0, 256), vox)
    rho = torch.zeros(1, 1, 8, 8, dtype=torch.float64)
    rho[0, 0, 3, 5] = 1.0  # voxel (x5, y3) sits right in front of scan point (3, 5)
    out = op.A(rho)[0]
    assert out[:, 3, 5].argmax().item() == math.floor(2 * 0.55 / 0.01)
    assert out[:, 3, 5].max() == out.max(), "nearest scan point is brightest"


@pytest.mark.parametrize("kind", KINDS)
def test_linearity_and_batch_independence(kind):
    op = make_op(kind)
    g = torch.Generator().manual_seed(2)
    a = torch.rand(3, *op.volume_shape, generator=g, dtype=torch.float64)
    b = torch.rand(3, *op.volume_shape, generator=g, dtype=torch.float64)
    torch.testing.assert_close(op.A(2.5 * a - b), 2.5 * op.A(a) - op.A(b))
    torch.testing.assert_close(op.A(a)[1:2], op.A(a[1:2]))


@pytest.mark.parametrize("kind", KINDS)
def test_float32_matches_float64(kind):
    op = make_op(kind)
    x = torch.rand(2, *op.volume_shape, dtype=torch.float64)
    y64, y32 = op.A(x), op.A(x.float())
    assert y32.dtype == torch.float32 and y64.dtype == torch.float64
    torch.testing.assert_close(y32.double(), y64, rtol=1e-5, atol=1e-5 * y64.abs().max().item())
    t = torch.rand(2, *op.output_shape, dtype=torch.float64)
    a64, a32 = op.A_adjoint(t), op.A_adjoint(t.float())
    torch.testing.assert_close(a32.double(), a64, rtol=1e-5, atol=1e-5 * a64.abs().max().item())


@pytest.mark.parametrize("kind", KINDS)
def test_skipping_zeros_changes_nothing(kind):
    skip, full = make_op(kind, skip=True), make_op(kind, skip=False)
    x = torch.zeros(2, *skip.volume_shape, dtype=torch.float64)
    x[0, 1, 1, 2], x[1, 2, 0, 0] = 1.0, 0.3
    assert torch.equal(skip.A(x), full.A(x))
    y = torch.rand(2, *skip.output_shape, dtype=torch.float64)
    y[..., 0, :] = 0  # dead scan rows
    assert torch.equal(skip.A_adjoint(y), full.A_adjoint(y))


def test_gradient_flows_even_with_sparse_input():
    op = make_op("confocal")
    x = torch.zeros(1, *op.volume_shape, dtype=torch.float64, requires_grad=True)
    op.A(x).sum().backward()
    assert (x.grad > 0).sum() > 0.5 * x.numel(), "zero voxels still get gradients"


def test_bad_inputs_are_rejected():
    op = make_op("confocal")
    with pytest.raises(ValueError, match="rho: expected"):
        op.A(torch.zeros(1, 2, 2, 2, dtype=torch.float64))
    with pytest.raises(TypeError, match="floating"):
        op.A(torch.zeros(1, *op.volume_shape, dtype=torch.int64))
    with pytest.raises(ValueError, match="z > 0"):
        ThreeBounceOperator(Scan("confocal", wall_grid(1.0, 2), 0.1, 0.0, 8),
                            VoxelGrid.regular((-1, 1), (-1, 1), (-0.1, 0.1), (2, 2, 2)))
    with pytest.raises(ValueError, match="delta_t"):
        Scan("confocal", wall_grid(1.0, 2), 0.0, 0.0, 8)
    with pytest.raises(ValueError, match="laser_grid"):
        Scan("exhaustive", wall_grid(1.0, 2), 0.1, 0.0, 8)
    with pytest.raises(TypeError, match="Scan"):
        ThreeBounceOperator("confocal", VoxelGrid.regular((-1, 1), (-1, 1), (0.1, 0.2),
                                                          (2, 2, 2)))


def test_lambertian_surface_facing_away_contributes_nothing():
    grid = wall_grid(1.0, 4)
    vox = VoxelGrid.regular((-0.5, 0.5), (-0.5, 0.5), (0.5, 0.6), (1, 4, 4))
    rho = torch.ones(1, 1, 4, 4, dtype=torch.float64)
    away = torch.zeros(1, 4, 4, 3, dtype=torch.float64)
    away[..., 2] = 1.0  # normals pointing away from the wall
    op = ThreeBounceOperator(Scan("confocal", grid, 0.01, 0.0, 128), vox,
                             voxel_normals=away)
    assert op.A(rho).abs().max() == 0
    op_towards = ThreeBounceOperator(Scan("confocal", grid, 0.01, 0.0, 128), vox,
                                     voxel_normals=-away)
    assert op_towards.A(rho).max() > 0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_runs_on_the_inputs_device():
    op = make_op("confocal").cuda()
    x = torch.rand(1, *op.volume_shape, dtype=torch.float64, device="cuda")
    torch.testing.assert_close(op.A(x).cpu(), make_op("confocal").A(x.cpu()))
