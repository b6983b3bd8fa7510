"""Writing a mesh file: atomically, byte-identically for the same input, nothing silently lost.

The file is written to a temporary file beside the target and renamed into place when complete;
on any failure the temporary file is removed. meshio's writers change the mesh handed to them,
so they get a copy (and some fixes: ``vtk.writing_fixes``, ``gmsh.writing_fixes``, Nastran reals
that fit their fields, ASCII ``.ugrid`` numbers as numbers). What the target format cannot hold
is dropped with one warning line.
An ``.inp`` from an ``.inp``, and a ``.msh`` from a ``.msh`` of the same version and encoding
without added fields, is the input file with only the node coordinates changed
(``abaqus.rewrite``, ``gmsh_rewrite``).
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import BinaryIO

import meshio
import numpy as np
from meshio.nastran import _nastran
from meshio.ugrid import _ugrid

from . import abaqus, formats, gmsh, gmsh_rewrite, patching, vtk
from .errors import ADDED_KEY, MeshFileError, Source, source_of
from .scratch import hold, release, scratch_directory, signals_held, temporary_place

_HOLDS = {  # what each writer keeps, of the kinds of data a meshio mesh has
    "gmsh": {"point_data", "cell_data", "field_data"},
    "gmsh22": {"point_data", "cell_data", "field_data"},
    "vtk": {"point_data", "cell_data", "field_data"},
    "vtu": {"point_data", "cell_data", "field_data"},
    "abaqus": {"point_sets", "cell_sets", "field_data"},
}


# the cell types each of meshio's writers keeps, where that is not every type: the others it drops
# without a word (a quad mesh written to .stl was an empty file) or fails on (.obj)
_CELL_TYPES = {
    "stl": {"triangle"}, "wkt": {"triangle"}, "off": {"triangle"}, "neuroglancer": {"triangle"},
    "tetgen": {"tetra"}, "dolfin-xml": {"triangle", "tetra"}, "obj": {"triangle", "quad"},
    "ply": {"vertex", "line", "triangle", "quad", "polygon"},
}
_PLURAL = {"quad": "quadrilaterals", "hexahedron": "hexahedra"}
# the packages meshio's writers of these formats import (not meshio's own requirements)
_NEEDS = {"exodus": "netCDF4", "xdmf": "h5py", "cgns": "h5py", "h5m": "h5py", "med": "h5py",
          "hmf": "h5py"}


def check_output(path: str | os.PathLike, file_format: str | None, element_type: str,
                mesh: meshio.Mesh | None = None) -> str:
    """The format ``path`` is written in; fails if it cannot hold the ``element_type`` cells the
    run smooths, its writer needs a package that is not installed, or (given the ``mesh`` to be
    written) meshio's writer fails on one cell of each of its types. All before smoothing, so a
    run never ends without its file."""
    fmt = formats.for_output(Path(path), file_format)
    needed = _NEEDS.get(fmt)
    if needed and not installed(needed):
        raise MeshFileError(f"{path}: writing {fmt} needs the {needed} package "
                            f"(pip install {needed}), which is not installed")
    if element_type not in _CELL_TYPES.get(fmt, {element_type}):
        holds = ", ".join(sorted(_CELL_TYPES[fmt]))
        raise MeshFileError(f"{path}: the {fmt} format cannot hold {_PLURAL[element_type]} (its "
                            f"cells: {holds}); write .msh, .vtu, .vtk or .inp")
    if mesh is not None and fmt not in ("gmsh", "gmsh22", "vtk", "vtu", "abaqus"):
        try:  # meshio 5.3's .su2 and .f3grid writers fail on quads whatever the mesh
            _encode(_one_cell_each(mesh), fmt, None)
        except MeshFileError as exc:
            raise MeshFileError(f"{path}: {exc}") from None
    return fmt


def installed(package: str) -> bool:
    """Whether ``package`` can be imported (looked up, not imported)."""
    return importlib.util.find_spec(package) is not None


def write(path: str | os.PathLike, mesh: meshio.Mesh, file_format: str | None = None,
          binary: bool | None = None, before_commit: Callable[[], object] | None = None) -> list[str]:
    """Write ``mesh`` to ``path`` atomically; returns one warning line naming the data the format
    cannot hold (two lines came from one write: cell sets and field data of a .vtk).
    ``before_commit``: see ``write_atomically``."""
    path = Path(path)
    fmt = formats.for_output(path, file_format)
    try:
        pieces, warnings = _encode(mesh, fmt, binary)
    except MeshFileError as exc:  # which output failed: a run may write two
        raise MeshFileError(f"{path}: {exc}") from None
    _atomic(path, pieces, before_commit)
    return ["; ".join(warnings)] if warnings else []  # one line for what the output lacks


def _encode(mesh: meshio.Mesh, fmt: str, binary: bool | None) -> tuple[Iterable[bytes], list[str]]:
    """The file's bytes, in pieces (a Gmsh rewrite makes them as they are written), and warnings."""
    source = source_of(mesh)
    if fmt == "abaqus":
        if source is not None and source.file_format == "abaqus":
            return [abaqus.rewrite(source, np.asarray(mesh.points, dtype=np.float64))], []
        vertices = sum(len(b.data) for b in mesh.cells if b.type == "vertex")
        points = [f"Abaqus has no point element: {vertices} vertex cell(s) not written as elements; "
                  "the sets holding them are node sets"] if vertices else []
        mesh, partly, _ = _fitted(mesh, fmt)
        return [abaqus.write_text(mesh).encode()], _lost(mesh, fmt, _lost_sections(mesh, fmt),
                                                         partly) + points
    warnings = []
    if _same_gmsh(mesh, source, fmt, binary):
        try:
            return gmsh_rewrite.rewrite(source, np.asarray(mesh.points, dtype=np.float64))
        except gmsh_rewrite.Unmappable as exc:
            warnings.append(f"the input's $Nodes could not be rewritten in place ({exc}); "
                            "written by meshio, which renumbers node and element tags from 1")
    mesh, partly, padded = _fitted(mesh, fmt)
    warnings += _lost(mesh, fmt, _lost_sections(mesh, fmt), partly, padded) + _lost_cells(mesh, fmt)
    if fmt == "gmsh22":
        mesh = gmsh.with_group_copies(mesh)
    mesh = _copy(mesh, fmt)
    if fmt == "gmsh" and "gmsh:dim_tags" not in mesh.point_data:
        if mesh.gmsh_periodic:
            warnings.append("$Periodic not written: msh 4.1 from another format or version gets "
                            "new entities, which its links cannot name")
        mesh = gmsh.with_entities(mesh)
    elif mesh.gmsh_periodic and source is not None and source.file_format in ("gmsh", "gmsh22"):
        mesh.gmsh_periodic = gmsh.periodic_by_index(mesh.gmsh_periodic, source.data, len(mesh.points))
    if fmt in ("vtk", "vtu"):
        mesh.cells = vtk.swap_wedges(mesh.cells)
    kwargs = {} if binary is None or fmt not in ("gmsh", "gmsh22", "vtk", "vtu") else {"binary": binary}
    try:
        with scratch_directory() as tmp:
            target = Path(tmp) / f"out{_suffix(fmt)}"
            _meshio_write(target, mesh, fmt, kwargs)
            written = target.read_bytes()
    except OSError as exc:  # TMPDIR full, missing or read-only: the output cannot be made
        raise MeshFileError(f"cannot write {fmt}: its temporary file in "
                            f"{temporary_place()} failed: {exc.strerror or exc}") from None
    if fmt in ("vtk", "vtu") and mesh.field_data:  # meshio's writers leave it out
        written, lost = vtk.with_field_data(written, fmt, mesh.field_data)
        warnings += lost
    return [written], warnings


def _meshio_write(target: Path, mesh: meshio.Mesh, fmt: str, kwargs: dict) -> None:
    """meshio's writer with the fixes, every failure of it one ``MeshFileError`` line."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured), contextlib.redirect_stdout(captured), \
                gmsh.writing_fixes(mesh), vtk.writing_fixes(mesh), \
                patching.attribute(_nastran, "_float_to_nastran_string", nastran_real), \
                patching.attribute(_ugrid, "_write_section", ugrid_section):
            meshio.write(target, mesh, file_format=fmt, **kwargs)
    except SystemExit:
        raise MeshFileError(f"cannot write {fmt}: {captured.getvalue().strip()}") from None
    except OSError:  # the temporary file's disk (TMPDIR full, ulimit -f): the caller names it
        raise
    except Exception as exc:
        said = str(exc).strip() or f"{type(exc).__name__} in meshio's writer"
        raise MeshFileError(f"cannot write {fmt}: {said}") from None


def nastran_real(value: float, length: int = 16) -> str:
    """A real number for a Nastran field of ``length`` characters: the shortest text that reads
    back as the same double where it fits, else as many digits as fit. meshio's writer gave 12
    digits and failed (an AssertionError, after the whole run) on values such as -1.2e-17, whose
    12 digits and two-digit exponent need 17 characters."""
    text = np.format_float_scientific(value, exp_digits=1).upper()
    if len(text) <= length:
        return text
    exponent = len(text) - text.index("E")  # "E-17": the exponent's characters
    digits = length - exponent - 2 - (value < 0)  # after the "d." of the mantissa
    while len(text) > length:  # rounding up can lengthen the exponent (9.99E+9 -> 1.0E+10)
        text = np.format_float_scientific(value, precision=digits, unique=False,
                                          exp_digits=1).upper()
        digits -= 1
    return text


_ORIGINAL_UGRID_SECTION = _ugrid._write_section


def ugrid_section(f, file_type: dict, array: np.ndarray, dtype) -> None:
    """meshio's ``.ugrid`` section, in ASCII each number as Python writes it: meshio formats them
    with ``%r``, which under numpy 2 wrote ``np.int64(861)`` and ``np.float64(0.0)`` (a file no
    reader takes, exit 0)."""
    if file_type["type"] != "ascii":
        _ORIGINAL_UGRID_SECTION(f, file_type, array, dtype)
        return
    text = "".join(" ".join(map(repr, row)) + "\n" for row in np.asarray(array).tolist())
    f.write(text.encode() if "b" in getattr(f, "mode", "") else text)


def _same_gmsh(mesh: meshio.Mesh, source: Source | None, fmt: str, binary: bool | None) -> bool:
    """Gmsh to Gmsh in the same version and encoding, with nothing added but new coordinates."""
    return (source is not None and fmt in ("gmsh", "gmsh22") and source.file_format == fmt
            and binary in (None, source.binary) and bool(source.data)
            and not (mesh.info or {}).get(ADDED_KEY))


def _suffix(fmt: str) -> str:
    return {"gmsh": ".msh", "gmsh22": ".msh", "vtk": ".vtk", "vtu": ".vtu"}.get(fmt, "")


GMSH_COMPONENTS = (1, 3, 9)  # what Gmsh's $NodeData and $ElementData take


def _fitted(mesh: meshio.Mesh, fmt: str) -> tuple[meshio.Mesh, list[str], list[str]]:
    """``mesh`` with what Gmsh and Abaqus files hold of its kinds of data, and what they do not:
    field data other than physical names ([tag, dim]; a .vtu's TIME was dropped without a word);
    for Gmsh, data arrays of 2 components get a zero third (a 2D velocity), of other counts
    than 1, 3 or 9 none (meshio refused the whole file)."""
    if not (fmt.startswith("gmsh") or fmt == "abaqus"):
        return mesh, [], []
    notes, padded_names = [], []
    names = {k: v for k, v in mesh.field_data.items() if _physical_name(v)}
    if len(names) < len(mesh.field_data):
        notes.append(f"field data {', '.join(k for k in mesh.field_data if k not in names)}")
    point_data, cell_data = dict(mesh.point_data), dict(mesh.cell_data)
    if fmt.startswith("gmsh"):
        for kind, data in (("point data", point_data), ("cell data", cell_data)):
            for key, value in list(data.items()):
                blocks = [value] if kind == "point data" else list(value)
                width = {1 if np.ndim(b) == 1 else int(np.prod(np.shape(b)[1:])) for b in blocks}
                if key.startswith("gmsh:") or width <= set(GMSH_COMPONENTS):
                    continue
                if width == {2}:
                    padded = [np.pad(np.asarray(b), ((0, 0), (0, 1))) for b in blocks]
                    data[key] = padded[0] if kind == "point data" else padded
                    padded_names.append(f"{kind} {key}")
                else:
                    del data[key]
                    notes.append(f"{kind} {key} with {'/'.join(map(str, sorted(width)))} components")
    fitted = meshio.Mesh(mesh.points, mesh.cells, point_data=point_data, cell_data=cell_data,
                         field_data=names, point_sets=mesh.point_sets, cell_sets=mesh.cell_sets,
                         gmsh_periodic=getattr(mesh, "gmsh_periodic", None), info=mesh.info)
    return (fitted, notes, padded_names) if notes or padded_names else (mesh, [], [])


def _physical_name(value) -> bool:
    """Whether field data is a Gmsh physical name: [tag, dimension] as integers."""
    value = np.asarray(value)
    return (value.shape == (2,) and np.issubdtype(value.dtype, np.integer)
            and 0 <= int(value[1]) <= 3)


def _lost(mesh: meshio.Mesh, fmt: str, also: list[str], partly: list[str] = (),
          padded: list[str] = ()) -> list[str]:
    """One line naming the kinds of data ``fmt`` cannot hold (for meshio's other writers: none),
    ``partly`` what of the others it cannot, ``padded`` the arrays given a zero third component,
    and ``also`` what else of the input is not written; none if nothing is lost or changed."""
    holds = _HOLDS.get(fmt)
    lost = []
    if holds is not None:
        present = {"point_data": [k for k in mesh.point_data if k != "gmsh:dim_tags"],
                   "cell_data": [k for k in mesh.cell_data
                                 if not (fmt == "abaqus" and k == "gmsh:physical")],
                   "field_data": list(mesh.field_data),
                   "point_sets": list(mesh.point_sets),
                   "cell_sets": [k for k in mesh.cell_sets if not k.startswith("gmsh:")]}
        if fmt.startswith("gmsh"):  # physical groups are cell sets that Gmsh holds as tags
            names = set(mesh.field_data)
            present["cell_sets"] = [k for k in present["cell_sets"] if k not in names]
        lost = [f"{kind.replace('_', ' ')} {', '.join(map(str, keys))}"
                for kind, keys in present.items() if keys and kind not in holds]
    parts = [f"cannot hold: {'; '.join([*lost, *partly])}; not written"] if lost or partly else []
    if padded:
        parts.append(f"{', '.join(padded)} written with a zero third component (Gmsh holds 1, 3 "
                     "or 9)")
    if also:
        parts.append(f"meshio's writer leaves out {', '.join(also)}")
    if not parts:
        return []
    return [f"{fmt} {parts[0]}" + "".join(f"; {p}" for p in parts[1:]) if lost or partly
            else f"{fmt} output: " + "; ".join(parts)]


def _lost_sections(mesh: meshio.Mesh, fmt: str) -> list[str]:
    """What of a Gmsh or Abaqus input meshio's ``fmt`` writer cannot keep (the Gmsh sections
    meshio does not read, $Periodic outside Gmsh files, an .inp's numbers and keywords): it was
    dropped without a word."""
    source = source_of(mesh)
    if source is not None and source.file_format == "abaqus":
        unread = "".join(f", its {t} elements" for t in source.unread_types)
        return [f"the .inp's node and element numbers{unread} and its other keywords (*Surface, "
                "*Material, *Step, ...)"]
    if source is None or source.file_format not in ("gmsh", "gmsh22") or not source.data:
        return []
    periodic = ["$Periodic"] if mesh.gmsh_periodic and not fmt.startswith("gmsh") else []
    unread, repeated = gmsh.unread_sections(source.data)
    partitions = ["the elements' partition tags"] if source.extra_tags else []
    steps = [f"all but the last of the views named {', '.join(repeated)} (time steps, or views of "
             "one name)"] if repeated else []
    return [f"${name}" for name in unread] + periodic + steps + partitions


def _one_cell_each(mesh: meshio.Mesh) -> meshio.Mesh:
    """A mesh of the first cell of each block type of ``mesh`` with its cell and point data, on
    its nodes alone."""
    firsts: dict[str, int] = {}  # cell type -> its first non-empty block
    for k, block in enumerate(mesh.cells):
        if len(block.data) and block.type not in firsts:
            firsts[block.type] = k
    cells = [np.asarray(mesh.cells[k].data[:1]) for k in firsts.values()]
    nodes = np.unique(np.concatenate([c.ravel() for c in cells])) if cells else np.zeros(0, int)
    return meshio.Mesh(
        np.asarray(mesh.points)[nodes],
        [(t, np.searchsorted(nodes, c)) for t, c in zip(firsts, cells, strict=True)],
        point_data={n: np.asarray(v)[nodes] for n, v in mesh.point_data.items()},
        cell_data={n: [np.asarray(v[k])[:1] for k in firsts.values()]
                   for n, v in mesh.cell_data.items()})


def _lost_cells(mesh: meshio.Mesh, fmt: str) -> list[str]:
    """One line naming the cell types ``fmt`` cannot hold (they are not written)."""
    holds = _CELL_TYPES.get(fmt)
    lost = sorted({b.type for b in mesh.cells} - holds) if holds is not None else []
    return [f"{fmt} cannot hold cells {', '.join(lost)}; not written"] if lost else []


def _copy(mesh: meshio.Mesh, fmt: str) -> meshio.Mesh:
    """A mesh of fresh arrays holding what ``fmt``'s meshio writer can take: the blocks of the
    cell types it holds, with their cell data and sets."""
    keep = [b.type in _CELL_TYPES.get(fmt, {b.type}) for b in mesh.cells]
    if not all(keep):
        mesh = meshio.Mesh(
            mesh.points, [b for b, k in zip(mesh.cells, keep, strict=True) if k],
            point_data=mesh.point_data, field_data=mesh.field_data, point_sets=mesh.point_sets,
            cell_data={n: [a for a, k in zip(v, keep, strict=True) if k] for n, v in mesh.cell_data.items()},
            cell_sets={n: [a for a, k in zip(v, keep, strict=True) if k] for n, v in mesh.cell_sets.items()})
    holds = _HOLDS.get(fmt, {"point_data", "cell_data", "field_data", "point_sets", "cell_sets"})
    keep_gmsh = fmt.startswith("gmsh")
    point_data = {k: _numbers(v) for k, v in mesh.point_data.items()
                  if "point_data" in holds and (keep_gmsh or k != "gmsh:dim_tags")}
    cell_data = {k: [_numbers(b) for b in v] for k, v in mesh.cell_data.items()
                 if "cell_data" in holds}
    cell_sets = {k: [None if b is None else np.array(b) for b in v] for k, v in mesh.cell_sets.items()
                 if keep_gmsh or ("cell_sets" in holds and not k.startswith("gmsh:"))}
    return meshio.Mesh(
        np.array(mesh.points),
        [meshio.CellBlock(b.type, np.array(b.data)) for b in mesh.cells],
        point_data=point_data, cell_data=cell_data,
        field_data={k: _numbers(v) for k, v in mesh.field_data.items() if "field_data" in holds},
        point_sets={k: np.array(v) for k, v in mesh.point_sets.items() if "point_sets" in holds},
        cell_sets=cell_sets,
        gmsh_periodic=getattr(mesh, "gmsh_periodic", None) if keep_gmsh else None,
    )


def _numbers(values) -> np.ndarray:
    """A fresh copy of a data array, booleans (a legacy VTK bit array) as 0/1 bytes (meshio's VTK
    writers failed on them after the whole run, and its Gmsh writer left them out silently), and
    an array of matrices (a legacy VTK ``TENSORS``, ``(n, 3, 3)``) as rows of their components
    (meshio's VTK writers wrote 3 or 1 components over its 9 values: a corrupt file, exit 0)."""
    values = np.array(values)
    if values.ndim > 2:
        values = values.reshape(len(values), -1)
    return values.astype(np.uint8) if values.dtype == bool else values


def _atomic(path: Path, pieces: Iterable[bytes], before_commit: Callable[[], object] | None = None) -> None:
    def put(f: BinaryIO) -> None:
        for piece in pieces:  # made while they are written: a failure leaves no part
            f.write(piece)

    try:
        write_atomically(path, put, before_commit)
    except OSError as exc:
        raise MeshFileError(f"{path}: cannot write: {exc.strerror or exc}") from None


TEMP_NAME_BYTES = 200  # of an output's name in its temporary file's name (NAME_MAX is 255)


# names of a process's own open files: whatever they lead to (a shell's ``> log``), they are
# written into; renaming over the file they lead to replaced a log and lost what it held
OPEN_FILE_NAMES = ("/dev/stdout", "/dev/stderr", "/dev/fd/", "/proc/self/fd/")


def _open_directly(path: Path) -> BinaryIO:
    """``path`` opened for writing in place: a name of an open file by its descriptor (opening
    ``/dev/stdout`` again truncated the file a shell's ``>> log`` had opened for appending)."""
    name = str(path)
    fd = {"/dev/stdout": 1, "/dev/stderr": 2}.get(name)
    if fd is None and name.startswith(OPEN_FILE_NAMES[2:]) and name.rsplit("/", 1)[-1].isdigit():
        fd = int(name.rsplit("/", 1)[-1])
    return os.fdopen(os.dup(fd), "wb") if fd is not None else open(path, "wb")  # noqa: SIM115


def written_directly(path: Path) -> bool:
    """Whether ``path`` is there but no regular file (a device, a pipe; symlinks followed), or
    names one of the process's open files (``OPEN_FILE_NAMES``): it is written into, not
    replaced. A symlink loop cannot be written (``OSError``)."""
    if str(path) in OPEN_FILE_NAMES[:2] or str(path).startswith(OPEN_FILE_NAMES[2:]):
        return True
    try:
        os.stat(path)
    except FileNotFoundError:
        return False
    return path.exists() and not path.is_file()


def write_atomically(path: Path, write: Callable[[BinaryIO], object],
                     before_commit: Callable[[], object] | None = None) -> None:
    """``write(file)`` into a temporary file beside ``path`` (beside the file a symlink points
    to), renamed into place only when complete, so no reader sees a part and a failure leaves
    the old file. ``before_commit`` runs once the file is complete, before the rename: if it
    fails, nothing is renamed (smooth's report: a report that cannot be written keeps OUT as it
    was). A path that is there but no regular file (``/dev/stdout``, ``/dev/null``, a pipe) is
    written directly (renaming over it replaced the device with a file), ``before_commit`` after."""
    if written_directly(path):
        with _open_directly(path) as f:
            write(f)
        if before_commit is not None:
            before_commit()
        return
    target = Path(os.path.realpath(path))
    # a file replaced keeps its permissions (a private 0600 mesh must not come back 0644)
    mode = target.stat().st_mode & 0o7777 if target.is_file() else 0o666 & ~_umask()
    # the name's first 200 bytes: 14 more for mkstemp's part made a 242-byte name fail
    # (os.fsencode: a name that is not UTF-8, a legal Linux name, failed as an internal error)
    prefix = "." + os.fsdecode(os.fsencode(target.name)[:TEMP_NAME_BYTES]) + "."
    with contextlib.ExitStack() as held:
        held.enter_context(signals_held())
        fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=target.parent)
        try:
            held.close()  # a signal that came meanwhile arrives here, where the file is removed
            with os.fdopen(fd, "wb") as f:
                write(f)
            os.chmod(tmp, mode)
            outer = _COMMITS["depth"] == 0
            try:
                _COMMITS["depth"] += 1
                if before_commit is not None:
                    before_commit()
                _rename(tmp, target)
            finally:
                if outer:  # all back to none (whatever a signal cut short); a signal since the
                    holds, _COMMITS["depth"], _COMMITS["holds"] = _COMMITS["holds"], 0, 0
                    release(holds)  # first of the renames arrives here
                else:
                    _COMMITS["depth"] -= 1
        except BaseException:
            with contextlib.suppress(OSError):
                os.remove(tmp)
            raise


# the write_atomically calls about to rename their file (one inside another's before_commit),
# and the signal holds their renames began: a SIGTERM between the report's rename and OUT's left
# a report of an OUT never written, and holding signals through before_commit held them while a
# picture was drawn
_COMMITS = {"depth": 0, "holds": 0}


def _rename(tmp: str, target: Path) -> None:
    """``os.replace``; inside another file's ``before_commit`` (a report before its OUT), with
    signals held until the outermost of those files is renamed."""
    if _COMMITS["depth"] > 1:
        hold()
        _COMMITS["holds"] += 1
    os.replace(tmp, target)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
