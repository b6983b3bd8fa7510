"""The only package that touches files: reading (``reading``), checking (``validation``) and
atomically writing (``writing``) meshes, with one module per format where meshio needs help
(``abaqus``, ``gmsh``, ``vtk``). The rest of meshsmooth uses the names below.
"""

from __future__ import annotations

import os

import meshio
import numpy as np

from .errors import PINNED_KEY, SOURCE_KEY, MeshFileError, Source, source_of
from .fields import CELL_DATA_FORMATS, check_cell_data_format, with_cell_data
from .formats import names as format_names
from .reading import read
from .validation import SECOND_ORDER, ElementMesh, extract, mirrored_warning
from .writing import check_output, write, write_atomically, written_directly

__all__ = [
    "CELL_DATA_FORMATS", "PINNED_KEY", "SECOND_ORDER", "SOURCE_KEY", "ElementMesh", "MeshFileError", "Source",
    "check_cell_data_format", "check_output", "extract", "format_names", "gmsh_version", "load",
    "mirrored_warning", "node_ids", "point_dtype", "read", "source_of", "with_cell_data",
    "with_points", "write", "write_atomically", "written_directly",
]


def load(path: str | os.PathLike, file_format: str | None = None) -> ElementMesh:
    """``read`` then ``extract``; when the mesh is unusable, meshio's warnings (a truncated file,
    say) join the error message as the hint."""
    mesh, warnings = read(path, file_format)
    try:
        element_mesh = extract(mesh, str(path))
    except MeshFileError as exc:
        hint = f" (meshio: {'; '.join(warnings)})" if warnings else ""
        raise MeshFileError(f"{exc}{hint}") from None
    element_mesh.warnings = warnings + element_mesh.warnings
    return element_mesh


def point_dtype(mesh: meshio.Mesh) -> np.dtype:
    """The float type a mesh's coordinates are written in: the file's own (VTK may hold Float32),
    float64 where it held integers (smoothed coordinates would be truncated)."""
    dtype = np.asarray(mesh.points).dtype
    return dtype if np.issubdtype(dtype, np.floating) else np.dtype(np.float64)


def with_points(mesh: meshio.Mesh, points: np.ndarray, dtype: np.dtype | None = None) -> meshio.Mesh:
    """A new meshio mesh: ``points`` (in the source's coordinate count, as ``dtype``, by default
    ``point_dtype``), everything else shared."""
    dim = np.asarray(mesh.points).shape[1]
    return meshio.Mesh(
        points[:, :dim].astype(point_dtype(mesh) if dtype is None else dtype, copy=False),
        [meshio.CellBlock(b.type, b.data, getattr(b, "tags", None)) for b in mesh.cells],
        point_data=dict(mesh.point_data),
        cell_data={k: list(v) for k, v in mesh.cell_data.items()},
        field_data=dict(mesh.field_data),
        point_sets=dict(mesh.point_sets),
        cell_sets={k: list(v) for k, v in mesh.cell_sets.items()},
        gmsh_periodic=getattr(mesh, "gmsh_periodic", None),
        info=dict(getattr(mesh, "info", None) or {}),
    )


def gmsh_version(path: str | os.PathLike) -> tuple[str, bool] | None:
    """The (meshio format, binary) of a Gmsh file, read from its ``$MeshFormat`` header."""
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16).removeprefix(b"\xef\xbb\xbf").replace(b"\r\n", b"\n")
        from .gmsh import header

        return header(head)
    except (OSError, MeshFileError):
        return None


def node_ids(mesh: meshio.Mesh) -> np.ndarray | None:
    """The file's own number of every point (Gmsh node tags, Abaqus node numbers), or None
    for formats whose nodes are just their 0-based order (VTK)."""
    source = source_of(mesh)
    if source is None:
        return None
    if source.node_ids is not None:
        return np.asarray(source.node_ids)
    if source.file_format in ("gmsh", "gmsh22") and source.data:
        from .gmsh_rewrite import Unmappable, node_tags

        try:
            tags = node_tags(source.data)
        except Unmappable:
            return None
        return tags if len(tags) == len(mesh.points) else None
    return None
