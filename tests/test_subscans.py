"""A dense scan served as interleaved sub-scans inside a model (``subscans``): the split and
the interleave are inverse and in the serving step's order, and the model is its own
network on each sub-scan, interleaved, refined once on the dense scan."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from nlosnet.models import CaptureGeometry, build_model
from nlosnet.models.refine import PeakRefine
from nlosnet.models.subscans import check_subscans, interleave_subscans, split_subscans

GEOM = CaptureGeometry(wall_size=0.8, n_points=8, n_bins=64, delta_t=0.03, z_min=0.3,
                       z_max=0.9)
TINY = {"base": 8, "levels": 2, "planes": 8, "norm": "batch", "counts_binning": 2}


@pytest.mark.parametrize("s", [2, 3])
def test_split_and_interleave_are_inverse_in_the_serving_order(s):
    from nlosnet.infer import Fitted

    x = torch.randn(2, 5, 4 * s, 4 * s)
    subs = split_subscans(x, s)
    assert subs.shape == (2 * s * s, 5, 4, 4)
    for i in range(2):  # nlosnet.infer.Fitted's order: (a, b) = (0, 0), (0, 1), ...
        fit = Fitted(transient=x[i].numpy(), phases=s)
        np.testing.assert_array_equal(subs[i * s * s:(i + 1) * s * s].numpy(), fit.inputs())
        for c in range(5):
            np.testing.assert_array_equal(
                fit.interleave(subs[i * s * s:(i + 1) * s * s, c].numpy()), x[i, c].numpy())
    assert torch.equal(interleave_subscans(subs, s), x)
    with pytest.raises(ValueError, match="does not split"):
        split_subscans(torch.zeros(1, 1, 9, 8), 2)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_subscans_must_be_a_whole_number_of_at_least_one(bad):
    with pytest.raises(ValueError, match="subscans"):
        check_subscans(bad)
    with pytest.raises(ValueError, match="subscans"):
        build_model("physics", GEOM, subscans=bad, **TINY)


def test_the_model_on_sub_scans_is_its_network_on_each_then_one_refinement():
    torch.manual_seed(0)
    opts = {**TINY, "views": 4, "refine": 0.06, "refine_lateral": 2, "refine_fallback": 0.05}
    dense = build_model("physics", GEOM, subscans=2, **opts).eval()
    plain = build_model("physics", GEOM, **{**opts, "refine": 0.0}).eval()
    plain.load_state_dict(dense.state_dict())
    g2 = dataclasses.replace(GEOM, n_points=2 * GEOM.n_points)
    assert dense.geometry == g2 and dense.net_geometry == GEOM
    refine = PeakRefine(g2, window=0.06, lateral=2, fallback=0.05)
    tau = torch.poisson(torch.rand(2, GEOM.n_bins, 16, 16) * 2)
    with torch.no_grad():
        got = dense(tau)
        subs = torch.cat([tau[i:i + 1, :, a::2, b::2] for i in range(2) for a in (0, 1)
                          for b in (0, 1)])
        maps = torch.zeros(2, 3, 16, 16)
        for k, m in enumerate(plain(subs)):
            i, a, b = k // 4, k % 4 // 2, k % 2
            maps[i, :, a::2, b::2] = m
        want = torch.cat([refine(maps[:, :1], tau), maps[:, 1:]], 1)
    torch.testing.assert_close(got, want, rtol=0, atol=0)
    assert not torch.equal(got[:, 0], maps[:, 0])  # the refinement did something
    dense.train()  # training never sees it: the trained geometry's scan
    assert dense(tau[:, :, ::2, ::2]).shape == (2, 3, 8, 8)
