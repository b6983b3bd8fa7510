"""Gmsh to Gmsh in the same version and encoding: the input file with only node coordinates changed.

meshio's writers renumber node and element tags from 1 and rebuild every section; here the input's
bytes are copied and, inside ``$Nodes`` (``$ParametricNodes`` in msh 2.2), only the coordinates
that moved are replaced: every tag, entity, physical name and every other section stays byte for
byte. Layouts (the Gmsh reference manual, "MSH file format"):

- msh 2.x ASCII ``tag x y z`` per node; binary ``int tag, double x y z`` records (data-size 8);
  ``$ParametricNodes`` (ASCII only) ``tag x y z dim entity [u [v]]``;
- msh 4.1 ``numBlocks numNodes minTag maxTag``, then per entity block ``dim entity parametric
  count``, ``count`` tags, ``count`` coordinate rows of ``3 + dim * parametric`` doubles; binary
  tags and counts are ``size_t`` of the header's data-size bytes.

Binary files are read in the byte order the ``$MeshFormat`` int 1 shows. A moved node's
parametric coordinates no longer match its position: in msh 4.1 an entity block with a moved
node is written with ``parametric = 0`` and without them (the other blocks keep theirs); msh 2.x
cannot drop them for single nodes, so a ``$ParametricNodes`` section with a moved node on a curve
or surface is written as plain ``$Nodes``. Both give one warning line.

Meshio's point ``k`` is the ``k``-th node of ``$Nodes`` in both versions; the coordinates parsed
here must equal those meshio read, or the file is not rewritten (``Unmappable``).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from .errors import Source

_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[list(b" \t\n\r\v\f")] = True
_NON_SPACE = re.compile(rb"\S")


class Unmappable(Exception):
    """The file's ``$Nodes`` cannot be matched to the nodes meshio read; the reason is the text."""


@dataclass
class _Nodes:
    """Where each node's coordinates are in the file, and what a parametric drop removes."""

    coords: np.ndarray  # (n, 3) float64, as parsed from the file
    at: np.ndarray  # (n, 3) int64: token index (ASCII) or byte offset (binary) of x, y, z
    tags: np.ndarray  # (n,) int64 node tags in file order
    blocks: list[_Block] = field(default_factory=list)  # the 4.1 blocks with parametric data
    classified: np.ndarray | None = None  # 2.x $ParametricNodes: (n, 2) dim, entity; dim 1, 2
    # carry u (v)


@dataclass
class _Block:
    """A msh 4.1 entity block with parametric coordinates: nodes[start:stop]."""

    entity: tuple[int, int]
    start: int
    stop: int
    flag: int  # token index / byte offset of the parametric flag
    extra: np.ndarray  # (count, 2) per row: first and last token of u, v, w / their byte span


def rewrite(source: Source, points: np.ndarray) -> tuple[Iterable[bytes], list[str]]:
    """The source file with the coordinates of the moved nodes replaced, as pieces to write one
    after another (a binary file's patched copy; a text file's pieces made as they are asked for,
    every check done before), and warnings."""
    data = source.data
    version, binary, order, nodes, span = _parse_nodes(data)
    if binary != source.binary:
        raise Unmappable("the file's encoding is not the one it was read with")
    _one_mesh(data)
    original = np.asarray(source.nodes, dtype=np.float64)
    if nodes.coords.shape != original.shape or not np.array_equal(nodes.coords, original):
        raise Unmappable("the $Nodes section does not hold the nodes that were read")
    new = np.asarray(points, dtype=np.float64)[:, :3]
    if new.shape != original.shape:
        raise Unmappable("the mesh has not the nodes that were read")
    moved = new != original
    moved_nodes = moved.any(axis=1)
    stale = [b for b in nodes.blocks if moved_nodes[b.start:b.stop].any()]
    entities = {b.entity for b in stale}
    to_plain = False
    if nodes.classified is not None:
        hit = moved_nodes & (nodes.classified[:, 0] > 0)
        entities |= {(d, t) for d, t in np.unique(nodes.classified[hit], axis=0).tolist()}
        to_plain = bool(hit.any())
    if binary:
        out = _patch_binary(data, nodes, new, moved, stale, order)
    else:
        out = _patch_ascii(data, span, nodes, new, moved, stale, to_plain)
    return out, _stale_warning(sorted(entities), version)


def nodes_twice(data: bytes) -> bool:
    """Whether a Gmsh file has more than one nodes section (Gmsh saves the mesh again before each
    view appended with ``PostProcessing.SaveMesh``, and reads the last copy)."""
    try:
        names = [name for name, _, _ in sections(data)]
    except Unmappable:
        return False
    return names.count(b"Nodes") + names.count(b"ParametricNodes") > 1


def _one_mesh(data: bytes) -> None:
    """Refuse to rewrite a file that holds its nodes twice: only the first copy was rewritten,
    so the output read back unsmoothed."""
    if nodes_twice(data):
        raise Unmappable("the file holds its nodes twice (a mesh saved again with each appended "
                         "view?)")


def node_tags(data: bytes) -> np.ndarray:
    """The node tags of a Gmsh file's ``$Nodes`` in file order (meshio's point order)."""
    return _parse_nodes(data)[3].tags


def _parse_nodes(data: bytes):
    """(version, binary, byte order, nodes, ASCII token span) of the file's ``$Nodes``."""
    version, binary, size, order = _mesh_format(data)
    head, body = _section(data, (b"Nodes", b"ParametricNodes"))
    parametric_22 = data[head:body].strip() == b"$ParametricNodes"
    if version.startswith(b"2"):
        nodes, span = (_binary_22(data, body, size, order) if binary
                       else _ascii_22(data, body, parametric_22))
    elif version == b"4.1":
        nodes, span = (_binary_41(data, body, size, order) if binary else _ascii_41(data, body))
    else:
        raise Unmappable(f"msh {version.decode(errors='replace')} is not rewritten")
    return version, binary, order, nodes, span


def _mesh_format(data: bytes) -> tuple[bytes, bool, int, str]:
    """(version, binary, data-size, byte order) from ``$MeshFormat``."""
    _, body = _section(data, (b"MeshFormat",))
    line_end = data.find(b"\n", body)
    fields = data[body:line_end].split()
    if len(fields) < 3 or fields[1] not in (b"0", b"1"):
        raise Unmappable("no valid $MeshFormat header")
    binary, size = fields[1] == b"1", int(fields[2])
    order = "<"
    if binary:
        one = data[line_end + 1:line_end + 5]
        order = {b"\x01\x00\x00\x00": "<", b"\x00\x00\x00\x01": ">"}.get(one, "")
        if not order:
            raise Unmappable("the binary $MeshFormat has no int 1 to tell the byte order")
    return fields[0], binary, size, order


def sections(data: bytes, pos: int = 0) -> Iterator[tuple[bytes, int, int]]:
    """(name, offset of the header line, offset of the body) of every section in order from
    ``pos``; each is skipped to its ``$End`` line, as meshio and Gmsh do (``Unmappable`` where
    that fails)."""
    while True:
        found = _NON_SPACE.search(data, pos)
        start = found.start() if found else len(data)
        end = data.find(b"\n", start)
        if start >= len(data) or end < 0:
            return
        name = data[start:end].strip()
        if not name.startswith(b"$"):
            raise Unmappable(f"unexpected line outside a section at byte {start}")
        yield name[1:], start, end + 1
        pos = _end_of(data, name[1:], end + 1)


def _section(data: bytes, names: tuple[bytes, ...]) -> tuple[int, int]:
    """(offset of the header line, offset of the body) of the first section named one of
    ``names``."""
    for name, start, body in sections(data):
        if name in names:
            return start, body
    raise Unmappable(f"no ${names[0].decode()} section")


def _end_of(data: bytes, name: bytes, pos: int) -> int:
    """The offset after the ``$End<name>`` line at or after ``pos``."""
    marker = b"$End" + name
    while True:
        found = data.find(marker, pos)
        if found < 0:
            raise Unmappable(f"${name.decode(errors='replace')} has no end")
        after = found + len(marker)
        if (found == 0 or data[found - 1:found] in b"\n\r \t") and \
                (after == len(data) or data[after:after + 1] in b"\n\r \t"):
            line_end = data.find(b"\n", after)
            return len(data) if line_end < 0 else line_end + 1
        pos = after


TOKEN_CHUNK = 1 << 20  # bytes of text per piece of ``_tokens``: its temporaries are ~5x that


def _tokens(data: bytes, start: int, stop: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts, ends, values) of the whitespace-separated numbers in data[start:stop], found
    ``TOKEN_CHUNK`` bytes at a time (cut at whitespace)."""
    pieces, a = [], start
    while a < stop:
        b = min(a + TOKEN_CHUNK, stop)
        while b < stop and not _WHITESPACE[data[b]]:
            b += 1
        pieces.append(_chunk_tokens(data, a, b))
        a = b
    if not pieces:
        return np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0)
    return tuple(np.concatenate(part) for part in zip(*pieces, strict=True))


def _chunk_tokens(data: bytes, start: int, stop: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    chars = np.frombuffer(data, dtype=np.uint8, count=stop - start, offset=start)
    space = np.concatenate([[True], _WHITESPACE[chars], [True]])
    starts = np.flatnonzero(space[:-1] & ~space[1:])
    ends = np.flatnonzero(~space[:-1] & space[1:])
    with warnings.catch_warnings():  # numpy warns where it stops at text that is no number
        warnings.simplefilter("ignore")
        values = np.fromstring(data[start:stop], dtype=np.float64, sep=" ")
    if len(values) != len(starts):
        raise Unmappable("$Nodes holds text that is not a number")
    return starts + start, ends + start, values


def _tags(data: bytes, starts: np.ndarray, ends: np.ndarray, values: np.ndarray,
          which: np.ndarray) -> np.ndarray:
    """The node tags at token positions ``which``: from the parsed doubles, or where one is 2^53
    or more (msh 4.1 tags are size_t) from the text, which doubles cannot hold (neighbouring tags
    became one; from 2^63 negative); uint64 from 2^63."""
    approx = values[which]
    if not len(approx) or np.abs(approx).max() < 2.0**53:
        return approx.astype(np.int64)
    try:
        exact = [int(data[starts[k]:ends[k]]) for k in which]
    except ValueError:
        raise Unmappable("$Nodes holds a node tag that is no whole number") from None
    return np.array(exact, dtype=np.uint64 if max(exact) >= 2**63 else np.int64)


def _ascii_body(data: bytes, body: int, name: bytes) -> int:
    stop = data.find(b"\n$End" + name, body - 1)
    if stop < 0:
        raise Unmappable(f"${name.decode()} has no end")
    return stop


def _ascii_22(data: bytes, body: int, parametric: bool):
    name = b"ParametricNodes" if parametric else b"Nodes"
    starts, ends, values = _tokens(data, body, _ascii_body(data, body, name))
    n = int(values[0]) if len(values) else -1
    if not parametric:
        if n < 0 or len(values) != 1 + 4 * n:
            raise Unmappable("the $Nodes count does not match its data")
        at = 1 + 4 * np.arange(n)[:, None] + np.arange(1, 4)
        return _Nodes(values[at], at, _tags(data, starts, ends, values, at[:, 0] - 1)), (starts, ends)
    fields = values.tolist()
    first, classified, t = np.empty(n, dtype=np.int64), np.full((n, 2), -1, dtype=np.int64), 1
    for k in range(n):  # records have 6 + (dim if dim is 1 or 2) numbers
        if t + 6 > len(fields):
            raise Unmappable("$ParametricNodes ends early")
        dim = int(fields[t + 4])
        first[k] = t
        if dim in (1, 2):
            classified[k] = dim, int(fields[t + 5])
        t += 6 + (dim if dim in (1, 2) else 0)
    if t != len(fields):
        raise Unmappable("the $ParametricNodes count does not match its data")
    at = first[:, None] + np.arange(1, 4)
    return (_Nodes(values[at], at, _tags(data, starts, ends, values, first), classified=classified),
            (starts, ends))


def _ascii_41(data: bytes, body: int):
    starts, ends, values = _tokens(data, body, _ascii_body(data, body, b"Nodes"))
    if len(values) < 4:
        raise Unmappable("$Nodes ends early")
    n_blocks, n_nodes = int(values[0]), int(values[1])
    at, tags, blocks, t, node = [], [], [], 4, 0
    for _ in range(n_blocks):
        if t + 4 > len(values):
            raise Unmappable("$Nodes ends early")
        dim, entity, parametric, count = (int(v) for v in values[t:t + 4])
        width = 3 + (dim if parametric else 0)
        rows = t + 4 + count + width * np.arange(count)
        tags.append(_tags(data, starts, ends, values, np.arange(t + 4, t + 4 + count)))
        at.append(rows[:, None] + np.arange(3))
        if parametric and dim > 0:
            blocks.append(_Block((dim, entity), node, node + count, t + 2,
                                 np.stack([rows + 3, rows + width - 1], axis=1)))
        t, node = t + 4 + count * (1 + width), node + count
    if t != len(values) or node != n_nodes:
        raise Unmappable("the $Nodes counts do not match its data")
    at = np.concatenate(at) if at else np.empty((0, 3), dtype=np.int64)
    wide = any(t.dtype == np.uint64 for t in tags)  # one type for all: mixed, they became floats
    tags = (np.concatenate([t.astype(np.uint64) if wide else t for t in tags]) if tags
            else np.empty(0, dtype=np.int64))
    return _Nodes(values[at], at, tags, blocks), (starts, ends)


def _binary_22(data: bytes, body: int, size: int, order: str):
    if size != 8:
        raise Unmappable(f"msh 2 binary with data-size {size} (only 8 exists)")
    line_end = data.find(b"\n", body)
    n = int(data[body:line_end])
    record = np.dtype([("tag", f"{order}i4"), ("x", f"{order}f8", (3,))])
    first = line_end + 1
    if first + n * record.itemsize > len(data):
        raise Unmappable("$Nodes ends early")
    records = np.frombuffer(data, dtype=record, count=n, offset=first)
    _check_end(data, first + n * record.itemsize)
    at = first + record.itemsize * np.arange(n)[:, None] + 4 + 8 * np.arange(3)
    return _Nodes(records["x"].astype(np.float64), at, records["tag"].astype(np.int64)), None


def _binary_41(data: bytes, body: int, size: int, order: str):
    size_t, int_t, double = np.dtype(f"{order}u{size}"), np.dtype(f"{order}i4"), np.dtype(f"{order}f8")

    def read(dtype, count, offset):
        if offset + count * dtype.itemsize > len(data):
            raise Unmappable("$Nodes ends early")
        return np.frombuffer(data, dtype=dtype, count=count, offset=offset), offset + count * dtype.itemsize

    header, pos = read(size_t, 4, body)
    coords, at, tags, blocks, node = [], [], [], [], 0
    for _ in range(int(header[0])):
        (dim, entity, parametric), after_ints = read(int_t, 3, pos)
        count_array, pos = read(size_t, 1, after_ints)
        count = int(count_array[0])
        block_tags, pos = read(size_t, count, pos)  # the tags stay as they are
        tags.append(block_tags.astype(np.int64))
        width = 3 + (int(dim) if parametric else 0)
        values, stop = read(double, count * width, pos)
        rows = pos + 8 * width * np.arange(count)
        coords.append(values.reshape(count, width)[:, :3])
        at.append(rows[:, None] + 8 * np.arange(3))
        if parametric and dim > 0:
            blocks.append(_Block((int(dim), int(entity)), node, node + count, after_ints - 4,
                                 np.stack([rows + 24, rows + 8 * width], axis=1)))
        pos, node = stop, node + count
    if node != int(header[1]):
        raise Unmappable("the $Nodes counts do not match its data")
    _check_end(data, pos)
    coords = np.concatenate(coords).astype(np.float64) if coords else np.empty((0, 3))
    at = np.concatenate(at) if at else np.empty((0, 3), dtype=np.int64)
    tags = np.concatenate(tags) if tags else np.empty(0, dtype=np.int64)
    return _Nodes(coords, at, tags, blocks), None


def _check_end(data: bytes, pos: int) -> None:
    if not data[pos:pos + 64].lstrip().startswith(b"$EndNodes"):
        raise Unmappable("$Nodes holds more data than its counts say")


def _patch_binary(data: bytes, nodes: _Nodes, new: np.ndarray, moved: np.ndarray,
                  stale: list[_Block], order: str) -> list[memoryview]:
    """Overwrite the moved doubles in place; cut the parametric values of stale blocks. Without
    stale blocks only the bytes from the first moved double to the last are copied (the rest of
    the file is written from ``data`` itself: on a 200k-quad file its elements, 8 of its 14 MB)."""
    offsets, values = nodes.at[moved], new[moved]
    start, stop = (int(offsets.min()), int(offsets.max()) + 8) if len(offsets) and not stale \
        else (0, len(data))
    buffer = np.frombuffer(data, dtype=np.uint8, count=stop - start, offset=start).copy()
    offsets = offsets - start
    # the doubles sit at any byte offset: each offset modulo 8 is one float64 view of the buffer,
    # so no (moved, 8) byte index is made (39 MB for 200k moved nodes)
    shifts = offsets % 8
    for shift in range(8):
        here = shifts == shift
        if here.any():
            count = (len(buffer) - shift) // 8
            view = buffer[shift:shift + 8 * count].view(f"{order}f8")
            view[(offsets[here] - shift) // 8] = values[here]
    if not stale:  # written as they are: a bytes copy would add their size
        whole = memoryview(data)
        return [whole[:start], memoryview(buffer), whole[stop:]]
    keep = np.ones(len(buffer), dtype=bool)
    for block in stale:  # flag 0, and the rows' u, v, w bytes go
        buffer[block.flag:block.flag + 4] = 0
        first, stop = block.extra[:, 0], block.extra[:, 1]
        keep[(first[:, None] + np.arange(stop[0] - first[0])).ravel()] = False
    return [memoryview(buffer[keep])]


def _patch_ascii(data: bytes, span, nodes: _Nodes, new: np.ndarray, moved: np.ndarray,
                 stale: list[_Block], to_plain: bool) -> Iterator[bytes]:
    """Replace the moved coordinate tokens; drop stale parametric tokens (with the whitespace
    before each run), set their flag to 0, or turn $ParametricNodes into $Nodes."""
    starts, ends = span
    tokens = nodes.at[moved]
    first, stop = [starts[tokens]], [ends[tokens]]
    texts: list[bytes] = []  # what replaces the spans after the coordinates
    if to_plain:  # every record loses dim and entity too (msh 2.x has no per-node choice)
        last = np.concatenate([nodes.at[1:, 0] - 2, [len(starts) - 1]])
        first.append(ends[nodes.at[:, 2]])
        stop.append(ends[last])
        texts += [b""] * len(last)
        head = data.rfind(b"$ParametricNodes", 0, starts[0])
        tail = data.find(b"$EndParametricNodes", ends[-1])
        first.append(np.array([head, tail]))
        stop.append(np.array([head + len(b"$ParametricNodes"), tail + len(b"$EndParametricNodes")]))
        texts += [b"$Nodes", b"$EndNodes"]
    for block in stale:
        first += [starts[[block.flag]], ends[block.extra[:, 0] - 1]]
        stop += [ends[[block.flag]], ends[block.extra[:, 1]]]
        texts += [b"0"] + [b""] * len(block.extra)
    return _splice(data, np.concatenate(first), np.concatenate(stop), new[moved], texts)


SPLICE_CHUNK = 16_384  # spans per piece of the output: no per-span object outlives its piece


def _splice(data: bytes, first: np.ndarray, stop: np.ndarray, values: np.ndarray,
            texts: list[bytes]) -> Iterator[bytes]:
    """``data`` with each span [first, stop) replaced (spans do not overlap): span k < len(values)
    by ``values[k]`` written as Python writes a float (the shortest text that reads back the
    same), the others by ``texts[k - len(values)]``. Yields the result ``SPLICE_CHUNK`` spans at a
    time: a text and a slice per span for the whole file took 180 MB on a 200k-quad file."""
    order = np.argsort(first, kind="stable")
    n = len(values)
    position = 0
    for start in range(0, len(order), SPLICE_CHUNK):
        spans = order[start:start + SPLICE_CHUNK]
        numbers = values[np.minimum(spans, n - 1)].tolist() if n else [0.0] * len(spans)
        pieces = []
        for k, a, b, number in zip(spans.tolist(), first[spans].tolist(), stop[spans].tolist(),
                                   numbers, strict=True):
            pieces += (data[position:a], float.__repr__(number).encode() if k < n else texts[k - n])
            position = b
        yield b"".join(pieces)
    yield data[position:]


def _stale_warning(entities: list[tuple[int, int]], version: bytes) -> list[str]:
    if not entities:
        return []
    names = ", ".join(f"{('point', 'curve', 'surface', 'volume')[d]} {t}" for d, t in entities[:5])
    names += ", ..." if len(entities) > 5 else ""
    if version.startswith(b"2"):
        return [f"moved nodes on {names} had parametric coordinates that no longer match; msh 2 "
                "cannot drop them per node, so $ParametricNodes was written as plain $Nodes"]
    return [f"moved nodes on {names} had parametric coordinates that no longer match; their "
            "entity blocks were written without them (the other blocks keep theirs)"]
