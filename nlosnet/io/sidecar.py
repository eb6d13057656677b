"""The ONNX sidecar ``MODEL.onnx.json``: its format, checks and the file hash (torch-free).

``nlosnet export`` writes it beside ``MODEL.onnx`` and ``nlosnet infer`` reads it; both use
this module. Keys every sidecar has (:data:`SIDECAR_KEYS`): ``format`` (``'nlosnet-onnx'``),
``sha256`` of the ``.onnx`` file, the model ``family``, the ``geometry`` it takes
(:meth:`nlosnet.geometry.CaptureGeometry.to_dict`), the ``input`` and the ``outputs``
(:data:`INPUT`, :data:`OUTPUTS`); export adds the normalisation, the training config and its
hash, the training record, the opset, the parity with torch and the run record.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from nlosnet.errors import NlosError

FORMAT = "nlosnet-onnx"
INPUT = "transient"
OUTPUTS = ("depth", "albedo", "mask_logit")
SIDECAR_KEYS = ("format", "sha256", "family", "geometry", "input", "outputs")
MAX_SIDECAR_BYTES = 16 << 20


class ModelFileError(NlosError):
    """An ONNX model or sidecar that cannot be used; names the file."""


def sidecar_path(model_path) -> Path:
    """``MODEL.onnx`` -> ``MODEL.onnx.json``."""
    return Path(str(model_path) + ".json")


def sha256_file(path) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_sidecar(model_path) -> dict:
    """The sidecar of ``model_path`` (``MODEL.onnx``), checked for its format and keys
    (at most :data:`MAX_SIDECAR_BYTES`)."""
    side = sidecar_path(model_path)
    if not side.is_file():
        raise ModelFileError(f"{side}: missing; an exported model comes with its sidecar "
                             f"(nlosnet export writes both)")
    if side.stat().st_size > MAX_SIDECAR_BYTES:
        raise ModelFileError(f"{side}: larger than {MAX_SIDECAR_BYTES >> 20} MiB")
    try:
        data = json.loads(side.read_text())
    except (UnicodeDecodeError, ValueError) as exc:
        raise ModelFileError(f"{side}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ModelFileError(f"{side}: expected a JSON object")
    missing = [k for k in SIDECAR_KEYS if k not in data]
    if missing:
        raise ModelFileError(f"{side}: field '{missing[0]}' missing (expected "
                             f"{', '.join(SIDECAR_KEYS)})")
    if data["format"] != FORMAT:
        raise ModelFileError(f"{side}: field 'format' is {data['format']!r}, expected "
                             f"{FORMAT!r}")
    return data


def check_model_file(model_path, sidecar: dict) -> None:
    """Refuse a ``.onnx`` whose bytes are not those the sidecar's ``sha256`` records."""
    digest = sha256_file(model_path)
    if digest != sidecar["sha256"]:
        raise ModelFileError(f"{model_path}: sha256 {digest[:16]}... does not match its "
                             f"sidecar's field 'sha256' {str(sidecar['sha256'])[:16]}... "
                             f"(the file was changed, truncated or replaced)")
