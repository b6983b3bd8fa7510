"""Abaqus ``.inp``: meshsmooth's own reader and writer (meshio's is wrong in ways that lose data).

meshio 5.3.5 reads a file without recognised content as an empty mesh, rejects ordinary quads
(``CPE4``, ``CAX4R``, lower-case types), reads ``C3D4H`` as a non-existent ``tetra4``, mixes up
the node ids of different ``*Part``s, and renumbers nodes and elements when writing (with odd
types: a quad becomes ``CAX4P``, a hex ``C3D8RH``). This module:

- reads ``*Node``, ``*Element`` (types by family, any case), ``*Nset``/``*Elset`` (lists,
  ``generate``, set names) at the top level and inside ``*Part``/``*Instance`` (each part has its
  own id space; its sets are named ``PART.SET``), and skips every other keyword; a keyword line
  ending in a comma goes on on the next line; elements of other types (springs, connectors) hold
  their nodes fixed, and a set may name them (it keeps its other elements);
- writes an ``.inp`` that came from an ``.inp`` by replacing the coordinates of the node lines and
  nothing else (every other line, id and keyword stays as it was);
- writes other meshes with plain types (``CPS4``, ``C3D8``, ...) and keeps the node and element
  order, cell sets and point sets (Gmsh physical groups become element sets, once each), under
  names a keyword line keeps as written (``_`` for blanks and other characters).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import meshio
import numpy as np

from .errors import PINNED_KEY, SOURCE_KEY, MeshFileError, Source

# element families: regular expression of the Abaqus type -> meshio type
_FAMILIES = [
    (r"(CPS|CPE|CAX|CGAX|CPEG|DC2D|DCAX|AC2D|ACAX|M3D|SFM3D|R3D|S)4[A-Z]*\d*", "quad"),
    (r"(CPS|CPE|CAX|CGAX|CPEG|DC2D|DCAX|M3D|SFM3D|S)8[A-Z]*\d*", "quad8"),
    (r"(M3D|S)9[A-Z]*\d*", "quad9"),
    (r"(CPS|CPE|CAX|CGAX|CPEG|DC2D|DCAX|AC2D|M3D|SFM3D|R3D|S|STRI)3[A-Z]*\d*", "triangle"),
    (r"(CPS|CPE|CAX|CGAX|DC2D|DCAX|M3D|SFM3D|S|STRI)6[A-Z]*\d*|STRI65", "triangle6"),
    (r"(C3D|DC3D|AC3D|SC)8[A-Z]*\d*", "hexahedron"),
    (r"(C3D|DC3D|AC3D)20[A-Z]*\d*", "hexahedron20"),
    (r"C3D27[A-Z]*\d*", "hexahedron27"),
    (r"(C3D|DC3D|AC3D)4[A-Z]*\d*", "tetra"),
    (r"(C3D|DC3D|AC3D)10[A-Z]*\d*", "tetra10"),
    (r"(C3D|DC3D|AC3D|SC)6[A-Z]*\d*", "wedge"),
    (r"(C3D|DC3D)15[A-Z]*\d*", "wedge15"),
    (r"C3D5[A-Z]*\d*", "pyramid"),
    (r"(T2D|T3D)2[A-Z]*|B21[A-Z]*|B31[A-Z]*|B23[A-Z]*|B33[A-Z]*|PIPE[23]1[A-Z]*", "line"),
    (r"(T2D|T3D)3[A-Z]*|B22[A-Z]*|B32[A-Z]*|PIPE[23]2[A-Z]*", "line3"),
]
_PATTERNS = [(re.compile(f"^(?:{p})$"), t) for p, t in _FAMILIES]
NODES_PER_CELL = {"quad": 4, "quad8": 8, "quad9": 9, "triangle": 3, "triangle6": 6,
                  "hexahedron": 8, "hexahedron20": 20, "hexahedron27": 27, "tetra": 4,
                  "tetra10": 10, "wedge": 6, "wedge15": 15, "pyramid": 5, "line": 2, "line3": 3}
# what meshsmooth writes for a meshio type (2D meshes / 3D meshes)
WRITE_TYPE = {"quad": ("CPS4", "S4"), "triangle": ("CPS3", "S3"), "hexahedron": ("C3D8",) * 2,
              "tetra": ("C3D4",) * 2, "wedge": ("C3D6",) * 2, "pyramid": ("C3D5",) * 2,
              "line": ("T2D2", "T3D2"), "quad8": ("CPS8", "S8R"), "triangle6": ("CPS6", "STRI65"),
              "hexahedron20": ("C3D20",) * 2, "hexahedron27": ("C3D27",) * 2,
              "tetra10": ("C3D10",) * 2, "wedge15": ("C3D15",) * 2, "line3": ("T2D3", "T3D3"),
              "quad9": ("S9R5",) * 2}


# keywords that make nodes or elements from others, or place them in another coordinate system:
# read without them, the mesh was another one (*ELGEN's 30 quads were 1, exit 0)
GENERATING = ("NGEN", "NFILL", "NCOPY", "NMAP", "NSPLINE", "ELGEN", "ELCOPY", "SYSTEM")


def meshio_type(abaqus_type: str) -> str | None:
    name = abaqus_type.strip().upper()
    return next((t for pattern, t in _PATTERNS if pattern.match(name)), None)


@dataclass
class _Reader:
    lines: list[str]
    points: list[list[float]] = field(default_factory=list)
    node_lines: list[int] = field(default_factory=list)  # line number of each node
    node_ids: list[int] = field(default_factory=list)  # the file's number of each node
    node_index: dict[tuple[str, int], int] = field(default_factory=dict)
    blocks: list[tuple[str, list[list[int]]]] = field(default_factory=list)
    element_index: dict[tuple[str, int], tuple[int, int]] = field(default_factory=dict)
    point_sets: dict[str, list[int]] = field(default_factory=dict)
    cell_sets: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    pinned: list[int] = field(default_factory=list)  # nodes of element types meshsmooth lacks
    skipped: dict[str, int] = field(default_factory=dict)
    # the ``element_index`` keys of the elements of those types: a set may name them
    unread_elements: set[tuple[str, int]] = field(default_factory=set)
    scope: str = ""  # the part (or instance) being read, upper case: the key of its labels
    scope_name: str = ""  # the same as written, for its sets' names
    instance_part: dict[str, str] = field(default_factory=dict)
    set_names: dict[tuple[str, str], str] = field(default_factory=dict)  # (word, NAME) -> name


def _keyword(line: str) -> tuple[str, dict[str, str]]:
    """The keyword and its parameters, upper case and without blanks (Abaqus ignores both:
    *End Part is *ENDPART); values as written."""
    parts = [p.strip() for p in line[1:].split(",")]
    params = {}
    for p in parts[1:]:
        key, _, value = p.partition("=")
        if key.strip():
            params[key.replace(" ", "").upper()] = value.strip()
    return parts[0].replace(" ", "").upper(), params


def _numbers(line: str) -> list[str]:
    return [v.strip() for v in line.split(",") if v.strip()]


def _coordinates(fields: list[str]) -> list[float]:
    """A node line's coordinate fields as Abaqus reads them: an empty field is 0 (it was dropped,
    shifting the others: "2, , 0.2" read as (0.2, 0)), and a Fortran exponent ``1.5D-3`` is one;
    trailing empty fields (a trailing comma) give nothing."""
    while fields and not fields[-1]:
        fields = fields[:-1]
    return [float(v.replace("D", "E").replace("d", "e")) if v else 0.0 for v in fields]


def _int(text: str, where: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise MeshFileError(f"{where}: '{text}' is not an integer") from None


def read(data: bytes, name: str) -> meshio.Mesh:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    reader = _Reader(text.split("\n"))
    i = 0
    while i < len(reader.lines):
        line = reader.lines[i].strip()
        if not line.startswith("*") or line.startswith("**"):
            i += 1
            continue
        i += 1
        while line.endswith(",") and i < len(reader.lines):  # continued on the next line
            line += reader.lines[i].strip()
            i += 1
        word, params = _keyword(line)
        i = _section(reader, word, params, i, name)
    return _to_mesh(reader, data, name)


def _data_lines(reader: _Reader, i: int):
    """Yield (line number, text) of the data lines from i up to the next keyword."""
    while i < len(reader.lines):
        text = reader.lines[i].strip()
        if text.startswith("*") and not text.startswith("**"):
            return
        if text and not text.startswith("**"):
            yield i, text
        i += 1


def _end(reader: _Reader, i: int) -> int:
    """The line number of the next keyword at or after i."""
    while i < len(reader.lines):
        text = reader.lines[i].strip()
        if text.startswith("*") and not text.startswith("**"):
            return i
        i += 1
    return i


def _section(reader: _Reader, word: str, params: dict[str, str], i: int, name: str) -> int:
    if word == "PART":
        reader.scope_name = params.get("NAME", "")
        reader.scope = reader.scope_name.upper()  # labels ignore case
    elif word in ("ENDPART", "ENDINSTANCE"):
        reader.scope = reader.scope_name = ""
    elif word == "INSTANCE":
        reader.instance_part[params.get("NAME", "").upper()] = params.get("PART", "").upper()
        if not params.get("PART"):
            reader.scope_name = params.get("NAME", "")
            reader.scope = reader.scope_name.upper()
    elif word == "INCLUDE":
        raise MeshFileError(f"{name}: *INCLUDE is not supported; put the included file inline")
    elif "INPUT" in params and word in ("NODE", "ELEMENT", "NSET", "ELSET"):
        raise MeshFileError(f"{name}: *{word}, input={params['INPUT']} is not supported (its "
                            "data is in another file); put the data inline")
    elif word in GENERATING:
        raise MeshFileError(f"{name}: *{word} is not supported (it makes or moves nodes or "
                            "elements); write the mesh out from Abaqus/CAE or your mesher first")
    elif word == "NODE":
        _nodes(reader, params, i, name)
    elif word == "ELEMENT":
        _elements(reader, params, i, name)
    elif word in ("NSET", "ELSET"):
        _set(reader, word, params, i, name)
    return _end(reader, i)


def _scope_of(reader: _Reader, params: dict[str, str]) -> str:
    instance = params.get("INSTANCE", "").upper()
    if instance:
        return reader.instance_part.get(instance) or instance
    return reader.scope


def _set_name(reader: _Reader, word: str, name: str) -> str:
    """The output's name of the ``word`` (NSET or ELSET) set ``name`` of the current scope: named
    by its part or instance, spelled as first written (Abaqus ignores case: Top and TOP are one
    set)."""
    full = f"{reader.scope_name}.{name}" if reader.scope_name else name
    return reader.set_names.setdefault((word, full.upper()), full)


def _defined_set(reader: _Reader, word: str, name: str) -> str | None:
    """The output's name of a set named in another set's data (of the current scope, else of
    the model, else ``INSTANCE.SET`` of an instance's part), or None if no such set was defined
    before."""
    scoped = f"{reader.scope_name}.{name}" if reader.scope_name else name
    instance, _, inner = name.partition(".")
    part = reader.instance_part.get(instance.upper())
    for full in (scoped, name, *([f"{part}.{inner}"] if part and inner else [])):
        if (word, full.upper()) in reader.set_names:
            return reader.set_names[(word, full.upper())]
    return None


def _nodes(reader: _Reader, params: dict[str, str], i: int, name: str) -> None:
    first = len(reader.points)
    for j, text in _data_lines(reader, i):
        values = [v.strip() for v in text.split(",")]
        node_id = _int(values[0], f"{name}: line {j + 1}")
        try:
            coords = _coordinates(values[1:4])
        except ValueError:
            raise MeshFileError(f"{name}: line {j + 1}: bad node coordinates") from None
        if not coords:
            raise MeshFileError(f"{name}: line {j + 1}: node {node_id} has no coordinates")
        if (reader.scope, node_id) in reader.node_index:
            raise MeshFileError(f"{name}: line {j + 1}: node {node_id} is defined twice")
        reader.node_index[(reader.scope, node_id)] = len(reader.points)
        reader.points.append(coords + [0.0] * (3 - len(coords)))
        reader.node_lines.append(j)
        reader.node_ids.append(node_id)
    if "NSET" in params:
        reader.point_sets.setdefault(_set_name(reader, "NSET", params["NSET"]), []).extend(
            range(first, len(reader.points)))


def _elements(reader: _Reader, params: dict[str, str], i: int, name: str) -> None:
    abaqus_type = params.get("TYPE", "")
    cell_type = meshio_type(abaqus_type)
    lines = [([(v, j) for v in _numbers(text)], text.endswith(","))
             for j, text in _data_lines(reader, i)]
    lines = [(values, comma) for values, comma in lines if values]
    if "ELSET" in params:  # also for an empty block: its set may be named later
        reader.cell_sets.setdefault(_set_name(reader, "ELSET", params["ELSET"]), [])
    if not lines:  # an empty block adds nothing
        return
    if cell_type is None:  # kept in the file, the nodes of each element (not its id) held fixed
        reader.skipped[abaqus_type.upper() or "(no type)"] = 1
        reader.pinned += [reader.node_index.get(_label_key(reader, v, j, name), -1)
                          for values, _ in lines for v, j in values[1:]]
        # an element starts each line that does not go on from a line ending in a comma
        starts = [values[0] for k, (values, _) in enumerate(lines) if k == 0 or not lines[k - 1][1]]
        reader.unread_elements.update(_label_key(reader, v, j, name) for v, j in starts)
        return
    rows, extra = _element_rows(lines, NODES_PER_CELL[cell_type], abaqus_type, name)
    block = len(reader.blocks)
    cells = []
    for k, ((element_id, j), *nodes) in enumerate(rows):
        element_id = _int(element_id, f"{name}: line {j + 1}")
        try:
            cells.append([reader.node_index[_label_key(reader, v, j, name)] for v, j in nodes])
        except KeyError as exc:
            raise MeshFileError(f"{name}: element {element_id} refers to node {exc.args[0][1]}, "
                                "which is not defined") from None
        reader.element_index[(reader.scope, element_id)] = (block, k)
    # a beam's orientation node: held fixed, as moving it would turn the beam's section
    reader.pinned += [reader.node_index.get(_label_key(reader, v, j, name), -1) for v, j in extra]
    reader.blocks.append((cell_type, cells))
    if "ELSET" in params:
        reader.cell_sets[_set_name(reader, "ELSET", params["ELSET"])].extend(
            (block, k) for k in range(len(cells)))


def _element_rows(lines: list, nodes: int, abaqus_type: str, name: str) -> tuple[list, list]:
    """The data lines (their values, and whether they end in a comma) cut into elements of an id
    and ``nodes`` nodes, and the orientation nodes of beams (B.., PIPE..: an optional node after
    the others). An element goes on on the next line while it lacks values (with or without a
    comma), or after a comma while it may still take its orientation node; a line that was a
    whole element before a comma is one (a writer's trailing commas)."""
    width = nodes + 1
    most = width + 1 if re.match(r"B|PIPE", abaqus_type.upper()) else width
    rows, extra, pending, sizes = [], [], [], []

    def take(values: list) -> None:
        rows.append(values[:width])
        extra.extend(values[width:])

    for values, comma in lines:
        pending, sizes = pending + values, sizes + [len(values)]
        if len(pending) > most and sizes[0] in (width, most):  # the first line was whole
            take(pending[: sizes[0]])
            pending, sizes = pending[sizes[0]:], sizes[1:]
        if len(pending) > most:
            value, j = pending[0]
            raise MeshFileError(f"{name}: line {j + 1}: element {value} of type {abaqus_type} has "
                                f"{len(pending) - 1} nodes; the type takes {nodes}")
        if len(pending) >= width and (not comma or len(pending) == most):
            take(pending)
            pending, sizes = [], []
    if len(pending) == width:  # a beam's last line, its comma not followed by an orientation node
        take(pending)
    elif pending:
        raise MeshFileError(f"{name}: *Element, type={abaqus_type} needs {nodes} nodes per "
                            "element; the data ends inside an element")
    return rows, extra


def _label_key(reader: _Reader, text: str, j: int, name: str) -> tuple[str, int]:
    """The ``node_index`` (or ``element_index``) key of a label of the current scope, or of
    ``INSTANCE.LABEL``: a member of an instance's part, as assembly-level connectors and sets
    name them."""
    instance, _, label = text.rpartition(".")
    if instance and instance.upper() in reader.instance_part:
        return reader.instance_part[instance.upper()] or instance.upper(), \
            _int(label, f"{name}: line {j + 1}")
    return reader.scope, _int(text, f"{name}: line {j + 1}")


def _set(reader: _Reader, word: str, params: dict[str, str], i: int, name: str) -> None:
    key = params.get(word, "")
    if not key:  # a file cut short inside the keyword line, or a set Abaqus would refuse
        raise MeshFileError(f"{name}: *{word} without {word.lower()}=NAME")
    scope = _scope_of(reader, params)
    ids: list[tuple[str, int]] = []  # node_index or element_index keys
    names: list[str] = []
    for j, text in _data_lines(reader, i):
        if "GENERATE" in params:  # a line each: start, end and an increment (default 1)
            numbers = [_int(v, f"{name}: line {j + 1}") for v in _numbers(text)]
            step = numbers[2] if len(numbers) == 3 else 1
            if len(numbers) not in (2, 3) or step < 1 or numbers[1] < numbers[0]:
                raise MeshFileError(f"{name}: line {j + 1}: *{word}, generate needs start <= end "
                                    "and an optional positive increment")
            ids += [(scope, n) for n in range(numbers[0], numbers[1] + 1, step)]
            continue
        for v in _numbers(text):
            if re.fullmatch(r"-?\d+", v):
                ids.append((scope, int(v)))
            elif re.fullmatch(r".+\.-?\d+", v):  # INSTANCE.LABEL: a member of an instance's part
                ids.append(_label_key(reader, v, j, name))
            else:
                names.append(v)
    table = reader.node_index if word == "NSET" else reader.element_index
    target = reader.point_sets if word == "NSET" else reader.cell_sets
    members = target.setdefault(_set_name(reader, word, key), [])
    for label in ids:
        if word == "ELSET" and label not in table and label in reader.unread_elements:
            continue  # an element of a type meshsmooth does not read: the .inp output keeps it
        if label not in table:
            raise MeshFileError(f"{name}: *{word} {key} refers to {'node' if word == 'NSET' else 'element'} "
                                f"{label[1]}, which is not defined")
        members.append(table[label])
    for other in names:
        known = _defined_set(reader, word, other)
        if known is None:
            raise MeshFileError(f"{name}: *{word} {key} refers to the set {other}, which is not "
                                "defined before it")
        members.extend(target[known])


def _to_mesh(reader: _Reader, data: bytes, name: str) -> meshio.Mesh:
    if not reader.points:
        raise MeshFileError(f"{name}: no *Node data found (not an Abaqus input file, or empty)")
    blocks = [meshio.CellBlock(t, np.array(c, dtype=np.int64)) for t, c in reader.blocks]
    cell_sets = {}
    for key, members in reader.cell_sets.items():
        per_block = [[] for _ in blocks]
        for b, k in members:
            per_block[b].append(k)
        cell_sets[key] = [np.unique(np.array(p, dtype=np.int64)) for p in per_block]
    point_sets = {k: np.unique(np.array(v, dtype=np.int64)) for k, v in reader.point_sets.items()}
    source = Source("abaqus", False, data, nodes=reader.node_lines,
                    node_ids=np.array(reader.node_ids, dtype=np.int64))
    if reader.skipped:
        source.unread_types = sorted(reader.skipped)
        source.notes.append(f"elements of types meshsmooth does not know hold their nodes fixed: "
                            f"{', '.join(source.unread_types)} (an .inp output keeps them; other "
                            "formats do not)")
    mesh = meshio.Mesh(np.array(reader.points, dtype=np.float64), blocks, point_sets=point_sets,
                       cell_sets=cell_sets)
    mesh.info = {SOURCE_KEY: source, PINNED_KEY: np.array(reader.pinned)}
    return mesh


def rewrite(source: Source, points: np.ndarray) -> bytes:
    """The source file with the coordinates of each node line replaced; unchanged nodes keep
    their line as it was."""
    lines = source.data.decode("utf-8", errors="surrogateescape").split("\n")
    original = read(source.data, "source").points
    for k, j in enumerate(source.nodes):
        if np.array_equal(points[k], original[k]):
            continue
        values = [v.strip() for v in lines[j].split(",")]
        given = len(_coordinates(values[1:4]))  # empty fields in between count (they are 0)
        # a z of 0 may be left out (Abaqus's default); a new z that is not 0 is written
        n_coords = 3 if points[k, 2] != 0 else max(given, 2)
        coords = ", ".join(repr(float(x)) for x in points[k, :n_coords])
        lines[j] = f"{values[0]}, {coords}" + ("" if len(values) <= 4 else ", " + ", ".join(values[4:]))
    return "\n".join(lines).encode("utf-8", errors="surrogateescape")


NAME_LENGTH = 80  # Abaqus's longest set name


def write_text(mesh: meshio.Mesh) -> str:
    """An ``.inp`` of any meshio mesh: nodes and elements numbered from 1 in order, plain types,
    cell sets (and Gmsh physical groups) as element sets, point sets as node sets. Vertex cells
    (Gmsh's physical points), which Abaqus has no element for, are not elements: the sets holding
    them are node sets of their nodes (besides the element set of their other cells)."""
    points = np.asarray(mesh.points, dtype=np.float64)
    flat = points.shape[1] == 2 or not np.any(points[:, 2:])
    out = ["*Heading", "written by meshsmooth", "*Node"]
    width = 2 if flat else 3
    out += [f"{k + 1}, " + ", ".join(repr(float(x)) for x in p[:width]) for k, p in enumerate(points)]
    first_id, offsets = 1, []
    for block in mesh.cells:
        types = WRITE_TYPE.get(block.type)
        if block.type == "vertex":
            offsets.append(None)
            continue
        if types is None:
            raise MeshFileError(f"Abaqus has no element for meshio's '{block.type}'")
        out.append(f"*Element, type={types[0 if flat else 1]}")
        offsets.append(first_id)
        for k, row in enumerate(np.asarray(block.data).tolist()):
            out.append(f"{first_id + k}, " + ", ".join(str(n + 1) for n in row))
        first_id += len(block.data)
    node_sets = {k: {int(n) for n in v} for k, v in mesh.point_sets.items()}
    for key, per_block in _element_sets(mesh).items():
        ids, nodes = [], set()
        for offset, block, members in zip(offsets, mesh.cells, per_block, strict=True):
            if offset is None:
                nodes.update(np.asarray(block.data)[members].ravel().tolist())
            else:
                ids += [offset + int(k) for k in members]
        if ids:
            out.append(f"*Elset, elset={key}")
            out += _rows(ids)
        if nodes:
            node_sets[key] = node_sets.get(key, set()) | nodes
    for key, nodes in _safe_names(node_sets).items():
        out.append(f"*Nset, nset={key}")
        out += _rows(sorted(int(n) + 1 for n in nodes))
    return "\n".join(out) + "\n"


def _element_sets(mesh: meshio.Mesh) -> dict[str, list[np.ndarray]]:
    """The cell sets, and the Gmsh physical groups that are not among them (meshio's Gmsh reader
    gives the named ones as cell sets already: they were written twice, once by their raw name)."""
    sets = {k: [np.zeros(0, dtype=np.int64) if b is None else np.asarray(b) for b in v]
            for k, v in mesh.cell_sets.items() if not k.startswith("gmsh:")}  # None: no members
    physical = mesh.cell_data.get("gmsh:physical")
    if physical is not None:
        names = {int(v[0]): k for k, v in mesh.field_data.items()}
        for tag in sorted({int(t) for block in physical for t in np.unique(block)} - {0}):
            name = names.get(tag, f"PHYSICAL_{tag}")
            if name not in sets:
                sets[name] = [np.flatnonzero(np.asarray(b) == tag) for b in physical]
    return _safe_names(sets)


def _safe_names(sets: dict) -> dict:
    """``sets`` under names an Abaqus keyword line keeps as written (letters, digits, ``_.-``, at
    most 80 characters: Abaqus drops blanks there, so "left wall" was read as "leftwall"), distinct
    without regard to case (Abaqus ignores it: "Left" and "LEFT" are one set): names that are safe
    and free stay, the others get ``_`` for what is not, and ``_2``, ... if taken."""
    out: dict = {}
    taken: set[str] = set()
    for name, members in sorted(sets.items(), key=lambda item: _safe_name(item[0]) != item[0]):
        key = base = _safe_name(name)
        count = 2
        while key.upper() in taken:
            suffix = f"_{count}"
            key, count = base[: NAME_LENGTH - len(suffix)] + suffix, count + 1
        taken.add(key.upper())
        out[key] = members
    return out


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)[:NAME_LENGTH] or "SET"


def _rows(ids: list[int], per_line: int = 16) -> list[str]:
    return [", ".join(map(str, ids[i:i + per_line])) for i in range(0, len(ids), per_line)]
