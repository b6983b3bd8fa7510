"""A tangled copy of any mesh file: its free nodes displaced as ``cases.perturb`` does.

    python benchmarks/perturb.py IN OUT [--fraction 0.15] [--amplitude 0.9] [--seed 3]
                                 [--make quad:200k]

``fraction`` of the free nodes (those ``meshsmooth smooth`` may move) go up to ``amplitude`` x their
mean edge length in a random direction (in the plane for quads); the file is written back through
meshsmooth's writer, so a Gmsh file keeps everything but the coordinates. The README's figures for
``auto`` on large tangled meshes come from such copies of ``bench.py``'s Gmsh meshes: ``--make
KIND:SIZE`` first writes that mesh (``bench.gmsh_mesh``, e.g. ``quad:200k``, ``hex:100k``) to IN.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench import SIZES, gmsh_mesh
from cases import AMPLITUDE, FRACTION, perturb

from meshsmooth_cli import meshfile
from meshsmooth_cli.commands.smooth import output_format


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("input")
    parser.add_argument("output")
    parser.add_argument("--fraction", type=float, default=FRACTION)
    parser.add_argument("--amplitude", type=float, default=AMPLITUDE)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--make", metavar="KIND:SIZE", help="write bench.py's Gmsh mesh to IN first")
    args = parser.parse_args()
    if args.make:
        kind, size = args.make.split(":")
        gmsh_mesh(kind, SIZES[size], Path(args.input))
    em = meshfile.load(args.input)
    points = perturb(em.points, em.elements, em.kind, args.seed, args.fraction, args.amplitude,
                     fixed=em.constrained)
    target, binary = output_format(em, args.output, None)
    meshfile.write(args.output, meshfile.with_points(em.source, points), target, binary)


if __name__ == "__main__":
    main()
