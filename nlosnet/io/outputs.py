"""The rules every command's outputs follow (``docs/usage.md``, "Outputs"): checked before
any work starts, so that a command never destroys data and fails before it works.

- :func:`check_paths`: no output is one of the command's inputs or another of its outputs
  (resolved paths and inodes compared), a file output is not a folder and a folder output
  not a file, and the nearest existing parent of each is a writable folder.
- :func:`run_record` / :func:`claim`: each output records the run that made it (command,
  inputs, options: a hash); an existing output that records another run, or none (a file
  that some other program wrote), is refused unless the user passes ``--overwrite``. The
  same run made again replaces its own output.

Files are written by :func:`nlosnet.io.atomic.atomic_path` (temporary file, then rename).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path

from nlosnet.errors import NlosError

log = logging.getLogger(__name__)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_RUN_KEY = "nlosnet-run"
"""The PNG ``tEXt`` key under which a figure records the run that drew it."""


class OutputError(NlosError):
    """An output path that the command must not (or cannot) write; names the path."""


def _keys(path: Path) -> list[tuple]:
    """What identifies the file at ``path``: its resolved path, and its inode if it exists."""
    keys: list[tuple] = [("path", str(path.resolve()))]
    try:
        st = path.stat()
        keys.append(("inode", st.st_dev, st.st_ino))
    except OSError:  # not there yet
        pass
    return keys


def same_file(a, b) -> bool:
    """Whether two paths name one file: equal once resolved, or the same inode."""
    return bool(set(_keys(Path(a))) & set(_keys(Path(b))))


def _unwritable(path: Path) -> Path | None:
    """The nearest existing folder that would hold ``path`` (``path`` itself for an existing
    folder), when it is not a writable folder; ``None`` when all is well."""
    parent = path.resolve()
    parent = parent if parent.is_dir() else parent.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        return parent
    return None


def check_paths(outputs: Mapping[str, object] | Sequence[tuple[str, object]],
                inputs: Mapping[str, object] | None = None, *,
                folders: Mapping[str, object] | None = None) -> None:
    """Refuse, before any work, outputs that would destroy an input or cannot be written.

    Parameters
    ----------
    outputs : mapping of str to path-like or None, or sequence of (str, path-like) pairs
        The files the command will write, by what they are (``'--out'``, ``'--png'``, ...;
        pairs where several share a label); ``None`` entries are skipped.
    inputs : mapping of str to path-like or None, optional
        The files (or folders) it reads.
    folders : mapping of str to path-like or None, optional
        Output folders (``infer --out DIR``); they may exist, as folders.

    Raises
    ------
    OutputError
        Naming both paths where an output is an input or another output; naming the path
        where a file output is a folder, a folder output a file, or the parent folder is
        missing its write permission (or is a file).

    Notes
    -----
    Files are told apart by resolved path and by inode (a hard link, ``./x`` or a symbolic
    link name the same file), in time linear in the number of paths.
    """
    pairs = outputs.items() if isinstance(outputs, Mapping) else outputs
    outs = [(k, Path(v)) for k, v in pairs if v is not None]
    dirs = [(k, Path(v)) for k, v in (folders or {}).items() if v is not None]
    seen: dict[tuple, tuple[str, Path, str]] = {}  # key -> (label, path, 'input'|'output')
    for label, inp in ((k, Path(v)) for k, v in (inputs or {}).items() if v is not None):
        for key in _keys(inp):
            seen.setdefault(key, (label, inp, "input"))
    for label, out, kind in [(k, p, "output") for k, p in outs] + \
            [(k, p, "folder") for k, p in dirs]:
        for key in _keys(out):
            if key not in seen:
                continue
            other_label, other, other_kind = seen[key]
            if other_kind == "input":
                raise OutputError(f"{label} {out} is the input {other_label} {other}: "
                                  f"refusing to overwrite an input; choose another {label}")
            raise OutputError(f"{other_label} {other} and {label} {out} are the same file; "
                              f"give them different paths")
        for key in _keys(out):
            seen[key] = (label, out, kind)
        if kind == "output" and out.is_dir():
            raise OutputError(f"{label} {out}: is a folder; expected a file path")
        if kind == "folder" and out.exists() and not out.is_dir():
            raise OutputError(f"{label} {out}: is a file; expected a folder")
    for label, p in (*outs, *dirs):
        bad = _unwritable(p)
        if bad is not None:
            what = "is not a folder" if not bad.is_dir() else "is not writable"
            raise OutputError(f"{label} {p}: cannot be written: {bad} {what}")


def run_record(command: str, **fields) -> dict:
    """What identifies a run's output: the command and everything that determines the
    result (input files as resolved paths, sample index, options), with their hash ``id``.

    Returns
    -------
    dict
        ``{'command', 'id', **fields}``, JSON-serialisable; written into the output's
        metadata (``metadata['run']``).
    """
    body = {"command": command, **fields}
    text = json.dumps(body, sort_keys=True, default=str)
    return {**json.loads(json.dumps(body, default=str)),
            "id": hashlib.sha256(text.encode()).hexdigest()[:16]}


def png_text(path) -> dict[str, str]:
    """The ``tEXt`` chunks of a PNG file (keyword -> text); empty for other files."""
    out: dict[str, str] = {}
    try:
        with open(path, "rb") as fh:
            if fh.read(8) != PNG_SIGNATURE:
                return out
            while True:
                head = fh.read(8)
                if len(head) < 8:
                    break
                n, kind = struct.unpack(">I4s", head)
                if kind == b"IDAT" or kind == b"IEND" or n > 1 << 20:
                    break
                data = fh.read(n)
                fh.seek(4, os.SEEK_CUR)  # CRC
                if kind == b"tEXt" and b"\0" in data:
                    k, v = data.split(b"\0", 1)
                    out[k.decode("latin-1")] = v.decode("latin-1")
    except OSError:
        pass
    return out


def recorded_run(path) -> dict | None:
    """The run record an existing output holds, or ``None`` (not written by nlosnet).

    Reads ``metadata['run']`` of nlosnet HDF5 files (captures, datasets, reconstructions),
    the ``nlosnet-run`` text chunk of PNG figures and the ``run`` key of JSON files.
    """
    from nlosnet.io.h5util import sniff

    path = Path(path)
    try:
        if sniff(path) == "hdf5":
            import h5py

            with h5py.File(path, "r") as h5:
                meta = json.loads(h5.attrs.get("metadata", "{}"))
            run = meta.get("run") if isinstance(meta, dict) else None
            if run is None and isinstance(meta, dict) and "run_id" in meta:
                run = {"command": "data-gen", "id": meta["run_id"]}
            return run if isinstance(run, dict) else None
        if path.suffix == ".onnx":  # an exported model records its run in its sidecar
            path = Path(str(path) + ".json")
        text = png_text(path).get(PNG_RUN_KEY)
        if text is not None:
            return json.loads(text)
        if path.suffix == ".json" and path.stat().st_size < 16 << 20:
            data = json.loads(path.read_text())
            return data.get("run") if isinstance(data, dict) else None
    except (OSError, ValueError, NlosError):
        return None
    return None


def describe(run: dict | None) -> str:
    """A run record in words, for the refusal message."""
    if not run:
        return "a file that nlosnet did not write (or that records no run)"
    skip = {"id", "command"}
    parts = [f"{k}={v}" for k, v in run.items() if k not in skip and v is not None][:4]
    return (f"the output of another run ({run.get('command', '?')}"
            + (f": {', '.join(parts)}" if parts else "") + ")")


def claim(path, record: dict, *, overwrite: bool, label: str = "--out",
          hint: str = "--overwrite") -> bool:
    """Check that ``path`` may receive the output of the run ``record``.

    Returns
    -------
    bool
        ``True`` when ``path`` already holds this same run's output (it is replaced),
        ``False`` when it does not exist or ``overwrite`` is set.

    Raises
    ------
    OutputError
        When ``path`` exists and holds another run's output, or a file nlosnet did not
        write, and ``overwrite`` is false: says what is there and offers ``hint``.
    """
    path = Path(path)
    if not path.exists():
        return False
    old = recorded_run(path)
    if old is not None and old.get("id") == record.get("id"):
        return True
    if overwrite:
        log.info("%s: replacing %s (%s)", path, describe(old), hint)
        return False
    raise OutputError(f"{label} {path}: already holds {describe(old)}; refusing to replace "
                      f"it: pass {hint} to replace it, or choose another {label}")
