"""Around meshio's Gmsh reader and writer.

What meshio 5.3.5 gets wrong, verified with files Gmsh 4.15 wrote:

- msh 4.1 saved with ``Mesh.SaveAll=1`` while only some entities are in physical groups: meshio
  builds ``gmsh:physical`` for the tagged blocks only and fails ("Incompatible cell data");
  meshsmooth gives untagged entities the physical tag 0, as meshio does for msh 2.2;
- nodes saved with ``Mesh.SaveParametric=1``: meshio 4.1 refuses them, 2.2 crashes; meshsmooth
  reads the coordinates and drops the parametric ones (moved nodes would not match them);
- msh 2.2 element node tags of 0 become node -1, the last node, silently: refused here;
- binary msh 2.2 nodes must be tagged 1..n in order or meshio fails; any positive tags are read
  here (ASCII ones already are);
- ``$NodeData``: binary sections must be tagged 1..n in order or meshio fails, ASCII ones are
  given to the nodes in row order whatever their tags say; here each row goes to the node of its
  tag, and a section that does not give every node one value is skipped with a warning;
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
from collections.abc import Iterator
from functools import partial
from unittest import mock

import meshio
import numpy as np
from meshio.gmsh import _gmsh22, _gmsh41

from .errors import MeshFileError
from .gmsh_rewrite import Unmappable, node_tags

_ORIGINAL_ENTITIES = _gmsh41._read_entities
_NODE_TAGS: contextvars.ContextVar = contextvars.ContextVar("node_tags", default=None)


def _entities_all_tagged(f, is_ascii, data_size):
    physical, bounding = _ORIGINAL_ENTITIES(f, is_ascii, data_size)
    return tuple({tag: (tags or [0]) for tag, tags in per_dim.items()} for per_dim in physical), \
        bounding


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
    _NODE_TAGS.set(tags + 1)
    return points, tags, dim_tags


def _nodes_22_any_tags(f, is_ascii):
    """msh 2.2 ``$Nodes``: binary records with any positive tags (meshio wants 1..n in order)."""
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
    _NODE_TAGS.set(np.asarray(tags, dtype=np.int64))
    return points, tags


_ORIGINAL_DATA = _gmsh22._read_data


def _data_by_tag(f, tag, data_dict, data_size, is_ascii):
    """``$NodeData`` rows placed by node tag; ``$ElementData`` as meshio reads it."""
    if tag != "NodeData":
        return _ORIGINAL_DATA(f, tag, data_dict, data_size, is_ascii)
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
    tags = _NODE_TAGS.get()
    name = names[0] if names else "NodeData"
    if tags is None or len(index) != len(tags) or not len(tags):
        _gmsh22.warn(f"$NodeData '{name}' does not give every node one value; not read")
        return
    lookup = np.full(max(int(tags.max()), int(index.max(initial=0))) + 1, -1)
    lookup[tags] = np.arange(len(tags))
    where = lookup[np.clip(index, 0, len(lookup) - 1)]
    if np.any(index < 0) or np.any(where < 0) or len(np.unique(where)) != len(tags):
        _gmsh22.warn(f"$NodeData '{name}' does not give every node one value; not read")
        return
    data = np.empty_like(values)
    data[where] = values
    data_dict[name] = data[:, 0] if width == 1 else data


_ORIGINAL_NODES_22 = _gmsh22._read_nodes
_ORIGINAL_ORDER_22 = _gmsh22._gmsh_to_meshio_order


def _order_checking_tags(cell_type, values):
    """msh 2.2 elements still hold node tags here: a tag below 1 would become node -1 (the last
    node) in meshio's lookup, silently."""
    if np.size(values) and np.min(values) < 0:  # tags minus 1 by now
        raise MeshFileError("an element refers to node tag 0 or below (Gmsh node tags start at 1)")
    return _ORIGINAL_ORDER_22(cell_type, values)


@contextlib.contextmanager
def _reset(var: contextvars.ContextVar, token) -> Iterator[None]:
    try:
        yield
    finally:
        var.reset(token)


@contextlib.contextmanager
def reading_fixes() -> Iterator[None]:
    token = _NODE_TAGS.set(None)
    with _reset(_NODE_TAGS, token), mock.patch.object(_gmsh41, "_read_entities", _entities_all_tagged), \
            mock.patch.object(_gmsh41, "_read_nodes", _nodes_with_parametric), \
            mock.patch.object(_gmsh22, "_read_nodes", _nodes_22_any_tags), \
            mock.patch.object(_gmsh22, "_read_data", _data_by_tag), \
            mock.patch.object(_gmsh41, "_read_data", _data_by_tag), \
            mock.patch.object(_gmsh22, "_gmsh_to_meshio_order", _order_checking_tags):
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
        with mock.patch.object(_gmsh41, "_write_entities", _write_entities), \
                mock.patch.object(_gmsh41, "_write_data", _write_data_as_floats), \
                mock.patch.object(_gmsh22, "_write_data", _write_data_as_floats):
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


def header(data: bytes) -> tuple[str, bool]:
    """(meshio writer name, binary) from ``$MeshFormat``."""
    lines = data[:256].split(b"\n")
    fields = lines[1].split() if len(lines) > 1 else []
    if not lines[0].strip().startswith(b"$MeshFormat") or len(fields) < 2:
        raise MeshFileError("no valid $MeshFormat header")
    return ("gmsh22" if fields[0].startswith(b"2") else "gmsh"), fields[1] == b"1"


CELL_DIM = {"vertex": 0, "line": 1, "line3": 1, "triangle": 2, "triangle6": 2, "quad": 2,
            "quad8": 2, "quad9": 2, "tetra": 3, "tetra10": 3, "hexahedron": 3,
            "hexahedron20": 3, "hexahedron27": 3, "wedge": 3, "wedge15": 3, "pyramid": 3,
            "pyramid13": 3}


def with_entities(mesh: meshio.Mesh) -> meshio.Mesh:
    """A copy of a mesh that did not come from msh 4.1, with the entity information meshio's 4.1
    writer needs: one entity per cell block (its ``gmsh:geometrical`` tag, or a new one)."""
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


def periodic_nodes(periodic: list, data: bytes, n_points: int) -> np.ndarray:
    """The point indices of every node in a periodic pair (both sides).

    meshio gives the pairs as node tag - 1, which is the index only when the tags run 1..n;
    the tags of ``$Nodes`` map them back whatever the numbering."""
    pairs = np.concatenate([np.asarray(p[3], dtype=np.int64).reshape(-1) for p in periodic]) + 1
    try:
        tags = node_tags(data)
    except Unmappable:
        tags = np.arange(1, n_points + 1)
    order = np.argsort(tags)
    where = np.searchsorted(tags[order], pairs)
    where = np.clip(where, 0, max(len(tags) - 1, 0))
    found = tags[order][where] == pairs if len(tags) else np.zeros(len(pairs), dtype=bool)
    return np.unique(order[where[found]])
