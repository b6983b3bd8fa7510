"""Temporary files and directories that a signal cannot leave behind.

A Ctrl-C or SIGTERM unwinds the run (``cli.py`` raises ``Interrupted`` or ``Terminated``
from the signal), and every temporary file goes on the way out, except one made in the instant
between its creation and the code that removes it: the directory of ``TemporaryDirectory`` before
its finaliser is set, a ``mkstemp`` file before its ``try``. Those are made in ``signals_held``:
the signal's exception is raised at the end of the block, when the removal is in place (1 to 3
runs of 40 left one before). Python runs signal handlers in the main thread, whichever thread
the signal reached, so the deferral is kept there, not in the threads' signal masks.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator

_held = 0  # the depth of ``signals_held`` blocks (main thread: where handlers run)
_pending: list[BaseException] = []


def interrupt(exception: BaseException) -> None:
    """Raise ``exception`` (a signal's) now, or at the end of the ``signals_held`` block."""
    if _held:
        _pending.append(exception)
        return
    raise exception


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """A block in which a signal's exception waits for the block's end."""
    hold()
    try:
        yield
    finally:
        release()


def hold() -> None:
    """Hold signals back until a matching ``release`` (for holds that span calls)."""
    global _held
    _held += 1


def release(count: int = 1) -> None:
    """End ``count`` holds; once none is left, a signal that came meanwhile raises here."""
    global _held
    _held -= count
    if not _held and _pending:
        exception = _pending[0]
        _pending.clear()
        raise exception


def temporary_place() -> str:
    """Where temporary files go, for a message: ``tempfile.gettempdir()``, which raises where no
    directory is usable (every candidate unwritable: the message about it was a traceback)."""
    try:
        return tempfile.gettempdir()
    except OSError:
        return "a temporary directory (none is writable: set TMPDIR to one that is)"


@contextlib.contextmanager
def scratch_directory() -> Iterator[str]:
    """The path of a new temporary directory, removed with everything in it at the end."""
    with signals_held():
        directory = tempfile.TemporaryDirectory(prefix="meshsmooth-")
    with directory as path:
        yield path
