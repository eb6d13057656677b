"""Consistency with the measurement: the right maps predict a capture, wrong ones do not."""

import numpy as np

from eval.consistency import consistency
from nlosnet.default_scene import render_scene, scene_ground_truth
from nlosnet.result import Reconstruction


def test_the_true_maps_predict_the_capture_and_wrong_ones_do_not():
    cap = render_scene(photons_per_point=None)  # noise-free forward-model render
    depth, mask, albedo = scene_ground_truth()
    true = Reconstruction("truth", depth, albedo, mask)
    c_true = consistency(cap, true, jitter_fwhm=0.0)
    assert c_true > 0.85  # (the render has surface cosines and area sampling; this has not)
    deeper = Reconstruction("deeper", depth + 0.1 * mask, albedo, mask)
    flipped = Reconstruction("flipped", depth[::-1].copy(), albedo[::-1].copy(),
                             mask[::-1].copy())
    near = Reconstruction("2 cm deep", depth + 0.02 * mask, albedo, mask)
    assert consistency(cap, near, jitter_fwhm=0.0) < c_true - 0.3
    assert consistency(cap, deeper, jitter_fwhm=0.0) < 0.1
    assert consistency(cap, flipped, jitter_fwhm=0.0) < c_true - 0.1
    empty = Reconstruction("none", depth, albedo, np.zeros_like(mask))
    assert consistency(cap, empty) == 0.0
