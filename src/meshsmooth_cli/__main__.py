"""The ``meshsmooth`` command (and ``python -m meshsmooth_cli``): ``cli.main`` once its imports
have run. numpy, scipy, meshio and rich take 0.3-0.8 s to import: a Ctrl-C then printed Python's
traceback of the import, and a SIGTERM ended the process without a word, instead of the one
line and exit code of an interrupted (130) or terminated (143) run."""

import signal
import sys


class _Terminated(BaseException):
    """SIGTERM during the imports (``cli`` installs its own handler for the run)."""


def _terminate(signum, frame):
    raise _Terminated


def main() -> int:
    signal.signal(signal.SIGTERM, _terminate)
    try:
        from .cli import main as run
    except KeyboardInterrupt:
        sys.stderr.write("meshsmooth: error: interrupted\n")
        return 130
    except _Terminated:
        sys.stderr.write("meshsmooth: error: terminated\n")
        return 128 + signal.SIGTERM
    return run()


if __name__ == "__main__":
    sys.exit(main())
