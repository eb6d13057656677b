"""A resumable store of per-(method, setting, noise level, capture) results.

``REPORT_DIR/records.jsonl`` holds one JSON object per line, appended and flushed to disk
(``fsync``) as each run finishes, so a killed evaluation loses at most the run in flight; a
truncated last line is ignored when the file is read back. ``REPORT_DIR/state.json`` records
what the records belong to (data files and their sha256, methods, settings, noise levels,
seed); a report folder holding another evaluation is refused unless ``fresh`` is asked for.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

from nlosnet.errors import NlosError
from nlosnet.io.atomic import atomic_path

log = logging.getLogger(__name__)


class StateMismatch(NlosError):
    """The report folder holds records of a different evaluation."""


def record_key(section: str, method: str, setting: str, level: str, sample: str) -> str:
    return "\x1f".join((section, method, setting, level, sample))


class Records:
    """Append-only records with a resume check.

    Parameters
    ----------
    folder : path-like
        The report folder.
    state : dict
        What this evaluation is (JSON-serialisable).
    fresh : bool
        Discard records of an earlier evaluation instead of refusing.
    """

    def __init__(self, folder, state: dict, fresh: bool = False):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / "records.jsonl"
        state_path = self.folder / "state.json"
        self.done: dict[str, dict] = {}
        if state_path.exists() and not fresh:
            try:
                old = json.loads(state_path.read_text())
            except ValueError:
                old = None
            if old != state:
                diff = sorted(k for k in set(state) | set(old or {})
                              if (old or {}).get(k) != state.get(k))
                raise StateMismatch(f"{self.folder}: holds an evaluation with other "
                                    f"{', '.join(diff) or 'settings'}; pass --fresh to start "
                                    f"over or choose another --out")
            self._load()
        else:
            if self.path.exists():
                self.path.unlink()
            with atomic_path(state_path) as tmp:
                tmp.write_text(json.dumps(state, indent=1, sort_keys=True))
        self._fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (closed in close())

    def _load(self) -> None:
        if not self.path.exists():
            return
        lines = self.path.read_text(encoding="utf-8").splitlines()
        good = []
        for i, line in enumerate(lines):
            try:
                rec = json.loads(line)
            except ValueError:
                log.warning("%s: line %d is incomplete (a killed run); it is run again",
                            self.path, i + 1)
                continue
            self.done[rec["key"]] = rec
            good.append(line)
        if len(good) != len(lines):  # rewrite without the broken line(s)
            with atomic_path(self.path) as tmp:
                tmp.write_text("".join(g + "\n" for g in good), encoding="utf-8")
        log.info("%s: %d runs already done", self.path, len(self.done))

    def __contains__(self, key: str) -> bool:
        return key in self.done

    def add(self, rec: dict) -> None:
        line = json.dumps(rec, allow_nan=False, sort_keys=True)
        self._fh.write(line + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.done[rec["key"]] = rec

    def close(self) -> None:
        self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
