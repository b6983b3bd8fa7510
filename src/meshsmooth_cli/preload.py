"""numba: whether it is installed, and loaded on a second thread while the main thread reads the
input file.

In a fresh process the compiled route first pays for numba's import (about 0.25 s) and for loading
each kernel's machine code from numba's disk cache on its first call (about 0.15 s for the setup
kernels). A file large enough to take that route is read for about as long, on one core, so the
other core does the loading meanwhile: on a 200k-quad Gmsh file a whole run then takes about 0.3 s
less and its setup runs compiled. Only files large enough to hold well over
``COMPILED_MIN_FREE`` nodes start it (by their size, as the node count is not known before
the read): the main thread waits for the loading before the setup, which a smaller mesh would not
gain from, and numba adds about 100 MB to the process.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import tempfile
import threading
from collections.abc import Callable
from functools import cache

import numpy as np

# Bytes of input from which the mesh takes the compiled route: a binary Gmsh file holds about 72
# bytes an element (nodes included), so 3 MiB are about 44,000 elements; text formats hold about
# 100 bytes a node, so about 30,000 nodes (with 1 MiB, a 15,600-node file of 1.1 MB waited
# 0.25-0.43 s for a numba its run did not use).
PRELOAD_MIN_BYTES = 3 << 20
# Free nodes from which the compiled sweep pays for numba's import (about 0.3 s when cached).
COMPILED_MIN_FREE = 20_000
# Nodes from which the compiled setup pays for importing numba by itself, where nothing loaded it
# (``smooth`` loads it beside the read of a large file, ``start``): the import costs about 0.3 s.
COMPILED_SETUP_MIN = 250_000


# Told once, at the first kernel numba compiles rather than loads from its cache (see
# ``report_compiles``); None: nobody is told.
_compile_notice: Callable[[], None] | None = None
_notice_lock = threading.Lock()
_watching = False  # whether numba's compile events are listened for
_told = False  # whether a notice was given (then no other is)
_uncached: list[str] = []  # why numba cannot cache its kernels, where ``cache_ready`` found so


@cache
def compiled_available() -> bool:
    """Whether numba is installed (looked up without importing it: the import takes a while) and
    can keep its kernels' machine code somewhere (``cache_ready``). Here, not in ``driver``:
    ``check`` and ``quality`` ask it without importing scipy."""
    return importlib.util.find_spec("numba") is not None and cache_ready()


def cache_ready() -> bool:
    """Whether numba can cache the kernels (``cache=True``: without a writable place it refuses to
    compile them at all, "no locator available", which was an internal error, exit 3, where the
    install and the home directory were read-only): next to the modules or in the user's cache
    directory, as numba looks; else in ``NUMBA_CACHE_DIR``, set here to a folder of the temporary
    directory (numba compiles the kernels again there). A ``NUMBA_CACHE_DIR`` the user set and
    cannot write, or no writable place at all: False, and everything runs in numpy."""
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    if chosen:
        if _writable(chosen):
            return True
        _uncached[:] = [f"NUMBA_CACHE_DIR {chosen} cannot be written"]
        return False
    home_cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    if _writable(os.path.join(os.path.dirname(__file__), "__pycache__")) or \
            _writable(os.path.join(home_cache, "numba")):
        return True
    try:
        fallback = os.path.join(tempfile.gettempdir(), f"meshsmooth-numba-{os.getuid()}")
    except (OSError, AttributeError):  # no usable temporary directory; no uid (Windows)
        fallback = None
    if fallback is None or not _writable(fallback):
        _uncached[:] = ["no writable place: the install, ~/.cache and the temporary directory"]
        return False
    os.environ["NUMBA_CACHE_DIR"] = fallback  # read by numba's import
    if "numba" in sys.modules:  # imported already: its settings were read then
        sys.modules["numba"].config.CACHE_DIR = fallback
    return True


def uncached_warning(n_nodes: int) -> str | None:
    """For a mesh of ``n_nodes`` nodes, large enough for the compiled route, the warning that it
    runs in numpy because numba cannot cache its kernels (``cache_ready``); else None."""
    if n_nodes < COMPILED_MIN_FREE or compiled_available() or not _uncached:
        return None
    return (f"numba cannot cache its kernels ({_uncached[0]}): everything runs in numpy, slower "
            "on a mesh this large; set NUMBA_CACHE_DIR to a writable folder")


def _writable(folder: str) -> bool:
    """Whether a file can be made in ``folder`` (made if missing), as numba's cache tests it
    (permissions alone do not tell a read-only mount)."""
    try:
        os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def compiled_wanted(n_nodes: int) -> bool:
    """Whether the setup of a mesh of ``n_nodes`` nodes runs in compiled kernels: when numba is
    loaded already (by ``start``, a compiled sweep or a report) or the mesh is large enough to
    pay for loading it, at least ``COMPILED_MIN_FREE`` nodes either way. Both paths build the same
    matrices."""
    loaded = "numba" in sys.modules
    return (n_nodes >= COMPILED_MIN_FREE and (loaded or n_nodes >= COMPILED_SETUP_MIN)
            and compiled_available())


def start(path: str) -> threading.Thread | None:
    """Start loading numba and the compiled setup kernels for the mesh in ``path``; None when numba
    is not installed, already loaded, or the file is small (or unreadable: the reader will say)."""
    try:
        large = os.path.getsize(path) >= PRELOAD_MIN_BYTES
    except OSError:
        return None
    if not large or _numba_loaded() or not compiled_available():
        return None
    thread = threading.Thread(target=_load_quietly, name="meshsmooth-preload", daemon=True)
    thread.start()
    return thread


def _numba_loaded() -> bool:
    return "numba" in sys.modules


def _load_quietly() -> None:
    try:
        load()
    except Exception:  # noqa: BLE001 - a broken numba fails again, and is reported, where it is used
        pass


def load() -> None:
    """Every compiled setup kernel and sweep called once on a tiny grid, with the argument types
    of a real run, so that each one's machine code is loaded (or compiled, on a first run)."""
    from . import grids, kernels, setup_kernels
    from .cells import QUAD
    from .smoothers import COUPLINGS, METHODS

    points, quads = grids.rectangle(4, 4, (1.0, 1.0))
    corners = setup_kernels.Corners.of(quads, len(points))
    setup_kernels.unshared_facet_nodes(corners, QUAD.edges)
    setup_kernels.mean_edge_length(points, corners, QUAD.edges)
    setup_kernels.quad_boundary_and_length(points, corners)
    setup_kernels.breadth_first(quads, len(points))
    for method in METHODS.values():
        matrix = method(quads, QUAD, len(points), corners)
        order = setup_kernels.reverse_cuthill_mckee(matrix)
        index = np.empty(len(order), dtype=np.int32)
        index[order] = np.arange(len(order), dtype=np.int32)
        indptr, columns, coef = setup_kernels.renumbered_rows(matrix.indptr, matrix.indices,
                                                              matrix.data, order, index)
        for dim, sweep in kernels.SWEEPS.items():
            sweep(indptr, columns, coef, 1.0 / matrix.diagonal(), np.zeros((len(order), dim)))
            kernels.matrix_sweep(matrix.indptr, matrix.indices, matrix.data, order.astype(np.int64),
                                 np.zeros((len(order), dim)))
    for couplings in COUPLINGS.values():
        setup_kernels.sweep_rows(corners, *couplings(QUAD), np.arange(len(points)))


def report_compiles(notice: Callable[[], None] | None) -> None:
    """Call ``notice`` at the first compilation of a kernel in this process (None: say nothing).
    numba compiles the kernels on their first use on a machine (a first large run after an install
    or upgrade took 57 s instead of 16 s, without a word) and loads them from its disk cache
    after that; a load is no compilation, so warm runs say nothing."""
    global _compile_notice
    with _notice_lock:
        if not _told:
            _compile_notice = notice
    if notice is not None and _numba_loaded():
        watch_compiles()


def watch_compiles() -> None:
    """Listen for numba's compilations, once per process (the kernel modules call this as they
    import numba: a run that never loads numba does not import it for this)."""
    global _watching
    with _notice_lock:
        if _watching:
            return
        _watching = True
    from numba.core import event

    class FirstCompile(event.Listener):
        def on_start(self, _event) -> None:
            _tell_compiling()

        def on_end(self, _event) -> None:
            pass

    event.register("numba:compile", FirstCompile())


def _tell_compiling() -> None:
    global _compile_notice, _told
    with _notice_lock:  # the preload thread compiles beside the main thread
        notice, _compile_notice = _compile_notice, None
        _told = _told or notice is not None
    if notice is not None:
        notice()
