"""How many threads the compiled kernels use: the affinity mask, a container's CPU quota, or
``MESHSMOOTH_THREADS``."""

from __future__ import annotations

import pytest

from meshsmooth_cli import parallel


@pytest.mark.parametrize("files, expected", [
    ({"cpu.max": "200000 100000\n"}, 2),
    ({"cpu.max": "150000 100000\n"}, 2),  # 1.5 CPUs: rounded up
    ({"cpu.max": "max 100000\n"}, None),  # no quota
    ({"cpu/cpu.cfs_quota_us": "300000\n", "cpu/cpu.cfs_period_us": "100000\n"}, 3),  # cgroup v1
    ({"cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n"}, None),
    ({}, None),
])
def test_the_cpu_quota_of_a_container(tmp_path, files, expected):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert parallel.cpu_quota(str(tmp_path)) == expected


def test_threads_follow_the_quota_and_the_variable(monkeypatch):
    monkeypatch.setattr(parallel.os, "sched_getaffinity", lambda pid: set(range(64)), raising=False)
    monkeypatch.setattr(parallel, "cpu_quota", lambda: 2)
    for value, expected in (("", 2), ("3", 3), (" 4 ", 4), ("99999999999999999999", 256)):
        monkeypatch.setenv(parallel.THREADS_VARIABLE, value)
        parallel.threads.cache_clear()
        assert parallel.threads() == expected
    monkeypatch.setenv(parallel.THREADS_VARIABLE, "9" * 5000)  # int() refuses it
    parallel.threads.cache_clear()
    assert parallel.threads() == 256
    for value in ("0", "000", "-1", "many", "\u00b2"):  # were ignored without a word
        monkeypatch.setenv(parallel.THREADS_VARIABLE, value)
        parallel.threads.cache_clear()
        with pytest.raises(ValueError, match="positive whole number"):
            parallel.threads()
    monkeypatch.setattr(parallel, "cpu_quota", lambda: None)
    monkeypatch.delenv(parallel.THREADS_VARIABLE)
    parallel.threads.cache_clear()
    assert parallel.threads() == 64
    parallel.threads.cache_clear()  # the next test sees this machine again
