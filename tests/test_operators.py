"""Every linear operator of the package (:class:`baselines.linear.LinearOperator`): exact
adjoint (dot-product test), float64 gradients, and a norm that bounds ``||A x|| / ||x||``.
One test, one tolerance formula (it follows the dtype): a new operator is one more factory."""

import pytest
import torch
from test_forward import make_op

from baselines.geometry import Scan, lateral_voxels, plane_centres, wall_grid
from baselines.iterative import Gradient3D
from baselines.iterative_methods import LightConeOperator, VoxelOperator
from baselines.lct import LCT
from baselines.linear import LinearOperator


def _scan(kind, n=3, T=30, dt=0.06):
    laser = torch.tensor([[[0.1, -0.05, 0.0]]]) if kind == "single_laser" else None
    return Scan(kind, wall_grid(0.8, n), dt, 0.1, T, laser)


def _three_bounce(kind, cosines=False):
    # 2 x 1 sensors for the exhaustive kind (x 2 x 2 lasers): gradcheck's numerical
    # Jacobian stays small
    n = 2 if kind == "exhaustive" else 3
    return lambda: make_op(kind, wall_cosines=cosines, normals=cosines, n=n, T=30, dt=0.06)


def _lct():
    return LCT(Scan.confocal_wall(0.8, 3, 40, 0.03), (0.2, 0.5), oversample=1.5)


def _light_cone():
    return LightConeOperator(Scan.confocal_wall(0.8, 3, 40, 0.03), (0.2, 0.5))


def _voxel():
    scan = _scan("single_laser")
    return VoxelOperator(scan, lateral_voxels(scan, plane_centres((0.3, 0.6), 3)), (0.3, 0.6))


OPERATORS = {
    "three_bounce_confocal": _three_bounce("confocal"),
    "three_bounce_single_laser": _three_bounce("single_laser"),
    "three_bounce_exhaustive": _three_bounce("exhaustive"),
    "three_bounce_cosines": _three_bounce("single_laser", cosines=True),
    "lct_light_cone_model": _lct,
    "lct_light_cone_model_matmul": lambda: _lct().set_impl("matmul"),
    "lct_light_cone_model_band": lambda: LCT(Scan.confocal_wall(0.8, 3, 40, 0.03), (0.2, 0.5),
                                             oversample=1.5, band=0.5),
    "lct_light_cone_model_band_matmul": lambda: LCT(Scan.confocal_wall(0.8, 3, 40, 0.03),
                                                    (0.2, 0.5), oversample=1.5, band=0.5,
                                                    impl="matmul"),
    "light_cone_operator": _light_cone,
    "voxel_operator": _voxel,
    "tv_gradient": lambda: Gradient3D((3, 4, 5)),
}


def _tol(dtype) -> float:
    return 1e3 * torch.finfo(dtype).eps


def _pair(op, dtype, batch=2, seed=1):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, *op.in_shape, generator=g, dtype=torch.float64).to(dtype)
    y = torch.randn(batch, *op.out_shape, generator=g, dtype=torch.float64).to(dtype)
    return x, y


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", OPERATORS)
def test_adjoint_dot_product(name, dtype):
    """``<A x, y> = <x, A^T y>`` to the dtype's precision, relative to ``||A|| ||x|| ||y||``."""
    op = OPERATORS[name]()
    assert isinstance(op, LinearOperator)
    x, y = _pair(op, dtype)
    ax, aty = op.A(x), op.A_adjoint(y)
    assert ax.shape == (2, *op.out_shape) and aty.shape == (2, *op.in_shape)
    assert ax.dtype == aty.dtype == dtype
    lhs, rhs = float((ax.double() * y.double()).sum()), float((x.double() * aty.double()).sum())
    scale = op.norm() * float(x.double().norm()) * float(y.double().norm())
    assert abs(lhs - rhs) <= _tol(dtype) * scale, (lhs, rhs)


@pytest.mark.parametrize("name", OPERATORS)
def test_norm_bounds_the_gain(name):
    op = OPERATORS[name]()
    sigma = op.norm()
    assert sigma > 0
    for seed in range(3):
        x, _ = _pair(op, torch.float64, batch=1, seed=seed)
        assert float(op.A(x).norm()) <= 1.01 * sigma * float(x.norm())


@pytest.mark.parametrize("name", OPERATORS)
def test_gradcheck_float64(name):
    op = OPERATORS[name]()
    x, y = _pair(op, torch.float64, batch=1)
    assert torch.autograd.gradcheck(op.A, (x.requires_grad_(),), eps=1e-6, atol=1e-8)
    assert torch.autograd.gradcheck(op.A_adjoint, (y.requires_grad_(),), eps=1e-6, atol=1e-8)
