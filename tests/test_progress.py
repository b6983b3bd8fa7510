"""The progress bar: on stderr when a person watches (a terminal), never with -q or when piped."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from meshsmooth_cli.commands import _common
from meshsmooth_cli.commands import smooth as smooth_module

HIDE_CURSOR = "\x1b[?25l"  # a live display (the bar) starts by hiding the cursor


def _fake_stderr(monkeypatch, terminal: bool) -> io.StringIO:
    stream = io.StringIO()
    console = Console(file=stream, force_terminal=terminal, width=100)
    monkeypatch.setattr(_common, "stderr", console)
    monkeypatch.setattr(smooth_module, "stderr", console)
    monkeypatch.setattr(smooth_module, "on_terminal", lambda: terminal)  # sys.stderr's isatty
    return stream


@pytest.mark.parametrize("extra", [["-n", "30"], ["--exact"]])
def test_progress_bar_on_a_terminal(run, monkeypatch, tmp_path, quad_file, extra):
    stream = _fake_stderr(monkeypatch, terminal=True)
    code, _, _ = run("smooth", quad_file, tmp_path / "out.vtu", "-m", "parallelogram", *extra)
    assert code == 0
    text = stream.getvalue()
    assert HIDE_CURSOR in text
    assert ("solve" if "--exact" in extra else "30/30") in text


@pytest.mark.parametrize("terminal, quiet", [(True, True), (False, False)])
def test_no_progress_bar_when_quiet_or_piped(run, monkeypatch, tmp_path, quad_file, terminal, quiet):
    stream = _fake_stderr(monkeypatch, terminal=terminal)
    code, _, _ = run("smooth", quad_file, tmp_path / "out.vtu", "-n", "30", *(["-q"] if quiet else []))
    assert code == 0
    assert HIDE_CURSOR not in stream.getvalue() and "30/30" not in stream.getvalue()


def test_a_run_on_a_real_terminal_finishes(tmp_path):
    """Under a pseudo-terminal the bar's proxy of sys.stderr fed the console's own writes back
    into it: every run a person watched hung (the fake consoles above did not show it)."""
    import os
    import pty
    import select
    import subprocess
    import sys
    import time

    from .conftest import SAMPLES

    command = [sys.executable, "-m", "meshsmooth_cli", "smooth", str(SAMPLES / "spike_tfi.msh"),
               str(tmp_path / "out.vtu"), "-m", "laplace", "-n", "3"]
    leader, follower = pty.openpty()
    process = subprocess.Popen(command, stdin=follower, stdout=follower, stderr=follower)
    os.close(follower)
    shown, deadline = b"", time.monotonic() + 60
    while process.poll() is None and time.monotonic() < deadline:
        if select.select([leader], [], [], 0.2)[0]:
            try:
                shown += os.read(leader, 65536)
            except OSError:
                break
    if process.poll() is None:
        process.kill()
    os.close(leader)
    assert process.wait() == 0 and b"inverted" in shown and (tmp_path / "out.vtu").exists()
