"""Setup (local numbering, boundary, operator, sweep order and rows) against meshsmooth's whole
read of the same binary .msh: structured meshes of 1M quads and 500k / 1M hexes, and any .msh
files named (e.g. the Gmsh meshes bench.py writes): ``--repeat`` rounds of a read and each setup
in turn (so each runs on the caches the others leave, as in a run), the best and the median of
each, plus one sweep. Two setups per method: for plain sweeps (``smooth -m METHOD``: the
compiled sweep's rows, written without the matrix) and with the matrix (``--exact``).

    python benchmarks/setup_vs_read.py [--dir DIR] [--numpy] [--repeat N] [MESH.msh ...]

``--dir``: where the structured meshes are written (default: a temporary folder); ``--numpy``: with
numba hidden (the setup and sweep of an install without the ``fast`` extra). The focused check of
issue 6's "setup costs no more than reading the file"; bench.py has the rest.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from bench import best, numbered_setup, structured

from meshsmooth_cli import driver, guard, preload, smoothing
from meshsmooth_cli.commands._common import load

MESHES = (("quad", 1_000_000), ("hex", 500_000), ("hex", 1_000_000))


def structured_meshes(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for kind, count in MESHES:
        path = folder / f"{kind}{count}.msh"
        if not path.exists():
            structured(kind, count).write(path, file_format="gmsh", binary=True)
        paths.append(path)
    return paths


METHODS = ("laplace", "parallelogram")


def compare(path: Path, repeat: int) -> None:
    """Per method, the setup of plain sweeps (``smooth -m METHOD``) and the setup with the matrix
    (``--exact``), each against the read."""
    em, _ = load(str(path), True)
    steps = {("read", False): lambda: load(str(path), True)}
    steps |= {(method, matrix): lambda m=method, a=matrix: numbered_setup(em, m, a)
              for method in METHODS for matrix in (False, True)}
    times: dict[tuple[str, bool], list[float]] = {name: [] for name in steps}
    for _ in range(repeat):
        for name, step in steps.items():
            start = time.perf_counter()
            step()
            times[name].append(time.perf_counter() - start)
    read, read_median = min(times["read", False]), statistics.median(times["read", False])

    def ratios(name: tuple[str, bool]) -> str:
        setup, median = min(times[name]), statistics.median(times[name])
        return f"{setup:5.3f} s = {setup / read:4.2f}x (medians {median / read_median:4.2f}x)"

    for method in METHODS:
        points, _, prepared = numbered_setup(em, method, matrix=False)
        smoothing.smooth(prepared, points, 1)  # compile or load the cached kernel first
        sweep = best(lambda p=prepared, x=points: smoothing.smooth(p, x, 10)) / 10
        print(f"{path.name:18s} {len(em.elements):>9,} {method:13s} read {read:5.3f} s  "
              f"setup {ratios((method, False))}  with matrix {ratios((method, True))}  "
              f"sweep {sweep * 1e3:5.1f} ms", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("meshes", nargs="*", type=Path)
    parser.add_argument("--dir", type=Path)
    parser.add_argument("--numpy", action="store_true", help="hide numba")
    parser.add_argument("--repeat", type=int, default=5, help="rounds of read and setups")
    args = parser.parse_args()
    if args.numpy:
        driver.compiled_available = guard.compiled_available = lambda: False
        preload.compiled_available = lambda: False
    else:
        import meshsmooth_cli.setup_kernels  # noqa: F401  (numba loaded, as smooth loads it)
    with tempfile.TemporaryDirectory() as tmp:
        for path in [*structured_meshes(args.dir or Path(tmp)), *args.meshes]:
            compare(path, args.repeat)


if __name__ == "__main__":
    main()
