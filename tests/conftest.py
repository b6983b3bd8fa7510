"""Shared fixtures: small meshes built in memory and a runner for the CLI's ``main``."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np
import pytest

from meshsmooth_cli import grids, meshfile
from meshsmooth_cli.cli import main

SAMPLES = Path(__file__).resolve().parent.parent / "sample_meshes"


@pytest.fixture
def run(capsys):
    """Call the CLI in-process: returns (exit code, stdout, stderr)."""

    def _run(*argv: str) -> tuple[int, str, str]:
        code = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return code, out, err

    return _run


def perturbed_grid(nx: int = 9, ny: int = 7, amount: float = 0.3, seed: int = 0):
    """A unit-spaced quad grid with its interior nodes moved by up to ``amount``."""
    points, quads = grids.rectangle(nx, ny, (nx - 1.0, ny - 1.0))
    rng = np.random.default_rng(seed)
    i, j = np.arange(nx * ny) % nx, np.arange(nx * ny) // nx
    interior = (i > 0) & (i < nx - 1) & (j > 0) & (j < ny - 1)
    points[interior, :2] += rng.uniform(-amount, amount, (int(interior.sum()), 2))
    return points, quads


def perturbed_box(n: int = 5, amount: float = 0.2, seed: int = 0):
    points, hexes = grids.box(n, n, n, (n - 1.0, n - 1.0, n - 1.0))
    rng = np.random.default_rng(seed)
    interior = np.all((points > 0) & (points < n - 1), axis=1)
    points[interior] += rng.uniform(-amount, amount, (int(interior.sum()), 3))
    return points, hexes


@pytest.fixture
def quad_file(tmp_path) -> Path:
    points, quads = perturbed_grid()
    path = tmp_path / "grid.vtu"
    meshio.write(path, meshio.Mesh(points, [("quad", quads)]))
    return path


@pytest.fixture(params=["numpy", "compiled"])
def sweep_kernel(request, monkeypatch):
    """Run a test with the numpy colour sweep and setup and again with the compiled (numba) ones,
    whatever the mesh size."""
    from meshsmooth_cli import preload

    monkeypatch.setattr(preload, "COMPILED_MIN_FREE", 0 if request.param == "compiled" else 10**18)
    monkeypatch.setattr(preload, "COMPILED_SETUP_MIN", 0 if request.param == "compiled" else 10**18)
    return request.param


def sample_elements(name: str) -> np.ndarray:
    """The element coordinates of a sample mesh, (n, nodes, 3)."""
    em = meshfile.load(SAMPLES / name)
    return em.points[em.elements]


def with_degenerate(xyz: np.ndarray, seed: int) -> np.ndarray:
    """The mesh's elements, perturbed copies, copies with two nodes merged (collapsed quads,
    zero-length edges, collapsed hexes) or flattened, and copies shrunk to 1e-8 .. 1e-20."""
    rng = np.random.default_rng(seed)
    scale = np.linalg.norm(xyz[:, 1] - xyz[:, 0], axis=1).mean()
    perturbed = xyz + rng.normal(scale=0.3 * scale, size=xyz.shape) * (xyz.std(axis=(0, 1)) > 0)
    merged = xyz[rng.choice(len(xyz), 200)].copy()
    n = xyz.shape[1]
    for element in merged:
        i, j = rng.choice(n, 2, replace=False)
        element[j] = element[i]
    collapsed = xyz[:50].copy()
    if n == 4:
        collapsed[:, 3] = collapsed[:, 2]  # Verdict's collapsed quad: the triangle metrics
    else:
        collapsed[:, 4:] = collapsed[:, :4]  # a flat hex
    tiny = [xyz[:20] * s for s in (1e-8, 3e-8, 1e-15, 1e-20)]  # Verdict's absolute thresholds
    return np.concatenate([xyz, perturbed, merged, collapsed, *tiny])
