"""Peak memory of one run, measured in a fresh process.

``python -m eval.memory`` reads a JSON request on stdin (``method``, ``setting``, ``data``,
``index``), imports what the method needs and loads the capture; a classical method is run
once on a tiny version of the capture (8 x 8 points, a quarter of the bins) so that torch's
lazily loaded kernels are in memory. It then resets the process's resident-set high-water
mark (``/proc/self/clear_refs``, Linux), sets the method up (a model's onnxruntime session
or torch module) and runs it once, and prints the peak resident set above the level before
the set-up, in MiB, as JSON: what the method needs on top of the program and the data
(buffers, FFT plans, an onnxruntime arena and its weights). A process of its own keeps one
method's buffers from hiding another's, and counts what torch and onnxruntime allocate
outside Python's own allocator (which ``tracemalloc`` cannot see).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def _status_kib(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _main() -> int:
    req = json.loads(sys.stdin.read())
    from eval.runners import make_runner
    from eval.settings import is_model

    path = Path(req["data"])
    if req.get("index") is not None:
        from nlosnet.io.nlosnet_h5 import DatasetFile

        with DatasetFile(path) as ds:
            cap = ds.capture(int(req["index"]))
    else:
        from nlosnet.io import read_capture

        cap = read_capture(path)
    if is_model(req["method"]):
        if req["method"].endswith(".onnx"):
            import onnxruntime  # noqa: F401  (the library, not the session, is the baseline)
        else:
            import torch  # noqa: F401
    else:
        h, w = cap.grid_shape
        f = max(1, min(h, w) // 8)
        try:
            tiny = cap.bin_space(f).bin_time(4) if f > 1 else cap.bin_time(4)
            make_runner(req["method"], {})(tiny, {})
        except Exception:  # noqa: BLE001 - the warm-up is best effort
            pass
    before = _status_kib("VmRSS")
    if before is None or not _reset_peak():
        print(json.dumps({"peak_mib": None, "why": "no /proc/self/clear_refs"}))
        return 0
    runner = make_runner(req["method"], req["setting"])
    runner(cap, req["setting"])
    peak = _status_kib("VmHWM")
    print(json.dumps({"peak_mib": max(0, peak - before) / 1024, "rss_before_mib": before / 1024}))
    return 0


def peak_memory_mib(method: str, setting: dict, data: str, index: int | None,
                    timeout: float = 600) -> float | None:
    """Peak resident memory (MiB) of one run of ``method`` on one capture, above the
    process's level before the run; ``None`` where it cannot be measured."""
    req = json.dumps({"method": method, "setting": setting, "data": str(data), "index": index})
    try:
        proc = subprocess.run([sys.executable, "-m", "eval.memory"], input=req, text=True,
                              capture_output=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return None
    if proc.returncode != 0:
        return None
    try:
        return json.loads(proc.stdout.strip().splitlines()[-1])["peak_mib"]
    except (ValueError, IndexError, KeyError):
        return None


if __name__ == "__main__":
    sys.exit(_main())
