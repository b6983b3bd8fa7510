"""The ``meshsmooth`` command (and ``python -m meshsmooth_cli``): ``cli.main`` once its imports
have run. numpy, scipy, meshio and rich take about 0.3 s to import, and a Ctrl-C then printed
Python's traceback of the import instead of the one line of an interrupted run."""

import sys


def main() -> int:
    try:
        from .cli import main as run
    except KeyboardInterrupt:
        sys.stderr.write("meshsmooth: error: interrupted\n")
        return 130
    return run()


if __name__ == "__main__":
    sys.exit(main())
