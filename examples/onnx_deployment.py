"""ONNX deployment: the shipped model in onnxruntime on a rendered capture.

Run: ``.venv/bin/python examples/onnx_deployment.py [--out DIR]``; renders the built-in
scene (needs torch for that step only), runs ``nlosnet.infer`` (numpy, h5py, onnxruntime)
and writes ``DIR/onnx_deployment.png`` (depth, albedo, mask) and ``DIR/default_scene.h5``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="examples/out")
    ap.add_argument("--small", action="store_true", help="accepted for the CI runner")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from nlosnet import zoo
    from nlosnet.default_scene import render_scene
    from nlosnet.infer import OnnxModel, infer_files
    from nlosnet.io import write_capture

    cap_path = write_capture(out / "default_scene.h5", render_scene())
    model = OnnxModel(zoo.ZOO / f"{zoo.DEFAULT}.onnx")
    rec = infer_files(model, [cap_path], out / "onnx", png=True, progress=False)[0]
    png = rec.path.with_suffix(".png")
    target = out / "onnx_deployment.png"
    target.write_bytes(png.read_bytes())
    print(f"{model.name}: {1000 * rec.runtime_s:.1f} ms -> {rec.path}, {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
