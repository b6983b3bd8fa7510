"""Per-cell arrays added to a mesh for viewers (``--fields``), and the formats that can hold them."""

from __future__ import annotations

import os
from pathlib import Path

import meshio
import numpy as np

from .errors import ADDED_KEY, MeshFileError
from .formats import for_output, from_extension

# meshio formats that store per-cell arrays (the others drop them without a word)
CELL_DATA_FORMATS = {"vtu", "vtk", "gmsh", "gmsh22", "xdmf"}


def check_cell_data_format(path: str | os.PathLike, file_format: str | None = None) -> str:
    """The format ``path`` is written in; fails if it cannot hold per-cell arrays."""
    path = Path(path)
    if file_format is None and from_extension(path, writing=True) is None:  # (no --out-format hint)
        raise MeshFileError(f"{path}: unknown output format '{path.suffix or path.name}'; "
                            "per-cell fields are written to .vtu, .vtk or .msh")
    file_format = for_output(path, file_format)
    if file_format not in CELL_DATA_FORMATS:
        raise MeshFileError(f"{path}: the {file_format} format cannot store per-cell fields; "
                            "write .vtu, .vtk or .msh")
    return file_format


def with_cell_data(mesh: meshio.Mesh, cell_type: str, fields: dict[str, np.ndarray],
                   fill: float = np.nan) -> meshio.Mesh:
    """A new meshio mesh with one cell array per field: the values, in file order, on the blocks
    of ``cell_type``, ``fill`` on every other block. Arrays of the same name are replaced."""
    from . import with_points

    sizes = [len(b.data) if b.type == cell_type else 0 for b in mesh.cells]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    out = with_points(mesh, np.asarray(mesh.points))
    for name, values in fields.items():
        out.cell_data[name] = [
            values[offsets[i] : offsets[i + 1]] if b.type == cell_type
            else np.full(len(b.data), fill) for i, b in enumerate(mesh.cells)]
    out.info[ADDED_KEY] = sorted(set(out.info.get(ADDED_KEY, [])) | set(fields))
    return out
