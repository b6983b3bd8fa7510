"""Around meshio's Gmsh reader and writer.

What meshio 5.3.5 gets wrong, verified with files Gmsh 4.15 wrote:

- msh 4.1 saved with ``Mesh.SaveAll=1`` while only some entities are in physical groups: meshio
  builds ``gmsh:physical`` for the tagged blocks only and fails ("Incompatible cell data");
  meshsmooth gives untagged entities the physical tag 0, as meshio does for msh 2.2;
- nodes saved with ``Mesh.SaveParametric=1``: meshio 4.1 refuses them, 2.2 crashes; meshsmooth
  reads the coordinates and drops the parametric ones (moved nodes would not match them);
- msh 2.2 element node tags of 0 become node -1, the last node, silently: refused here;
- msh 2.2 elements with fewer tags than others (none beside elements with two) make it fail
  ("Incompatible cell data"): a missing tag is 0 here, Gmsh's "no tag";
- binary msh 2.2 nodes must be tagged 1..n in order or meshio fails; any positive tags are read
  here (ASCII ones already are);
- ``$NodeData``: binary sections must be tagged 1..n in order or meshio fails, ASCII ones are
  given to the nodes in row order whatever their tags say; here each row goes to the node of its
  tag, and a section that does not give every node one value is skipped with a warning;
- ``$ElementData``: msh 2.2 always fails (block sizes taken as len() of (type, array) pairs),
  and so does a view of some elements only (Gmsh's of the 2D ones); here each row goes to the
  element of its tag, elements without one get NaN, rows of absent elements are ignored (one
  warning), a section with a tag twice is skipped with a warning;
- partitioned msh 4.1 (``$PartitionedEntities``) fails: its elements are on entities that
  $Entities does not list; here they are read with that section's physical groups;
- element node tags are looked up in a table as long as the largest tag (7.9 GB for 16 nodes
  tagged from 1e9; from 5e9 it fails): here a sorted search when the tags are sparse;
- msh 2.2 writes an element once per physical group it is in (a curve in two groups gives every
  line twice); meshsmooth keeps the copies in the file and counts each smoothed element once;
- its msh 4.1 writer keeps one physical group per entity (a curve in two groups loses one) and
  writes "no group" as group 0: meshsmooth writes ``$Entities`` itself;
- writing msh 4.1 from anything that is not Gmsh's own 4.1 output fails with several blocks
  ("Specify entity information"): meshsmooth synthesises one entity per cell block;
- its ASCII ``$NodeData``/``$ElementData`` rows print ``np.float64(0.5)`` under numpy 2, which
  no reader takes: the values are handed to it as Python floats.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import sys
from collections.abc import Callable, Iterator
from functools import partial
from typing import NamedTuple

import meshio
import numpy as np
from meshio import CellBlock
from meshio._common import num_nodes_per_cell
from meshio.gmsh import _gmsh22, _gmsh41

from . import patching
from .errors import MeshFileError
from .gmsh_rewrite import Unmappable, node_tags, sections

_ORIGINAL_ENTITIES = _gmsh41._read_entities
_ORIGINAL_READ_41 = _gmsh41.read_buffer
_ORIGINAL_SKIP_41 = _gmsh41._fast_forward_to_end_block
_ORIGINAL_NODES_22 = _gmsh22._read_nodes
_ORIGINAL_CELLS_22 = (_gmsh22._read_cells_ascii, _gmsh22._read_cells_binary)
_ORIGINAL_ORDER_22 = _gmsh22._gmsh_to_meshio_order
DENSE_SLACK = 1 << 20  # a tag table this much longer than 4 entries per tag is still cheap


def tag_finder(tags: np.ndarray | None) -> Callable[[np.ndarray], np.ndarray]:
    """A function giving the position in ``tags`` of each tag asked for, -1 for one not there.

    A table indexed by tag when the tags are compact (the fast path), else a sorted search: a
    table spans the largest tag (37 GiB for 16 nodes tagged from 5e9), the search the tags."""
    tags = np.asarray([] if tags is None else tags, dtype=np.int64)
    if not len(tags):
        return lambda wanted: np.full(np.shape(wanted), -1, dtype=np.int64)
    top = int(tags.max())
    if tags.min() >= 0 and top <= 4 * len(tags) + DENSE_SLACK:
        table = np.full(top + 2, -1, dtype=np.int64)  # the last entry answers tags outside
        table[tags] = np.arange(len(tags))
        return lambda wanted: table[np.clip(wanted, -1, top + 1)]
    order = np.argsort(tags, kind="stable")
    ordered = tags[order]

    def find(wanted: np.ndarray) -> np.ndarray:
        at = np.minimum(np.searchsorted(ordered, wanted), len(tags) - 1)
        return np.where(ordered[at] == wanted, order[at], -1)

    return find


@dataclasses.dataclass
class _Read:
    """What one read learns for the sections after: node tags, element tags (meshio's order), the
    msh 4.1 encoding (ASCII, size_t size) and the entities of ``$PartitionedEntities``."""

    node_tags: np.ndarray | None = None
    element_tags: np.ndarray | Callable[[], np.ndarray | None] | None = None
    encoding: tuple[bool, int] = (True, 8)
    partitioned: tuple | None = None
    _finder: Callable | None = None

    def elements(self) -> np.ndarray | None:
        """The element tags; msh 2.2's are read when first asked for."""
        if callable(self.element_tags):
            self.element_tags = self.element_tags()
        return self.element_tags

    def find_nodes(self) -> Callable[[np.ndarray], np.ndarray]:
        if self._finder is None:
            self._finder = tag_finder(self.node_tags)
        return self._finder


_STATE: contextvars.ContextVar = contextvars.ContextVar("gmsh_read", default=None)


def _node_positions(tags: np.ndarray) -> np.ndarray:
    """The point index of each element node tag; -1 for a tag in a gap of the node tags (as
    meshio gives it: validation names it), refused for one below 1 or above the largest."""
    where = _STATE.get().find_nodes()(tags)
    if where.size and where.min() < 0:
        missing = np.asarray(tags)[where < 0]
        if missing.min() < 1:
            raise MeshFileError("an element refers to node tag 0 or below (Gmsh node tags start at 1)")
        known = _STATE.get().node_tags
        if known is None or not len(known) or missing.max() > known.max():
            raise MeshFileError(f"an element refers to node tag {int(missing.max())}, which does "
                                "not exist")
    return where


def _entities_all_tagged(f, is_ascii, data_size):
    physical, bounding = _ORIGINAL_ENTITIES(f, is_ascii, data_size)
    return tuple({tag: (tags or [0]) for tag, tags in per_dim.items()} for per_dim in physical), \
        bounding


def _read_41(f, is_ascii, data_size):
    """meshio's msh 4.1 reader, the encoding kept for the sections it skips."""
    _STATE.get().encoding = (is_ascii, data_size)
    return _ORIGINAL_READ_41(f, is_ascii, data_size)


def _skip_or_read(f, block):
    """meshio skips the sections it does not know; ``$PartitionedEntities`` is read on the way
    (a partitioned mesh's nodes and elements are on its entities, not on those of $Entities)."""
    if block == "PartitionedEntities":
        try:
            _STATE.get().partitioned = _partitioned_entities(f, *_STATE.get().encoding)
        except (IndexError, ValueError):  # a count or tag missing: the file ends in it
            raise MeshFileError("the $PartitionedEntities section ends early") from None
    _ORIGINAL_SKIP_41(f, block)


def _partitioned_entities(f, is_ascii, data_size):
    """(physical tags, bounding entities) of each partitioned entity, per dimension, as
    ``_entities_all_tagged`` gives those of ``$Entities``."""
    fromfile = partial(np.fromfile, sep=" " if is_ascii else "")
    size_t = np.dtype(f"u{int(data_size)}")

    def ints():  # a count, then that many ints
        return fromfile(f, np.int32, int(fromfile(f, size_t, 1)[0]))

    fromfile(f, size_t, 1)  # the number of partitions
    fromfile(f, np.int32, 2 * int(fromfile(f, size_t, 1)[0]))  # ghost (entity, partition) pairs
    physical, bounding = ({}, {}, {}, {}), ({}, {}, {}, {})
    for dim, count in enumerate(fromfile(f, size_t, 4)):
        for _ in range(int(count)):
            tag = int(fromfile(f, np.int32, 3)[0])  # then the parent's dimension and tag
            ints()  # its partitions
            fromfile(f, np.float64, 3 if dim == 0 else 6)  # the bounding box
            physical[dim][tag] = [int(t) for t in ints()] or [0]
            if dim > 0:
                bounding[dim][tag] = ints()
    return physical, bounding


def _all_entities(physical, bounding, partitioned):
    if partitioned is None:
        return physical, bounding
    if physical is None:
        return partitioned
    return tuple(tuple({**a, **b} for a, b in zip(mine, theirs, strict=True))
                 for mine, theirs in ((physical, partitioned[0]), (bounding, partitioned[1])))


def _nodes_with_parametric(f, is_ascii, data_size):
    """msh 4.1 ``$Nodes``; parametric coordinates (u, v, w per entity dimension) are skipped."""
    fromfile = partial(np.fromfile, sep=" " if is_ascii else "")
    size_t = np.dtype(f"u{int(data_size)}")
    n_blocks, n_nodes, _, _ = (int(v) for v in fromfile(f, size_t, 4))
    points = np.empty((n_nodes, 3))
    tags = np.empty(n_nodes, dtype=np.int64)
    dim_tags = np.empty((n_nodes, 2), dtype=np.int64)
    start = 0
    for _ in range(n_blocks):
        dim, entity, parametric = (int(v) for v in fromfile(f, np.int32, 3))
        count = int(fromfile(f, size_t, 1)[0])
        stop = start + count
        tags[start:stop] = fromfile(f, size_t, count).astype(np.int64) - 1
        width = 3 + (dim if parametric else 0)
        values = fromfile(f, np.float64, count * width)
        if values.size != count * width:
            raise MeshFileError("the $Nodes section ends early")
        points[start:stop] = values.reshape(count, width)[:, :3]
        dim_tags[start:stop] = dim, entity
        start = stop
    _gmsh41._fast_forward_to_end_block(f, "Nodes")
    _STATE.get().node_tags = tags + 1
    return points, tags, dim_tags


def _element_block(f, fromfile, size_t):
    """(dimension, entity tag, meshio type, rows of element tag and node tags) of one block."""
    dim, entity, gmsh_type = (int(v) for v in fromfile(f, np.int32, 3))
    count = int(fromfile(f, size_t, 1)[0])
    kind = _gmsh41._gmsh_to_meshio_type[gmsh_type]
    width = 1 + num_nodes_per_cell[kind]
    rows = fromfile(f, size_t, count * width)
    if rows.size != count * width:
        raise MeshFileError("the $Elements section ends early")
    return dim, entity, kind, rows.reshape(count, width).astype(np.int64)


def _elements_41(f, point_tags, physical_tags, bounding_entities, is_ascii, data_size, field_data):
    """msh 4.1 ``$Elements``, replacing meshio's: node tags found by ``tag_finder`` (meshio's
    table spans the largest tag), blocks on ``$PartitionedEntities``' entities read (meshio looks
    them up in $Entities and fails), element tags kept for ``$ElementData``."""
    fromfile = partial(np.fromfile, sep=" " if is_ascii else "")
    size_t = np.dtype(f"u{int(data_size)}")
    try:
        blocks = [_element_block(f, fromfile, size_t) for _ in range(int(fromfile(f, size_t, 4)[0]))]
    except (IndexError, ValueError):  # a block header missing: the file ends in it
        raise MeshFileError("the $Elements section ends early") from None
    _gmsh41._fast_forward_to_end_block(f, "Elements")
    _STATE.get().element_tags = np.concatenate([rows[:, 0] for *_, rows in blocks] or [[]])
    physical, bounding = _all_entities(physical_tags, bounding_entities, _STATE.get().partitioned)
    cells, cell_data, cell_sets = [], {}, {name: [] for name in field_data}
    for dim, entity, kind, rows in blocks:
        nodes = _node_positions(rows[:, 1:])
        cells.append(CellBlock(kind, _gmsh41._gmsh_to_meshio_order(kind, nodes)))
        groups = physical[dim].get(entity) if physical else None
        if physical and groups is None:
            raise MeshFileError(f"$Elements has a block on entity ({dim}, {entity}), which no "
                                "$Entities or $PartitionedEntities section lists")
        if groups:
            cell_data.setdefault("gmsh:physical", []).append(np.full(len(rows), groups[0], int))
        cell_data.setdefault("gmsh:geometrical", []).append(np.full(len(rows), entity, int))
        for name, (tag, set_dim, *_) in field_data.items():
            inside = bool(groups) and set_dim == dim and tag in groups
            cell_sets[name].append(np.arange(len(rows) if inside else 0, dtype=size_t))
        if bounding:
            cell_sets.setdefault("gmsh:bounding_entities", []).append(
                bounding[dim].get(entity) if dim > 0 else None)
    return cells, cell_data, cell_sets


def _nodes_22_any_tags(f, is_ascii):
    """msh 2.2 ``$Nodes``: binary records with any positive tags (meshio wants 1..n in order);
    meshio is given stand-in tags, ``_order_checking_tags`` looks up the real ones."""
    if is_ascii:
        points, tags = _ORIGINAL_NODES_22(f, is_ascii)
    else:
        count = int(f.readline().decode())
        record = np.dtype([("tag", _gmsh22.c_int), ("x", _gmsh22.c_double, (3,))])
        data = np.fromfile(f, count=count, dtype=record)
        if len(data) != count:
            raise MeshFileError("the $Nodes section ends early")
        _gmsh22._fast_forward_to_end_block(f, "Nodes")
        points, tags = np.ascontiguousarray(data["x"]), data["tag"]
    if len(tags) and np.min(tags) < 1:
        raise MeshFileError("a node tag is 0 or below (Gmsh node tags start at 1)")
    _STATE.get().node_tags = np.asarray(tags, dtype=np.int64)
    return points, np.arange(2, len(tags) + 2)  # see _order_checking_tags


def _order_checking_tags(cell_type, values):
    """msh 2.2 element node tags (minus 1, as meshio holds them here) as point indices + 1, and 0
    for a tag no node has: meshio's table, made of the tags 2..n+1 ``_nodes_22_any_tags`` gave
    it, turns them into the indices and -1. Its own table would span the largest tag, and turn a
    tag below 1 into node -1 (the last node), silently."""
    return _ORIGINAL_ORDER_22(cell_type, _node_positions(np.asarray(values, dtype=np.int64) + 1) + 1)


def _cells_22_ascii(f, cells, cell_tags, total):
    """meshio's ASCII msh 2.2 elements; their tags are read from the same text again only if an
    ``$ElementData`` section asks for them."""
    start = f.tell()
    _ORIGINAL_CELLS_22[0](f, cells, cell_tags, total)
    _pad_tags(cell_tags)
    _STATE.get().element_tags = partial(_reread, f, start, f.tell(), _line_heads)


def _cells_22_binary(f, cells, cell_tags, total):
    start = f.tell()
    _ORIGINAL_CELLS_22[1](f, cells, cell_tags, total)
    _pad_tags(cell_tags)
    _STATE.get().element_tags = partial(_reread, f, start, f.tell(), _binary_22_tags)


def _pad_tags(cell_tags: dict) -> None:
    """Elements with fewer of the two standard tags (physical, elementary) than others in the file
    get 0 for the missing ones, Gmsh's "no tag": meshio made a tag array per cell type from the
    elements that had one, and refused the file when its length did not match ("Incompatible
    cell data"; Gmsh reads such a file)."""
    width = max((min(len(t), 2) for tags in cell_tags.values() for t in tags), default=0)
    for cell_type, tags in cell_tags.items():
        cell_tags[cell_type] = [t if len(t) >= width else [*t, *[0] * (width - len(t))]
                                for t in tags]


def _reread(f, start: int, stop: int, parse: Callable[[bytes], np.ndarray | None]):
    at = f.tell()
    f.seek(start)
    try:
        return parse(f.read(stop - start))
    finally:
        f.seek(at)


def _line_heads(text: bytes) -> np.ndarray | None:
    """The number each line starts with (msh 2.2 ASCII: the element tag), one digit position
    of every line at a time; None if a line does not start with a digit."""
    chars = np.frombuffer(text, dtype=np.uint8)
    starts = np.concatenate([[0], np.flatnonzero(chars == ord("\n")) + 1])
    starts = starts[starts < len(chars)]
    value, going = np.zeros(len(starts), dtype=np.int64), np.ones(len(starts), dtype=bool)
    for k in range(19):  # digits of an int64
        at = starts + k
        digit = chars[np.minimum(at, len(chars) - 1)].astype(np.int64) - ord("0")
        going &= (at < len(chars)) & (digit >= 0) & (digit <= 9)
        if k == 0 and not going.all():
            return None
        value[going] = 10 * value[going] + digit[going]
    return value


def _binary_22_tags(data: bytes) -> np.ndarray:
    """The element tags of binary msh 2.2 elements: blocks of a (type, count, number of tags)
    header and count records (element tag, tags, node tags)."""
    ints = np.frombuffer(data, dtype=_gmsh22.c_int, count=len(data) // 4)
    pieces, at = [], 0
    while at + 3 <= len(ints):
        gmsh_type, count, n_tags = (int(v) for v in ints[at:at + 3])
        width = 1 + n_tags + num_nodes_per_cell[_gmsh22._gmsh_to_meshio_type[gmsh_type]]
        pieces.append(ints[at + 3:at + 3 + count * width:width])
        at += 3 + count * width
    return np.concatenate(pieces or [[]]).astype(np.int64)


class _Rows(NamedTuple):
    """An ``$ElementData`` section's rows, placed once every element is read."""

    tags: np.ndarray
    values: np.ndarray


def _data_rows(f, tag, is_ascii):
    """(name, tags, values) of a ``$NodeData``/``$ElementData`` section, rows as in the file."""
    names = [f.readline().decode().strip().replace('"', "")
             for _ in range(int(f.readline().decode()))]
    for _ in range(int(f.readline().decode())):
        f.readline()  # real tags (the time)
    integers = [int(f.readline().decode()) for _ in range(int(f.readline().decode()))]
    width, count = integers[1], integers[2]
    if is_ascii:
        rows = np.fromfile(f, count=count * (1 + width), sep=" ").reshape(-1, 1 + width)
        index, values = rows[:, 0].astype(np.int64), rows[:, 1:]
    else:
        rows = np.fromfile(f, count=count, dtype=[("index", _gmsh22.c_int),
                                                  ("values", _gmsh22.c_double, (width,))])
        index, values = rows["index"].astype(np.int64), rows["values"]
    _gmsh22._fast_forward_to_end_block(f, tag)
    return (names[0] if names else tag), index, (values[:, 0] if width == 1 else values)


def _data_by_tag(f, tag, data_dict, data_size, is_ascii):
    """``$NodeData`` rows placed by node tag; ``$ElementData`` rows kept with their tags for
    ``_cell_data_by_tag`` (the element tags may not all be known yet)."""
    name, index, values = _data_rows(f, tag, is_ascii)
    if tag == "ElementData":
        data_dict[name] = _Rows(index, values)
        return
    tags = _STATE.get().node_tags
    where = _STATE.get().find_nodes()(index)
    if tags is None or len(index) != len(tags) or not len(tags) or np.any(where < 0) \
            or len(np.unique(where)) != len(tags):
        _warn(f"$NodeData '{name}' does not give every node one value; not read")
        return
    data = np.empty_like(values)
    data[where] = values
    data_dict[name] = data


def _cell_data_by_tag(cells, raw):
    """meshio's ``cell_data_from_raw``, with ``$ElementData`` rows placed by element tag and the
    sizes of msh 2.2's (type, array) blocks (meshio takes len() of the pair: 2)."""
    sizes = [len(c[1]) if isinstance(c, tuple) else len(c) for c in cells]
    placed = {name: _by_element_tag(name, rows, sum(sizes)) for name, rows in raw.items()}
    return {name: np.split(data, np.cumsum(sizes)[:-1])
            for name, data in placed.items() if data is not None}


def _warn(text: str) -> None:
    """A warning line as meshio's (``reading`` collects them), unwrapped: meshio's console breaks
    lines at 80 columns, and each piece becomes a warning."""
    print(f"Warning: {text}", file=sys.stderr)


def _by_element_tag(name, rows, count):
    """A value for each element from the row of its tag, NaN without one (Gmsh writes views of
    some elements only, e.g. of the 2D ones, and keeps rows of elements the file does not have);
    None, with a warning, if no row fits or a tag has two rows."""
    tags = _STATE.get().elements()
    if tags is None or len(tags) != count or len(np.unique(rows.tags)) != len(rows.tags):
        _warn(f"$ElementData '{name}' does not give each element one row; not read")
        return None
    where = tag_finder(rows.tags)(tags)
    hit = where >= 0
    used = len(np.unique(where[hit]))  # elements repeated in msh 2.2 share a row
    if not used:
        _warn(f"$ElementData '{name}' has no row of an element in the file; not read")
        return None
    said = [] if hit.all() else [f"covers {int(hit.sum())} of {count} elements (others NaN)"]
    said += [f"{len(rows.tags) - used} row(s) of absent elements ignored"] \
        if used < len(rows.tags) else []
    if said:
        _warn(f"$ElementData '{name}': " + "; ".join(said))
    data = np.full((count, *rows.values.shape[1:]), np.nan)
    data[hit] = rows.values[where[hit]]
    return data


@contextlib.contextmanager
def _reset(var: contextvars.ContextVar, token) -> Iterator[None]:
    try:
        yield
    finally:
        var.reset(token)


_READING_FIXES = (
    (_gmsh41, "read_buffer", _read_41),
    (_gmsh41, "_fast_forward_to_end_block", _skip_or_read),
    (_gmsh41, "_read_entities", _entities_all_tagged),
    (_gmsh41, "_read_nodes", _nodes_with_parametric),
    (_gmsh41, "_read_elements", _elements_41),
    (_gmsh41, "_read_data", _data_by_tag),
    (_gmsh41, "cell_data_from_raw", _cell_data_by_tag),
    (_gmsh22, "_read_nodes", _nodes_22_any_tags),
    (_gmsh22, "_read_cells_ascii", _cells_22_ascii),
    (_gmsh22, "_read_cells_binary", _cells_22_binary),
    (_gmsh22, "_gmsh_to_meshio_order", _order_checking_tags),
    (_gmsh22, "_read_data", _data_by_tag),
    (_gmsh22, "cell_data_from_raw", _cell_data_by_tag),
)


@contextlib.contextmanager
def reading_fixes() -> Iterator[None]:
    token = _STATE.set(_Read())
    with _reset(_STATE, token), contextlib.ExitStack() as stack:
        for module, name, fix in _READING_FIXES:
            stack.enter_context(patching.attribute(module, name, fix))
        yield


def _write_entities(fh, cells, tag_data, cell_sets, point_data, binary):
    """The ``$Entities`` section, replacing meshio's: every entity of a node or a cell block, with
    all its physical groups (meshio writes the first only, and writes "no group" as group 0)."""
    geometrical = tag_data["gmsh:geometrical"]
    physical = tag_data.get("gmsh:physical") or [np.zeros(len(g), int) for g in geometrical]
    names = _PHYSICAL_SETS.get()
    groups: dict[tuple[int, int], set[int]] = {}
    bounds: dict[tuple[int, int], list[int]] = {}
    for k, block in enumerate(cells):
        if not len(geometrical[k]):
            continue
        key = (CELL_DIM.get(block.type, 3), int(np.asarray(geometrical[k])[0]))
        found = groups.setdefault(key, set())
        found |= {int(t) for t in np.unique(physical[k])} - {0}
        found |= {tag for tag, dim, members in names if dim == key[0] and len(members[k])}
        bounding = cell_sets.get("gmsh:bounding_entities", [None] * len(cells))[k]
        if bounding is not None and np.ndim(bounding) == 1:
            bounds[key] = [int(b) for b in bounding]
    for dim, tag in np.unique(np.asarray(point_data["gmsh:dim_tags"]).reshape(-1, 2), axis=0):
        groups.setdefault((int(dim), int(tag)), set())
    entities = sorted(groups)
    counts = [sum(1 for d, _ in entities if d == dim) for dim in range(4)]
    fh.write(b"$Entities\n")
    if binary:
        np.array(counts, dtype=_gmsh41.c_size_t).tofile(fh)
    else:
        fh.write((" ".join(map(str, counts)) + "\n").encode())
    for dim, tag in entities:
        tags, bound = sorted(groups[(dim, tag)]), bounds.get((dim, tag), [])
        if binary:
            np.array([tag], dtype=_gmsh41.c_int).tofile(fh)
            np.zeros(3 if dim == 0 else 6, dtype=_gmsh41.c_double).tofile(fh)
            np.array([len(tags)], dtype=_gmsh41.c_size_t).tofile(fh)
            np.array(tags, dtype=_gmsh41.c_int).tofile(fh)
            if dim > 0:
                np.array([len(bound)], dtype=_gmsh41.c_size_t).tofile(fh)
                np.array(bound, dtype=_gmsh41.c_int).tofile(fh)
        else:
            fields = [tag] + [0] * (3 if dim == 0 else 6) + [len(tags)] + tags
            fields += [len(bound)] + bound if dim > 0 else []
            fh.write((" ".join(map(str, fields)) + "\n").encode())
    if binary:
        fh.write(b"\n")
    fh.write(b"$EndEntities\n")


_PHYSICAL_SETS: contextvars.ContextVar = contextvars.ContextVar("physical_sets", default=())


def physical_sets(mesh: meshio.Mesh) -> tuple:
    """(physical tag, dim, per-block members) of each physical name meshio made a cell set of."""
    return tuple((int(v[0]), int(v[1]), mesh.cell_sets[k]) for k, v in mesh.field_data.items()
                 if k in mesh.cell_sets and len(v) >= 2)


_ORIGINAL_WRITE_DATA = _gmsh22._write_data


def _write_data_as_floats(fh, tag, name, data, binary):
    values = data if binary else np.asarray(data, dtype=np.float64).astype(object)
    _ORIGINAL_WRITE_DATA(fh, tag, name, values, binary)


@contextlib.contextmanager
def writing_fixes(mesh: meshio.Mesh) -> Iterator[None]:
    token = _PHYSICAL_SETS.set(physical_sets(mesh))
    try:
        with patching.attribute(_gmsh41, "_write_entities", _write_entities), \
                patching.attribute(_gmsh41, "_write_data", _write_data_as_floats), \
                patching.attribute(_gmsh22, "_write_data", _write_data_as_floats):
            yield
    finally:
        _PHYSICAL_SETS.reset(token)


def parametric_22_to_plain(data: bytes) -> bytes:
    """An ASCII msh 2.2 ``$ParametricNodes`` section as plain ``$Nodes`` (tag x y z)."""
    head, sep, rest = data.partition(b"$ParametricNodes\n")
    if not sep:
        return data
    body, sep, tail = rest.partition(b"$EndParametricNodes")
    if not sep:
        raise MeshFileError("$ParametricNodes has no end")
    lines = body.split(b"\n")
    nodes = [b" ".join(line.split()[:4]) for line in lines[1:] if line.strip()]
    return head + b"$Nodes\n" + lines[0].strip() + b"\n" + b"\n".join(nodes) + b"\n$EndNodes" + tail


def is_parametric_22_binary(data: bytes) -> bool:
    return b"$ParametricNodes" in data[:4096] and header(data)[1]


# the sections meshio's Gmsh readers turn into the mesh; what else a file holds its writers leave out
MESHIO_READS = {b"MeshFormat", b"PhysicalNames", b"Entities", b"Nodes", b"ParametricNodes",
                b"Elements", b"Periodic", b"NodeData", b"ElementData"}


def unread_sections(data: bytes) -> tuple[list[str], list[str]]:
    """The names of the file's sections meshio does not read ($Comments, $ElementNodeData, a
    program's own), in order, and of its $NodeData/$ElementData views that come more than once
    (time steps, or two views of one name: meshio keeps the last)."""
    unread, views = [], []
    try:
        for name, _, body in sections(data):
            if name not in MESHIO_READS and name.decode(errors="replace") not in unread:
                unread.append(name.decode(errors="replace"))
            elif name in (b"NodeData", b"ElementData"):
                lines = data[body : body + 512].split(b"\n", 2)
                views.append(lines[1].strip().strip(b'"').decode(errors="replace") if len(lines) > 1 else "")
    except Unmappable:
        pass
    return unread, sorted({v for v in views if views.count(v) > 1})


def shared_names(data: bytes) -> list[str]:
    """A note on the physical names that name two groups (Gmsh allows a curve and a surface group
    "wall"): meshio keeps one group per name, so only the same Gmsh version keeps both."""
    body = None
    try:  # Gmsh writes the names before the nodes: no walk through the rest of a large file
        for name, _, start in sections(data):
            if name == b"PhysicalNames":
                body = start
            if name in (b"PhysicalNames", b"Nodes", b"ParametricNodes", b"Elements"):
                break
    except Unmappable:
        pass
    if body is None:
        return []
    lines = data[body : data.find(b"$EndPhysicalNames", body)].decode(errors="replace").splitlines()
    names = [line.split(None, 2)[2].strip().strip('"') for line in lines[1:] if len(line.split(None, 2)) == 3]
    shared = sorted({name for name in names if names.count(name) > 1})
    if not shared:
        return []
    return [f"the physical name(s) {', '.join(shared)} name more than one group: outputs other than "
            "this Gmsh version keep one group per name"]


def header(data: bytes) -> tuple[str, bool]:
    """(meshio writer name, binary) from ``$MeshFormat`` (after any ``$Comments`` sections)."""
    fields = _format_fields(data)
    return ("gmsh22" if fields[0].startswith(b"2") else "gmsh"), fields[1] == b"1"


def is_msh40(data: bytes) -> bool:
    """Whether the file is msh 4.0 (Gmsh writes its version as ``4``)."""
    try:
        return float(_format_fields(data)[0]) == 4.0
    except (MeshFileError, ValueError):
        return False


def _format_fields(data: bytes) -> list[bytes]:
    start = data.find(b"$MeshFormat") if data.lstrip().startswith(b"$Comments") else 0
    lines = data[max(start, 0) : max(start, 0) + 256].split(b"\n")
    fields = lines[1].split() if len(lines) > 1 else []
    if not lines[0].strip().startswith(b"$MeshFormat") or len(fields) < 2:
        raise MeshFileError("no valid $MeshFormat header")
    return fields


CELL_DIM = {"vertex": 0, "line": 1, "line3": 1, "triangle": 2, "triangle6": 2, "quad": 2,
            "quad8": 2, "quad9": 2, "tetra": 3, "tetra10": 3, "hexahedron": 3,
            "hexahedron20": 3, "hexahedron27": 3, "wedge": 3, "wedge15": 3, "pyramid": 3,
            "pyramid13": 3}


def with_entities(mesh: meshio.Mesh) -> meshio.Mesh:
    """A copy of a mesh that did not come from msh 4.1, with the entity information meshio's 4.1
    writer needs: one entity per cell block (its ``gmsh:geometrical`` tag, or a new one), the
    blocks split to one physical and geometrical tag each (an entity holds its physical tags for
    all its elements: a msh 2.2 block of the lines of two groups put every line in both)."""
    mesh = _one_tag_pair_per_block(mesh)
    cells = list(mesh.cells)
    dims = [CELL_DIM.get(b.type, 3) for b in cells]
    geometrical = mesh.cell_data.get("gmsh:geometrical")
    tags, used = [], {d: set() for d in range(4)}
    for k, dim in enumerate(dims):
        wanted = int(np.asarray(geometrical[k])[0]) if geometrical is not None and len(cells[k].data) else 0
        tag = wanted if wanted > 0 and wanted not in used[dim] else max(used[dim] | {0}) + 1
        used[dim].add(tag)
        tags.append(tag)
    # every node on one entity (the first of the highest dimension): meshio writes nodes grouped
    # by entity, so this keeps their order (Gmsh accepts nodes classified on any entity)
    top = int(np.argmax(dims))
    dim_tags = np.tile([dims[top], tags[top]], (len(mesh.points), 1))
    cell_data = {k: list(v) for k, v in mesh.cell_data.items()}
    cell_data["gmsh:geometrical"] = [np.full(len(b.data), t) for b, t in zip(cells, tags, strict=True)]
    physical = cell_data.get("gmsh:physical") or [np.zeros(len(b.data), int) for b in cells]
    cell_data["gmsh:physical"] = physical
    point_data = dict(mesh.point_data) | {"gmsh:dim_tags": dim_tags}
    return meshio.Mesh(mesh.points, cells, point_data=point_data, cell_data=cell_data,
                       field_data=dict(mesh.field_data),
                       cell_sets={k: v for k, v in mesh.cell_sets.items()
                                  if k != "gmsh:bounding_entities"})


def with_group_copies(mesh: meshio.Mesh) -> meshio.Mesh:
    """A mesh for msh 2.2, which holds one physical tag per element: the elements of a physical
    group (its cell set, as meshio reads msh 4.1) that carry another group's tag are added once
    more with its tag, as Gmsh writes them (a curve in two groups lost the second one)."""
    physical = mesh.cell_data.get("gmsh:physical")
    if physical is None:
        return mesh
    cells, data = list(mesh.cells), {name: list(arrays) for name, arrays in mesh.cell_data.items()}
    for name, (tag, _) in ((n, v) for n, v in mesh.field_data.items() if n in mesh.cell_sets):
        for k, block in enumerate(mesh.cells):
            members = np.asarray(mesh.cell_sets[name][k], dtype=np.int64)
            others = members[np.asarray(physical[k])[members] != tag]
            if len(others):
                cells.append(meshio.CellBlock(block.type, np.asarray(block.data)[others]))
                for key, arrays in mesh.cell_data.items():
                    values = np.asarray(arrays[k])[others]
                    data[key].append(np.full_like(values, tag) if key == "gmsh:physical" else values)
    if len(cells) == len(mesh.cells):
        return mesh
    return meshio.Mesh(mesh.points, cells, point_data=dict(mesh.point_data), cell_data=data,
                       field_data=dict(mesh.field_data), gmsh_periodic=mesh.gmsh_periodic)


def _one_tag_pair_per_block(mesh: meshio.Mesh) -> meshio.Mesh:
    """``mesh`` with each cell block split by its elements' (physical, geometrical) tags, the
    parts in the order they first appear, each element's order kept; cell data and cell sets
    follow their elements."""
    tags = [mesh.cell_data[k] for k in ("gmsh:physical", "gmsh:geometrical") if k in mesh.cell_data]
    if not tags:
        return mesh
    cells, data = [], {name: [] for name in mesh.cell_data}
    sets = {name: [] for name in mesh.cell_sets if name != "gmsh:bounding_entities"}
    for k, block in enumerate(mesh.cells):
        keys = np.stack([np.asarray(t[k]).reshape(-1) for t in tags], axis=1)
        _, first, group = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        rank = np.empty(len(first), dtype=np.int64)
        rank[np.argsort(first)] = np.arange(len(first))
        group = rank[group.reshape(-1)]
        order = np.argsort(group, kind="stable")
        bounds = np.cumsum(np.bincount(group, minlength=len(first)))[:-1]
        position = np.empty(len(group), dtype=np.int64)  # each element's index in its part
        position[order] = np.arange(len(group)) - np.concatenate([[0], bounds])[group[order]]
        parts = np.split(order, bounds)
        cells += [meshio.CellBlock(block.type, np.asarray(block.data)[part]) for part in parts]
        for name, arrays in mesh.cell_data.items():
            data[name] += [np.asarray(arrays[k])[part] for part in parts]
        for name in sets:
            members = np.asarray(mesh.cell_sets[name][k], dtype=np.int64)
            by_part = members[np.argsort(group[members], kind="stable")]
            counts = np.bincount(group[members], minlength=len(first))
            sets[name] += [position[m] for m in np.split(by_part, np.cumsum(counts)[:-1])]
    return meshio.Mesh(mesh.points, cells, point_data=dict(mesh.point_data), cell_data=data,
                       field_data=dict(mesh.field_data), cell_sets=sets)


def periodic_nodes(periodic: list, data: bytes, n_points: int) -> np.ndarray:
    """The point indices of every node in a periodic pair (both sides).

    meshio gives the pairs as node tag - 1, which is the index only when the tags run 1..n;
    the tags of ``$Nodes`` map them back whatever the numbering."""
    pairs = np.concatenate([np.asarray(p[3], dtype=np.int64).reshape(-1) for p in periodic])
    where, found = _tag_indices(pairs + 1, data, n_points)
    return np.unique(where[found])


def periodic_by_index(periodic: list, data: bytes, n_points: int) -> list:
    """meshio's periodic links with their pairs as point index (what its writers add 1 to for the
    nodes' new tags 1..n): written as they were read, with the file's tags, every pair of a file
    whose tags do not run 1..n named nodes that were not in the output. Pairs of nodes not found
    are left out. ``$Nodes`` is read once for all links (a model has dozens)."""
    pairs = [np.asarray(p, dtype=np.int64).reshape(-1, 2) for _, _, _, p in periodic]
    wanted = np.concatenate([p.reshape(-1) for p in pairs]) + 1 if pairs else np.zeros(0, np.int64)
    where, found = _tag_indices(wanted, data, n_points)
    bounds = np.cumsum([0] + [2 * len(p) for p in pairs])
    out = []
    for (dim, tags, affine, _), start, stop in zip(periodic, bounds[:-1], bounds[1:], strict=True):
        keep = found[start:stop].reshape(-1, 2).all(axis=1)
        out.append([dim, tags, affine, where[start:stop].reshape(-1, 2)[keep]])
    return out


def _tag_indices(tags_wanted: np.ndarray, data: bytes, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Per node tag wanted, its point index (by the tags of ``$Nodes``) and whether it is there."""
    try:
        tags = node_tags(data)
    except Unmappable:
        tags = np.arange(1, n_points + 1)
    if not len(tags):
        return np.zeros(len(tags_wanted), dtype=np.int64), np.zeros(len(tags_wanted), dtype=bool)
    order = np.argsort(tags)
    where = np.clip(np.searchsorted(tags[order], tags_wanted), 0, len(tags) - 1)
    return order[where], tags[order][where] == tags_wanted
