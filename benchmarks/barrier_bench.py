"""The corner barrier (``untangle.py``): numpy ``Barrier`` against the compiled one
(``barrier_kernels.py``), per energy + gradient evaluation and per whole ``minimise``, and the
peak memory of ``minimise`` per element, each measured in a fresh process against a baseline of
the mesh arrays alone (Linux: it reads /proc/self/status).

    python benchmarks/barrier_bench.py                     # every case
    python benchmarks/barrier_bench.py --cases quad250k    # one of them

Needs gmsh for the Gmsh cases (``benchmarks/cases.py``) and numba for the compiled barrier.
"""

from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench import best, structured  # noqa: E402 - the benchmarks' own modules

CASES = ("tfi_large", "plate_hexes_large", "quad250k", "hex125k")


def mesh(case: str):
    """(local coordinates in the barrier's frame, elements, kind, free node indices)."""
    from meshsmooth_cli import quality
    from meshsmooth_cli.cells import HEXAHEDRON, QUAD
    from meshsmooth_cli.smoothing import free_nodes
    from meshsmooth_cli.untangle import frame

    if case in ("quad250k", "hex125k"):
        m = structured("quad", 250_000) if case == "quad250k" else structured("hex", 125_000)
        kind = QUAD if case == "quad250k" else HEXAHEDRON
        elements = m.cells[0].data.astype(np.int64)
        points = np.zeros((len(m.points), 3))
        points[:, : m.points.shape[1]] = m.points
    else:
        import cases

        name = "tfi_patch_quads" if case == "tfi_large" else "plate_hole_hexes"
        _, points, elements, kind = cases.make(name, "large")
    normal = None
    if kind is QUAD:
        normal = quality.quad_orientation(points, elements).normal
    local = frame(points, kind, normal).local(points)
    free = np.flatnonzero(free_nodes(elements, kind, np.zeros(len(points), bool))[0])
    return local, elements, kind, free


def timings(case: str) -> dict:
    from meshsmooth_cli.untangle import barrier, minimise

    local, elements, kind, free = mesh(case)
    out = {"elements": len(elements)}
    x = np.ascontiguousarray(local[free].T)
    for compiled in (False, True):
        tag = "compiled" if compiled else "numpy"
        energy = barrier(local, elements, kind, free, compiled=compiled)
        minimise(energy, local)  # warm-up (compilation, caches)
        out[f"{tag}_setup_s"] = best(lambda c=compiled: barrier(local, elements, kind, free,
                                                                compiled=c), 3)
        out[f"{tag}_eval_ms"] = 1e3 * best(lambda e=energy: e.energy(x, 1e-3), 5)
        result = minimise(energy, local)
        out[f"{tag}_minimise_s"] = best(lambda e=energy: minimise(e, local), 2)
        out[f"{tag}_rounds"] = result.rounds
        out[f"{tag}_evaluations"] = result.evaluations
        out[f"{tag}_min_det"] = result.min_det
    return out


def peak_memory(case: str, compiled: bool) -> dict:
    """Peak RSS of barrier + minimise over the RSS of the mesh arrays alone: the peak is reset
    (Linux ``clear_refs``) once the mesh is built, so its temporaries do not hide the barrier's.
    With ``compiled`` numba's code is loaded first, on a tiny mesh: that costs some 50 MB once per
    process, whatever the mesh (reported apart)."""
    from meshsmooth_cli import grids
    from meshsmooth_cli.cells import QUAD
    from meshsmooth_cli.untangle import barrier, minimise

    local, elements, kind, free = mesh(case)
    before = _status("VmRSS")
    if compiled:
        points, tiny = grids.rectangle(3, 3) if kind is QUAD else grids.box(2, 2, 2)
        warm = points[:, : kind.dim] + 0.01
        minimise(barrier(warm, tiny, kind, np.arange(len(points)), compiled=True), warm)
    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")
    base = _status("VmRSS")
    minimise(barrier(local, elements, kind, free, compiled=compiled), local)
    return {"bytes_per_element": (_status("VmHWM") - base) / len(elements),
            "numba_code_MB": (base - before) / 2**20}


def _status(key: str) -> int:
    """A size from /proc/self/status, in bytes."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    raise KeyError(key)


def fresh(args: list[str]) -> dict:
    done = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                          check=True)
    return json.loads(done.stdout.splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--one", nargs=2, help=argparse.SUPPRESS)  # (what, case): in this process
    args = parser.parse_args()
    if args.one:
        what, case = args.one
        print(json.dumps(timings(case) if what == "time" else
                         peak_memory(case, what == "memory-compiled")))
        return
    for case in args.cases.split(","):
        row = fresh(["--one", "time", case])
        for tag in ("numpy", "compiled"):
            memory = fresh(["--one", f"memory-{tag}", case])
            row[f"{tag}_peak_B_per_element"] = round(memory["bytes_per_element"])
        row["numba_code_MB"] = round(memory["numba_code_MB"])
        print(case, json.dumps(row, indent=1))


if __name__ == "__main__":
    main()
