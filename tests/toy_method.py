"""A toy reconstruction method for the registry test: the confocal transient read at the
bin of each depth plane's round trip (``tau[floor((2 z - t_start) / delta_t)]``), times a
``gain``. One module plus one registry entry is all a method needs."""

import torch
from torch import nn

from baselines.geometry import plane_centres


class TimeOfFlight(nn.Module):
    def __init__(self, scan, z, gain):
        super().__init__()
        self.scan, self.gain = scan, gain
        k = torch.floor((2 * z - scan.t_start) / scan.delta_t).long().clamp(0, scan.n_bins - 1)
        self.register_buffer("k", k, persistent=False)
        self.register_buffer("z", z, persistent=False)

    def forward(self, tau):
        return self.gain * tau[:, self.k]


def build(scan, z_range, *, depth_planes, radiometry, xy_upsample, gain):
    n = depth_planes or max(2, round((z_range[1] - z_range[0]) / (scan.delta_t / 2)))
    return TimeOfFlight(scan, plane_centres(z_range, n), gain)
