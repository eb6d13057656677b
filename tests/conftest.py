"""Shared fixtures: small captures made with the forward model, and data locations."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
REAL_DATA = REPO.parent / "shared" / "data" / "real"
sys.path.insert(0, str(TESTS))


def mitsuba_ok() -> bool:
    """Whether Mitsuba's ``llvm_ad_mono`` variant loads here (libLLVM 19)."""
    try:
        from data_gen.render import mitsuba

        mitsuba()
        return True
    except Exception:  # noqa: BLE001
        return False


def method_kind_cases(methods, kinds):
    """``(method, kind)`` parameters for every pair, the expensive ones marked ``slow``: an
    iterative solver on a non-confocal capture through the general three-bounce operator
    (each solve builds and iterates the operator on every voxel-pair entry). The fast lane
    keeps every method and every kind, and each solver on that operator in
    ``tests/test_iterative.py`` and ``tests/test_operators.py`` at tiny sizes."""
    from baselines import registry

    out = []
    for m in methods:
        for k in kinds:
            e = registry.get(m)
            slow = e.iterative and k != "confocal" and not e.uses_moveout(k)
            out.append(pytest.param(m, k, marks=pytest.mark.slow) if slow else (m, k))
    return out


def small_capture(kind: str = "confocal", n: int = 6, n_bins: int = 48, seed: int = 0,
                  dtype=np.float32):
    """A capture rendered by the forward model from two point scatterers (wall frame)."""
    import torch

    from baselines import Scan, ThreeBounceOperator, VoxelGrid
    from nlosnet.capture import Capture
    from nlosnet.grids import wall_grid

    grid = wall_grid(0.8, n, 0.6, n - 1)  # non-square on purpose: W = n, H = n - 1
    vox = VoxelGrid.regular((-0.4, 0.4), (-0.3, 0.3), (0.3, 0.6), (3, 4, 5))
    rho = torch.zeros(1, *vox.shape, dtype=torch.float64)
    rho[0, 1, 2, 3] = 1.0
    rho[0, 2, 0, 1] = 0.5
    laser = None
    if kind == "single_laser":
        laser = np.array([[[0.1, -0.2, 0.0]]])
    elif kind == "exhaustive":
        laser = wall_grid(0.4, 3, 0.2, 2)
    op = ThreeBounceOperator(Scan(kind, grid, 0.03, 0.0, n_bins, laser), vox)
    y = op.A(rho)[0].numpy()
    rng = np.random.default_rng(seed)
    y = (y / y.max() * 100 + rng.random(y.shape)).astype(dtype)
    return Capture(transient=y, kind=kind, sensor_grid_xyz=grid, delta_t=0.03, t_start=0.0,
                   laser_grid_xyz=laser, sensor_xyz=np.array([0.0, -0.5, 0.8]),
                   laser_xyz=np.array([0.1, -0.5, 0.8]),
                   volume_bounds=np.array([[-0.4, -0.3, 0.3], [0.4, 0.3, 0.6]]),
                   metadata={"made_by": "tests"})


@pytest.fixture(params=["confocal", "single_laser", "exhaustive"])
def any_capture(request):
    return small_capture(request.param)


@pytest.fixture
def confocal_capture():
    return small_capture("confocal")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "real" in item.keywords and not REAL_DATA.is_dir():
            item.add_marker(pytest.mark.skip(reason=f"real captures not found at {REAL_DATA}"))
