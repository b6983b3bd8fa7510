"""The ``meshsmooth`` command (and ``python -m meshsmooth_cli``): ``cli.main`` once its imports
have run. numpy, scipy, meshio and rich take 0.3-0.8 s to import: a Ctrl-C then printed Python's
traceback of the import, and a SIGTERM ended the process without a word, instead of the one
line and exit code of an interrupted (130) or terminated (143) run."""

import signal
import sys


class _Terminated(BaseException):
    """SIGTERM during the imports (``cli`` installs its own handler for the run)."""


# the signal that came during the imports: Python swallows an exception raised in some of the
# imports' callbacks ("Exception ignored in ..."), and the run went on to write OUT with exit 0
_SIGNALLED: list[tuple[str, int]] = []


def _terminate(signum, frame):
    if not _SIGNALLED:  # a second signal must not break off the way out (a traceback)
        _SIGNALLED.append(("terminated", 128 + signal.SIGTERM))
        raise _Terminated


def _interrupt(signum, frame):
    if not _SIGNALLED:
        _SIGNALLED.append(("interrupted", 130))
        raise KeyboardInterrupt


def main() -> int:
    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, _interrupt)
    try:
        from .cli import main as run

        if not _SIGNALLED:
            code = run()
            for number in (signal.SIGTERM, signal.SIGINT):  # the run is over: its code stands
                signal.signal(number, signal.SIG_IGN)
            return code
    except (KeyboardInterrupt, _Terminated):  # before ``cli`` put its own handlers in place
        pass
    if _SIGNALLED:
        try:  # a stderr that cannot be written: the exit code tells
            sys.stderr.write(f"meshsmooth: error: {_SIGNALLED[0][0]}\n")
            sys.stderr.flush()
        except (OSError, AttributeError, ValueError):
            pass
        return _SIGNALLED[0][1]
    return 130  # a KeyboardInterrupt of no signal of ours


if __name__ == "__main__":
    sys.exit(main())
