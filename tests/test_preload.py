"""numba's background loading: only for files large enough, and the loading itself works."""

import os
import subprocess
import sys

import pytest

from meshsmooth_cli import preload

pytest.importorskip("numba")


def test_small_or_missing_files_start_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(preload, "_numba_loaded", lambda: False)  # as in a fresh process
    monkeypatch.setattr(preload, "load", lambda: None)
    small = tmp_path / "small.msh"
    small.write_bytes(b"x" * 1023)
    monkeypatch.setattr(preload, "PRELOAD_MIN_BYTES", 1024)
    assert preload.start(str(small)) is None
    assert preload.start(str(tmp_path / "missing.msh")) is None
    small.write_bytes(b"x" * 1024)
    thread = preload.start(str(small))  # the same file at the threshold does start it
    assert thread is not None
    thread.join(timeout=30)


def test_a_large_file_starts_the_loading_once_numba_is_not_loaded(tmp_path, monkeypatch):
    large = tmp_path / "large.msh"
    large.write_bytes(b"x" * 2048)
    monkeypatch.setattr(preload, "PRELOAD_MIN_BYTES", 1024)
    monkeypatch.setattr(preload, "_numba_loaded", lambda: False)
    monkeypatch.setattr(preload, "load", lambda: None)  # the thread, not the loading, is tested here
    thread = preload.start(str(large))
    assert thread is not None
    thread.join(timeout=30)
    assert not thread.is_alive()


def test_loading_calls_the_setup_kernels_and_sweeps_in_a_fresh_process():
    """In a process of its own (the test process has called every kernel already): after
    ``load``, each kernel a setup and a sweep call has its machine code for a run's argument types."""
    code = """
from meshsmooth_cli import kernels, preload, setup_kernels as s
preload.load()
kernels_ = [s._corner_counts, s._place_corners, s._row_sizes, s._fill_rows, s._facet_holders,
            s._unshared_facet_nodes, s._edge_length_sum, s._quad_edge_pass, s._breadth_first,
            s._fill_renumbered_rows, s._cuthill_mckee,
            s._fill_sweep_rows, kernels.sweep2, kernels.sweep3, kernels.matrix_sweep]
missing = [k.__name__ for k in kernels_ if not k.signatures]
assert not missing, missing
# the breadth-first search reads 32-bit copies; the corner table of the renumbered mesh is 64-bit
assert any("int32" in str(sig) for sig in s._breadth_first.signatures), s._breadth_first.signatures
assert {"int32" in str(sig) for sig in s._corner_counts.signatures} == {True, False}
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


def test_the_first_compilation_in_a_process_is_told_once(monkeypatch):
    """A first large run compiles every kernel (57 s against 16 s warm, without a word): the CLI
    is told at the first compilation, once, and a second notice set later is not armed."""
    import numba

    monkeypatch.setattr(preload, "_told", False)
    told = []
    preload.report_compiles(lambda: told.append("first"))
    numba.njit(lambda x: x + 1)(1)  # a new function: always compiled
    numba.njit(lambda x: x + 2)(1)
    preload.report_compiles(lambda: told.append("second"))
    numba.njit(lambda x: x + 3)(1)
    assert told == ["first"]
    monkeypatch.setattr(preload, "_told", False)
    preload.report_compiles(None)  # -q, or not on a terminal
    numba.njit(lambda x: x + 4)(1)
    assert told == ["first"]


CACHED_KERNEL = """
import sys
import numpy as np
from meshsmooth_cli import preload
preload.report_compiles(lambda: print("compiling"))
from meshsmooth_cli import setup_kernels
setup_kernels.Corners.of(np.array([[0, 1, 2, 3]]), 4)
"""


def test_a_kernel_loaded_from_numba_s_cache_is_no_compilation(tmp_path):
    """The notice is for compilations only: the second process loads the kernel its first one
    compiled into the cache, and says nothing."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    said = [subprocess.run([sys.executable, "-c", CACHED_KERNEL], env=env, capture_output=True,
                           text=True, check=True).stdout for _ in range(2)]
    assert said == ["compiling\n", ""]


def test_the_cli_tells_only_a_terminal_not_quiet(monkeypatch):
    from meshsmooth_cli.commands import _common

    monkeypatch.setattr(preload, "_told", False)
    for terminal, quiet, armed in ((True, False, True), (True, True, False), (False, False, False)):
        monkeypatch.setattr(_common, "on_terminal", lambda t=terminal: t)
        _common.tell_compiling(quiet)
        assert (preload._compile_notice is not None) == armed
    preload.report_compiles(None)


def test_numba_gets_a_cache_place_or_the_run_stays_in_numpy(tmp_path, monkeypatch):
    """numba refuses to compile a ``cache=True`` kernel it cannot cache ("no locator available"):
    with the install and the home directory read-only that was an internal error, exit 3. The
    kernels then cache in a folder of the temporary directory; a NUMBA_CACHE_DIR the user set
    and cannot write, or no writable place at all, keeps the run in numpy."""
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(preload, "_uncached", [])
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home-cache"))
    monkeypatch.setattr(preload.tempfile, "gettempdir", lambda: str(tmp_path))
    import numba

    monkeypatch.setattr(numba.config, "CACHE_DIR", numba.config.CACHE_DIR)  # set below: restored
    writable = {"package": True, "home": True, "temp": True}

    def place(folder):
        kind = ("package" if folder.endswith("__pycache__") else "home"
                if folder.startswith(str(tmp_path / "home-cache")) else "temp")
        return writable[kind]

    monkeypatch.setattr(preload, "_writable", place)
    assert preload.cache_ready() and "NUMBA_CACHE_DIR" not in os.environ
    writable.update(package=False, home=False)
    assert preload.cache_ready()
    assert os.environ["NUMBA_CACHE_DIR"].startswith(str(tmp_path / "meshsmooth-numba-"))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "chosen"))
    writable["temp"] = False  # the user's folder is taken as it is: unwritable, no compiled route
    assert not preload.cache_ready()
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    assert not preload.cache_ready()


def test_a_folder_is_writable_only_if_a_file_can_be_made_in_it(tmp_path):
    assert preload._writable(str(tmp_path / "new" / "folder"))
    (tmp_path / "plain").write_text("a file, not a folder")
    assert not preload._writable(str(tmp_path / "plain"))


def test_a_large_mesh_says_when_numba_cannot_cache(run, tmp_path, monkeypatch):
    """An unwritable NUMBA_CACHE_DIR keeps the run in numpy (``cache_ready``): a mesh large
    enough for the compiled route says so in one warning line, so a slow run has a reason."""
    import meshio

    from meshsmooth_cli import grids

    points, quads = grids.rectangle(6, 6, (1.0, 1.0))
    meshio.write(tmp_path / "grid.vtu", meshio.Mesh(points, [("quad", quads)]))
    (tmp_path / "plain").write_text("a file, not a folder")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "plain"))
    monkeypatch.setattr(preload, "_uncached", [])
    preload.compiled_available.cache_clear()
    try:
        monkeypatch.setattr(preload, "COMPILED_MIN_FREE", len(points))  # "large" for this test
        code, _, err = run("quality", tmp_path / "grid.vtu")
        assert code == 0 and "numba cannot cache its kernels" in " ".join(err.split())
        monkeypatch.setattr(preload, "COMPILED_MIN_FREE", len(points) + 1)  # a small mesh: silent
        code, _, err = run("quality", tmp_path / "grid.vtu")
        assert code == 0 and "numba" not in err
    finally:
        preload.compiled_available.cache_clear()
