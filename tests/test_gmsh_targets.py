"""Issue 4's targets on small Gmsh cases: auto leaves 0 inverted elements and a minimum scaled
Jacobian at least that of Gmsh's own optimisers on the same perturbed mesh."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

gmsh = pytest.importorskip("gmsh")  # in the test extra; only a bare install lacks it

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from cases import CASES, make  # noqa: E402
from gmsh_compare import gmsh_optimise, measure, seed_list  # noqa: E402

from meshsmooth_cli import quality  # noqa: E402
from meshsmooth_cli.cells import QUAD  # noqa: E402
from meshsmooth_cli.smoothing import smooth_mesh  # noqa: E402


@pytest.mark.parametrize("name", list(CASES))
def test_auto_beats_gmsh_optimisers(name):
    model, points, elements, kind = make(name, "small", seed=7)
    try:
        orientation = quality.quad_orientation(points, elements) if kind is QUAD else None
        # UntangleMeshGeometry takes minutes on hexes and leaves them worse (see README)
        methods = ["UntangleMeshGeometry", "Relocate2D"] if kind is QUAD else ["Relocate3D"]
        theirs = [measure(gmsh_optimise(model, points, m)[0], elements, kind, orientation)
                  for m in methods]
    finally:
        model.clear()
    used = np.zeros(len(points), bool)
    used[elements.ravel()] = True
    ours = measure(smooth_mesh(points, elements, kind, ~used).points, elements, kind, orientation)
    assert ours["inverted"] == 0
    assert ours["min"] >= max((t["min"] for t in theirs if t["inverted"] == 0), default=-1.0) - 1e-12


def test_seed_list_reads_commas_and_refuses_what_is_no_seed():
    assert seed_list("3") == [3]
    assert seed_list("2,5,0") == [2, 5, 0]
    for text in ("", "x", "1,,2", "-1", "1.5"):
        with pytest.raises(ValueError):
            seed_list(text)
