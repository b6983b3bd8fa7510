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
