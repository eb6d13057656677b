"""A dense scan as interleaved sub-scans, inside a model (``docs/concepts.md``, "Dense scans").

A scan of ``s n x s n`` points of a model's wall is ``s^2`` scans of ``n x n`` points, each
every ``s``-th point along both axes from its own offset ``(a, b)``: the model's own scan
shifted by a fraction of its pitch. :func:`split_subscans` makes them one batch (in the
order ``k = a s + b``, ``a`` the row offset), :func:`interleave_subscans` puts each one's
maps back at its own points. The same order as the serving step of
:class:`nlosnet.infer.Fitted` (``inputs`` / ``interleave``), which does this outside a model
in numpy; here it is part of the model (the ``subscans`` inference setting of
:class:`~nlosnet.models.physics.LCTNet`), so that one exported graph serves the dense scan.
Both are reshapes with slices or a transpose, every size but the batch a constant.
"""

from __future__ import annotations

import torch


def check_subscans(subscans) -> int:
    """``subscans`` (the sub-scans per axis a dense scan is served as; 1: none) as an int
    >= 1, or a ValueError naming the option."""
    if isinstance(subscans, bool) or not isinstance(subscans, int) or subscans < 1:
        raise ValueError(f"subscans: expected a whole number >= 1 of sub-scans per axis "
                         f"(1: the scan served as it is), got {subscans!r}")
    return int(subscans)


def split_subscans(x: torch.Tensor, s: int) -> torch.Tensor:
    """``(B, C, s n, s n) -> (B s^2, C, n, n)``: item ``B_i s^2 + a s + b`` is
    ``x[B_i, :, a::s, b::s]``."""
    c, h, w = (int(d) for d in x.shape[1:])
    if h % s or w % s:
        raise ValueError(f"subscans = {s}: a scan of {h} x {w} points does not split into "
                         f"{s} x {s} interleaved sub-scans")
    y = x.reshape(-1, c, h // s, s, w // s, s)
    # one slice per offset, joined along the batch: in onnxruntime about 7 x faster than the
    # transpose (B, C, n, a, m, b) -> (B, a, b, C, n, m), whose innermost axis is a stride-s
    # gather (1.2 ms for a 64 x 64 scan of 64 channels against 0.18)
    subs = [y[:, :, :, a, :, b] for a in range(s) for b in range(s)]  # each (B, C, n, m)
    return torch.stack(subs, 1).reshape(-1, c, h // s, w // s)


def interleave_subscans(maps: torch.Tensor, s: int) -> torch.Tensor:
    """``(B s^2, C, n, n) -> (B, C, s n, s n)``, the inverse of :func:`split_subscans`: each
    sub-scan's maps at its own points."""
    c, n, m = (int(d) for d in maps.shape[1:])
    y = maps.reshape(-1, s, s, c, n, m).permute(0, 3, 4, 1, 5, 2)  # (B, C, n, a, m, b)
    return y.reshape(-1, c, n * s, m * s)
