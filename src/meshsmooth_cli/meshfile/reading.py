"""Reading a mesh file: the format, the bytes made safe for meshio, meshio's failures caught.

meshio calls ``sys.exit`` on some read errors and prints to stdout/stderr itself: both are caught
here and become ``MeshFileError`` with one line. Byte-order marks and CR line endings of text
files are removed before meshio sees them (a BOM breaks its ``.msh`` and ``.vtk`` readers).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

import meshio
import numpy as np

from . import abaqus, formats, gmsh, gmsh_rewrite, vtk
from .errors import PINNED_KEY, SOURCE_KEY, MeshFileError, Source
from .scratch import scratch_directory, temporary_place

BOM = b"\xef\xbb\xbf"


def read(path: str | os.PathLike, file_format: str | None = None) -> tuple[meshio.Mesh, list[str]]:
    """Read a mesh file; the second value holds warnings (meshio's and meshsmooth's). Every
    failure is a ``MeshFileError`` whose line starts with the file's name."""
    path = Path(path)
    try:
        return _read(path, file_format)
    except vtk.Truncated as exc:
        raise MeshFileError(f"{path}: cannot read: {exc}") from None
    except MeshFileError as exc:  # some checks of the format's pieces know no file name
        if str(exc).startswith(f"{path}:"):
            raise
        raise MeshFileError(f"{path}: {exc}") from None


def _read(path: Path, file_format: str | None) -> tuple[meshio.Mesh, list[str]]:
    data = _bytes(path)
    warnings: list[str] = []
    fmt = _format(path, data, file_format, warnings)
    data = _clean(data, fmt)
    if fmt == "vtu":
        if vtk.pieces_differ(data):
            raise MeshFileError(f"{path}: cannot read: its pieces hold different point data "
                                "arrays (merge them into one piece first)")
        data, left_out = vtk.without_unreadable_arrays(data)
        warnings += [_not_read(kind, names) for kind, names in left_out.items()]
    if fmt == "abaqus":
        return abaqus.read(data, str(path)), warnings
    mesh, meshio_warnings = _meshio_read(path, _for_meshio(data, fmt), fmt)
    if fmt in ("vtk", "vtu"):
        unknown = sorted({m.group(1) for w in meshio_warnings if (m := UNKNOWN_CELLS.match(w))})
        if unknown:  # meshio drops them: lost from the output, and their nodes free to move
            raise MeshFileError(f"{path}: holds cells of VTK type {', '.join(unknown)}, which "
                                "meshio cannot read (they would be lost, and their nodes moved)")
        mesh.cells, renamed = vtk.as_quads_and_hexes(vtk.swap_wedges(mesh.cells))
        if renamed.get("polygon"):
            warnings.append(f"{renamed['polygon']} four-node polygon(s) read as quads (and "
                            "written as quads)")
        if renamed.get("pixel", 0) + renamed.get("voxel", 0):
            warnings.append(f"{renamed.get('pixel', 0) + renamed.get('voxel', 0)} VTK pixel or "
                            "voxel cell(s) read as quads or hexahedra (and written as such)")
    source = Source(fmt, _is_binary(data, fmt))
    # meshio's line for msh 2.2 partition tags (which only output of the same version keeps, and
    # the writer's warning names): it came on every run, also where the tags were kept
    source.extra_tags = EXTRA_TAGS in meshio_warnings
    meshio_warnings = [w for w in meshio_warnings if w != EXTRA_TAGS]
    if fmt == "gmsh":  # kept so that Gmsh to Gmsh changes only the coordinates (gmsh_rewrite)
        source.file_format = gmsh.header(data)[0]
        # the points themselves, not a copy: nothing writes to a mesh's points (smoothers return
        # new arrays), and read-only arrays would make numba compile its kernels once more
        mesh.points = np.ascontiguousarray(mesh.points, dtype=np.float64)  # msh 2.2 text: a view
        source.data, source.nodes = data, mesh.points
        source.notes += gmsh.shared_names(data)
    mesh.info = {SOURCE_KEY: source}
    if fmt == "gmsh" and getattr(mesh, "gmsh_periodic", None):
        # held fixed: moving one side of a periodic pair would break the copy
        mesh.info[PINNED_KEY] = gmsh.periodic_nodes(mesh.gmsh_periodic, data, len(mesh.points))
    return mesh, warnings + meshio_warnings


EXTRA_TAGS = "The file contains tag data that couldn't be processed."  # meshio's words
UNKNOWN_CELLS = re.compile(r"File contains cells that meshio cannot handle \(type (\d+)\)")


def _bytes(path: Path) -> bytes:
    if not path.exists():
        raise MeshFileError(f"{path}: no such file")
    if not path.is_file():
        raise MeshFileError(f"{path}: not a regular file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not data or data.isspace():  # isspace stops at the first other byte; strip copies
        raise MeshFileError(f"{path}: the file is empty")
    return data


def _format(path: Path, data: bytes, override: str | None, warnings: list[str]) -> str:
    """--format wins; else the content of the four formats that show theirs; else the extension."""
    if override:
        return _readable(path, formats.normalise(override))
    by_name, by_content = formats.from_extension(path), formats.sniff(data[:512])
    if by_name == "ansys" and by_content == "gmsh":  # .msh is both; the content decides
        by_name = "gmsh"
    if by_content and by_name and by_content != by_name:
        said = "gmsh" if path.suffix.lower() == ".msh" else by_name  # .msh is ANSYS's too
        warnings.append(f"{path.name} holds {by_content} data, not {said} as its extension "
                        f"says; reading it as {by_content}")
    fmt = by_content or by_name
    if fmt == "ansys" and not data.lstrip()[:1] == b"(":  # ANSYS (Fluent) files open with "("
        raise MeshFileError(f"{path}: cannot read: neither a Gmsh file (no $MeshFormat at its "
                            "start) nor an ANSYS one")
    if fmt is None:
        raise MeshFileError(f"{path}: unknown format (extension '{path.suffix}'); "
                            "name it .msh/.vtk/.vtu/.inp or pass --format")
    return _readable(path, fmt)


def _readable(path: Path, fmt: str) -> str:
    """The reader of ``fmt``: a version only meshio's writers tell apart is read as its format,
    and a format meshio only writes (svg) is refused (meshio's error named the temporary copy)."""
    fmt = WRITER_VERSIONS.get(fmt, fmt)
    if fmt not in meshio._helpers.reader_map:
        raise MeshFileError(f"{path}: cannot read {fmt} files (meshio only writes them)")
    return fmt


WRITER_VERSIONS = {"gmsh22": "gmsh", "vtk42": "vtk", "vtk51": "vtk"}


def _is_binary(data: bytes, fmt: str) -> bool:
    if fmt == "gmsh":
        return gmsh.header(data)[1]
    if fmt == "vtk":
        lines = data[:512].split(b"\n")
        return len(lines) > 2 and lines[2].strip().upper() == b"BINARY"
    return fmt == "vtu"


def _clean(data: bytes, fmt: str) -> bytes:
    data = data.removeprefix(BOM)
    if fmt == "gmsh":
        data = data.replace(b"\r\n", b"\n") if not _is_binary(data, fmt) else _crlf_header(data)
    elif fmt == "vtu":
        data = vtk.raw_to_inline(vtk.unpad_offsets(data))
    elif fmt == "vtk" and _is_binary(data.replace(b"\r", b""), fmt):
        # Gmsh ends binary legacy files right after the last array; meshio wants a newline there
        data = data if data.endswith(b"\n") else data + b"\n"
    elif fmt in ("abaqus", "vtk"):
        data = data.replace(b"\r\n", b"\n")
    return data


def _for_meshio(data: bytes, fmt: str) -> bytes:
    """What meshio cannot parse itself, rewritten for it (the source keeps the original)."""
    if fmt != "gmsh" or gmsh.header(data)[0] != "gmsh22":  # $ParametricNodes is msh 2.2's
        return data
    if gmsh.is_parametric_22_binary(data):
        raise MeshFileError("binary msh 2.2 with $ParametricNodes is not supported; "
                            "save it without Mesh.SaveParametric")
    return gmsh.parametric_22_to_plain(data)


def _crlf_header(data: bytes) -> bytes:
    """A binary msh file's header with Unix line ends (its data as it is): copied only if it has
    CR LF ones (three copies of a 15 MB file took 19 ms)."""
    end = data.find(b"$EndMeshFormat")
    if end < 0 or b"\r\n" not in data[:end]:
        return data
    return data[:end].replace(b"\r\n", b"\n") + data[end:]


def _no_cells(data: bytes, fmt: str) -> bool:
    """Whether a VTK file declares no cells (points only): every piece of a .vtu has
    NumberOfCells 0, a legacy file has no CELL_TYPES (or CELL_TYPES 0)."""
    if fmt == "vtu":
        counts = re.findall(rb'NumberOfCells="\s*(\d+)', data)
        return bool(counts) and not any(int(c) for c in counts)
    if fmt == "vtk" and b"UNSTRUCTURED_GRID" in data[:1024]:  # other datasets type no cells
        found = re.search(rb"^CELL_TYPES\s+(\d+)", data, re.MULTILINE)
        return found is None or int(found.group(1)) == 0
    return False


def _meshio_read(path: Path, data: bytes, fmt: str) -> tuple[meshio.Mesh, list[str]]:
    """meshio's reader on a copy of the (cleaned) bytes in a temporary directory; a copy that
    cannot be made (TMPDIR full, missing, read-only) is a file that cannot be read, exit 2."""
    try:
        with scratch_directory() as tmp:
            clean = Path(tmp) / f"input{_suffix(fmt, path)}"
            clean.write_bytes(data)
            return _read_copy(path, clean, data, fmt)
    except OSError as exc:
        raise MeshFileError(f"{path}: cannot read: its temporary copy in {temporary_place()} "
                            f"failed: {exc.strerror or exc}") from None


def _own_bug(exc: BaseException) -> bool:
    """A NameError, or an import of meshsmooth's own that failed (a bug or a broken install):
    not a file meshio cannot read. A package a reader needs (netCDF4) is the user's to install."""
    if isinstance(exc, ImportError):  # of meshsmooth's modules only (a reader's own: exit 2)
        return (exc.name or "").split(".")[0] == __package__.split(".")[0]
    return isinstance(exc, NameError)


def _read_copy(path: Path, clean: Path, data: bytes, fmt: str) -> tuple[meshio.Mesh, list[str]]:
    """meshio's reader on ``clean``, every failure of it one ``MeshFileError`` line."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured), contextlib.redirect_stdout(captured), \
                vtk.reading_fixes() as left, gmsh.reading_fixes():
            mesh = meshio.read(clean, file_format=fmt)
    except (SystemExit, Exception) as exc:  # meshio exits by itself on some errors
        if _own_bug(exc):  # not the file: exit 3
            raise
        if _no_cells(data, fmt):  # meshio fails on points-only files, each in its own words
            raise MeshFileError(f"{path}: no quadrilateral or hexahedral elements (found: no "
                                "cells at all)") from None
        if fmt == "gmsh" and gmsh.is_msh40(data):  # what Gmsh 4.15 writes as 4.0 fails
            raise MeshFileError(f"{path}: cannot read msh 4.0 (meshio's reader failed: "
                                f"{_reason(exc, data, fmt, path, clean)}); save the mesh as msh 4.1 or 2.2 "
                                "(Mesh.MshFileVersion)") from None
        if fmt == "gmsh" and gmsh_rewrite.nodes_twice(data):  # msh 2.2: "'ndarray' has no 'append'"
            raise MeshFileError(f"{path}: cannot read: the file holds its nodes twice (a mesh "
                                "saved again with each appended view?); save the views without "
                                "the mesh (PostProcessing.SaveMesh=0)") from None
        if isinstance(exc, KeyError) and exc.args == ("empty",) and fmt in ("vtk", "vtu"):
            raise MeshFileError(f"{path}: holds VTK empty cells (type 0), which meshio cannot "
                                "read") from None
        if isinstance(exc, SystemExit):
            said = _last_line(captured.getvalue()).replace(str(clean), path.name)
            raise MeshFileError(f"{path}: cannot read as {fmt}: {said or 'not a valid file'}") from None
        if isinstance(exc, MeshFileError):
            raise MeshFileError(f"{path}: cannot read: {exc}") from None
        # any parser failure of meshio is a failure to read the file
        raise MeshFileError(f"{path}: cannot read as {fmt}: {_reason(exc, data, fmt, path, clean)}") from None
    return mesh, _left_out(left) + _warning_lines(captured.getvalue())


def _left_out(left: vtk.Left) -> list[str]:
    """A warning line for each kind of legacy VTK content the read left out."""
    tables = (f"lookup table(s) {', '.join(left.lookup_tables)} not read (a colour map, not "
              "data); the output does not have them")
    return ([_not_read("string", left.strings)] if left.strings else []) + \
        ([tables] if left.lookup_tables else [])


def _not_read(kind: str, names: list[str]) -> str:
    why = "meshio reads numbers only" if kind == "string" else "meshio's .vtu reader has no bit type"
    return f"{kind} array(s) {', '.join(names)} not read ({why}); the output does not have them"


def _reason(exc: Exception, data: bytes, fmt: str, path: Path, clean: Path) -> str:
    """meshio's failure in words for ``path`` (``clean``: the temporary copy it read)."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    text = text.replace(str(clean), path.name)
    if "vtkLZ4DataCompressor" in text or (fmt == "vtu" and b"vtkLZ4DataCompressor" in data[:4096]):
        return ("LZ4-compressed .vtu is not supported; save it with ZLib or LZMA compression "
                "or none (ParaView: Save Data, Compressor)")
    if isinstance(exc, IndexError):
        return f"an element refers to a node that does not exist ({text})"
    if isinstance(exc, ModuleNotFoundError) and exc.name:
        return f"meshio's {fmt} reader needs the {exc.name} package (pip install {exc.name})"
    return text


def _suffix(fmt: str, path: Path) -> str:
    return {"gmsh": ".msh", "vtk": ".vtk", "vtu": ".vtu"}.get(fmt, path.suffix.lower())


def _last_line(text: str) -> str:
    """What meshio said last before it gave up, passing over its closing "Couldn't read file"
    when a reason came before it (legacy VTK POLYDATA: "Only VTK 'UNSTRUCTURED_GRID', ...
    supported (not POLYDATA)")."""
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    reasons = [line for line in lines if "Couldn't read file" not in line]
    return reasons[-1] if reasons else lines[-1] if lines else ""


def _warning_lines(text: str) -> list[str]:
    lines = (line.strip() for line in text.splitlines())
    return [line.removeprefix("Warning:").strip() for line in lines if line]
