"""The target cases of issue 4, made with the gmsh Python package (``pip install gmsh``).

Quads: a plate with a hole, an L-shape, a gear, three TFI patches (transfinite surfaces with curved
sides: one with sides bowing inwards, one pinched);
hexes: a transfinite box and an extruded plate with a hole. ``perturb`` then displaces 15% of the
interior nodes by up to 0.9 of their local edge length, in random directions (seeded), the way
meshes arrive tangled from generators and mesh morphing.

``python benchmarks/cases.py DIR [--scale small|large]`` writes every perturbed case to DIR as
Gmsh 4.1 files; ``small`` is the test data in ``tests/data/tangled``, and there it also writes
``ogrid_cylinder_hexes.vtu`` (``held_cylinder``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

import meshio
import numpy as np

from meshsmooth_cli.cells import HEXAHEDRON, QUAD, ElementKind
from meshsmooth_cli.smoothing import free_nodes

FRACTION = 0.15
AMPLITUDE = 0.9
# mesh size per scale: "large" gives about 2,000 quads and 5,000-6,000 hexes
SIZES = {"small": {"plate": 0.16, "lshape": 0.2, "gear": 0.17, "tfi": 14, "tfi_concave": 24,
                   "tfi_pinched": 20, "box": 7, "plate3d": 0.2, "layers3d": 3},
         "large": {"plate": 0.0325, "lshape": 0.040, "gear": 0.0466, "tfi": 45, "tfi_concave": 53,
                   "tfi_pinched": 53, "box": 18, "plate3d": 0.055, "layers3d": 8}}


def _start(name: str):
    import gmsh

    if not gmsh.isInitialized():
        gmsh.initialize(["-noenv"])
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.clear()
    gmsh.model.add(name)
    return gmsh


def _quad_options(gmsh, size: float) -> None:
    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
    gmsh.option.setNumber("Mesh.MeshSizeMin", size)
    gmsh.option.setNumber("Mesh.RecombineAll", 1)
    gmsh.option.setNumber("Mesh.Algorithm", 8)
    gmsh.option.setNumber("Mesh.RecombinationAlgorithm", 2)


def _plate_surface(gmsh) -> None:
    occ = gmsh.model.occ
    plate = occ.addRectangle(0, 0, 0, 2, 1)
    hole = occ.addDisk(0.7, 0.5, 0, 0.25, 0.25)
    occ.cut([(2, plate)], [(2, hole)])
    occ.synchronize()


def plate_hole(size: float):
    gmsh = _start("plate_hole")
    _plate_surface(gmsh)
    _quad_options(gmsh, size)
    gmsh.model.mesh.generate(2)
    return gmsh


def _polygon_loop(geo, corners) -> int:
    """A closed curve loop through ``corners`` (x, y) with straight sides."""
    pts = [geo.addPoint(x, y, 0) for x, y in corners]
    return geo.addCurveLoop([geo.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))])


def _mesh_planar(gmsh, loops: list[int], size: float):
    gmsh.model.geo.addPlaneSurface(loops)
    gmsh.model.geo.synchronize()
    _quad_options(gmsh, size)
    gmsh.model.mesh.generate(2)
    return gmsh


def lshape(size: float):
    gmsh = _start("lshape")
    corners = [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]
    return _mesh_planar(gmsh, [_polygon_loop(gmsh.model.geo, corners)], size)


def gear(size: float, teeth: int = 12):
    """A spur-gear-like outline (trapezoidal teeth) with a bore."""
    gmsh = _start("gear")
    geo = gmsh.model.geo
    outline = []
    root, tip = 1.0, 1.25
    for k in range(teeth):
        a = 2 * math.pi * k / teeth
        step = 2 * math.pi / teeth
        for frac, r in ((0.0, root), (0.2, tip), (0.45, tip), (0.65, root)):
            outline.append((r * math.cos(a + frac * step), r * math.sin(a + frac * step)))
    centre = geo.addPoint(0, 0, 0)
    bore = [geo.addPoint(0.4 * math.cos(t), 0.4 * math.sin(t), 0) for t in (0, math.pi / 2, math.pi,
                                                                          3 * math.pi / 2)]
    arcs = [geo.addCircleArc(bore[i], centre, bore[(i + 1) % 4]) for i in range(4)]
    return _mesh_planar(gmsh, [_polygon_loop(geo, outline), geo.addCurveLoop(arcs)], size)


def tfi_patch(n: int):
    """A four-sided patch with curved sides, meshed transfinitely (a TFI grid of n x n nodes)."""
    return _transfinite_patch("tfi_patch", ((0, 0), (2, 0.2), (2.2, 1.6), (-0.1, 1.4)),
                              (((1.0, -0.25),), ((2.3, 0.9),), ((1.1, 1.85),), ((0.25, 0.7),)),
                              (n,) * 4, True)


def tfi_concave(n: int):
    """A transfinite patch of n x 0.7 n quads whose top and left sides bow inwards: the graded
    cells near them are what Laplacian sweeps spoil."""
    across = round(0.7 * n)
    return _transfinite_patch("tfi_concave", ((0, 0), (3, 0.3), (2.6, 2.2), (-0.2, 1.8)),
                              (((1.5, -0.45),), ((3.3, 1.0),), ((1.8, 1.6),), ((0.35, 0.9),)),
                              (n + 1, across + 1, n + 1, across + 1), False)


def tfi_pinched(n: int):
    """A transfinite patch of n x 0.75 n nodes whose bottom and top sides bow towards each other
    (the waist is about a sixth of the ends' height): the quads there are thin and sheared, and a
    max-min ascent stalls on them short of the best mesh (a random patch of the kind that an audit
    found, made reproducible here)."""
    across = round(0.75 * n)
    return _transfinite_patch("tfi_pinched",
                              ((0.144, 0.167), (2.024, 0.237), (1.868, 1.573), (-0.217, 1.528)),
                              (((0.993, 0.748),), ((2.086, 0.899),), ((1.316, 0.955), (0.462, 1.052)),
                               ((0.016, 0.975),)), (n, across, n, across), False)


def _transfinite_patch(name: str, corners, through, nodes, filling: bool):
    """Four spline sides, each from a corner through its points of ``through`` to the next corner,
    meshed transfinitely with ``nodes`` nodes per side and recombined; ``filling``: a surface
    filling, else a plane surface."""
    gmsh = _start(name)
    geo = gmsh.model.geo
    c = [geo.addPoint(*p, 0) for p in corners]
    sides = [geo.addSpline([c[i], *(geo.addPoint(*p, 0) for p in points), c[(i + 1) % 4]])
             for i, points in enumerate(through)]
    loop = [geo.addCurveLoop(sides)]
    surface = geo.addSurfaceFilling(loop) if filling else geo.addPlaneSurface(loop)
    geo.synchronize()
    for side, count in zip(sides, nodes, strict=True):
        gmsh.model.mesh.setTransfiniteCurve(side, count)
    gmsh.model.mesh.setTransfiniteSurface(surface)
    gmsh.model.mesh.setRecombine(2, surface)
    gmsh.model.mesh.generate(2)
    return gmsh


def transfinite_box(n: int):
    gmsh = _start("box")
    gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
    gmsh.model.occ.synchronize()
    for _, curve in gmsh.model.getEntities(1):
        gmsh.model.mesh.setTransfiniteCurve(curve, n)
    for _, surface in gmsh.model.getEntities(2):
        gmsh.model.mesh.setTransfiniteSurface(surface)
        gmsh.model.mesh.setRecombine(2, surface)
    gmsh.model.mesh.setTransfiniteVolume(1)
    gmsh.option.setNumber("Mesh.Recombine3DAll", 1)
    gmsh.model.mesh.generate(3)
    return gmsh


def extruded_plate(size: float, layers: int):
    gmsh = _start("plate3d")
    _plate_surface(gmsh)
    _quad_options(gmsh, size)
    gmsh.model.occ.extrude([(2, 1)], 0, 0, 0.5, numElements=[layers], recombine=True)
    gmsh.model.occ.synchronize()
    gmsh.model.mesh.generate(3)
    return gmsh


def ogrid_cylinder(n: int):
    """A cylinder of radius 1 and height 2 meshed as an O-grid: a centre square of n x n hexes and
    four blocks of n x 0.75 n between it and the circle (graded outwards), all transfinite, in n
    layers. Not one of ``CASES``: its blocks' shared faces are free nodes to meshsmooth but held by
    Gmsh's optimisers (see ``held_cylinder``)."""
    gmsh = _start("ogrid_cylinder")
    geo = gmsh.model.geo
    centre = geo.addPoint(0, 0, 0)
    angles = [math.pi / 4 + k * math.pi / 2 for k in range(4)]
    outer = [geo.addPoint(math.cos(t), math.sin(t), 0) for t in angles]
    inner = [geo.addPoint(0.4 * math.cos(t), 0.4 * math.sin(t), 0) for t in angles]
    arcs = [geo.addCircleArc(outer[k], centre, outer[(k + 1) % 4]) for k in range(4)]
    sides = [geo.addLine(inner[k], inner[(k + 1) % 4]) for k in range(4)]
    spokes = [geo.addLine(inner[k], outer[k]) for k in range(4)]
    surfaces = [geo.addSurfaceFilling([geo.addCurveLoop([-sides[k], spokes[k], arcs[k],
                                                         -spokes[(k + 1) % 4]])])
                for k in range(4)]
    surfaces.append(geo.addSurfaceFilling([geo.addCurveLoop(sides)]))
    geo.synchronize()
    for curve in sides + arcs:
        geo.mesh.setTransfiniteCurve(curve, n + 1)
    for curve in spokes:
        geo.mesh.setTransfiniteCurve(curve, round(0.75 * n) + 1, "Progression", 1.1)
    for surface in surfaces:
        geo.mesh.setTransfiniteSurface(surface)
        geo.mesh.setRecombine(2, surface)
    geo.extrude([(2, s) for s in surfaces], 0, 0, 2.0, [n], recombine=True)
    geo.synchronize()
    gmsh.model.mesh.generate(3)
    return gmsh


def held_cylinder(n: int = 4, seed: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``ogrid_cylinder(n)`` perturbed with the nodes on its blocks' faces held, as Gmsh's
    optimisers hold them: (points, hexes), unused nodes dropped. Its worst valid hexes stay at
    1/sqrt(2), the unperturbed value (``tests/data/tangled/ogrid_cylinder_hexes.vtu``)."""
    gmsh = ogrid_cylinder(n)
    points, elements = mesh_of(gmsh, HEXAHEDRON)
    dimension = np.full(len(points), -1)  # of the entity each node is inside
    for dim, tag in gmsh.model.getEntities():
        tags = gmsh.model.mesh.getNodes(dim, tag, includeBoundary=False)[0].astype(np.int64)
        dimension[tags - 1] = dim
    gmsh.finalize()
    moved = perturb(points, elements, HEXAHEDRON, seed, fixed=dimension < 3)
    used = np.unique(elements)
    renumber = np.full(len(points), -1)
    renumber[used] = np.arange(len(used))
    return moved[used], renumber[elements]


CASES: dict[str, tuple[Callable, str, ElementKind]] = {  # name -> (builder, size key, kind)
    "plate_hole_quads": (plate_hole, "plate", QUAD),
    "lshape_quads": (lshape, "lshape", QUAD),
    "gear_quads": (gear, "gear", QUAD),
    "tfi_patch_quads": (tfi_patch, "tfi", QUAD),
    "tfi_pinched_quads": (tfi_pinched, "tfi_pinched", QUAD),
    "tfi_concave_quads": (tfi_concave, "tfi_concave", QUAD),
    "box_hexes": (transfinite_box, "box", HEXAHEDRON),
    "plate_hole_hexes": (extruded_plate, "plate3d", HEXAHEDRON),
}


def mesh_of(gmsh, kind: ElementKind) -> tuple[np.ndarray, np.ndarray]:
    """All nodes (in gmsh's tag order, tag i+1 at row i) and the elements of ``kind``."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    order = np.argsort(tags)
    points = coords.reshape(-1, 3)[order]
    if not np.array_equal(tags[order], np.arange(1, len(tags) + 1)):
        raise RuntimeError("gmsh node tags are not contiguous")
    gmsh_type = 3 if kind is QUAD else 5
    _, nodes = gmsh.model.mesh.getElementsByType(gmsh_type)
    return points, nodes.reshape(-1, kind.n_nodes).astype(np.int64) - 1


def perturb(points: np.ndarray, elements: np.ndarray, kind: ElementKind, seed: int,
            fraction: float = FRACTION, amplitude: float = AMPLITUDE,
            fixed: np.ndarray | None = None) -> np.ndarray:
    """Displace ``fraction`` of the free nodes by up to ``amplitude`` x their mean edge length,
    uniformly in a random direction (in the plane for quads)."""
    rng = np.random.default_rng(seed)
    constrained = np.zeros(len(points), bool) if fixed is None else fixed
    free = np.flatnonzero(free_nodes(elements, kind, constrained)[0])
    pairs = elements[:, kind.edges].reshape(-1, 2)
    length = np.linalg.norm(points[pairs[:, 1]] - points[pairs[:, 0]], axis=1)
    total = np.bincount(pairs.ravel(), np.repeat(length, 2), minlength=len(points))
    count = np.maximum(np.bincount(pairs.ravel(), minlength=len(points)), 1)
    local = total / count
    chosen = rng.choice(free, size=round(fraction * len(free)), replace=False)
    direction = rng.normal(size=(len(chosen), 3))
    if kind is QUAD:
        direction[:, 2] = 0.0
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    out = points.copy()
    out[chosen] += direction * (amplitude * local[chosen] * rng.uniform(0, 1, len(chosen)))[:, None]
    return out


def make(name: str, scale: str, seed: int = 1):
    """Build case ``name``; returns (gmsh module with the model loaded, perturbed points, elements,
    kind). The model's nodes are still the unperturbed ones."""
    builder, key, kind = CASES[name]
    size = SIZES[scale][key]
    gmsh = builder(size, SIZES[scale]["layers3d"]) if key == "plate3d" else builder(size)
    points, elements = mesh_of(gmsh, kind)
    return gmsh, perturb(points, elements, kind, seed), elements, kind


def write(path: Path, points: np.ndarray, elements: np.ndarray, kind: ElementKind) -> None:
    tags = np.ones(len(elements), dtype=int)  # one physical group and entity, as Gmsh writes
    mesh = meshio.Mesh(points, [(kind.name, elements)],
                       cell_data={"gmsh:physical": [tags], "gmsh:geometrical": [tags]})
    meshio.write(path, mesh, file_format="gmsh", binary=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path)
    parser.add_argument("--scale", choices=sorted(SIZES), default="small")
    args = parser.parse_args()
    args.directory.mkdir(parents=True, exist_ok=True)
    for name in CASES:
        _, points, elements, kind = make(name, args.scale)
        used = np.unique(elements)  # drop the nodes of other entities' elements only
        renumber = np.full(len(points), -1)
        renumber[used] = np.arange(len(used))
        write(args.directory / f"{name}.msh", points[used], renumber[elements], kind)
        print(f"{name}: {len(elements)} {kind.name}")
    if args.scale == "small":
        points, hexes = held_cylinder()
        meshio.write(args.directory / "ogrid_cylinder_hexes.vtu",
                     meshio.Mesh(points, [("hexahedron", hexes)]))
        print(f"ogrid_cylinder_hexes: {len(hexes)} hexahedron")


if __name__ == "__main__":
    main()
