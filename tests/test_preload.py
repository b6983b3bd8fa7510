"""numba's background loading: only for files large enough, and the loading itself works."""

import numpy as np
import pytest

from meshsmooth_cli import preload

pytest.importorskip("numba")


def test_small_or_missing_files_start_nothing(tmp_path):
    small = tmp_path / "small.msh"
    small.write_bytes(b"x" * 100)
    assert preload.start(str(small)) is None
    assert preload.start(str(tmp_path / "missing.msh")) is None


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


def test_loading_calls_every_setup_kernel_without_error():
    preload.load()  # raises if a kernel's argument types do not fit
    from meshsmooth_cli import setup_kernels

    assert setup_kernels._cuthill_mckee.signatures and setup_kernels._fill_rows.signatures
    assert np.all([len(k.signatures) for k in (setup_kernels._row_sizes, setup_kernels._node_corners)])
