"""The shape checks of eval.real_checks on drawn images: each passes its shape and fails
the mirrored, upside-down or shapeless image (so a check on a real capture means something)."""

import numpy as np
import pytest

from eval import real_checks as rc


def _canvas(n=32):
    return np.zeros((n, n))


def _s(n=32):
    """An S in image order (rows along +y: row 0 is the bottom)."""
    a = _canvas(n)
    a[24:27, 8:24] = 1  # top bar
    a[16:27, 8:11] = 1  # upper left stroke
    a[15:18, 8:24] = 1  # middle bar
    a[6:18, 21:24] = 1  # lower right stroke
    a[6:9, 8:24] = 1  # bottom bar
    return a


def _u(a, x0):
    a[8:26, x0:x0 + 3] = 1
    a[8:26, x0 + 9:x0 + 12] = 1
    a[8:11, x0:x0 + 12] = 1
    return a


def test_an_s_is_an_s_and_its_mirror_images_are_not():
    s = _s()
    assert rc.is_an_s(s) and rc.is_an_s(s[::-1, ::-1])  # an S turned half round is an S
    assert not rc.is_an_s(s[:, ::-1]) and not rc.is_an_s(s[::-1])
    blob = _canvas()
    blob[8:24, 8:24] = 1
    eight = _s()
    eight[16:27, 21:24] = 1
    eight[6:18, 8:11] = 1
    assert not rc.is_an_s(blob) and not rc.is_an_s(eight) and not rc.is_an_s(_canvas())
    rng = np.random.default_rng(0)  # noise and a floor do not change the answer
    assert rc.is_an_s(0.3 + s + 0.1 * rng.standard_normal(s.shape))


def test_two_letters_side_by_side_and_not_one_shape():
    a = _u(_canvas(64), 40)
    a[8:26, 6:18] = _s(32)[4:22, 6:18]
    assert rc.two_letters(a)
    assert not rc.two_letters(_u(_canvas(64), 40))  # one letter
    joined = a.copy()
    joined[8:11, 6:52] = 1  # the two joined into one shape
    assert not rc.two_letters(joined)
    stacked = np.zeros((64, 64))
    stacked[40:52, 20:40] = 1
    stacked[8:20, 20:40] = 1
    assert not rc.two_letters(stacked)  # one above the other


def _exit_sign(n=64):
    a = _canvas(n)
    a[12:52, 8:56] = 1  # the sign
    a[40:46, 14:50] = 0.4  # "EXIT": a dim band near the top
    a[21:27, 16:40] = 0  # the arrow's shaft...
    for i in range(10):  # ...and its head, tapering to the right
        a[24 - (9 - i):24 + (9 - i), 40 + i] = 0
    return a


def test_the_exit_sign_reads_upright_left_to_right_and_not_mirrored():
    a = _exit_sign()
    assert rc.exit_sign_reads(a) == (True, True) and rc.check("data_exit_sign", a)
    assert rc.exit_sign_reads(a[::-1]) == (False, True)
    assert rc.exit_sign_reads(a[:, ::-1]) == (True, False)
    assert not rc.check("data_exit_sign", np.ones((64, 64)))


def test_every_real_capture_has_a_check():
    with pytest.raises(KeyError):
        rc.check("unknown", _s())
    assert set(rc.CHECKS) == {"data_exit_sign", "data_s_u", "data_outdoor_s"}
