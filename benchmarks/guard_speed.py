"""One guarded sweep and one max-min ascent pass, numpy (class by class) against compiled (node by
node, guard_kernels.py), on two Gmsh meshes and two large perturbed grids; best of 3 after warm-up.

    python benchmarks/guard_speed.py            # needs gmsh (the test extra) and numba
"""

from __future__ import annotations

import numpy as np
from bench import best, structured
from cases import make

from meshsmooth_cli import guard_kernels, quality, shape
from meshsmooth_cli.cells import HEXAHEDRON, QUAD
from meshsmooth_cli.driver import prepare, run_sweeps
from meshsmooth_cli.guard import Guard, element_classes
from meshsmooth_cli.smoothers import METHODS
from meshsmooth_cli.smoothing import free_nodes


def gmsh_case(name: str):
    gmsh, points, elements, kind = make(name, "large")
    gmsh.finalize()
    return points, elements, kind


def grid_case(kind_name: str, count: int):
    mesh = structured(kind_name, count)
    points = np.zeros((len(mesh.points), 3))
    points[:, : mesh.points.shape[1]] = mesh.points
    kind = QUAD if kind_name == "quad" else HEXAHEDRON
    return points, mesh.cells_dict[kind.name], kind


def measure(label: str, points, elements, kind) -> None:
    free = np.flatnonzero(free_nodes(elements, kind, np.zeros(len(points), bool))[0])
    classes = element_classes(elements, len(points), free)
    normal = quality.quad_orientation(points, elements).normal if kind is QUAD else None
    row = [f"{label:<28}"]
    for method in ("laplace", "parallelogram"):
        op = prepare(METHODS[method](elements, kind, len(points)), free, points, colours=tuple(classes))
        order = guard_kernels.class_order(op)

        def guard(op=op):
            return Guard(points, elements, kind, normal, op.columns)

        numpy_s = best(lambda g=guard, op=op: run_sweeps(op, points, 1, limit=g().limit)) - best(guard)
        guard_kernels.guarded_sweeps(guard(), op, points, 1, order)  # warm-up (compilation)
        compiled_s = best(lambda g=guard, op=op, o=order: guard_kernels.guarded_sweeps(
            g(), op, points, 1, o)) - best(guard)
        row.append(f"{method} sweep {1e3 * numpy_s:8.1f} / {1e3 * compiled_s:6.1f} ms")
    d = kind.dim
    base = np.zeros((len(points), 3))
    base[:, :d] = points[:, :d]
    ascent_guard = Guard(base, elements, kind, np.array([0, 0, 1.0]) if kind is QUAD else None,
                         np.arange(d), halvings=6)
    h = np.full(len(points), float(np.linalg.norm(np.diff(points[elements[:, :2]], axis=1), axis=2).mean()))
    threshold = float(np.quantile(ascent_guard.measure, shape.WORST_FRACTION))
    neighbourhoods = [ascent_guard.around(nodes) for nodes in classes]
    saved = ascent_guard.measure.copy()

    def numpy_pass():
        ascent_guard.measure = saved.copy()
        shape._class_pass(ascent_guard, points[:, :d].copy(), classes, neighbourhoods, h,
                          shape.STEP * h, threshold)

    def compiled_pass():
        ascent_guard.measure = saved.copy()
        guard_kernels.ascent(ascent_guard, np.ascontiguousarray(points[:, :d]), np.concatenate(classes),
                             h, shape.STEP * h, threshold)

    compiled_pass()  # warm-up
    copy_s = best(lambda: saved.copy())
    row.append(f"ascent pass {1e3 * (best(numpy_pass) - copy_s):8.1f} / "
               f"{1e3 * (best(compiled_pass) - copy_s):6.1f} ms")
    print("  ".join(row), flush=True)


def main() -> None:
    print("numpy / compiled, one call each (guard construction not counted)")
    measure("tfi_patch_quads large", *gmsh_case("tfi_patch_quads"))
    measure("plate_hole_hexes large", *gmsh_case("plate_hole_hexes"))
    measure("250k perturbed quads", *grid_case("quad", 250_000))
    measure("125k perturbed hexes", *grid_case("hex", 125_000))


if __name__ == "__main__":
    main()
