"""Depth refined at the LCT's peak (nlosnet.models.refine; docs/concepts.md, "Depth refined at
the LCT's peak"): the peak search, the flatness gate, the physics on a rendered plane, and the
model option."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nlosnet.geometry import CaptureGeometry
from nlosnet.models.refine import PeakRefine, depth_slope, local_peak_depth


def _profile(v: torch.Tensor, peaks, widths, heights, dtype) -> torch.Tensor:
    """``(1, K, 1, P)``: per pixel a sum of Gaussians in ``d`` sampled on the ``d^2`` grid."""
    d = v.clamp_min(0).sqrt().to(dtype)
    cols = []
    for pk, wd, ht in zip(peaks, widths, heights, strict=True):
        col = sum(h * torch.exp(-0.5 * ((d - p) / w) ** 2) for p, w, h in zip(pk, wd, ht,
                                                                          strict=True))
        cols.append(col)
    return torch.stack(cols, -1)[None, :, None, :]


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 5e-4), (torch.float32, 5e-4)])
def test_the_peak_is_found_between_cells_within_the_window_only(dtype, tol):
    """On a ``d^2`` grid of cells (as the LCT's) a peak lying between cells comes back to a
    fraction of a cell (the three-point parabola: 0.5 mm, 6 % of the 8 mm cell at 0.41 m),
    at near and far depths; a higher peak
    outside the window is not taken; a profile with no positive value leaves the depth."""
    v = torch.linspace(0.09, 1.44, 200, dtype=torch.float64)  # cells of 6.8e-3 m^2
    truth = [0.4123, 0.7071, 1.0457, 0.6000, 0.8000]
    prof = _profile(v, [[truth[0]], [truth[1]], [truth[2]], [truth[3], 0.70], [0.0]],
                    [[0.01]] * 3 + [[0.01, 0.01], [0.01]], [[1.0]] * 3 + [[1.0, 3.0], [0.0]],
                    dtype)
    start = torch.tensor([truth[0] + 0.03, truth[1] - 0.025, truth[2] + 0.01, truth[3] + 0.01,
                          0.8], dtype=dtype).view(1, 1, 1, -1)
    got = local_peak_depth(start, prof, v, 0.04)[0, 0, 0]
    assert got.dtype == dtype
    for i in range(3):
        assert abs(float(got[i]) - truth[i]) < tol, (i, float(got[i]))
    # the brighter peak at 0.70 m is 9 cm from the start, outside the 4 cm window
    assert abs(float(got[3]) - truth[3]) < tol
    wide = local_peak_depth(start, prof, v, 0.10)[0, 0, 0]
    assert abs(float(wide[3]) - 0.70) < tol  # within a wider one it wins
    assert float(got[4]) == pytest.approx(0.8)  # nothing there: the model's depth stays
    # a peak symmetric about a cell centre comes back exactly (the parabola is flat there)
    on = v[120].sqrt().to(dtype)
    p = torch.exp(-(((v - v[120]) / 0.02) ** 2)).to(dtype).view(1, -1, 1, 1)
    assert abs(float(local_peak_depth(on.view(1, 1, 1, 1) + 0.01, p, v, 0.04)) - float(on)) < 1e-6
    with pytest.raises(ValueError, match="window"):
        local_peak_depth(start, prof, v, 0.0)
    with pytest.raises(ValueError, match="cells"):
        local_peak_depth(start, prof, v[:-1], 0.04)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_climb_takes_a_lone_return_past_the_window_end_and_nothing_else(dtype):
    """``climb``: a start 5 cm deep of a lone peak (an object's edge pixel, its depth pulled
    towards the empty background) or 6 cm shallow of one, its window on that peak's flank,
    comes to the peak, with and without a faint ripple elsewhere; a second return past the
    window's other end above the share (a back plane behind the edge of a near plate), a
    window holding a peak of its own, or the strongest return on the other side keep the
    plain search's answer; ``climb = 0`` is the plain search."""
    v = torch.linspace(0.09, 1.44, 400, dtype=torch.float64)
    w = [0.01]
    prof = _profile(v, [[0.55], [0.80], [0.55, 0.95], [0.55, 0.95], [0.55, 0.65], [0.55, 0.75]],
                    [w, w, w * 2, w * 2, w * 2, w * 2],
                    [[1.0], [1.0], [1.0, 0.2], [1.0, 0.05], [1.0, 0.3], [0.5, 1.0]], dtype)
    start = torch.tensor([0.60, 0.74, 0.60, 0.60, 0.61, 0.60],
                         dtype=dtype).view(1, 1, 1, -1)
    plain = local_peak_depth(start, prof, v, 0.04)[0, 0, 0]
    got = local_peak_depth(start, prof, v, 0.04, climb=0.1)[0, 0, 0]
    assert torch.equal(local_peak_depth(start, prof, v, 0.04, climb=0.0)[0, 0, 0], plain)
    for i, truth in ((0, 0.55), (1, 0.80), (3, 0.55)):  # lone returns (a 5 % ripple at 3)
        assert abs(float(got[i]) - truth) < 5e-4 and abs(float(plain[i]) - truth) > 5e-3, i
    assert float(got[2]) == float(plain[2])  # a 20 % return past the other end: no climb
    assert float(got[4]) == float(plain[4])  # the window holds the 0.65 m peak
    assert abs(float(got[4]) - 0.65) < 5e-4
    assert float(got[5]) == float(plain[5])  # the strongest return lies the other way
    assert abs(float(local_peak_depth(start, prof, v, 0.04, climb=0.25)[0, 0, 0, 2])
               - 0.55) < 5e-4  # under a larger share it climbs


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_a_depth_hedged_between_two_surfaces_falls_back_to_the_strongest(dtype):
    """``fallback``: a depth between a near plate (0.50 m) and a dimmer plane behind it
    (0.95 m), where neither answers within the window, moves to the strongest return; a
    depth whose window holds a return of at least ``fallback`` of the strongest keeps to its
    own surface (the dimmer one), one below it leaves; 0 leaves the window's answer."""
    v = torch.linspace(0.09, 1.44, 200, dtype=torch.float64)
    two = [[0.50, 0.95]] * 3
    prof = _profile(v, two, [[0.01, 0.01]] * 3, [[1.0, 0.3]] * 3, dtype)
    start = torch.tensor([0.72, 0.93, 0.52], dtype=dtype).view(1, 1, 1, -1)
    got = local_peak_depth(start, prof, v, 0.04, fallback=0.1)[0, 0, 0]
    assert abs(float(got[0]) - 0.50) < 5e-4  # hedged: the strongest return
    assert abs(float(got[1]) - 0.95) < 5e-4  # 0.3 of the strongest >= 0.1: its own
    assert abs(float(got[2]) - 0.50) < 5e-4
    high = local_peak_depth(start, prof, v, 0.04, fallback=0.5)[0, 0, 0]
    assert abs(float(high[1]) - 0.50) < 5e-4  # 0.3 < 0.5: it leaves for the strongest
    plain = local_peak_depth(start, prof, v, 0.04)[0, 0, 0]
    assert abs(float(plain[0]) - 0.72) <= 0.04 + 5e-3  # within its window, wherever
    assert abs(float(plain[1]) - 0.95) < 5e-4
    torch.testing.assert_close(local_peak_depth(start, prof, v, 0.04, fallback=0.0), plain[
        None, None, None], rtol=0, atol=0)


def test_slope_is_zero_on_flat_surfaces_and_their_edges_and_tan_on_tilted_ones():
    pitch = 1 / 32
    x = (torch.arange(16, dtype=torch.float64) + 0.5) * pitch
    flat = torch.zeros(1, 1, 16, 16, dtype=torch.float64)
    flat[..., 4:12, 4:12] = 0.7  # a plate at 0.7 m, nothing (0) around it
    s = depth_slope(flat, pitch)
    assert float(s[..., 4:12, 4:12].max()) == 0.0  # its edge pixels have a flat side
    assert float(s.max()) == 0.0
    a = math.radians(30)
    tilted = (0.6 + math.tan(a) * x).view(1, 1, 1, 16).expand(1, 1, 16, 16)
    torch.testing.assert_close(depth_slope(tilted, pitch), torch.full_like(tilted, math.tan(a)))


def test_short_moves_are_kept_on_tilted_surfaces_and_long_ones_only_on_flat_ones():
    """The gate (``PeakRefine.forward``): off a flat surface a move of at most ``near`` is
    kept and a longer one is not; on a flat surface both are."""
    g = CaptureGeometry(n_points=16)
    ref = PeakRefine(g)
    x = (torch.arange(16, dtype=torch.float64) + 0.5) * ref.pitch
    v = ref.lct.v_centres.double()
    for slope in (0.3, 0.0):
        true = (0.6 + slope * x).view(1, 1, 1, 16).expand(1, 1, 16, 16)
        prof = torch.exp(-0.5 * ((v.sqrt().view(1, -1, 1, 1) - true) / 0.006) ** 2)
        ref.profile = lambda tau, prof=prof: prof  # the LCT's profile, peaked on the surface
        for off in (0.005, 0.02):
            got = ref(true + off, None)
            err = (got - true).abs().max().item()
            if slope == 0.0 or off <= ref.near:
                assert err < 1e-3, (slope, off, err)
            else:
                torch.testing.assert_close(got, true + off)  # the model's depth stays


def _plane_capture(z: float, geometry: CaptureGeometry):
    from nlosnet.default_scene import render_scene, scene_ground_truth

    rects = ((-0.25, 0.25, -0.25, 0.25, z, 0.8),)
    cap = render_scene(rects, geometry, photons_per_point=None)
    return torch.as_tensor(cap.transient)[None].float(), scene_ground_truth(rects, geometry)


@pytest.mark.parametrize("z,n,lateral", [(0.45, 16, 1), (0.82, 16, 1), (0.45, 32, 2),
                                         (0.82, 32, 2)])
def test_a_model_depth_off_by_centimetres_comes_back_to_a_rendered_plane(z, n, lateral):
    """The physics: a plane parallel to the wall rendered by the three-bounce model; a depth
    map 1.5 cm too deep (or too near) on it moves to within 2 mm of the plane at every
    pixel the gate keeps, and the gate keeps most of them; where the start is already
    wrong by more than the window, nothing moves. The same with the LCT on means of 2 x 2
    points (``lateral``, the option ``refine_lateral``) of a 32 x 32 scan (on 16 x 16, an
    8 x 8 LCT of 12.5 cm blocks puts the 0.45 m plane 6 mm short)."""
    g = CaptureGeometry(n_points=n)
    tau, (depth, mask, _) = _plane_capture(z, g)
    ref = PeakRefine(g, lateral=lateral)
    for off in (0.015, -0.015):
        start = torch.where(torch.as_tensor(mask), torch.as_tensor(depth) + off, 0.5)[None, None]
        with torch.no_grad():
            got = ref(start.float(), tau)[0, 0].numpy()
        moved = mask & (np.abs(got - depth) < 0.002)
        assert moved.sum() >= 0.9 * mask.sum(), (off, moved.sum(), mask.sum())
        assert abs(float((got - depth)[mask].mean())) < 0.002
    far = torch.where(torch.as_tensor(mask), torch.as_tensor(depth) + 0.08, 0.5)[None, None]
    with torch.no_grad():
        kept = ref(far.float(), tau)[0, 0].numpy()
    assert np.all(np.abs(kept - depth)[mask] > 0.03)  # no surface within 4 cm: no move


def test_refine_is_an_eval_only_option_of_the_physics_model():
    from nlosnet.models import build_model

    g = CaptureGeometry(n_points=16)
    torch.manual_seed(0)
    opts = dict(features=0, planes=45, time_binning=4, base=8, levels=2, counts_binning=4)
    plain = build_model("physics", g, **opts).eval()
    refined = build_model("physics", g, refine=0.04, **opts).eval()
    refined.load_state_dict(plain.state_dict())  # the refiner has no parameters or state
    assert set(plain.state_dict()) == set(refined.state_dict())
    tau, _ = _plane_capture(0.7, g)
    tau = torch.poisson(tau / tau.mean() * 0.05 + 0.01)
    with torch.no_grad():
        a, b = plain(tau), refined(tau)
        torch.testing.assert_close(b[:, 1:], a[:, 1:], rtol=0, atol=0)  # albedo, mask
        assert not torch.equal(a[:, 0], b[:, 0])  # depth moves somewhere
        assert ((b[:, 0] >= g.z_min) & (b[:, 0] <= g.z_max)).all()
        plain.train(), refined.train()
        torch.testing.assert_close(refined(tau), plain(tau))  # training never sees it
    for bad in (-0.01, True, "0.04"):
        with pytest.raises(ValueError, match="refine"):
            build_model("physics", g, refine=bad, **opts)
    with pytest.raises(ValueError, match="lateral"):
        PeakRefine(g, lateral=3)
    for bad in (3, 0, 2.0, True):
        with pytest.raises(ValueError, match="refine_lateral"):
            build_model("physics", g, refine=0.04, refine_lateral=bad, **opts)
    blocks = build_model("physics", g, refine=0.04, refine_lateral=2, **opts).eval()
    blocks.load_state_dict(plain.state_dict())
    assert blocks.refiner.lateral == 2 and blocks.refiner.lct.hw == (8, 8)
    with torch.no_grad():
        c = blocks(tau)
        torch.testing.assert_close(c[:, 1:], a[:, 1:], rtol=0, atol=0)
        assert not torch.equal(c[:, 0], b[:, 0])  # its own profile
    for option, attr in (("refine_fallback", "fallback"), ("refine_climb", "climb")):
        for bad in (-0.1, 1.0, True, "0.1"):  # shares of the strongest return in [0, 1)
            with pytest.raises(ValueError, match=option):
                build_model("physics", g, refine=0.04, **{option: bad}, **opts)
        other = build_model("physics", g, refine=0.04, **{option: 0.1}, **opts).eval()
        other.load_state_dict(plain.state_dict())
        assert getattr(other.refiner, attr) == 0.1 and getattr(refined.refiner, attr) == 0.0
        with torch.no_grad():  # depth only
            torch.testing.assert_close(other(tau)[:, 1:], a[:, 1:], rtol=0, atol=0)
    for bad in (0, 1.5, True, "0.5"):
        with pytest.raises(ValueError, match="refine_band"):
            build_model("physics", g, refine=0.04, refine_band=bad, **opts)
    banded = build_model("physics", g, refine=0.04, refine_band=0.5, **opts).eval()
    banded.load_state_dict(plain.state_dict())
    assert banded.refiner.lct.band == 0.5 and refined.refiner.lct.band == 1.0
    lv = banded.refiner.lct.pad[0]
    assert banded.refiner.lct.kv_keep == lv // 4 + 1
    with torch.no_grad():
        d = banded(tau)
        torch.testing.assert_close(d[:, 1:], a[:, 1:], rtol=0, atol=0)
        assert ((d[:, 0] >= g.z_min) & (d[:, 0] <= g.z_max)).all()
    with pytest.raises(ValueError, match="window"):
        PeakRefine(g, window=0)
    with pytest.raises(ValueError, match="near"):
        PeakRefine(g, near=0.05)


def test_a_shipped_model_loads_without_its_refinement_for_comparison():
    """``load_checkpoint(path, options=...)`` replaces inference settings only (how the
    model card's unrefined numbers are made: ``bench_models.py --model PATH@refine=0``)."""
    import importlib.util

    from nlosnet import zoo
    from nlosnet.models import load_checkpoint

    from conftest import REPO

    path = zoo.ZOO / f"{zoo.DEFAULT}.pt"
    shipped, plain = load_checkpoint(path), load_checkpoint(path, {"refine": 0})
    assert shipped.refiner is not None and plain.refiner is None
    torch.testing.assert_close(plain.state_dict(), shipped.state_dict(), rtol=0, atol=0)
    with pytest.raises(ValueError, match="inference settings"):
        load_checkpoint(path, {"planes": 32})  # not an inference setting: refused
    spec = importlib.util.spec_from_file_location("bench_models",
                                                  REPO / "bench" / "bench_models.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.model_spec("a/b.pt") == ("a/b.pt", {})
    assert bench.model_spec("a/b.pt@refine=0,views=2,albedo_in_mask=true") == (
        "a/b.pt", {"refine": 0, "views": 2, "albedo_in_mask": True})
    with pytest.raises(SystemExit, match="KEY=VALUE"):
        bench.model_spec("a/b.pt@refine")
    with pytest.raises(SystemExit, match="not an inference setting"):
        bench.model_spec("a/b.pt@planes=32")  # caught before the checkpoint is read
