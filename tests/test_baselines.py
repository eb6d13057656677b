"""Classical reconstructions: positions, inversion, agreement, adjoints, dtypes, gradients,
time cropping, and clear errors.

Synthetic data come from the forward model of :mod:`baselines.forward` (point voxels at
voxel centres), blurred by the detector's 60 ps jitter of ``docs/concepts.md``.
"""

import math

import pytest
import torch

from baselines.backprojection import BackProjection, backproject
from baselines.filters import (
    JITTER_FWHM_M,
    filter_volume,
    morlet_filter,
    temporal_jitter,
)
from baselines.fk import FK
from baselines.forward import ThreeBounceOperator
from baselines.geometry import KINDS, Scan, VoxelGrid, pixel_centres, wall_grid
from baselines.lct import LCT
from baselines.maps import volume_maps
from baselines.methods import METHODS, Reconstructor, reconstruct
from baselines.nmo import moveout, to_confocal
from baselines.phasor import RSD

from conftest import method_kind_cases

N, T, DT = 16, 160, 0.015  # 1 m wall, 16 x 16 scan, 2.4 m of path in 1.5 cm bins
Z_RANGE = (0.3, 1.0)


def make_scan(kind, n=N, n_bins=T, dt=DT, width=1.0):
    laser = None
    if kind == "single_laser":
        laser = torch.tensor([[[0.05, -0.05, 0.0]]], dtype=torch.float64)
    elif kind == "exhaustive":
        laser = wall_grid(0.5, 2)
    return Scan(kind, wall_grid(width, n), dt, 0.0, n_bins, laser)


def render(scan, voxels, rho, jitter=JITTER_FWHM_M):
    op = ThreeBounceOperator(scan, voxels)
    return temporal_jitter(op.A(rho), scan.delta_t, jitter)


def point(scan, p):
    vox = VoxelGrid(*(torch.tensor([c], dtype=torch.float64) for c in p))
    return render(scan, vox, torch.ones(1, 1, 1, 1, dtype=torch.float64))


def patch(scan, centre, side, depth, n=6):
    """A small square plane parallel to the wall, sampled by ``n x n`` points."""
    xs = torch.linspace(centre[0] - side / 2, centre[0] + side / 2, n, dtype=torch.float64)
    ys = torch.linspace(centre[1] - side / 2, centre[1] + side / 2, n, dtype=torch.float64)
    vox = VoxelGrid(xs, ys, torch.tensor([depth], dtype=torch.float64))
    return render(scan, vox, torch.ones(1, 1, n, n, dtype=torch.float64) / n ** 2)


def peak_xyz(volume, z, scan):
    """(x, y, z) of the largest ``|volume|`` voxel, on the scan's lateral grid."""
    v = volume[0].abs()
    zz, hh, ww = v.shape
    i = int(v.argmax())
    iz, iy, ix = i // (hh * ww), (i // ww) % hh, i % ww
    ax = scan.axes
    return ax.x0 + ix * ax.dx, ax.y0 + iy * ax.dy, float(z[iz])


_CACHE = {}


def reconstructor(method, kind):
    key = (method, kind)
    if key not in _CACHE:
        _CACHE[key] = Reconstructor(method, make_scan(kind), Z_RANGE)
    return _CACHE[key]


# --------------------------------------------------------------------------- positions
@pytest.mark.parametrize(("method", "kind"), method_kind_cases(METHODS, KINDS))
def test_point_scatterer_comes_back_within_one_voxel(method, kind):
    scan = make_scan(kind)
    p = (0.1, -0.15, 0.6)
    rec = reconstructor(method, kind)
    vol = rec(point(scan, p).float())
    assert vol.shape == (1, rec.z.numel(), N, N) and vol.dtype == torch.float32
    x, y, z = peak_xyz(vol, rec.z, scan)
    dz = float(rec.z[1] - rec.z[0])
    assert abs(x - p[0]) <= scan.axes.dx and abs(y - p[1]) <= scan.axes.dy
    assert abs(z - p[2]) <= dz, (z, p[2], dz)


@pytest.mark.parametrize(("method", "kind"), method_kind_cases(METHODS, KINDS))
def test_small_plane_comes_back_within_one_voxel(method, kind):
    scan = make_scan(kind)
    centre, side, depth = (-0.175, 0.125), 0.15, 0.75
    rec = reconstructor(method, kind)
    vol = rec(patch(scan, centre, side, depth).float())
    maps = volume_maps(vol, rec.z, mask_fraction=0.5)
    m, alb = maps.mask[0], maps.albedo[0]
    ax = scan.axes
    xs = ax.x0 + torch.arange(N, dtype=torch.float64) * ax.dx
    ys = ax.y0 + torch.arange(N, dtype=torch.float64) * ax.dy
    wgt = (alb * m).double()
    cx = float((wgt.sum(0) * xs).sum() / wgt.sum())
    cy = float((wgt.sum(1) * ys).sum() / wgt.sum())
    dz = float(rec.z[1] - rec.z[0])
    assert abs(cx - centre[0]) <= ax.dx and abs(cy - centre[1]) <= ax.dy, (cx, cy)
    z_med = float(maps.depth[0][m].median())
    assert abs(z_med - depth) <= dz, (z_med, depth, dz)
    # the mask is compact: it lies within one voxel of the patch
    iy, ix = torch.nonzero(m, as_tuple=True)
    assert (xs[ix] - centre[0]).abs().max() <= side / 2 + 1.5 * ax.dx
    assert (ys[iy] - centre[1]).abs().max() <= side / 2 + 1.5 * ax.dy


# --------------------------------------------------------------------------- LCT / f-k
def _height_field(n=32, dt=0.01, n_bins=256):
    """A curved, tilted surface with a varying albedo, rendered by the forward model."""
    scan = Scan.confocal_wall(1.0, n, n_bins, dt)
    xs = pixel_centres(1.0, n)
    zf = torch.arange(0.40, 0.70, 0.0025, dtype=torch.float64)
    yy, xx = torch.meshgrid(xs, xs, indexing="ij")
    depth = 0.55 + 0.15 * xx + 0.05 * torch.cos(4 * yy)
    inside = (xx.abs() < 0.3) & (yy.abs() < 0.3)
    albedo = (0.6 + 0.4 * torch.cos(6 * xx) * torch.sin(5 * yy)) * inside
    rho = torch.zeros(1, zf.numel(), n, n, dtype=torch.float64)
    iz = ((depth - zf[0]) / 0.0025).round().long().clamp(0, zf.numel() - 1)
    rho[0].scatter_(0, iz[None], albedo[None])
    tau = render(scan, VoxelGrid(xs, xs, zf), rho)
    return scan, tau, depth, albedo, inside


def test_lct_inverts_the_forward_model_on_a_synthetic_surface():
    """Stated: depth RMSE 2.0 mm (planes 5 mm apart), albedo error 0.14 after a scale fit,
    mask IoU 0.96, on noise-free data (Wiener SNR 100). The volume itself is not compared
    voxel by voxel: the axial response spreads each surface over about three planes."""
    scan, tau, depth, albedo, inside = _height_field()
    lct = LCT(scan, (0.3, 0.9), snr=100.0)
    maps = volume_maps(lct(tau), lct.z, 0.25)
    err = (maps.depth[0] - depth)[inside]
    assert err.pow(2).mean().sqrt() < 0.003
    a, g = maps.albedo[0][inside], albedo[inside]
    scale = (a @ g) / (a @ a)
    assert (scale * a - g).norm() / g.norm() < 0.2
    iou = (maps.mask[0] & inside).sum() / (maps.mask[0] | inside).sum()
    assert iou > 0.9


def test_lct_wiener_error_shrinks_as_the_data_get_cleaner():
    """Photon noise: the albedo error at 1e6 photons per scan point is below that at 1e3."""
    scan, tau, depth, albedo, inside = _height_field(n=16, n_bins=200)
    lct = LCT(scan, (0.3, 0.9), snr=10.0)
    errs = []
    for photons in (1e3, 1e6):
        g = torch.Generator().manual_seed(0)
        s = photons / tau.sum((1,)).mean()
        noisy = torch.poisson(tau * s, generator=g)
        a = volume_maps(lct(noisy), lct.z).albedo[0][inside]
        ref = albedo[inside]
        errs.append(float(((a @ ref) / (a @ a) * a - ref).norm() / ref.norm()))
    assert errs[1] < errs[0]


def test_fk_and_lct_agree_on_a_plane():
    scan = make_scan("confocal", n=24, n_bins=200, dt=0.01)
    tau = patch(scan, (0.05, -0.05), 0.4, 0.55, n=16)
    vl = LCT(scan, Z_RANGE)
    vf = FK(scan, Z_RANGE)
    ml, mf = volume_maps(vl(tau), vl.z, 0.5), volume_maps(vf(tau), vf.z, 0.5)
    both = ml.mask[0] & mf.mask[0]
    assert both.sum() >= 0.8 * max(ml.mask[0].sum(), mf.mask[0].sum())
    dz = float(vl.z[1] - vl.z[0])
    assert (ml.depth[0][both] - mf.depth[0][both]).abs().max() <= dz + 1e-9
    assert (ml.depth[0][both] - 0.55).abs().median() <= dz


def test_lct_band_keeps_a_share_of_the_frequencies_along_v():
    """``band``: 1 is the transform itself, bit for bit; below 1 the spectra are zero above
    that share of the v axis' Nyquist frequency (the output is low-passed along v, not
    across the wall), impl 'matmul' holds only the frequencies kept, a point scatterer
    still comes back at its depth, and a bad share is refused with the option named."""
    p = (0.1, -0.15, 0.6)
    scan = make_scan("confocal", n_bins=300)
    tau = point(scan, p)
    full = LCT(scan, Z_RANGE, oversample=2.0)
    same = LCT(scan, Z_RANGE, oversample=2.0, band=1)
    half = LCT(scan, Z_RANGE, oversample=2.0, band=0.5)
    torch.testing.assert_close(same(tau), full(tau), rtol=0, atol=0)
    lv = full.pad[0]
    assert full.kv_keep == lv // 2 + 1 and half.kv_keep == lv // 4 + 1
    spec = half._spectrum("filter", torch.float64, "cpu")  # (lv, Ly, Lx // 2 + 1)
    k = torch.arange(lv)
    high = torch.minimum(k, lv - k) >= half.kv_keep
    assert spec[high].abs().max() == 0 and spec[~high].abs().amax((1, 2)).min() > 0
    vol = half.forward_v(tau)  # a low-pass along v: its spectrum along v stops at the band
    f = torch.fft.rfft(vol, n=lv, dim=1).abs()
    assert float(f[:, half.kv_keep + 2:].max() / f.max()) < 0.05
    x, y, z = peak_xyz(half(tau), half.z, scan)
    assert abs(z - p[2]) <= float(half.z[1] - half.z[0])
    assert abs(x - p[0]) <= scan.axes.dx and abs(y - p[1]) <= scan.axes.dy
    mm = LCT(scan, Z_RANGE, oversample=2.0, band=0.5, impl="matmul")
    assert mm._dense_get("dftv:resample:", torch.float64, "cpu")["c"].shape[0] == mm.kv_keep
    for bad in (0, -0.5, 1.5, True, "0.5"):
        with pytest.raises(ValueError, match="band"):
            LCT(scan, Z_RANGE, band=bad)


def test_lct_handles_any_number_of_bins_and_the_bp_variant():
    p = (0.1, -0.15, 0.6)
    for n_bins in (97, 211, 300):  # any T: a prime, an odd, a window cut by the depth range
        scan = make_scan("confocal", n_bins=n_bins)
        tau = point(scan, p)
        for method in ("wiener", "bp"):
            lct = LCT(scan, Z_RANGE, method=method, radiometry="retroreflective")
            x, y, z = peak_xyz(lct(tau), lct.z, scan)
            assert abs(z - p[2]) <= float(lct.z[1] - lct.z[0])
            assert abs(x - p[0]) <= scan.axes.dx and abs(y - p[1]) <= scan.axes.dy


# --------------------------------------------------------------------------- adjoints
def _dot_test(fwd, adj, x, y):
    lhs, rhs = (fwd(x) * y).sum(), (x * adj(y)).sum()
    return float((lhs - rhs).abs() / (lhs.abs() + rhs.abs()))


@pytest.mark.parametrize("n,length,real", [(5, 8, False), (5, 9, True), (6, 12, True),
                                           (7, 7, False)])
def test_dft_matrices_are_the_fft_and_its_cropped_inverse(n, length, real):
    from baselines.lct import dft_matrices

    g = torch.Generator().manual_seed(0)
    x = torch.rand(3, n, generator=g, dtype=torch.float64)
    d = dft_matrices(n, length, real=real)
    spec = (torch.fft.rfft if real else torch.fft.fft)(x, n=length)
    assert torch.allclose(x @ d["c"].T, spec.real, atol=1e-12)
    assert torch.allclose(x @ d["s"].T, spec.imag, atol=1e-12)
    back = (torch.fft.irfft(spec, n=length) if real else torch.fft.ifft(spec).real)[:, :n]
    sign = 1 if real else -1  # the real inverse stores its sine negated
    got = spec.real @ d["gc"].T + sign * (spec.imag @ d["gs"].T)
    assert torch.allclose(got, back, atol=1e-12) and torch.allclose(got, x, atol=1e-12)


@pytest.mark.parametrize("n,length", [(5, 9), (5, 10), (8, 16), (1, 1)])
def test_even_matrices_stand_for_a_dft_under_an_even_spectrum(n, length):
    """With a complex spectrum even in its frequency (K[k] = K[L - k]), the cropped circular
    convolution is T^T diag(K w) T, T real; an uneven spectrum is not (the test can fail)."""
    from baselines.lct import even_matrices, even_weights

    g = torch.Generator().manual_seed(0)
    x = torch.rand(3, n, generator=g, dtype=torch.float64)
    half = torch.randn(length // 2 + 1, 2, generator=g, dtype=torch.float64)
    half = torch.complex(half[:, 0], half[:, 1])
    k = torch.arange(length)
    spec = half[torch.minimum(k, length - k)]  # even
    t, rows = even_matrices(n, length)
    assert t.shape == (length, n) and rows.shape == (length,)
    want = torch.fft.ifft(spec * torch.fft.fft(x, n=length))[:, :n]
    d = spec[rows] * even_weights(length, rows)
    got = (x.to(torch.complex128) @ t.T.to(torch.complex128)) * d @ t.to(torch.complex128)
    assert torch.allclose(got, want, atol=1e-12)
    if length > 2:
        odd = spec.clone()
        odd[1] += 1.0  # K[1] != K[L - 1]
        want = torch.fft.ifft(odd * torch.fft.fft(x, n=length))[:, :n]
        got = (x.to(torch.complex128) @ t.T.to(torch.complex128)) * (
            odd[rows] * even_weights(length, rows)) @ t.to(torch.complex128)
        assert not torch.allclose(got, want, atol=1e-6)


def _in_order(lct, v_first: bool, fn, u):
    """``fn(u)`` with ``lct``'s matrix products in the order ``v_first``."""
    lct.v_first = lambda pre=None, post=None: v_first  # an instance attribute, removed after
    try:
        return fn(u)
    finally:
        del lct.v_first


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
@pytest.mark.parametrize("grid", [(7, 70, 0.025, None), (6, 60, 0.03, 0.805)],
                         ids=["odd lateral padding", "odd v padding"])
@pytest.mark.parametrize("band", [1.0, 0.55])
def test_lct_matmul_form_equals_the_fft_form(dtype, tol, grid, band):
    """impl='matmul' (dense matrices only, what ONNX export uses) is the same operator:
    forward, forward_v, A, A_adjoint (their resamplings fused into the DFTs) and the bare
    spectrum products (what the iterative solvers call) agree with the FFT form to
    rounding, with odd and with even padded lengths along v and across the wall, in either
    order (the DFT along v first, or the wall's transforms), with all the frequencies along
    v or a share of them (``band``: the matrices cropped, the FFT's spectra zeroed), and
    A / A_adjoint stay exact adjoints (a dot-product test); gradients flow."""
    n, n_bins, dt, oversample = grid
    scan = make_scan("confocal", n=n, n_bins=n_bins, dt=dt)
    a = LCT(scan, (0.2, 0.8), oversample=oversample, band=band)
    b = LCT(scan, (0.2, 0.8), oversample=oversample, impl="matmul", band=band)
    assert b.pad[0] % 2 == (oversample is not None) and b.pad[1] % 2 == (oversample is None)
    g = torch.Generator().manual_seed(1)
    tau = torch.rand(2, n_bins, n, n, generator=g, dtype=dtype)
    x = torch.rand(2, a.z.numel(), n, n, generator=g, dtype=dtype)
    y = torch.rand(2, a.k1 - a.k0, n, n, generator=g, dtype=dtype)
    v = torch.rand(2, a.m, n, n, generator=g, dtype=dtype)
    cases = [(a, b, tau), (a.forward_v, b.forward_v, tau), (a.A, b.A, x),
             (a.A_adjoint, b.A_adjoint, y)]
    cases += [(fa, lambda u, fb=fb, o=o: _in_order(b, o, fb, u), u)
              for fa, fb, u in cases for o in (True, False)]
    cases += [(lambda u, k=k: a._fft_apply(u, k), lambda u, k=k, o=o: b._matmul_apply(u, k, o),
               v) for k in ("kernel", "adjoint", "filter") for o in (True, False)]
    for fa, fb, u in cases:
        ra, rb = fa(u), fb(u)
        assert rb.dtype == dtype and rb.shape == ra.shape
        assert float((ra - rb).abs().max() / ra.abs().max()) < tol
    lhs, rhs = (b.A(x) * y).sum(), (x * b.A_adjoint(y)).sum()
    assert float((lhs - rhs).abs() / lhs.abs()) < tol
    assert b.set_impl("fft") is b and b.impl == "fft"
    with pytest.raises(ValueError, match="impl: expected one of"):
        b.set_impl("dft")
    tiny = LCT(make_scan("confocal", n=3, n_bins=24, dt=0.05), (0.2, 0.5), impl="matmul")
    t = torch.rand(1, 24, 3, 3, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tiny, (t,), eps=1e-6, atol=1e-8)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("lattice", [True, False])
def test_bp_adjoint_weighting_is_the_forward_adjoint(kind, lattice):
    scan = make_scan(kind, n=6, n_bins=90, dt=0.0213)
    if lattice:  # voxels under the scan points, half the spacing apart: the fast path
        xs = pixel_centres(1.0, 12)
    else:  # an unrelated lateral spacing: the general path
        xs = torch.linspace(-0.41, 0.37, 7, dtype=torch.float64)
    vox = VoxelGrid(xs, xs, torch.linspace(0.31, 0.77, 5, dtype=torch.float64))
    bp = BackProjection(scan, vox, weighting="adjoint")
    assert bp._plan(torch.device("cpu")).lattice is lattice
    op = ThreeBounceOperator(scan, vox)
    y = torch.rand(2, *scan.transient_shape, generator=torch.Generator().manual_seed(1),
                   dtype=torch.float64)
    torch.testing.assert_close(bp(y), op.A_adjoint(y), rtol=1e-12, atol=1e-12)
    # and so the normalised dot-product test holds for (A, BP)
    x = torch.rand(2, *vox.shape, dtype=torch.float64)
    assert _dot_test(op.A, bp, x, y) < 1e-12


def _bp_by_the_formula(tau, scan, vox, weighting, wall_cosines):
    """Back-projection term by term (module docstring of baselines.backprojection): every
    laser, sensor and voxel, the bin that holds the path, the weight of ``weighting``."""
    a = {"none": 0.0, "diffuse": 2.0, "retroreflective": 1.0, "adjoint": -2.0}[weighting]
    c = 1.0 if wall_cosines else 0.0
    pts = vox.points().reshape(-1, 3)
    r_s = torch.cdist(scan.sensor_grid.reshape(-1, 3), pts)  # (S, V)
    if scan.kind == "confocal":  # the laser on each sensor's spot: one pair per scan point
        r_l = r_s[:, None]  # (S, 1, V): paired with its own sensor only
        r_s = r_s[:, None]
    else:
        r_l = torch.cdist(scan.lasers(), pts)[:, None]  # (L, 1, V)
        r_s = r_s[None]  # (1, S, V)
    path = r_l + r_s  # (L, S, V); confocal (S, 1, V)
    k = torch.floor((path - scan.t_start) / scan.delta_t).long()
    inside = (k >= 0) & (k < scan.n_bins)
    w = (r_l * r_s) ** a * (r_l * r_s / pts[:, 2] ** 2) ** c
    b = tau.shape[0]
    flat = tau.reshape(b, scan.n_bins, -1).transpose(1, 2)  # (B, L S, T)
    vals = flat.gather(2, k.clamp(0, scan.n_bins - 1).reshape(1, -1, pts.shape[0])
                       .expand(b, -1, -1)).reshape(b, *k.shape)
    return (vals * torch.where(inside, w, 0).to(tau.dtype)).sum((1, 2)).reshape(b, *vox.shape)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32, torch.complex64,
                                   torch.complex128])
@pytest.mark.parametrize("weighting,cosines", [("none", False), ("diffuse", True),
                                               ("adjoint", False)])
def test_confocal_lattice_bp_is_the_term_by_term_sum(dtype, weighting, cosines):
    """The confocal lattice kernel: boxes of live sensors (whole rows, or the same run of
    columns in every row of a step) take the table's view as their index (complex traces
    gather through it, real ones copy it), scattered live sensors look theirs up; steps of
    half a row, a row and two rows, a batch, voxels half the pitch apart, against the
    term-by-term sum."""
    scan = Scan.confocal_wall(0.8, 4, 90, 0.0213, 0.05)  # no path on a bin edge
    vox = VoxelGrid(pixel_centres(0.8, 8), pixel_centres(0.8, 8),
                    torch.linspace(0.25, 0.6, 3, dtype=torch.float64))
    g = torch.Generator().manual_seed(4)
    tol = dict(rtol=1e-12, atol=1e-12) if dtype in (torch.float64, torch.complex128) else \
        dict(rtol=1e-5, atol=1e-5)
    n_vox = vox.n_voxels
    for pattern in ("scattered", "column"):
        tau = torch.rand(2, *scan.transient_shape, generator=g, dtype=torch.float64)
        if dtype.is_complex:
            tau = tau + 1j * torch.rand(tau.shape, generator=g, dtype=torch.float64)
        if pattern == "scattered":
            tau[:, :, 1, 2] = 0  # a row with one empty sensor
        else:
            tau[:, :, :, 0] = tau[:, :, :, 3] = 0  # the outer columns empty: boxes of two
        tau[:, :, 3] = 0  # an empty row
        tau = tau.to(dtype)
        ref = _bp_by_the_formula(tau.to(torch.complex128 if dtype.is_complex
                                        else torch.float64), scan, vox, weighting, cosines)
        for step in (2, 4, 8):  # sensors per step: half a row, a row, two rows
            bp = BackProjection(scan, vox, weighting=weighting, wall_cosines=cosines,
                                chunk_elements=step * n_vox * 2)
            assert bp._plan(torch.device("cpu")).lattice
            torch.testing.assert_close(bp(tau), ref.to(dtype), **tol)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32, torch.complex64])
@pytest.mark.parametrize("weighting,cosines", [("none", False), ("diffuse", True),
                                               ("retroreflective", True), ("adjoint", False)])
def test_exhaustive_bp_on_the_sensors_own_grid_folds_reciprocal_pairs(dtype, weighting,
                                                                      cosines):
    """Lasers on the sensors' own spots: a pair and its reciprocal are back-projected once,
    with their traces added (half the terms), and the answer is the term-by-term sum;
    sparse traces (skipped lasers and sensors), a batch, voxels half the pitch apart."""
    grid = wall_grid(0.6, 3)
    scan = Scan("exhaustive", grid, 0.02, 0.1, 90, grid)
    vox = VoxelGrid(pixel_centres(0.6, 6), pixel_centres(0.6, 6),
                    torch.linspace(0.25, 0.6, 4, dtype=torch.float64))
    g = torch.Generator().manual_seed(3)
    tau = torch.rand(2, *scan.transient_shape, generator=g, dtype=torch.float64)
    tau[:, :, 0, 1] = 0  # a laser without counts
    tau[:, :, :, :, 2, 2] = 0  # a sensor without counts
    tau = tau.to(dtype)
    bp = BackProjection(scan, vox, weighting=weighting, wall_cosines=cosines)
    assert bp._plan(torch.device("cpu")).lattice
    tol = dict(rtol=1e-12, atol=1e-12) if dtype == torch.float64 else dict(rtol=1e-5,
                                                                          atol=1e-5)
    ref = _bp_by_the_formula(tau.to(torch.complex128 if dtype.is_complex else torch.float64),
                             scan, vox, weighting, cosines)
    torch.testing.assert_close(bp(tau), ref.to(dtype), **tol)
    if weighting == "adjoint" and dtype == torch.float64:  # the forward model's adjoint
        op = ThreeBounceOperator(scan, vox, wall_cosines=cosines)
        torch.testing.assert_close(bp(tau), op.A_adjoint(tau), **tol)


def test_pf_on_a_reciprocal_grid_filters_the_folded_pairs():
    """Phasor-field BP folds a reciprocal grid's pairs before its filter: the same image as
    the same capture with its lasers listed in another order (nothing to fold); a BP told
    its input is folded takes it as is, and refuses on a grid without reciprocal pairs."""
    from baselines.backprojection import fold_reciprocal, reciprocal_grid
    from baselines.phasor import PhasorBackProjection

    grid = wall_grid(0.6, 3)
    scan = Scan("exhaustive", grid, 0.02, 0.1, 90, grid)
    other = Scan("exhaustive", grid, 0.02, 0.1, 90, grid.flip(0, 1))
    assert reciprocal_grid(scan) and not reciprocal_grid(other)
    vox = VoxelGrid(pixel_centres(0.6, 3), pixel_centres(0.6, 3),
                    torch.linspace(0.25, 0.6, 4, dtype=torch.float64))
    tau = torch.rand(2, *scan.transient_shape, generator=torch.Generator().manual_seed(5),
                     dtype=torch.float64)
    tau[:, :, 1, 1] = 0  # a laser without counts
    a = PhasorBackProjection(scan, vox, weighting="diffuse")(tau)
    b = PhasorBackProjection(other, vox, weighting="diffuse")(tau.flip(2, 3))
    torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    bp = BackProjection(scan, vox)
    torch.testing.assert_close(bp(fold_reciprocal(tau), folded=True), bp(tau),
                               rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="folded"):
        BackProjection(other, vox)(tau, folded=True)


@pytest.mark.parametrize("case", ["confocal", "confocal_generic", "single_laser",
                                  "exhaustive", "exhaustive_unfolded", "exhaustive_generic"])
@pytest.mark.parametrize("weighting,cosines", [("none", False), ("diffuse", False),
                                               ("diffuse", True)])
def test_bp_with_a_trace_filter_is_bp_of_the_filtered_traces(case, weighting, cosines):
    """``trace_filter`` applies a map along time to every trace where BP lays them out
    time-last: the same volume as back-projecting the filtered transient, on every path
    (lattice and general, confocal with its per-bin weights, one laser, reciprocal and
    unfolded pairs), with empty traces left out and under autograd; all-empty lasers on the
    general path give zeros of the filter's dtype."""
    dt, wl = 0.02, 0.12

    def filt(rows):
        return morlet_filter(rows, dt, wl, 4.0, dim=-1)

    grid = wall_grid(0.6, 3)
    laser = torch.tensor([[[0.2, -0.1, 0.0]]], dtype=torch.float64)
    kind = case.split("_")[0] if case != "single_laser" else "single_laser"
    lasers = {"confocal": None, "single_laser": laser, "exhaustive": grid}[kind]
    if case == "exhaustive_unfolded":
        lasers = grid.flip(0, 1)
    if case == "exhaustive_generic":
        lasers = grid + torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64)
    scan = Scan(kind, grid, dt, 0.1, 90, lasers)
    n_xy = 5 if case.endswith("generic") else 6  # 5: not commensurate with the grid
    vox = VoxelGrid(pixel_centres(0.6, n_xy), pixel_centres(0.6, n_xy),
                    torch.linspace(0.25, 0.6, 4, dtype=torch.float64))
    g = torch.Generator().manual_seed(11)
    tau = torch.rand(2, *scan.transient_shape, generator=g, dtype=torch.float64)
    tau[..., 1, 2] = 0  # an empty sensor (a pair of every laser)
    if kind == "exhaustive":
        tau[:, :, 0, 1] = 0  # a laser without counts
    bp = BackProjection(scan, vox, weighting=weighting, wall_cosines=cosines)
    assert bp._plan(torch.device("cpu")).lattice == (not case.endswith("generic"))
    ref = bp(morlet_filter(tau, dt, wl, 4.0, dim=1))
    out = bp(tau, trace_filter=filt)
    assert out.dtype == torch.complex128
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(backproject(tau, scan, vox, weighting=weighting,
                                           wall_cosines=cosines, trace_filter=filt), ref,
                               rtol=1e-12, atol=1e-12)
    leaf = tau.clone().requires_grad_()
    grad_out = bp(leaf, trace_filter=filt)
    torch.testing.assert_close(grad_out.detach(), ref, rtol=1e-12, atol=1e-12)
    grad_out.abs().sum().backward()
    assert leaf.grad is not None and bool(leaf.grad.abs().sum() > 0)
    if case == "exhaustive_generic":
        zero = bp(torch.zeros_like(tau), trace_filter=filt)
        assert zero.dtype == torch.complex128 and not bool(zero.abs().any())


def test_exhaustive_bp_gradcheck_float64_with_folded_pairs():
    """The folded pairs' path under autograd (fresh tensors instead of its buffers)."""
    grid = wall_grid(0.6, 2)
    scan = Scan("exhaustive", grid, 0.05, 0.2, 30, grid)
    vox = VoxelGrid(pixel_centres(0.6, 2), pixel_centres(0.6, 2),
                    torch.tensor([0.3, 0.5], dtype=torch.float64))
    bp = BackProjection(scan, vox, weighting="diffuse", wall_cosines=True)
    tau = torch.rand(1, *scan.transient_shape, generator=torch.Generator().manual_seed(0),
                     dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(bp, (tau,), eps=1e-6, atol=1e-8)
    with torch.no_grad():  # and it is the same function without autograd
        torch.testing.assert_close(bp(tau), bp(tau.detach().requires_grad_()).detach(),
                                   rtol=1e-12, atol=1e-12)


def test_rsd_on_an_exhaustive_capture_sums_its_lasers_as_single_lasers():
    """Exhaustive RSD (each laser a virtual point source): a capture whose counts come from
    one laser is that laser's single-laser RSD (the others skipped, or kept under autograd:
    the same image); the lasers listed in another order give the same image (each laser's
    phase goes with its own traces); float32 follows float64."""
    from baselines.geometry import time_crop

    grid = wall_grid(0.6, 4)
    lasers = torch.tensor([[[-0.2, 0.1, 0.0], [0.15, -0.05, 0.0]],
                           [[0.0, 0.2, 0.0], [0.25, 0.25, 0.0]]], dtype=torch.float64)
    scan = Scan("exhaustive", grid, 0.02, 0.1, 90, lasers)
    z = torch.linspace(0.25, 0.6, 5, dtype=torch.float64)
    rsd_exh = RSD(scan, z)
    g = torch.Generator().manual_seed(3)
    tau = torch.rand(2, *scan.transient_shape, generator=g, dtype=torch.float64)
    one = torch.zeros_like(tau)
    one[:, :, 1, 0] = tau[:, :, 1, 0]
    single = Scan("single_laser", grid, 0.02, 0.1, 90, lasers[1:2, 0:1])
    with time_crop(False):  # the same window for both (each kind crops to its own paths)
        uncropped = RSD(scan, z)
        want = RSD(single, z)(tau[:, :, 1, 0])
    torch.testing.assert_close(uncropped(one), want, rtol=1e-10, atol=1e-12)
    with torch.enable_grad():
        kept = uncropped(one.clone().requires_grad_())
    torch.testing.assert_close(kept.detach(), want, rtol=1e-10, atol=1e-12)
    other = Scan("exhaustive", grid, 0.02, 0.1, 90, lasers.flip(0, 1))
    torch.testing.assert_close(RSD(other, z)(tau.flip(2, 3)), rsd_exh(tau), rtol=1e-10,
                               atol=1e-12)
    full = rsd_exh(tau)
    # the coherent sum is not the sum of the lasers' magnitudes
    parts = []
    for i in range(2):
        for j in range(2):
            lone = torch.zeros_like(tau)
            lone[:, :, i, j] = tau[:, :, i, j]
            parts.append(rsd_exh(lone))
    assert (sum(parts) - full).abs().max() > 1e-3 * full.abs().max()
    torch.testing.assert_close(rsd_exh(tau.float()).double(), full, rtol=1e-4,
                               atol=1e-5 * float(full.abs().max()))
    assert not rsd_exh(torch.zeros_like(tau)).any()


def test_rsd_gradcheck_float64_on_a_tiny_exhaustive_capture():
    grid = wall_grid(0.6, 2)
    scan = Scan("exhaustive", grid, 0.05, 0.2, 30, grid)
    layer = RSD(scan, torch.tensor([0.3, 0.5], dtype=torch.float64))
    tau = torch.rand(1, *scan.transient_shape, generator=torch.Generator().manual_seed(1),
                     dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(layer, (tau,), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_moveout_conserves_counts_and_is_exact_straight_ahead():
    g = torch.Generator().manual_seed(0)
    sep = torch.tensor([0.0, 0.2, 0.5], dtype=torch.float64)
    traces = torch.zeros(1, 200, 3, dtype=torch.float64)
    traces[0, 120:180] = torch.rand(60, 3, generator=g, dtype=torch.float64)
    out = moveout(traces, sep, 0.01)
    torch.testing.assert_close(out.sum(1), traces.sum(1), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out[..., 0], traces[..., 0])  # zero separation: identity
    # a scatterer straight ahead of the midpoint at depth d: path 2 sqrt(d^2 + (D/2)^2)
    d, D = 0.6, 0.5
    t = 2 * math.sqrt(d ** 2 + (D / 2) ** 2)
    one = torch.zeros(1, 200, 1, dtype=torch.float64)
    one[0, int(t / 0.01), 0] = 1.0
    mo = moveout(one, torch.tensor([D], dtype=torch.float64), 0.01)
    centre = float((mo[0, :, 0] * (torch.arange(200) + 0.5)).sum() * 0.01)
    assert abs(centre - 2 * d) < 0.01


def test_normal_moveout_single_laser_depth_error():
    """Stated: a 0.4 m plane at 0.55 m lit by one laser 0.3 m off the scan centre (16 x 16
    scan, 1.5 cm bins, data from the forward model) comes back through normal moveout with
    a depth RMS error on the mask of 4.2 mm by LCT and 6.3 mm by f-k (planes 7.5 mm apart);
    bp on the same data, without moveout, 11 mm (planes 15 mm apart)."""
    scan = Scan("single_laser", wall_grid(1.0, N), DT, 0.0, T,
                torch.tensor([[[0.3, 0.0, 0.0]]], dtype=torch.float64))
    tau = patch(scan, (0.0, 0.0), 0.4, 0.55, n=16)
    conf_tau, conf = to_confocal(tau, scan)
    assert conf.kind == "confocal" and conf_tau.shape[1] >= scan.n_bins
    assert conf.t_start <= scan.t_start
    # one laser: every sensor has its own midpoint cell, so the moveout keeps every count
    torch.testing.assert_close(conf_tau.sum(), tau.sum(), rtol=1e-9, atol=0)
    for method, bound in (("lct", 0.005), ("fk", 0.0075)):
        rec = Reconstructor(method, scan, Z_RANGE)
        maps = volume_maps(rec(tau), rec.z, 0.5)
        err = maps.depth[0][maps.mask[0]] - 0.55
        assert maps.mask[0].sum() >= 10
        assert err.pow(2).mean().sqrt() < bound, (method, err)


# --------------------------------------------------------------------------- dtypes
@pytest.mark.parametrize("method", METHODS)
def test_float32_and_float64_agree(method):
    scan = make_scan("confocal", n=8, n_bins=100, dt=0.02)
    tau = patch(scan, (0.0, 0.1), 0.3, 0.6, n=8) + point(scan, (-0.2, -0.2, 0.45))
    rec = Reconstructor(method, scan, Z_RANGE)
    v64 = rec(tau)
    v32 = rec(tau.float())
    assert v64.dtype == torch.float64 and v32.dtype == torch.float32
    err = (v32.double() - v64).norm() / v64.norm()
    assert err < 1e-4, err


def test_batches_are_independent():
    scan = make_scan("single_laser", n=8, n_bins=100, dt=0.02)
    a, b = point(scan, (0.1, 0.1, 0.5)), point(scan, (-0.2, 0.0, 0.7))
    for method in METHODS:
        rec = Reconstructor(method, scan, Z_RANGE)
        both = rec(torch.cat([a, b]))
        torch.testing.assert_close(both[1:], rec(b), rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- gradients
def _tiny():
    scan = make_scan("confocal", n=4, n_bins=24, dt=0.05)
    g = torch.Generator().manual_seed(0)
    tau = (torch.rand(1, 24, 4, 4, generator=g, dtype=torch.float64) + 0.1)
    return scan, tau.requires_grad_()


@pytest.mark.parametrize("name", ["lct", "lct_bp", "fk", "fk_linear", "rsd", "bp", "pf"])
def test_float64_gradcheck_on_tiny_inputs(name):
    scan, tau = _tiny()
    z = torch.tensor([0.25, 0.35, 0.45], dtype=torch.float64)
    layer = {
        "lct": lambda: LCT(scan, (0.2, 0.5)),
        "lct_bp": lambda: LCT(scan, (0.2, 0.5), method="bp"),
        "fk": lambda: FK(scan, (0.2, 0.5)),  # sqrt amplitude: positive input
        "fk_linear": lambda: FK(scan, (0.2, 0.5), amplitude="linear"),
        "rsd": lambda: RSD(scan, z, pad=2),
        "bp": lambda: Reconstructor("fbp", scan, (0.2, 0.5), depth_planes=4),
        "pf": lambda: Reconstructor("pf", scan, (0.2, 0.5), depth_planes=3),
    }[name]()
    assert torch.autograd.gradcheck(layer, (tau,), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_gradients_flow_through_every_method_in_float32():
    scan = make_scan("confocal", n=8, n_bins=100, dt=0.02)
    tau = point(scan, (0.0, 0.0, 0.5)).float().requires_grad_()
    for method in METHODS:
        vol, _ = reconstruct(tau, scan, method, Z_RANGE)
        (g,) = torch.autograd.grad(vol.square().sum(), tau)
        assert torch.isfinite(g).all() and g.abs().sum() > 0, method


# --------------------------------------------------------------------------- skipping
@pytest.mark.parametrize(("method", "kind"),
                         method_kind_cases(METHODS, ["confocal", "single_laser"]))
def test_bins_outside_the_path_window_are_never_read(method, kind):
    """Poison every bin the depth range cannot produce (plus the wavelet's support for pf):
    the output is unchanged, so the crop happens before any FFT or back-projection."""
    scan = make_scan(kind)
    tau = patch(scan, (0.0, 0.0), 0.3, 0.6)
    rec = Reconstructor(method, scan, (0.45, 0.8))
    ref = rec(tau)
    k0, k1 = scan.bin_window((0.45, 0.8))
    if method == "pf":
        k0, k1 = rec.core.k0, rec.core.k1
    poisoned = tau.clone()
    poisoned[:, :k0] = float("nan")
    poisoned[:, k1:] = float("inf")
    out = rec(poisoned)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out, ref, rtol=0, atol=0)
    assert k1 - k0 < 0.75 * scan.n_bins  # the window is a real saving here


def test_empty_scan_points_are_skipped_without_changing_the_result():
    scan = make_scan("confocal")
    tau = patch(scan, (0.0, 0.0), 0.3, 0.6)
    tau[..., :8] = 0  # half the scan points carry no counts
    vox = Reconstructor("bp", scan, Z_RANGE).voxels
    a = backproject(tau, scan, vox, skip_empty=True, chunk_elements=1 << 12)
    b = backproject(tau, scan, vox, skip_empty=False, chunk_elements=1 << 22)
    torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- filters, maps
def test_temporal_jitter_conserves_counts_and_has_the_stated_width():
    tau = torch.zeros(1, 200, 1, 1, dtype=torch.float64)
    tau[0, 100] = 1.0
    out = temporal_jitter(tau, 0.002)[0, :, 0, 0]
    assert float(out.sum()) == pytest.approx(1.0, abs=1e-12)
    half = out >= out.max() / 2
    width = float(half.sum()) * 0.002
    assert abs(width - JITTER_FWHM_M) <= 0.002 + 1e-9


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("delta_t", [0.01, 0.0005])  # 9 taps (shifted sums), 123 (conv1d)
def test_temporal_jitter_equals_a_direct_gaussian_convolution_along_any_axis(dtype, delta_t):
    gen = torch.Generator().manual_seed(0)
    tau = torch.rand(2, 40, 3, 5, generator=gen, dtype=torch.float64)
    sigma = JITTER_FWHM_M / (2 * math.sqrt(2 * math.log(2))) / delta_t
    r = max(1, math.ceil(4 * sigma))
    edges = (torch.arange(-r, r + 2, dtype=torch.float64) - 0.5) / (sigma * math.sqrt(2))
    k = 0.5 * torch.diff(torch.erf(edges))
    k = k / k.sum()
    ref = torch.zeros_like(tau)  # y[t] = sum_j k[j] x[t + j - r], zero outside the window
    for t in range(40):
        for j in range(2 * r + 1):
            if 0 <= t + j - r < 40:
                ref[:, t] += k[j] * tau[:, t + j - r]
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    out = temporal_jitter(tau.to(dtype), delta_t)
    assert out.dtype == dtype
    torch.testing.assert_close(out.double(), ref, rtol=tol, atol=tol)
    last = temporal_jitter(tau.to(dtype).movedim(1, -1), delta_t, dim=-1)
    torch.testing.assert_close(last.movedim(-1, 1).double(), ref, rtol=tol, atol=tol)


def test_volume_filters_peak_on_a_surface_and_morlet_keeps_its_band():
    vol = torch.zeros(1, 20, 9, 9, dtype=torch.float64)
    vol[0, 10] = 1.0
    for kind in ("laplacian_z", "laplacian", "log"):
        out = filter_volume(vol, kind)
        assert int(out[0, :, 4, 4].argmax()) == 10, kind
    t = torch.arange(400, dtype=torch.float64) * 0.005
    tau = (torch.cos(2 * math.pi * t / 0.1) + torch.cos(2 * math.pi * t / 0.02))[None, :]
    ph = morlet_filter(tau, 0.005, wavelength=0.1, cycles=6, dim=1)
    mid = ph[0, 100:300].abs()
    # the 0.1 m wave at unit gain on its positive frequency (half a real cosine's amplitude),
    # the 0.02 m one gone
    assert (mid - 0.5).abs().max() < 0.02


def test_fast_len_is_the_next_length_without_a_prime_factor_above_5():
    from baselines.filters import fast_len

    def smooth(m):
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        return m == 1

    for n in range(1, 400):
        m = fast_len(n)
        assert m >= n and smooth(m) and not any(smooth(k) for k in range(n, m)), n


def test_volume_maps_depth_albedo_mask():
    z = torch.linspace(0.3, 0.9, 7, dtype=torch.float64)
    vol = torch.zeros(2, 7, 3, 4, dtype=torch.float64)
    vol[0, 2, 1, 1] = 4.0
    vol[0, 5, 0, 3] = -2.0  # magnitude counts
    vol[1, 6, 2, 0] = 1e-3
    m = volume_maps(vol, z, mask_fraction=0.25)
    assert m.depth.shape == m.albedo.shape == m.mask.shape == (2, 3, 4)
    assert float(m.depth[0, 1, 1]) == pytest.approx(0.5)
    assert float(m.depth[0, 0, 3]) == pytest.approx(0.8)
    assert float(m.albedo[0, 0, 3]) == pytest.approx(0.5)
    assert m.mask[0].sum() == 2 and m.mask[1].sum() == 1
    with pytest.raises(ValueError, match="z: expected 7 depths"):
        volume_maps(vol, z[:5])


# --------------------------------------------------------------------------- errors
def test_clear_errors():
    scan = make_scan("confocal", n=8, n_bins=50, dt=0.02)
    rec = Reconstructor("bp", scan, Z_RANGE)
    with pytest.raises(ValueError, match=r"expected \(B, 50, 8, 8\) for this confocal scan"):
        rec(torch.zeros(1, 49, 8, 8))
    with pytest.raises(TypeError, match="floating"):
        rec(torch.zeros(1, 50, 8, 8, dtype=torch.int64))
    with pytest.raises(ValueError, match="method: expected one of"):
        Reconstructor("art", scan)
    with pytest.raises(ValueError, match=r"lct: unknown option\(s\) \['sigma'\]"):
        Reconstructor("lct", scan, sigma=2)
    with pytest.raises(ValueError, match="z_range"):
        Reconstructor("fk", scan, (0.9, 0.3))
    with pytest.raises(ValueError, match="confocal"):
        LCT(make_scan("single_laser", n=8, n_bins=50, dt=0.02))
    jittered = wall_grid(1.0, 8).clone()
    jittered[2, 3, 0] += 0.01
    irregular = Scan("confocal", jittered, 0.02, 0.0, 50)
    with pytest.raises(ValueError, match="regular"):
        RSD(irregular, torch.tensor([0.5]))
    with pytest.raises(ValueError, match="regular"):
        FK(irregular)
    # bp works on an irregular grid (the general path)
    out = Reconstructor("bp", irregular, Z_RANGE)(torch.rand(1, 50, 8, 8))
    assert torch.isfinite(out).all()
    with pytest.raises(ValueError, match="laser_grid: required"):
        Scan("single_laser", wall_grid(1.0, 4), 0.02, 0.0, 50)
    with pytest.raises(ValueError, match="time window"):
        Scan.confocal_wall(1.0, 4, 10, 0.01).default_z_range(z_near=1.0)


def test_time_crop_switch_only_changes_cost():
    """``time_crop(False)`` builds the methods on the whole window (what ``bench/`` compares
    with): back-projection is identical, the others find the same depths."""
    from baselines.geometry import time_crop

    scan = make_scan("confocal")
    tau = patch(scan, (0.0, 0.0), 0.3, 0.6) + point(scan, (0.2, 0.2, 0.8))
    for method in METHODS:
        on = Reconstructor(method, scan, (0.45, 0.9))
        with time_crop(False):
            off = Reconstructor(method, scan, (0.45, 0.9))
        assert off.core is not None
        a, b = on(tau), off(tau)
        if method in ("bp", "fbp"):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
        ma, mb = volume_maps(a, on.z, 0.5), volume_maps(b, off.z, 0.5)
        both = ma.mask[0] & mb.mask[0]
        assert both.sum() >= 0.8 * ma.mask[0].sum()
        dz = float(on.z[1] - on.z[0])
        assert (ma.depth[0][both] - mb.depth[0][both]).abs().median() <= dz, method


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
@pytest.mark.parametrize("kind", KINDS)
def test_every_method_runs_on_cuda_and_matches_the_cpu(kind):
    scan = make_scan(kind, n=8, n_bins=100, dt=0.02)
    tau = point(scan, (0.1, 0.0, 0.5)).float()
    for method in METHODS:
        rec = Reconstructor(method, scan, Z_RANGE)
        cpu = rec(tau)
        gpu = rec.to("cuda")(tau.cuda())
        assert gpu.device.type == "cuda" and gpu.dtype == torch.float32
        err = (gpu.cpu() - cpu).norm() / cpu.norm()
        assert err < 1e-4, (method, float(err))
