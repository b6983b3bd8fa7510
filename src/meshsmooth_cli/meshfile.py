"""Reading and writing mesh files through meshio, and finding the elements to smooth.

This is the only module that touches files. meshio's own failures (it calls ``sys.exit`` on some
read errors and prints warnings to stderr itself) are caught here and turned into ``MeshFileError``
with a one-line message; its warnings are collected and handed back instead of printed.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import meshio
import numpy as np

from .cells import HEXAHEDRON, QUAD, ElementKind

SECOND_ORDER = {"quad8": "quad", "quad9": "quad", "hexahedron20": "hexahedron",
                "hexahedron24": "hexahedron", "hexahedron27": "hexahedron"}


class MeshFileError(Exception):
    """A mesh file cannot be read, has nothing to smooth, or cannot be written."""


@dataclass
class ElementMesh:
    """The elements meshsmooth works on, taken out of a meshio mesh.

    ``elements`` concatenates every cell block of ``kind`` in file order; ``constrained`` marks the
    nodes that other cell types use (lines, triangles, boundary quads of a hex mesh, prisms ...),
    which are held fixed.
    """

    source: meshio.Mesh
    points: np.ndarray  # (n, 3) float64
    kind: ElementKind
    elements: np.ndarray  # (m, kind.n_nodes) int64
    constrained: np.ndarray  # (n,) bool
    warnings: list[str] = field(default_factory=list)


def read(path: str | os.PathLike, file_format: str | None = None) -> tuple[meshio.Mesh, list[str]]:
    """Read any file meshio reads; the second value holds meshio's warnings."""
    path = Path(path)
    if not path.exists():
        raise MeshFileError(f"{path}: no such file")
    if not path.is_file():
        raise MeshFileError(f"{path}: not a regular file")
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured), contextlib.redirect_stdout(captured):
            mesh = meshio.read(path, file_format=file_format)
    except SystemExit:  # meshio exits by itself on unknown formats
        message = _last_line(captured.getvalue()) or "unknown or unsupported file format"
        raise MeshFileError(f"{path}: cannot read: {message}") from None
    except Exception as exc:  # any parser failure of meshio is a failure to read the file
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise MeshFileError(f"{path}: cannot read: {reason}") from None
    return mesh, _warning_lines(captured.getvalue())


def load(path: str | os.PathLike, file_format: str | None = None) -> ElementMesh:
    """``read`` then ``extract``; when the mesh is unusable, meshio's warnings (a truncated file,
    say) join the error message as the hint."""
    mesh, warnings = read(path, file_format)
    try:
        element_mesh = extract(mesh, str(path))
    except MeshFileError as exc:
        hint = f" (meshio: {'; '.join(warnings)})" if warnings else ""
        raise MeshFileError(f"{exc}{hint}") from None
    element_mesh.warnings = warnings
    return element_mesh


def extract(mesh: meshio.Mesh, name: str = "input") -> ElementMesh:
    """Find the hexes (or, without hexes, the quads) and check what they index."""
    points = np.asarray(mesh.points, dtype=np.float64)
    if points.size == 0:
        raise MeshFileError(f"{name}: the file holds no nodes (empty or truncated?)")
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise MeshFileError(f"{name}: points must have 2 or 3 coordinates")
    if not np.all(np.isfinite(points)):
        raise MeshFileError(f"{name}: coordinates contain NaN or infinity")
    points3 = np.zeros((len(points), 3))
    points3[:, : points.shape[1]] = points
    kind = _element_kind(mesh, name)
    blocks = [np.asarray(b.data, dtype=np.int64) for b in mesh.cells if b.type == kind.name]
    elements = np.concatenate(blocks) if blocks else np.empty((0, kind.n_nodes), np.int64)
    constrained = np.zeros(len(points3), dtype=bool)
    for block in mesh.cells:
        data = np.asarray(block.data, dtype=np.int64)
        _check_indices(data, len(points3), block.type, name)
        if block.type != kind.name:
            constrained[data.ravel()] = True
    return ElementMesh(mesh, points3, kind, elements, constrained)


def _element_kind(mesh: meshio.Mesh, name: str) -> ElementKind:
    types = [b.type for b in mesh.cells if len(b.data)]
    for kind in (HEXAHEDRON, QUAD):
        if kind.name in types:
            return kind
    higher = sorted({t for t in types if t in SECOND_ORDER})
    if higher:
        raise MeshFileError(
            f"{name}: second-order elements ({', '.join(higher)}) are not supported; "
            "convert the mesh to linear quads or hexes first"
        )
    found = ", ".join(sorted(set(types))) or "no cells at all"
    raise MeshFileError(f"{name}: no quadrilateral or hexahedral elements (found: {found})")


def _check_indices(data: np.ndarray, n_points: int, cell_type: str, name: str) -> None:
    if data.size and (data.min() < 0 or data.max() >= n_points):
        raise MeshFileError(
            f"{name}: {cell_type} cells refer to nodes outside 0..{n_points - 1}"
        )


def with_points(mesh: meshio.Mesh, points: np.ndarray) -> meshio.Mesh:
    """A new meshio mesh: ``points`` (in the source's coordinate count), everything else shared."""
    dim = np.asarray(mesh.points).shape[1]
    return meshio.Mesh(
        points[:, :dim].astype(np.asarray(mesh.points).dtype, copy=False),
        [meshio.CellBlock(b.type, b.data, getattr(b, "tags", None)) for b in mesh.cells],
        point_data=dict(mesh.point_data),
        cell_data={k: list(v) for k, v in mesh.cell_data.items()},
        field_data=dict(mesh.field_data),
        point_sets=dict(mesh.point_sets),
        cell_sets={k: list(v) for k, v in mesh.cell_sets.items()},
        gmsh_periodic=getattr(mesh, "gmsh_periodic", None),
        info=getattr(mesh, "info", None),
    )


# meshio formats that store per-cell arrays (the others drop them without a word)
CELL_DATA_FORMATS = {"vtu", "vtk", "gmsh", "gmsh22", "xdmf"}


def check_cell_data_format(path: str | os.PathLike, file_format: str | None = None) -> str:
    """The meshio format of ``path``; fails if it cannot hold per-cell arrays."""
    path = Path(path)
    file_format = file_format or _format_from_extension(path)
    if file_format not in CELL_DATA_FORMATS:
        raise MeshFileError(f"{path}: the {file_format} format cannot store per-cell fields; "
                            "write .vtu, .vtk or .msh")
    return file_format


def with_cell_data(mesh: meshio.Mesh, cell_type: str, fields: dict[str, np.ndarray],
                   fill: float = np.nan) -> meshio.Mesh:
    """A new meshio mesh with one cell array per field: the values, in file order, on the blocks
    of ``cell_type``, ``fill`` on every other block. Arrays of the same name are replaced."""
    sizes = [len(b.data) if b.type == cell_type else 0 for b in mesh.cells]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    out = with_points(mesh, np.asarray(mesh.points))
    for name, values in fields.items():
        out.cell_data[name] = [
            values[offsets[i] : offsets[i + 1]] if b.type == cell_type
            else np.full(len(b.data), fill) for i, b in enumerate(mesh.cells)]
    return out


def gmsh_version(path: str | os.PathLike) -> tuple[str, bool] | None:
    """The (meshio format, binary) of a Gmsh file, read from its ``$MeshFormat`` header."""
    try:
        with open(path, "rb") as f:
            head = f.read(256).lstrip(b"\xef\xbb\xbf").split(b"\n")
    except OSError:
        return None
    if len(head) < 2 or not head[0].strip().startswith(b"$MeshFormat"):
        return None
    fields = head[1].split()
    if len(fields) < 2:
        return None
    version = "gmsh22" if fields[0].startswith(b"2") else "gmsh"
    return version, fields[1] == b"1"


def write(
    path: str | os.PathLike,
    mesh: meshio.Mesh,
    file_format: str | None = None,
    binary: bool | None = None,
) -> list[str]:
    """Write atomically: into a temporary file beside ``path``, renamed into place when complete.

    Returns meshio's warnings. Nothing is left behind on failure.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    file_format = file_format or _format_from_extension(path)
    kwargs = {} if binary is None or not file_format.startswith("gmsh") else {"binary": binary}
    captured = io.StringIO()
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise MeshFileError(f"{path}: cannot write: {exc.strerror or exc}") from None
    os.close(fd)
    try:
        with contextlib.redirect_stderr(captured), contextlib.redirect_stdout(captured):
            meshio.write(tmp, mesh, file_format=file_format, **kwargs)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except SystemExit:
        _remove(tmp)
        raise MeshFileError(f"{path}: cannot write: {_last_line(captured.getvalue())}") from None
    except Exception as exc:
        _remove(tmp)
        raise MeshFileError(f"{path}: cannot write: {exc}") from None
    return _warning_lines(captured.getvalue())


def _format_from_extension(path: Path) -> str:
    suffixes = "".join(path.suffixes[-2:]).lower()
    ext = path.suffix.lower()
    table = meshio._helpers.extension_to_filetypes  # the mapping meshio itself uses
    for key in (suffixes, ext):
        if key in table:
            return table[key][0]
    raise MeshFileError(f"{path}: unknown output format '{ext or path.name}'")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _remove(path: str) -> None:
    with contextlib.suppress(OSError):
        os.remove(path)


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else ""


def _warning_lines(text: str) -> list[str]:
    lines = (line.strip() for line in text.splitlines())
    return [line.removeprefix("Warning:").strip() for line in lines if line]



