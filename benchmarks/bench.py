"""meshsmooth's benchmark: every phase of a ``smooth`` run on quad and hex meshes of 10k, 100k and
1M elements, against a compiled Gauss-Seidel reference, the numpy (scipy) sweep and, when
installed, Gmsh's own smoothing, VTK's scaled Jacobian and MKL PARDISO on the same mesh.

    python benchmarks/bench.py                 # all sizes, structured and (with gmsh) Gmsh meshes
    python benchmarks/bench.py --sizes 10k,100k --no-gmsh-smoothing

Not a test: it prints a table of times (best of a few runs), node updates per second, peak memory
per element of a whole ``meshsmooth smooth`` run, and the ratios of the issue. All ratios come from
one run on one machine. Needs gcc for the compiled reference (``gs_reference.c``).
"""

from __future__ import annotations

import argparse
import ctypes
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import meshio
import numpy as np
from scipy.sparse.csgraph import reverse_cuthill_mckee

from meshsmooth_cli import driver, grids, quality, report, smoothing
from meshsmooth_cli.commands._common import load
from meshsmooth_cli.numbering import local_numbering
from meshsmooth_cli.smoothers import METHODS

HERE = Path(__file__).resolve().parent
SWEEPS = 10  # per timing of the sweeps: the renumbering in and out is shared by them
SIZES = {"10k": 10_000, "100k": 100_000, "200k": 200_000, "500k": 500_000, "1M": 1_000_000}


def best(fn, repeat: int = 3) -> float:
    """Best wall time of ``repeat`` calls (the machine is shared: the minimum is the cost)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def numbered_setup(em, method: str, matrix: bool = True, exact: bool | None = None
                   ) -> tuple[np.ndarray, np.ndarray, smoothing.Setup]:
    """What ``smooth_mesh`` sets up: the mesh in its local numbering (``numbering.py``; the
    file's where the setup runs in numpy), then the setup: with ``matrix``, as for ``--exact``
    (the matrix; in a local numbering the compiled sweep's rows only where the solve needs them:
    ``driver.prepare``'s ``rows_later``), else as for plain sweeps (``smooth -m METHOD``: the
    rows alone, written without the matrix where the setup is compiled). ``exact`` (by default
    ``matrix``) False: the matrix and the compiled sweep's rows, made now (the operator the
    benchmark times both sweeps and solves on). Returns the points, elements and setup in that
    numbering."""
    numbering, corners = local_numbering(em.elements, em.kind, len(em.points))
    points, elements, constrained = numbering.mesh(em.points, em.elements, em.constrained)
    prepared = smoothing.setup(points, elements, em.kind, constrained, method, guarded=False,
                               local=numbering.local, corners=corners, sweeps_only=not matrix,
                               exact=matrix if exact is None else exact)
    return points, elements, prepared


# --- meshes ------------------------------------------------------------------------------------

def structured(kind: str, count: int) -> meshio.Mesh:
    """A perturbed structured grid with about ``count`` elements."""
    rng = np.random.default_rng(0)
    if kind == "quad":
        side = round(count ** 0.5) + 1
        points, cells = grids.rectangle(side, side, (1.0, 1.0))
        h = 1.0 / (side - 1)
        inner = np.all((points[:, :2] > 0) & (points[:, :2] < 1), axis=1)
        points[inner, :2] += rng.uniform(-0.2 * h, 0.2 * h, (int(inner.sum()), 2))
        return _tagged(points[:, :2], "quad", cells)
    side = round(count ** (1 / 3)) + 1
    points, cells = grids.box(side, side, side)
    h = 1.0 / (side - 1)
    inner = np.all((points > 0) & (points < 1), axis=1)
    points[inner] += rng.uniform(-0.2 * h, 0.2 * h, (int(inner.sum()), 3))
    return _tagged(points, "hexahedron", cells)


def _tagged(points: np.ndarray, cell_type: str, cells: np.ndarray) -> meshio.Mesh:
    """A mesh with the Gmsh tags meshio needs to write it back as .msh."""
    tags = np.ones(len(cells), dtype=np.int32)
    return meshio.Mesh(points, [(cell_type, cells)],
                       cell_data={"gmsh:physical": [tags], "gmsh:geometrical": [tags]})


def gmsh_mesh(kind: str, count: int, path: Path) -> None:
    """An unstructured Gmsh mesh of about ``count`` elements: recombined quads of a plate with a
    hole, or those quads extruded into hex layers. Written as binary msh 4.1."""
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Verbosity", 1)
        gmsh.option.setNumber("General.NumThreads", 2)
        occ = gmsh.model.occ
        plate = occ.addRectangle(0, 0, 0, 2, 1)
        hole = occ.addDisk(0.6, 0.5, 0, 0.2, 0.2)
        surface = occ.cut([(2, plate)], [(2, hole)])[0]
        area = 2.0 - np.pi * 0.04
        layers = 1 if kind == "quad" else max(2, round((count / 8) ** (1 / 3)))
        quads = count / layers
        h = (area / quads) ** 0.5
        if kind == "hex":
            occ.extrude(surface, 0, 0, layers * h, numElements=[layers], recombine=True)
        occ.synchronize()
        dim = 2 if kind == "quad" else 3
        for tag_dim in range(dim + 1):  # physical groups, as a user's model has them
            gmsh.model.addPhysicalGroup(tag_dim, [t for _, t in gmsh.model.getEntities(tag_dim)])
        gmsh.option.setNumber("Mesh.MeshSizeMin", h)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.Algorithm", 8)
        gmsh.option.setNumber("Mesh.RecombineAll", 1)
        gmsh.option.setNumber("Mesh.RecombinationAlgorithm", 1)
        gmsh.model.mesh.generate(dim)
        gmsh.option.setNumber("Mesh.Binary", 1)
        gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()


def gmsh_smoothing_per_sweep(kind: str, path: Path) -> dict[str, float]:
    """Seconds per sweep of Gmsh's own smoothers on the mesh at ``path``."""
    import gmsh

    methods = ["Laplace2D", "Relocate2D"] if kind == "quad" else ["Relocate3D"]
    out = {}
    for method in methods:
        gmsh.initialize()
        try:
            gmsh.option.setNumber("General.Verbosity", 1)
            gmsh.open(str(path))
            start = time.perf_counter()
            gmsh.model.mesh.optimize(method, niter=1)
            out[method] = time.perf_counter() - start
        finally:
            gmsh.finalize()
    return out


# --- references --------------------------------------------------------------------------------

def compiled_reference():
    """The C Gauss-Seidel sweep of ``gs_reference.c``, compiled now with gcc -O3 -march=native."""
    lib_path = Path(tempfile.mkdtemp()) / "gs_reference.so"
    subprocess.run(["gcc", "-O3", "-march=native", "-shared", "-fPIC", "-o", str(lib_path),
                    str(HERE / "gs_reference.c")], check=True)
    lib = ctypes.CDLL(str(lib_path))
    ptr = ctypes.c_void_p
    lib.gs_sweep.argtypes = [ctypes.c_int64, ptr, ptr, ptr, ptr, ctypes.c_int64, ptr]

    def seconds_per_sweep(matrix, free, coords) -> float:
        perm = reverse_cuthill_mckee(matrix, symmetric_mode=True)  # as the issue measured it
        inverse = np.empty_like(perm)
        inverse[perm] = np.arange(len(perm))
        a = matrix[perm][:, perm].tocsr()
        indptr, indices = a.indptr.astype(np.int64), a.indices.astype(np.int32)
        data = np.ascontiguousarray(a.data, dtype=np.float64)
        rows = np.sort(inverse[free]).astype(np.int32)
        x = np.ascontiguousarray(coords[perm])
        return best(lambda: lib.gs_sweep(len(rows), rows.ctypes.data, indptr.ctypes.data,
                                         indices.ctypes.data, data.ctypes.data, x.shape[1],
                                         x.ctypes.data), 5)

    return seconds_per_sweep


def vtk_scaled_jacobian_seconds(mesh: meshio.Mesh, kind: str) -> float | None:
    """vtkMeshQuality's scaled Jacobian alone on the same elements (None: VTK not installed)."""
    try:
        import vtk
        from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    except ImportError:
        return None
    cell_type, n_nodes = ("hexahedron", 8) if kind == "hex" else ("quad", 4)
    cells_of_kind = np.concatenate([b.data for b in mesh.cells if b.type == cell_type])
    points = np.zeros((len(mesh.points), 3))
    points[:, : mesh.points.shape[1]] = mesh.points
    grid = vtk.vtkUnstructuredGrid()
    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(points, deep=True))
    grid.SetPoints(pts)
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, n_nodes * len(cells_of_kind) + 1, n_nodes, dtype=np.int64)
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_to_vtkIdTypeArray(cells_of_kind.astype(np.int64).ravel(), deep=True))
    grid.SetCells(vtk.VTK_HEXAHEDRON if kind == "hex" else vtk.VTK_QUAD, cells)
    filt = vtk.vtkMeshQuality()
    filt.SetInputData(grid)
    filt.SetHexQualityMeasureToScaledJacobian()
    filt.SetQuadQualityMeasureToScaledJacobian()

    def run() -> None:
        filt.Modified()  # else a second Update does nothing
        filt.Update()

    return best(run, 5)


def exact_seconds(op: driver.Operator, points: np.ndarray, solver: str) -> float | None:
    """One exact solve forced through ``solver``, one of ``driver.EXACT_SOLVERS`` (None: not
    available here)."""
    available = {"pardiso": driver.pardiso_available(), "amg": driver.amg_available(),
                 "pcg": op.compiled is not None and len(op.columns) == 3}
    if not available.get(solver, True):
        return None
    return best(lambda: driver.solve_exact(op, points, solver=solver), 1)


def peak_rss_bytes(path: Path, args: list[str]) -> tuple[float, int]:
    """Wall time and peak resident memory of a whole ``meshsmooth smooth`` run in a child process.

    The child starts under GNU ``time``: a process forked from this (large) one reports this
    one's pages as its peak, since Linux keeps the peak across ``exec``; ``time`` is small."""
    out = path.with_name(path.stem + "-out.msh")
    report_path = path.with_name(path.stem + "-rss.txt")
    command = [sys.executable, "-m", "meshsmooth_cli", "smooth", str(path), str(out), "-q", *args]
    if Path("/usr/bin/time").exists():
        command = ["/usr/bin/time", "-f", "%M", "-o", str(report_path), *command]
    start = time.perf_counter()
    child = subprocess.Popen(command)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - start
    if status != 0:
        raise RuntimeError(f"meshsmooth smooth failed on {path}")
    out.unlink(missing_ok=True)
    if report_path.exists():
        kilobytes = int(report_path.read_text().split()[-1])
        report_path.unlink()
        return wall, kilobytes * 1024
    return wall, usage.ru_maxrss * 1024  # Linux reports kilobytes


# --- one mesh ----------------------------------------------------------------------------------

def bench_mesh(label: str, kind: str, path: Path, opts, reference) -> list[dict]:
    read = best(lambda: load(str(path), True), 2)
    raw_read = best(lambda: meshio.read(path), 3)
    em, orientation = load(str(path), True)
    n_el = len(em.elements)
    rows = []
    quality_s = best(lambda: report.quality_blocks(
        [quality.element_metrics(em.points, em.elements, em.kind, orientation)], 10), 5)
    vtk_s = vtk_scaled_jacobian_seconds(em.source, kind)
    gmsh_s = gmsh_smoothing_per_sweep(kind, path) if opts.gmsh_smoothing and label == "gmsh" else {}
    for method in ("laplace", "parallelogram"):
        setup_s = best(lambda m=method: numbered_setup(em, m, matrix=False), 2)
        matrix_setup_s = best(lambda m=method: numbered_setup(em, m), 2)
        points, elements, prepared = numbered_setup(em, method, exact=False)  # rows for sweeps
        op = prepared.operator
        n_free = len(op.free)
        smoothing.smooth(prepared, points, 1)  # compile or load the cached kernel first
        sweep_s = best(lambda p=prepared, x=points: smoothing.smooth(p, x, SWEEPS), 3) / SWEEPS
        coords = np.ascontiguousarray(points[:, op.columns])
        numpy_op = driver.Operator(op.matrix, op.free, op.columns)
        numpy_s = best(lambda o=numpy_op, c=coords: driver.colour_sweep(o, c.copy()), 2)
        laplacian = METHODS["laplace"](elements, em.kind, len(points))
        ref_lap = reference(laplacian, op.free, coords)
        ref_same = reference(op.matrix, op.free, coords)
        row = {"mesh": f"{label} {kind}", "elements": n_el, "method": method, "free": n_free,
               "read": read, "meshio read": raw_read, "setup": setup_s,
               "setup with matrix": matrix_setup_s, "sweep": sweep_s,
               "updates/s": n_free / sweep_s, "numpy sweep": numpy_s,
               "C ref (laplacian)": ref_lap, "C ref (same A)": ref_same,
               "quality": quality_s, "vtk sJ": vtk_s}
        if method == "laplace" and "Laplace2D" in gmsh_s:
            row["gmsh Laplace2D"] = gmsh_s["Laplace2D"]
        for name, seconds in gmsh_s.items():
            row[f"gmsh {name}"] = seconds
        if n_free <= opts.exact_max_free:
            row["exact"] = best(lambda o=op, x=points: driver.solve_exact(o, x), 1)
            splu_limit = opts.splu_max_free if kind == "quad" else opts.splu_max_free_3d
            if n_free <= splu_limit:
                row["exact splu"] = exact_seconds(op, points, "splu")
            if kind == "hex" and n_free <= opts.pcg_max_free and method == "parallelogram":
                row["exact pcg"] = exact_seconds(op, points, "pcg")
            if kind == "hex" and (method == "laplace" or n_free <= opts.amg_max_free):
                row["exact amg"] = exact_seconds(op, points, "amg")
            row["pardiso"] = exact_seconds(op, points, "pardiso")
        if not opts.no_memory:
            row["smooth run"], rss = peak_rss_bytes(path, ["-m", method, "-n", "10"])
            row["bytes/element"] = rss / n_el
        rows.append(row)
        print(format_row(row), flush=True)
    if not opts.no_memory:  # the default method: the whole auto chain, as a user runs it
        wall, rss = peak_rss_bytes(path, [])
        rows.append({"mesh": f"{label} {kind}", "elements": n_el, "method": "auto",
                     "smooth run": wall, "bytes/element": rss / n_el})
        print(f"{label + ' ' + kind:<14} {n_el:>8} auto (default) | whole smooth run {wall:.2f} s, "
              f"{rss / n_el:.0f} B/el", flush=True)
    return rows


def format_row(row: dict) -> str:
    def ms(key):
        value = row.get(key)
        return "-" if value is None else f"{value * 1e3:.1f}"

    ratios = [f"sweep/Cref(lap) {row['sweep'] / row['C ref (laplacian)']:.2f}",
              f"sweep/Cref(same A) {row['sweep'] / row['C ref (same A)']:.2f}",
              f"numpy/sweep {row['numpy sweep'] / row['sweep']:.1f}",
              f"setup/read {row['setup'] / row['read']:.2f}",
              f"with matrix {row['setup with matrix'] / row['read']:.2f}",
              f"setup/meshio read {row['setup'] / row['meshio read']:.1f}"]
    for key in ("gmsh Laplace2D", "gmsh Relocate2D", "gmsh Relocate3D"):
        if key in row:
            ratios.append(f"{key}/sweep {row[key] / row['sweep']:.0f}")
    if row.get("vtk sJ"):
        ratios.append(f"quality/vtk {row['quality'] / row['vtk sJ']:.1f}")
    if row.get("exact") and row.get("pardiso"):
        ratios.append(f"exact/pardiso {row['exact'] / row['pardiso']:.2f}")
    for key in ("exact splu", "exact pcg", "exact amg"):
        if row.get(key) and row.get("pardiso"):
            ratios.append(f"{key.split()[1]}/pardiso {row[key] / row['pardiso']:.2f}")
    memory = f" {row['bytes/element']:.0f} B/el" if "bytes/element" in row else ""
    return (f"{row['mesh']:<14} {row['elements']:>8} {row['method']:<13} free {row['free']:>8} | "
            f"read {ms('read')} (meshio {ms('meshio read')}) setup {ms('setup')} "
            f"(with matrix {ms('setup with matrix')}) sweep {ms('sweep')} "
            f"({row['updates/s'] / 1e6:.0f} M upd/s) numpy {ms('numpy sweep')} "
            f"Cref {ms('C ref (laplacian)')}/{ms('C ref (same A)')} quality {ms('quality')} "
            f"vtk {ms('vtk sJ')} exact {ms('exact')} splu {ms('exact splu')} pcg {ms('exact pcg')} "
            f"amg {ms('exact amg')} pardiso {ms('pardiso')}{memory} | " + ", ".join(ratios))


def first_call_latency(workdir: Path) -> float:
    """Wall time of ``meshsmooth smooth`` on a small file in a fresh process (what a user waits)."""
    path = workdir / "small.msh"
    meshio.write(path, structured("quad", 400), file_format="gmsh", binary=True)
    return peak_rss_bytes(path, [])[0]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10k,100k,1M")
    parser.add_argument("--kinds", default="quad,hex")
    parser.add_argument("--no-gmsh", action="store_true", help="structured meshes only")
    parser.add_argument("--no-gmsh-smoothing", dest="gmsh_smoothing", action="store_false")
    parser.add_argument("--no-memory", action="store_true")
    parser.add_argument("--exact-max-free", type=int, default=600_000)
    parser.add_argument("--splu-max-free", type=int, default=250_000)
    parser.add_argument("--splu-max-free-3d", type=int, default=40_000,
                        help="SuperLU's fill in 3D: 212 s and 6.9 GB at 91k free nodes")
    parser.add_argument("--pcg-max-free", type=int, default=150_000)
    parser.add_argument("--amg-max-free", type=int, default=150_000,
                        help="AMG on the parallelogram system: 40-50x PARDISO at 91k free nodes")
    opts = parser.parse_args(argv)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numba sweep: {driver.compiled_available()}, "
          f"pardiso: {driver.pardiso_available()}")
    reference = compiled_reference()
    if driver.compiled_available():  # as in a smooth run, where the sweep has loaded numba
        import meshsmooth_cli.kernels  # noqa: F401
    try:
        import gmsh  # noqa: F401
        have_gmsh = not opts.no_gmsh
    except ImportError:
        have_gmsh = False
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        print(f"first call (400 quads, fresh process): {first_call_latency(workdir):.2f} s")
        for kind in opts.kinds.split(","):
            for size in opts.sizes.split(","):
                count = SIZES[size]
                path = workdir / f"grid-{kind}-{size}.msh"
                meshio.write(path, structured(kind, count), file_format="gmsh", binary=True)
                bench_mesh("grid", kind, path, opts, reference)
                if have_gmsh:
                    path = workdir / f"gmsh-{kind}-{size}.msh"
                    gmsh_mesh(kind, count, path)
                    bench_mesh("gmsh", kind, path, opts, reference)


if __name__ == "__main__":
    main()
