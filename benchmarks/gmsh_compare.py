"""Gmsh's own optimisers against ``meshsmooth smooth -m auto`` on the issue-4 target cases.

For every case of ``cases.py`` (``--scale large``: about 2,000 quads, 5,000-6,000 hexes) the same
perturbed mesh goes to Gmsh's ``UntangleMeshGeometry``, ``Relocate2D`` (quads) or ``Relocate3D``
(hexes), and to meshsmooth's ``auto``, once with its guarded moves and barrier in numpy (the route
of meshes under ``guard.COMPILED_MIN_ELEMENTS`` in a fresh process, but for a hard untangling from
``untangle_parts.HARD_COMPILED_MIN_QUADS``) and once compiled (numba loaded first);
the table shows inverted elements and the minimum and mean scaled Jacobian (meshsmooth's metric,
Verdict's definition) and the wall time of the optimiser alone (best of ``--repeat``).
Run: ``python benchmarks/gmsh_compare.py [--scale small|large] [--cases NAME ...] [--seeds 1,2,...]
[--repeat N]``; each seed perturbs the same Gmsh mesh differently (``cases.perturb``).
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np
from cases import CASES, SIZES, make, mesh_of

from meshsmooth_cli import driver, grids, guard, quality, untangle_parts
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.smoothing import smooth_mesh


def gmsh_optimise(gmsh, points: np.ndarray, method: str) -> tuple[np.ndarray, float]:
    """Load ``points`` into the current model's nodes, run ``method``, return its nodes and time."""
    tags, _, _ = gmsh.model.mesh.getNodes()
    for tag in tags:
        xyz = points[tag - 1]
        _, _, dim, entity = gmsh.model.mesh.getNode(tag)
        param = gmsh.model.getParametrization(dim, entity, xyz) if dim in (1, 2) else []
        gmsh.model.mesh.setNode(tag, xyz, param)
    start = time.perf_counter()
    gmsh.model.mesh.optimize(method, force=True)
    seconds = time.perf_counter() - start
    kind = QUAD if gmsh.model.mesh.getElementsByType(5)[0].size == 0 else HEXAHEDRON
    optimised, _ = mesh_of(gmsh, kind)
    return optimised, seconds


def warm_up() -> None:
    """Load numba and every kernel ``auto`` uses (on a small folded quad grid and hex box) before
    timing, as a long-running process has: in a fresh one that costs about 0.5 s once."""
    import meshsmooth_cli.guard_kernels  # noqa: F401  (loads numba: the compiled route from here on)
    points, quads = grids.rectangle(9, 9, (8.0, 8.0))
    points[40, :2] += 1.6  # folds the quads around the centre node
    smooth_mesh(points, quads, QUAD, np.zeros(len(points), bool), "auto")
    points, hexes = grids.box(5, 5, 5, (4.0, 4.0, 4.0))
    points[62] += 1.6
    smooth_mesh(points, hexes, HEXAHEDRON, np.zeros(len(points), bool), "auto")


def measure(points, elements, kind, orientation) -> dict:
    m = quality.element_metrics(points, elements, kind, orientation)
    sj = m["scaled_jacobian"]
    return {"inverted": int(m["inverted"].sum()), "min": float(sj.min()), "mean": float(sj.mean())}


def seed_list(text: str) -> list[int]:
    """``--seeds``: "1,2,3" as [1, 2, 3] (argparse turns the ValueError into a usage line)."""
    seeds = [int(part) for part in text.split(",")]
    if any(seed < 0 for seed in seeds):
        raise ValueError(text)
    return seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", default="large", choices=sorted(SIZES))
    parser.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    parser.add_argument("--seeds", type=seed_list, default=[1],
                        help="comma-separated perturbation seeds, each case once per seed (default 1)")
    parser.add_argument("--repeat", type=int, default=3, help="times shown: the best of this many")
    parser.add_argument("--untangle-hexes", action="store_true",
                        help="also run UntangleMeshGeometry on hexes (minutes, and it worsens them)")
    args = parser.parse_args()
    if driver.compiled_available():
        warm_up()
    print(f"{'case':18} {'elements':>8}  {'method':22} {'inv':>4} {'min SJ':>7} {'mean SJ':>7} {'time':>10}")
    for name, seed in itertools.product(args.cases, args.seeds):
        gmsh, points, elements, kind = make(name, args.scale, seed)
        case = name if args.seeds == [1] else f"{name} s{seed}"
        orientation = quality.quad_orientation(points, elements) if kind is QUAD else None
        used = np.zeros(len(points), bool)
        used[elements.ravel()] = True
        rows = [("input", measure(points, elements, kind, orientation), 0.0)]
        methods = ["UntangleMeshGeometry", "Relocate2D"] if kind is QUAD else ["Relocate3D"]
        if kind is not QUAD and args.untangle_hexes:
            methods.insert(0, "UntangleMeshGeometry")
        for method in methods:
            runs = [gmsh_optimise(gmsh, points, method) for _ in range(args.repeat)]
            optimised, seconds = runs[0][0], min(t for _, t in runs)
            rows.append((f"gmsh {method}", measure(optimised, elements, kind, orientation), seconds))
        chains = []
        for label, compiled in (("meshsmooth auto numpy", False), ("meshsmooth auto numba", True)):
            if compiled and not driver.compiled_available():
                continue
            guard.compiled_available = lambda c=compiled: c and driver.compiled_available()
            untangle_parts.compiled_available = guard.compiled_available
            seconds = np.inf
            for _ in range(args.repeat):  # the same mesh every time: auto is deterministic
                start = time.perf_counter()
                outcome = smooth_mesh(points, elements, kind, ~used, "auto")
                seconds = min(seconds, time.perf_counter() - start)
            chains.append(" > ".join(outcome.details.get("chain", [])))
            rows.append((label, measure(outcome.points, elements, kind, orientation), seconds))
        for method, r, seconds in rows:
            print(f"{case:18} {len(elements):8d}  {method:22} {r['inverted']:4d} {r['min']:7.3f} "
                  f"{r['mean']:7.3f} {seconds * 1e3:7.1f} ms")
        print(f"{'':18} {'':8}  auto chains: {' | '.join(chains)}")
        gmsh.clear()


if __name__ == "__main__":
    main()
