"""Setup (boundary, operator, sweep order and rows) against meshsmooth's whole read of the same
binary .msh, on structured meshes of 1M quads and 500k / 1M hexes; best of 3 each, plus one sweep.

    python benchmarks/setup_vs_read.py [DIR]    # meshes are written to DIR (default: a temp dir)

The focused check of issue 6's "setup costs no more than reading the file"; bench.py has the rest.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from bench import best, structured

from meshsmooth_cli import smoothing
from meshsmooth_cli.commands._common import load

MESHES = (("quad", 1_000_000), ("hex", 500_000), ("hex", 1_000_000))


def main(folder: Path) -> None:
    for kind, count in MESHES:
        path = folder / f"{kind}{count}.msh"
        if not path.exists():
            structured(kind, count).write(path, file_format="gmsh", binary=True)
        read = best(lambda p=path: load(str(p), True))
        em, _ = load(str(path), True)
        for method in ("laplace", "parallelogram"):
            setup = best(lambda m=method, e=em: smoothing.setup(e.points, e.elements, e.kind,
                                                                e.constrained, m))
            prepared = smoothing.setup(em.points, em.elements, em.kind, em.constrained, method)
            smoothing.smooth(prepared, em.points, 1)  # compile or load the cached kernel first
            sweep = best(lambda p=prepared, x=em.points: smoothing.smooth(p, x, 10)) / 10
            print(f"{kind} {len(em.elements):>9,} {method:13s} read {read:5.2f} s  setup {setup:5.2f} s"
                  f"  setup/read {setup / read:4.2f}  sweep {sweep * 1e3:5.1f} ms", flush=True)


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(Path(sys.argv[1]))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp))
