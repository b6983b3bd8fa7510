"""Around meshio's VTK readers and writers (legacy ``.vtk`` and XML ``.vtu``).

What meshio 5.3.5 gets wrong, verified here with files VTK 9 wrote:

- legacy 5.1 files: the type name ``int`` is read as 64-bit (it is 32-bit in VTK), so any int32
  data array (what VTK 9 writes for integer point or cell data) derails the binary reader;
- legacy ASCII ``CELLS`` are parsed as int32, so a node id beyond 2**31 wraps around into range;
- linear wedges: meshio swaps nodes 1 and 2 (and 4 and 5) on reading and writing, believing VTK
  and Gmsh orient prisms oppositely; they do not (VTK's and Gmsh's own Jacobians agree), so a
  wedge read from VTK comes back inside-out in every other format. meshsmooth undoes the swap.
- raw appended ``.vtu`` data is misread (offsets padded with spaces are not found, and the
  arrays are re-encoded to base64 with padding inside): meshsmooth turns it into inline arrays;
- its writers change the mesh passed to them (cell sets become cell data, data is byte-swapped):
  meshsmooth hands them a copy;
- ``VTK_PIXEL`` and ``VTK_VOXEL`` cells (what ParaView's filters make of image data) fail to read
  (meshio knows no node count for pixels and no voxel type): they are read, and numbered as the
  quads and hexahedra they are (a pixel's and voxel's nodes run in x, then y, then z order);
- a ``.vtu`` of several ``<Piece>``s keeps the last piece's cells only: every piece is read;
- a dataset's own field data (ParaView's ``TIME``) is dropped by the legacy readers and by both
  writers: it is read and written;
- string arrays (``<Array type="String">``) and bit arrays make the ``.vtu`` reader refuse the file,
  and the legacy readers fail on string arrays and misread binary bit arrays: string arrays, and
  bit arrays in ``.vtu``, are left out with a warning; legacy bit arrays are read;
- its legacy writer names int32 arrays ``vtktypeint32``, which VTK's reader refuses (the array is
  lost there): VTK's own names are written;
- its legacy writer appends a zero component to every two-component point or cell data array:
  they are written with their two;
- legacy attributes VTK's writer makes: ``NORMALS``, ``TEXTURE_COORDINATES`` and ``TENSORS6`` make
  the reader refuse the file, ASCII ``COLOR_SCALARS`` and a binary ``LOOKUP_TABLE`` are parsed
  wrongly (refused too), binary ``COLOR_SCALARS`` are dropped without a word, and ``TENSORS``
  come as ``(n, 3, 3)``, which every writer writes wrong (a corrupt file): each is read as an
  array of rows (a tensor's 9 components), a lookup table (a colour map) is left out by name.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import re
from collections.abc import Iterator

import meshio
import numpy as np
from meshio import _common, _mesh, _vtk_common
from meshio._exceptions import ReadError
from meshio.vtk import _vtk_42, _vtk_51
from meshio.vtu import _vtu

from . import patching

WEDGE_SWAP = np.array([0, 2, 1, 3, 5, 4])
VTK_VOXEL = 11
# (meshio type, nodes per cell) -> the quad or hexahedron it is, in that node order: a four-node
# polygon (``VTK_POLYGON``, which some tools write for quads), and a pixel's and a voxel's nodes,
# which run in x, then y, then z order
AS_QUADS_AND_HEXES = {("polygon", 4): ("quad", np.arange(4)),
                      ("pixel", 4): ("quad", np.array([0, 1, 3, 2])),
                      ("voxel", 8): ("hexahedron", np.array([0, 1, 3, 2, 4, 5, 7, 6]))}

# the legacy type names as VTK defines them (int is 32 bit, long 64 bit), for both versions (4.2's
# table lacked signed_char, which VTK writes for int8)
_LEGACY_TYPES = dict(_vtk_51.vtk_to_numpy_dtype_name) | {
    "bit": "bool", "unsigned_char": "uint8", "char": "int8", "unsigned_short": "uint16",
    "short": "int16", "unsigned_int": "uint32", "int": "int32", "unsigned_long": "uint64",
    "long": "int64", "signed_char": "int8",
    # VTK's legacy writer stores vtkIdType as 4-byte ints (8 bytes read past the array's end:
    # ParaView's vtkOriginalPointIds made the file unreadable)
    "vtkidtype": "int32", "vtkIdType": "int32",
}


def _read_int_data_wide(f, is_ascii, num_items, dtype=None):
    if is_ascii:  # ASCII has no width: read it wide enough that no id wraps around
        return np.fromfile(f, count=num_items, sep=" ", dtype=np.int64)
    return _ORIGINAL_READ_INT(f, is_ascii, num_items, np.dtype("int32") if dtype is None else dtype)


_ORIGINAL_READ_INT = _vtk_42._read_int_data
_NUMNODES = _vtk_42.vtk_type_to_numnodes.copy()  # the legacy reader's node count per VTK type
_NUMNODES[[8, VTK_VOXEL]] = [4, 8]  # pixel, voxel (meshio: -1, cannot handle)


def _cells_of_every_piece(point_offsets, cells, cell_data_raw):
    """``_vtu._organize_cells`` keeping every ``<Piece>``'s cells and cell data, each piece's node
    numbers shifted past the points of the pieces before it (meshio's kept the last piece's)."""
    if len(cells) < 2 or any(np.any(c["types"] == 42) for c in cells):  # polyhedra: meshio's
        return _ORIGINAL_ORGANIZE(point_offsets, cells, cell_data_raw)
    if len({frozenset(raw) for raw in cell_data_raw}) > 1:
        raise meshio.ReadError("its pieces hold different cell data arrays")
    blocks, data = [], {}
    for offset, piece, raw in zip(point_offsets, cells, cell_data_raw, strict=True):
        piece_blocks, piece_data = _vtk_common.vtk_cells_from_data(
            piece["connectivity"].ravel(), piece["offsets"].ravel(), piece["types"].ravel(), raw)
        blocks += [meshio.CellBlock(b.type, b.data + offset) for b in piece_blocks]
        for name, arrays in piece_data.items():
            data.setdefault(name, []).extend(arrays)
    return blocks, data


def _attribute_data(info) -> dict | None:
    """Where a legacy reader files the attribute arrays of its current section: the point or
    cell data being read, else None."""
    return {"POINT_DATA": info.point_data, "CELL_DATA": info.cell_data_raw}.get(info.active)


# components of the legacy attributes read as rows of numbers (a tensor's 9 as one row: meshio's
# (n, 3, 3) was written as 3 or 1 components over its 9 values by every writer)
_ATTRIBUTE_WIDTH = {"NORMALS": 3, "TENSORS": 9, "TENSORS6": 6}


def _legacy_subsection(module, subsection):
    """A legacy reader's ``_read_subsection`` (``module``: meshio's 4.2 or 5.1 reader) that keeps a
    dataset's own ``FIELD`` block (ParaView's ``TIME``) as field data (meshio read it into the
    dataset's geometry and dropped it) and reads the attributes meshio does not know, which VTK's
    writer makes (meshio refused the file): ``NORMALS`` (3 components), ``TEXTURE_COORDINATES``
    (1 to 3) and ``TENSORS6`` (a symmetric tensor's 6); ``TENSORS`` as rows of 9."""
    def read(f, info):
        data = _attribute_data(info)
        if info.section == "FIELD" and info.active == "DATASET":
            info.active = None  # meshio's reader then files the arrays as field data
            subsection(f, info)
            info.active = "DATASET"
        elif info.section in _ATTRIBUTE_WIDTH and data is not None:
            width = _ATTRIBUTE_WIDTH[info.section]
            data.update(module._read_field(f, info.num_items, info.split, [width], info.is_ascii))
        elif info.section == "TEXTURE_COORDINATES" and data is not None:
            name, width, data_type = info.split[1:4]  # TEXTURE_COORDINATES name dim type
            arrays = module._read_field(f, info.num_items, [info.section, name, data_type],
                                        [int(width)], info.is_ascii)
            data.update({k: v[:, 0] if v.shape[1] == 1 else v for k, v in arrays.items()})
        else:
            subsection(f, info)
    return read


def _legacy_section(section, left: Left):
    """A legacy reader's ``_read_section`` that reads ``COLOR_SCALARS`` as a data array (meshio
    read ASCII ones as bytes and lost its place, and dropped binary ones without a word) and passes
    a binary ``LOOKUP_TABLE`` (meshio parsed it as text), naming the table in ``left``: it is a
    colour map, not data, and no output keeps it."""
    def read(f, info):
        if info.section == "COLOR_SCALARS":
            name, width = info.split[1], int(info.split[2])
            values = _legacy_values(f, info.num_items * width, info.is_ascii, name)
            data = _attribute_data(info)
            if data is not None:
                data[name] = values.reshape(info.num_items, width) if width > 1 else values
        elif info.section == "LOOKUP_TABLE":  # name, then its colours (4 components each)
            _legacy_values(f, int(info.split[2]) * 4, info.is_ascii, info.split[1])
            left.lookup_tables.append(info.split[1])
        else:
            section(f, info)
    return read


def _legacy_values(f, count: int, is_ascii: bool, name: str) -> np.ndarray:
    """``count`` values of a colour section (``COLOR_SCALARS``, ``LOOKUP_TABLE``): in ASCII
    fractions separated by white space, in binary bytes followed by a line end."""
    if is_ascii:
        values = np.fromfile(f, count=count, sep=" ", dtype=np.float64)
    else:
        values = np.fromfile(f, count=count, dtype=np.uint8)
        if f.readline() != b"\n":
            raise ReadError(f"{name} is not followed by a line end")
    if len(values) != count:
        raise ReadError(f"{name} holds {len(values)} values, not {count}")
    return values


def _legacy_fields(module, skipped: list[str]):
    """A legacy reader's ``_read_fields`` (``module``: meshio's 4.2 or 5.1 reader) that reads bit
    arrays in binary files (VTK packs them 8 to a byte; meshio read a byte each and lost its place)
    and leaves string arrays out, naming them in ``skipped`` (meshio failed on their type)."""
    def read(f, num_fields, is_ascii):
        data = {}
        for _ in range(num_fields):
            line = f.readline().decode().split()
            if line[0] == "METADATA":
                module._skip_meta(f)
                line = f.readline().decode().split()
            name, components, tuples, data_type = line
            count = int(components) * int(tuples)
            if data_type.lower() == "string":
                _skip_strings(f, count, is_ascii)
                skipped.append(name)
                continue
            if data_type.lower() == "bit" and not is_ascii:
                values = np.unpackbits(np.fromfile(f, count=(count + 7) // 8, dtype=np.uint8))
                values = values[:count].astype(bool)
                if f.readline() != b"\n":
                    raise ReadError(f"bit array {name} is not followed by a line end")
            else:
                dtype = np.dtype(module.vtk_to_numpy_dtype_name[data_type.lower()])
                if is_ascii:
                    values = np.fromfile(f, count=count, sep=" ", dtype=dtype)
                else:
                    values = np.fromfile(f, count=count, dtype=dtype.newbyteorder(">"))
                    if f.readline() != b"\n":
                        raise ReadError(f"array {name} is not followed by a line end")
            data[name] = values.reshape(int(tuples), int(components)) if int(components) != 1 else values
        return data
    return read


def _skip_strings(f, count: int, is_ascii: bool) -> None:
    """Past the ``count`` values of a legacy string array: a line each in ASCII (an empty line may
    follow); in binary each has a length header of 1, 2, 4 or 8 big-endian bytes (its top two bits
    11, 10, 01, 00), then a line end after the last."""
    for _ in range(count):
        if is_ascii:
            f.readline()
            continue
        first = f.read(1)[0]
        size = {3: 1, 2: 2, 1: 4, 0: 8}[first >> 6]
        length = int.from_bytes(bytes([first & 0x3F]) + f.read(size - 1), "big")
        f.seek(length, 1)
    if not is_ascii and f.readline() != b"\n":
        raise ReadError("a string array is not followed by a line end")
    if is_ascii:  # VTK ends the array with an empty line
        where = f.tell()
        if f.readline().strip():
            f.seek(where)


_ORIGINAL_ORGANIZE = _vtu._organize_cells


@dataclasses.dataclass
class Left:
    """What a legacy VTK read leaves out, by name: string arrays, lookup tables."""

    strings: list[str] = dataclasses.field(default_factory=list)
    lookup_tables: list[str] = dataclasses.field(default_factory=list)


@contextlib.contextmanager
def reading_fixes() -> Iterator[Left]:
    """meshio's legacy readers with VTK's type widths, dataset field data kept, binary bit arrays
    read, the attributes it does not know read (normals, texture coordinates, symmetric tensors,
    colour scalars), string arrays and lookup tables left out (their names are put in the
    ``Left`` given), pixels and voxels known, and every piece of a ``.vtu``; restored on exit."""
    left = Left()
    with patching.entries(_vtk_51.vtk_to_numpy_dtype_name, _LEGACY_TYPES), \
            patching.entries(_vtk_42.vtk_to_numpy_dtype_name, _LEGACY_TYPES), \
            patching.attribute(_vtk_51, "_read_fields", _legacy_fields(_vtk_51, left.strings)), \
            patching.attribute(_vtk_42, "_read_fields", _legacy_fields(_vtk_42, left.strings)), \
            patching.attribute(_vtu, "_organize_cells", _cells_of_every_piece), \
            patching.attribute(_vtk_51, "_read_subsection",
                               _legacy_subsection(_vtk_51, _vtk_51._read_subsection)), \
            patching.attribute(_vtk_42, "_read_subsection",
                               _legacy_subsection(_vtk_42, _vtk_42._read_subsection)), \
            patching.attribute(_vtk_51, "_read_section", _legacy_section(_vtk_51._read_section, left)), \
            patching.attribute(_vtk_42, "_read_section", _legacy_section(_vtk_42._read_section, left)), \
            patching.attribute(_vtk_42, "_read_int_data", _read_int_data_wide), \
            patching.attribute(_vtk_42, "vtk_type_to_numnodes", _NUMNODES), \
            patching.entries(_vtk_common.vtk_to_meshio_type, {VTK_VOXEL: "voxel"}), \
            patching.entries(_common.num_nodes_per_cell, {"pixel": 4, "voxel": 8}), \
            patching.entries(_mesh.topological_dimension, {"pixel": 2, "voxel": 3}):
        yield left


# what meshio's .vtu reader refuses a file for: string arrays (VTK's ``<Array type="String">``, e.g.
# a case name in its field data) and bit arrays (``vtkBitArray``)
_UNREADABLE_ARRAYS = {
    "string": re.compile(rb'<Array\b[^>]*?type="String"[^>]*?(?:/>|>.*?</Array>)', re.S),
    "bit": re.compile(rb'<DataArray\b[^>]*?type="Bit"[^>]*?(?:/>|>.*?</DataArray>)', re.S)}


def without_unreadable_arrays(data: bytes) -> tuple[bytes, dict[str, list[str]]]:
    """A ``.vtu`` without the arrays meshio cannot read (it refused the whole file for one), and
    their names by kind ("string", "bit")."""
    head, sep, tail = data.partition(b"<AppendedData")
    left_out = {}
    for kind, pattern in _UNREADABLE_ARRAYS.items():
        names = [re.search(rb'Name="([^"]*)"', m.group(0)) for m in pattern.finditer(head)]
        if names:
            left_out[kind] = [n.group(1).decode() if n else "?" for n in names]
            head = pattern.sub(b"", head)
    return head + sep + tail, left_out


_PIECE = re.compile(rb"<Piece\b.*?</Piece>", re.S)
_POINT_DATA = re.compile(rb"<PointData\b[^>]*>(.*?)</PointData>", re.S)
_ARRAY_NAME = re.compile(rb'<DataArray\b[^>]*?Name="([^"]*)"')


def pieces_differ(data: bytes) -> bool:
    """Whether the ``<Piece>``s of a ``.vtu`` hold different point data arrays: meshio's reader
    then drops one silently (when the first piece lacks it) or fails on a bare name."""
    head = data.partition(b"<AppendedData")[0]
    names = {frozenset(_ARRAY_NAME.findall(b"".join(_POINT_DATA.findall(piece))))
             for piece in _PIECE.findall(head)}
    return len(names) > 1


def unpad_offsets(data: bytes) -> bytes:
    """VTK pads ``offset="40      "`` with spaces; meshio looks offsets up verbatim and fails on
    raw appended data. Only the XML before ``<AppendedData`` is touched."""
    head, sep, tail = data.partition(b"<AppendedData")
    return re.sub(rb'offset="\s*(\d+)\s*"', rb'offset="\1"', head) + sep + tail


_APPENDED_ARRAY = re.compile(rb'<DataArray\b([^>]*?)format="appended"([^>]*?)offset="(\d+)"([^>]*?)(/?)>')


class Truncated(ValueError):
    """Raw appended data shorter than its headers say."""


def raw_to_inline(data: bytes) -> bytes:
    """Raw appended ``.vtu`` data as inline base64 arrays, which meshio reads correctly (its own
    raw reader joins per-array base64 strings with padding inside and decodes garbage)."""
    head, sep, rest = data.partition(b"<AppendedData")
    if not sep or b'encoding="raw"' not in rest[:200]:
        return data
    if b"_" not in rest:
        raise Truncated("the appended data does not start (the file is cut short?)")
    raw = rest[rest.index(b"_") + 1:]
    size = 8 if b'header_type="UInt64"' in head else 4
    word = np.dtype("<u8" if size == 8 else "<u4")
    if b'byte_order="BigEndian"' in head:
        word = word.newbyteorder(">")
    compressed = b"compressor=" in head

    def piece(start: int, stop: int) -> bytes:
        if stop > len(raw):
            raise Truncated(f"the appended data ends at byte {len(raw)} of it, inside an array "
                            "(the file is cut short?)")
        return raw[start:stop]

    def inline(match: re.Match) -> bytes:
        start = int(match.group(3))
        if compressed:
            n_blocks = int(np.frombuffer(piece(start, start + size), word)[0])
            end = start + (3 + n_blocks) * size
            header = np.frombuffer(piece(start, end), word)
            text = (base64.b64encode(raw[start:end])
                    + base64.b64encode(piece(end, end + int(header[3:].sum()))))
        else:
            n_bytes = int(np.frombuffer(piece(start, start + size), word)[0])
            text = base64.b64encode(piece(start, start + size + n_bytes))
        tag = b"<DataArray" + match.group(1) + b'format="binary"' + match.group(2) + match.group(4)
        return tag + b">" + text + (b"</DataArray>" if match.group(5) else b"")

    body = _APPENDED_ARRAY.sub(inline, head)
    closing = rest.rfind(b"</AppendedData>")
    return body + rest[closing + len(b"</AppendedData>"):]


# the legacy type names VTK 9 writes and reads for each width (meshio writes "vtktypeint32",
# which VTK's reader refuses, losing the array: it reads only the 64-bit "vtktype" names)
_LEGACY_WRITE_TYPES = {"int8": "signed_char", "uint8": "unsigned_char", "int16": "short",
                       "uint16": "unsigned_short", "int32": "int", "uint32": "unsigned_int"}


@contextlib.contextmanager
def writing_fixes(mesh: meshio.Mesh) -> Iterator[None]:
    """meshio's legacy writer, for ``mesh``, with the type names VTK reads and a third coordinate
    added to 2D points only (it added a zero component to every two-component data array too,
    which VTK's ``FIELD`` arrays do not need); restored on exit."""
    pad = _vtk_51._pad

    def points_only(array: np.ndarray) -> np.ndarray:
        return pad(array) if array is mesh.points else array

    with patching.entries(_vtk_51.numpy_to_vtk_dtype, _LEGACY_WRITE_TYPES), \
            patching.attribute(_vtk_51, "_pad", points_only):
        yield


def with_field_data(data: bytes, fmt: str, field_data: dict) -> tuple[bytes, list[str]]:
    """meshio's ``.vtk`` or ``.vtu`` bytes with the mesh's field data (a dataset's ``FIELD`` block,
    ``<FieldData>``), which its writers leave out; arrays that are not numbers, or named with a
    space in legacy files, are not written (named in the warning returned)."""
    kept = {name: np.asarray(v) for name, v in field_data.items()
            if np.asarray(v).dtype.kind in "biuf" and not (fmt == "vtk" and re.search(r"\s", name))}
    lost = [f"field data {', '.join(n for n in field_data if n not in kept)} (not numbers, or a "
            "space in the name); not written"] if len(kept) < len(field_data) else []
    if not kept:
        return data, lost
    if fmt == "vtk":
        binary = data.split(b"\n", 3)[2].strip() == b"BINARY"  # meshio's third line
        anchor, block = b"DATASET UNSTRUCTURED_GRID\n", _legacy_field_block(kept, binary)
    else:
        anchor, block = b"<UnstructuredGrid>\n", _vtu_field_block(kept)
    head, sep, tail = data.partition(anchor)
    return (head + sep + block + tail, lost) if sep else (data, lost)


def _as_table(values: np.ndarray) -> np.ndarray:
    return values.reshape(len(values), -1) if values.ndim else values.reshape(1, 1)


def _legacy_field_block(arrays: dict[str, np.ndarray], binary: bool) -> bytes:
    out = [f"FIELD FieldData {len(arrays)}\n".encode()]
    for name, values in arrays.items():
        table = _as_table(values.astype(np.int8) if values.dtype.kind == "b" else values)
        vtk_type = _LEGACY_WRITE_TYPES.get(table.dtype.name) or _vtk_51.numpy_to_vtk_dtype[table.dtype.name]
        out.append(f"{name} {table.shape[1]} {table.shape[0]} {vtk_type}\n".encode())
        out.append(table.astype(table.dtype.newbyteorder(">")).tobytes() if binary
                   else " ".join(map(str, table.ravel().tolist())).encode())
        out.append(b"\n")
    return b"".join(out)


def _vtu_field_block(arrays: dict[str, np.ndarray]) -> bytes:
    from xml.sax.saxutils import quoteattr

    out = ["<FieldData>"]
    for name, values in arrays.items():
        table = _as_table(values.astype(np.uint8) if values.dtype.kind == "b" else values)
        components = f' NumberOfComponents="{table.shape[1]}"' if values.ndim > 1 else ""
        out.append(f'<DataArray type="{_vtu.numpy_to_vtu_type[table.dtype]}" Name={quoteattr(name)} '
                   f'NumberOfTuples="{table.shape[0]}"{components} format="ascii">'
                   f'{" ".join(map(str, table.ravel().tolist()))}</DataArray>')
    return ("\n".join(out) + "\n</FieldData>\n").encode()


def swap_wedges(cells: list[meshio.CellBlock]) -> list[meshio.CellBlock]:
    """New blocks with meshio's wedge permutation applied once more (it is its own inverse)."""
    return [meshio.CellBlock(b.type, np.asarray(b.data)[:, WEDGE_SWAP]) if b.type == "wedge"
            else b for b in cells]


def as_quads_and_hexes(cells: list[meshio.CellBlock]) -> tuple[list[meshio.CellBlock], dict]:
    """The blocks that are quads or hexahedra under another VTK name (``AS_QUADS_AND_HEXES``) as
    quad and hexahedron blocks, their nodes reordered; and how many cells of each name were."""
    out, counts = [], {}
    for b in cells:
        data = np.asarray(b.data)
        target = AS_QUADS_AND_HEXES.get((b.type, data.shape[1] if data.ndim == 2 else None))
        if target is None:
            out.append(b)
            continue
        kind, order = target
        out.append(meshio.CellBlock(kind, data[:, order]))
        counts[b.type] = counts.get(b.type, 0) + len(data)
    return out, counts
