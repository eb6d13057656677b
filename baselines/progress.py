"""Progress of long reconstructions, reported to whoever listens (torch only, no display).

A method that loops over many blocks (back-projection over an exhaustive capture's lasers:
:mod:`baselines.backprojection`) calls :func:`report` after each one; a caller that shows a
bar (``nlosnet reconstruct`` draws one with tqdm on stderr) listens inside
:func:`progress_hook`. Nobody listening costs one lookup per block.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Iterator

_HOOK: contextvars.ContextVar = contextvars.ContextVar("baselines_progress", default=None)


@contextlib.contextmanager
def progress_hook(fn: Callable[[int, int, str], None] | None) -> Iterator[None]:
    """Within the block, :func:`report` calls ``fn(done, total, what)`` (``None``: nobody)."""
    token = _HOOK.set(fn)
    try:
        yield
    finally:
        _HOOK.reset(token)


def report(done: int, total: int, what: str) -> None:
    """``done`` of ``total`` blocks of ``what`` finished; passed to the listener, if any."""
    fn = _HOOK.get()
    if fn is not None:
        fn(int(done), int(total), what)
