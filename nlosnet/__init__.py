"""nlosnet: non-line-of-sight imaging from transient captures.

Importing this package is cheap: it imports neither torch nor :mod:`baselines`, nor any of
the heavy optional dependencies (mitsuba, onnxruntime, matplotlib). Torch is imported where a
tensor is made (for example :meth:`nlosnet.capture.Capture.to_tensor`).
"""

from nlosnet._version import __version__
from nlosnet.capture import KINDS, Capture
from nlosnet.errors import CaptureError, NlosError
from nlosnet.io import read_capture, write_capture

__all__ = [
    "KINDS",
    "Capture",
    "CaptureError",
    "NlosError",
    "__version__",
    "read_capture",
    "write_capture",
]
