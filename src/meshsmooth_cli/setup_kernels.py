"""The compiled setup (numba, the optional ``fast`` extra): the mesh's local numbering, boundary,
energy matrices and length scale straight from the element table, then the sweep's node order
and rows from the matrix (or, for plain sweeps, the rows straight from the table).

All but the order start from one counting sort of the element table, ``Corners``: per node, the
element corners it occupies. Each node's matrix row, boundary facets and edges are then found from
its own corners, in scratch arrays indexed by node: no COO triplets, no sort of millions of keys,
and ranges of nodes are independent, so those kernels (and the rows') run on blocks of nodes in
threads (the kernels release the GIL), as does the counting sort, over blocks of elements; the
breadth-first numbering and the Cuthill-McKee order run on one.
Results do not depend on the number of threads: rows and masks are exact, and sums run over fixed
blocks added in order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp

from .parallel import block_bounds, over_blocks, threads
from .preload import watch_compiles

watch_compiles()  # a first run compiles the kernels: the CLI may say so

# Nodes per block of the edge-length sum: fixed, so the sum's rounding is the same on any machine.
SUM_BLOCK_NODES = 1 << 16
CORNER_SORT_BLOCKS = 8  # each block counts into an array per node: bounded memory on many cores


@numba.njit(cache=True, nogil=True)
def _corner_counts(elements, n_points, start, stop):  # pragma: no cover - compiled
    """Per node, the corners of the elements ``start:stop`` it occupies."""
    counts = np.zeros(n_points, dtype=np.int64)
    for e in range(start, stop):
        for k in range(elements.shape[1]):
            counts[elements[e, k]] += 1
    return counts


@numba.njit(cache=True, nogil=True)
def _place_corners(elements, start, stop, fill, owner, corner):  # pragma: no cover - compiled
    """The corners of the elements ``start:stop`` into their places, node ``p``'s next at
    ``fill[p]``, in element order."""
    for e in range(start, stop):
        for k in range(elements.shape[1]):
            p = elements[e, k]
            owner[fill[p]] = e
            corner[fill[p]] = k
            fill[p] += 1


@dataclass(frozen=True)
class Corners:
    """Per node, the element corners it occupies: ``owner[ptr[p]:ptr[p+1]]`` are its elements (in
    element order, the incidence the guards use) and ``corner`` the node's place in each."""

    elements: np.ndarray  # the element table, C-contiguous
    ptr: np.ndarray
    owner: np.ndarray
    corner: np.ndarray

    @classmethod
    def of(cls, elements: np.ndarray, n_points: int) -> Corners:
        """A counting sort of the element table over element blocks in threads: each block counts
        its corners per node, and places them after the blocks before it, so every node's
        corners stay in element order (the one-thread table; 512k Gmsh hexes 66-78 -> 37-48 ms)."""
        elements = np.ascontiguousarray(elements)
        blocks = min(threads(), CORNER_SORT_BLOCKS)
        counts = over_blocks(lambda a, b: _corner_counts(elements, n_points, a, b), len(elements),
                             blocks)
        ptr = np.zeros(n_points + 1, dtype=np.int64)
        np.cumsum(counts[0] if len(counts) == 1 else np.sum(counts, axis=0), out=ptr[1:])
        fill = {}  # per block (by its start; an empty block may share one, with the same places)
        first = ptr[:-1]
        for start, count in zip(block_bounds(len(elements), blocks)[:-1], counts, strict=True):
            fill[start] = first.copy()
            first = first + count
        owner = np.empty(ptr[-1], dtype=_owner_type(elements))
        corner = np.empty(ptr[-1], dtype=np.int8)
        over_blocks(lambda a, b: _place_corners(elements, a, b, fill[a], owner, corner),
                    len(elements), blocks)
        return cls(elements, ptr, owner, corner)

    @property
    def n_points(self) -> int:
        return len(self.ptr) - 1


def _owner_type(elements: np.ndarray) -> type:
    """The owners' integers: 32-bit beside a 32-bit table (``breadth_first``'s) if they fit."""
    fits = len(elements) <= np.iinfo(np.int32).max
    return np.int32 if elements.dtype == np.int32 and fits else np.int64


def narrowed(elements: np.ndarray, n_points: int) -> np.ndarray:
    """The element table in 32-bit integers where its nodes and elements fit, else itself."""
    fits = max(n_points, len(elements)) <= np.iinfo(np.int32).max
    return elements.astype(np.int32) if fits and elements.dtype != np.int32 else elements


# --- the energy matrices ---------------------------------------------------------------------------

NOT_INT8, OVERFLOW = 1, 2  # the row kernels' status bits


@numba.njit(cache=True, nogil=True)
def _row_sizes(elements, ptr, owner, corner, table, laplacian, rows, start, stop,
               sizes):  # pragma: no cover - compiled
    """``sizes[p]`` for the rows ``p`` in ``rows[start:stop]``: the distinct columns row ``p``
    couples (an upper bound: zero sums drop later)."""
    mark = np.full(len(ptr) - 1, -1, dtype=np.int32)  # the row that last met a column
    for i in range(start, stop):
        p = rows[i]
        size = 1 if laplacian and ptr[p + 1] > ptr[p] else 0
        mark[p] = p if laplacian else -1
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            k = corner[c]
            for s in range(table.shape[1]):
                q = elements[e, table[k, s]]
                if mark[q] != p:
                    mark[q] = p
                    size += 1
        sizes[p] = size


@numba.njit(cache=True, nogil=True)
def _fill_rows(elements, ptr, owner, corner, table, weight, laplacian, start, stop, indptr,
               columns, values, kept):  # pragma: no cover - compiled
    """Row ``p`` into ``indptr[p]:`` sorted by column, zero sums dropped; ``kept[p]``: its length.
    The sums gather in a scratch array indexed by column, so the sort moves only the columns.
    Returns ``OVERFLOW`` if a row met more columns than its room (the rest of the block is left
    undone), else 0."""
    n_points = len(ptr) - 1
    mark = np.full(n_points, -1, dtype=np.int32)  # the row that last met a column
    total = np.zeros(n_points, dtype=np.float64)  # a column's sum in the current row
    for p in range(start, stop):
        first = indptr[p]
        count = first
        if laplacian and ptr[p + 1] > ptr[p]:
            columns[count] = p
            total[p] = 0.0
            mark[p] = p
            count += 1
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            k = corner[c]
            for s in range(table.shape[1]):
                q = elements[e, table[k, s]]
                if laplacian and q == p:
                    continue
                if mark[q] != p:
                    if count == indptr[p + 1]:
                        return OVERFLOW
                    mark[q] = p
                    columns[count] = q
                    count += 1
                    if laplacian:
                        total[q] = -1.0
                        total[p] += 1.0
                    else:
                        total[q] = 0.0
                if not laplacian:
                    total[q] += weight[k, s]
        _sort_row(columns, first, count)
        n_kept = first
        for a in range(first, count):
            value = total[columns[a]]
            if value != 0.0:
                columns[n_kept] = columns[a]
                values[n_kept] = value
                n_kept += 1
        kept[p] = n_kept - first
    return 0


@numba.njit(cache=True, nogil=True)
def _sort_row(columns, first, stop):  # pragma: no cover - compiled
    """Insertion sort of ``columns[first:stop]``: rows hold at most a few dozen."""
    for a in range(first + 1, stop):
        col = columns[a]
        b = a - 1
        while b >= first and columns[b] > col:
            columns[b + 1] = columns[b]
            b -= 1
        columns[b + 1] = col


@numba.njit(cache=True, nogil=True)
def _compact_rows(indptr, columns, values, new_indptr, new_columns, new_values, start,
                  stop):  # pragma: no cover - compiled
    """Rows ``start:stop`` moved from their bounds' places to their kept lengths' places."""
    for p in range(start, stop):
        shift = indptr[p] - new_indptr[p]
        for a in range(new_indptr[p], new_indptr[p + 1]):
            new_columns[a] = columns[a + shift]
            new_values[a] = values[a + shift]


def coupling_matrix(corners: Corners, pairs: np.ndarray, weights: np.ndarray,
                    laplacian: bool, ball: np.ndarray | None = None) -> sp.csr_matrix:
    """CSR (sorted int32 columns, float64 values) of a node-coupling matrix: corner ``k`` of an
    element couples its node to the node at corner ``pairs[i, 1]`` for the ``pairs[i, 0] == k``,
    with ``weights[i]``. Weights add up and zero sums drop; with ``laplacian`` each distinct
    neighbour gets -1 once and the diagonal their number (the graph Laplacian of the coupling).
    Row sizes first, then rows, so the arrays are allocated once; each pass over node blocks.
    ``ball``: per node, whether its elements make a ball around it (the free nodes do): those
    rows' sizes come from ``star_sizes``, not from a counting pass (47-50 ms of the
    parallelogram matrix of 512k Gmsh hexes); if one outgrows it, every row is counted."""
    table, weight = stencil(pairs, weights, corners.elements.shape[1])
    n = corners.n_points
    sizes = np.empty(n, dtype=np.int64)
    if ball is not None:
        sizes[:] = star_sizes(corners.elements.shape[1], laplacian, np.diff(corners.ptr)) + 1
        _count_rows(corners, table, laplacian, np.flatnonzero(~ball), sizes)
        matrix = _filled_matrix(corners, table, weight, laplacian, sizes)
        if matrix is not None:
            return matrix
    _count_rows(corners, table, laplacian, np.arange(n), sizes)
    return _filled_matrix(corners, table, weight, laplacian, sizes)


def _count_rows(corners: Corners, table: np.ndarray, laplacian: bool, rows: np.ndarray,
                sizes: np.ndarray) -> None:
    """``sizes[rows]``: the distinct columns of those rows (``_row_sizes``), over row blocks."""
    el, ptr, owner, corner = corners.elements, corners.ptr, corners.owner, corners.corner
    over_blocks(lambda a, b: _row_sizes(el, ptr, owner, corner, table, laplacian, rows, a, b,
                                        sizes), len(rows), threads())


def _filled_matrix(corners: Corners, table: np.ndarray, weight: np.ndarray, laplacian: bool,
                   sizes: np.ndarray) -> sp.csr_matrix | None:
    """``coupling_matrix``'s rows in rooms of ``sizes`` (None if one needs more)."""
    el, ptr, owner, corner = corners.elements, corners.ptr, corners.owner, corners.corner
    n = corners.n_points
    bound = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(sizes, out=bound[1:])
    columns = np.empty(bound[-1], dtype=np.int32)
    values = np.empty(bound[-1], dtype=np.float64)
    kept = np.empty(n, dtype=np.int64)
    status = over_blocks(lambda a, b: _fill_rows(el, ptr, owner, corner, table, weight, laplacian,
                                                 a, b, bound, columns, values, kept), n, threads())
    if max(status, default=0):
        return None
    indptr, columns, values = _packed(bound, kept, columns, values)
    matrix = sp.csr_matrix((values, columns, indptr), shape=(n, n))
    matrix.has_sorted_indices = True
    return matrix


def _packed(bound: np.ndarray, kept: np.ndarray, columns: np.ndarray, values: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows written in rooms ``bound`` (a pointer) with ``kept`` entries each, as CSR arrays:
    (indptr, columns, values), the gaps closed where some sums were zero or a room was more."""
    indptr = np.zeros(len(kept) + 1, dtype=np.int64)
    np.cumsum(kept, out=indptr[1:])
    if indptr[-1] == bound[-1]:
        return indptr, columns, values
    packed_columns = np.empty(indptr[-1], dtype=columns.dtype)
    packed_values = np.empty(indptr[-1], dtype=values.dtype)
    over_blocks(lambda a, b: _compact_rows(bound, columns, values, indptr, packed_columns,
                                            packed_values, a, b), len(kept), threads())
    return indptr, packed_columns, packed_values


def stencil(pairs: np.ndarray, weights: np.ndarray, per: int) -> tuple[np.ndarray, np.ndarray]:
    """Local couplings by corner, repeated pairs summed (a hex corner's 12 face entries are 7
    distinct ones), zero sums left out: (coupled corners, weights), one row per corner, rows
    padded with the corner itself at weight 0. A table of fixed width, not a pointer per corner:
    the kernels' inner loops read one array less (the hex matrix passes ran 5-10% faster)."""
    keys, where = np.unique(pairs[:, 0] * per + pairs[:, 1], return_inverse=True)
    summed = np.bincount(where.ravel(), weights=weights.astype(np.float64), minlength=len(keys))
    keys, summed = keys[summed != 0], summed[summed != 0]
    owner, coupled = keys // per, keys % per
    counts = np.bincount(owner, minlength=per)
    table = np.repeat(np.arange(per, dtype=np.int64)[:, None], max(1, counts.max(initial=0)), axis=1)
    weight = np.zeros(table.shape)
    slot = np.arange(len(keys)) - np.repeat(np.cumsum(counts) - counts, counts)  # keys are sorted
    table[owner, slot] = coupled
    weight[owner, slot] = summed
    return table, weight


# --- the boundary ----------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _facet_holders(elements, local, start, stop, held):  # pragma: no cover - compiled
    """``held[e, k]``: the facets of element ``e`` (bits, by their row in ``local``) whose smallest
    node is at corner ``k`` (its first such corner in the facet's order), for ``start:stop``."""
    for e in range(start, stop):
        for k in range(elements.shape[1]):
            held[e, k] = 0
        for f in range(local.shape[0]):
            first = local[f, 0]
            for i in range(1, local.shape[1]):
                if elements[e, local[f, i]] < elements[e, first]:
                    first = local[f, i]
            held[e, first] |= np.uint8(1 << f)


@numba.njit(cache=True, nogil=True)
def _unshared_facet_nodes(elements, ptr, owner, corner, local, held, start, stop,
                          mask):  # pragma: no cover - compiled
    """Marks in ``mask`` the nodes of the facets not shared by exactly two elements, for the facets
    whose smallest node is in ``start:stop``: each met once, from the corner ``held`` gives it;
    the facets of one smallest node are compared among themselves."""
    width = local.shape[1]
    most_corners = 0
    for p in range(start, stop):
        most_corners = max(most_corners, ptr[p + 1] - ptr[p])
    keys = np.empty((most_corners * local.shape[0], width), dtype=elements.dtype)
    others = np.empty(len(keys), dtype=np.int64)
    for p in range(start, stop):
        n = 0
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            bits = held[e, corner[c]]
            f = 0
            while bits:
                if bits & 1:
                    for i in range(width):  # insertion sort of the facet's nodes into keys[n]
                        v = elements[e, local[f, i]]
                        j = i - 1
                        while j >= 0 and keys[n, j] > v:
                            keys[n, j + 1] = keys[n, j]
                            j -= 1
                        keys[n, j + 1] = v
                    n += 1
                bits >>= 1
                f += 1
        for a in range(n):
            others[a] = 0
        for a in range(n):  # each pair once: the facets that equal ``a``, but ``a`` itself
            for b in range(a + 1, n):
                same = True
                for i in range(1, width):  # keys[., 0] is p
                    if keys[a, i] != keys[b, i]:
                        same = False
                        break
                if same:
                    others[a] += 1
                    others[b] += 1
            if others[a] != 1:
                for i in range(width):
                    mask[keys[a, i]] = True


def unshared_facet_nodes(corners: Corners, local: np.ndarray) -> np.ndarray:
    """Mask of the nodes on facets (``local``: the facets' corners, one row each, at most 8) not
    shared by exactly two elements: linear time, over element blocks (which corner holds each
    facet's smallest node: a byte per corner, read once in the node pass instead of the facets'
    nodes, and each pair of keys compared once: 512k Gmsh hexes 110 -> 74 ms), then node blocks,
    in threads."""
    local = np.ascontiguousarray(local, dtype=np.int64)
    if len(local) > 8:
        raise ValueError("unshared_facet_nodes: at most 8 facets an element")
    elements = corners.elements
    held = np.empty(elements.shape, dtype=np.uint8)
    over_blocks(lambda a, b: _facet_holders(elements, local, a, b, held), len(elements), threads())
    mask = np.zeros(corners.n_points, dtype=np.bool_)
    over_blocks(lambda a, b: _unshared_facet_nodes(elements, corners.ptr, corners.owner,
                                                    corners.corner, local, held, a, b, mask),
                 corners.n_points, threads())
    return mask


# --- the length scale ------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _edge_length_sum(elements, ptr, owner, corner, points, table, start,
                     stop):  # pragma: no cover - compiled
    """(sum of the lengths, number) of the distinct edges ``p < q`` with ``p`` in ``start:stop``
    (each node visits its own neighbours above it once)."""
    mark = np.full(len(ptr) - 1, -1, dtype=np.int32)
    total = 0.0
    count = 0
    for p in range(start, stop):
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            k = corner[c]
            for s in range(table.shape[1]):
                q = elements[e, table[k, s]]
                if q > p and mark[q] != p:
                    mark[q] = p
                    length = 0.0
                    for d in range(points.shape[1]):
                        length += (points[q, d] - points[p, d]) ** 2
                    total += np.sqrt(length)
                    count += 1
    return total, count


def mean_edge_length(points: np.ndarray, corners: Corners, edges: np.ndarray) -> float:
    """Mean length of the distinct element edges (``edges``: the local pairs of one element)."""
    pairs = np.concatenate([edges, edges[:, ::-1]])
    table, _ = stencil(pairs, np.ones(len(pairs)), corners.elements.shape[1])
    points = np.ascontiguousarray(points, dtype=np.float64)
    n = corners.n_points
    parts = over_blocks(lambda a, b: _edge_length_sum(corners.elements, corners.ptr, corners.owner,
                                                       corners.corner, points, table, a, b),
                        n, -(-n // SUM_BLOCK_NODES))
    total = sum(part[0] for part in parts)  # in block order: the same rounding on any machine
    count = sum(part[1] for part in parts)
    return total / count if count else 0.0


# --- both at once, for quads -----------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _quad_edge_pass(elements, ptr, owner, corner, points, start, stop,
                    mask):  # pragma: no cover - compiled
    """For the nodes ``p`` in ``start:stop``: marks ``p`` in ``mask`` if one of its edges is used
    by other than exactly two quads (a quad's facets are its edges), and returns (sum of the
    lengths, number) of its distinct edges ``p < q``. A quad corner's edges lead to the corners
    before and after it; ``uses`` counts each neighbour's edge within the node's own corners
    (which are all the corners of the quads using that edge)."""
    n_points = len(ptr) - 1
    # per neighbour: the node that last met it, and its edge's uses (int32: half the scratch)
    mark = np.full(n_points, -1, dtype=np.int32)
    uses = np.zeros(n_points, dtype=np.int32)
    total = 0.0
    count = 0
    for p in range(start, stop):
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            for step in (1, 3):
                q = elements[e, (corner[c] + step) % 4]
                if q == p and step == 3:  # a collapsed edge: counted once, from its first corner
                    continue
                if mark[q] == p:
                    uses[q] += 1
                    continue
                mark[q] = p
                uses[q] = 1
                if q > p:
                    length = 0.0
                    for d in range(points.shape[1]):
                        length += (points[q, d] - points[p, d]) ** 2
                    total += np.sqrt(length)
                    count += 1
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            for step in (1, 3):
                if uses[elements[e, (corner[c] + step) % 4]] != 2:
                    mask[p] = True
    return total, count


def quad_boundary_and_length(points: np.ndarray, corners: Corners) -> tuple[np.ndarray, float]:
    """For a quad mesh, in one pass over every node's corners instead of two: the boundary of
    ``unshared_facet_nodes`` (nodes on edges not shared by exactly two quads) and the mean length
    of the distinct edges (``mean_edge_length``). 12 ms instead of 26 + 14 on a 203k-quad Gmsh
    mesh here. Fixed node blocks, as the length sum's, in threads."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    mask = np.zeros(corners.n_points, dtype=np.bool_)
    n = corners.n_points
    parts = over_blocks(lambda a, b: _quad_edge_pass(corners.elements, corners.ptr, corners.owner,
                                                      corners.corner, points, a, b, mask),
                        n, -(-n // SUM_BLOCK_NODES))
    total = sum(part[0] for part in parts)  # in block order: the same rounding on any machine
    count = sum(part[1] for part in parts)
    return mask, total / count if count else 0.0


# --- the compiled sweep's rows ---------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _fill_renumbered_rows(indptr, indices, data, rows, new_index, out_ptr, columns, coef, start,
                          stop):  # pragma: no cover - compiled
    """Rows ``rows[start:stop]``, negated, columns renumbered by ``new_index``, into their places.
    Returns 0 if every value was an integer in [-127, 127], 1 if one was not (an int8 ``coef``
    is then wrong), 2 if a row's off-diagonal entries did not fill its place (no diagonal, or more
    than one: nothing is written past the place)."""
    status = 0
    for i in range(start, stop):
        k = out_ptr[i]
        for m in range(indptr[rows[i]], indptr[rows[i] + 1]):
            if indices[m] != rows[i]:
                if k == out_ptr[i + 1]:
                    return 2
                v = data[m]
                if status == 0 and not (abs(v) <= 127 and v == np.floor(v)):
                    status = 1
                columns[k] = new_index[indices[m]]
                coef[k] = -v
                k += 1
        if k != out_ptr[i + 1]:
            return 2
    return status


def renumbered_rows(indptr, indices, data, rows, new_index):
    """The rows ``rows`` of the CSR matrix without their diagonal, negated, columns renumbered by
    ``new_index``: (indptr, int32 columns, coefficients: int8 when every one is a small integer, else
    float64). Every row in ``rows`` must hold its diagonal entry once (the free rows do:
    ``driver.prepare`` keeps those with a positive diagonal; else ValueError), so the sizes come
    from ``indptr`` alone; the rows are written once, as int8 (the shipped smoothers' entries),
    over row blocks in threads, and again as float64 if a value does not fit."""
    out_ptr = np.zeros(len(rows) + 1, dtype=np.int64)
    np.cumsum(indptr[rows + 1] - indptr[rows] - 1, out=out_ptr[1:])
    columns = np.empty(out_ptr[-1], dtype=np.int32)
    for dtype in (np.int8, np.float64):
        coef = np.empty(out_ptr[-1], dtype=dtype)
        status = max(over_blocks(lambda a, b, c=coef: _fill_renumbered_rows(
            indptr, indices, data, rows, new_index, out_ptr, columns, c, a, b), len(rows), threads()))
        if status == 2:
            raise ValueError("renumbered_rows: a row does not hold its diagonal entry exactly once")
        if status == 0:
            break
    return out_ptr, columns, coef


@numba.njit(cache=True, nogil=True)
def _fill_sweep_rows(elements, ptr, owner, corner, table, weight, laplacian, rows, new_index,
                     start, stop, out_ptr, columns, coef, kept, met,
                     diagonal):  # pragma: no cover - compiled
    """Rows ``rows[start:stop]`` of ``-A`` without the diagonal into ``out_ptr[i]:out_ptr[i + 1]``,
    summed as ``_fill_rows`` sums them but not sorted: each row's entries stay in the order they
    are first met (the node's corners in element order, each corner's couplings in the table's
    order), the order the sweep adds them in; then the columns renumbered by ``new_index``.
    ``kept[i]``: the row's length; ``met[i]``: the other nodes it couples (an upper bound of the
    length: zero sums drop), stored or not; ``diagonal[i]``: its diagonal entry (a Laplacian's:
    ``met[i]``). With no room at all it only counts (``sweep_rows``'s counting pass). Returns the
    status bits: ``NOT_INT8`` if a value was no integer in [-127, 127] (an int8 ``coef`` is then
    wrong), ``OVERFLOW`` if a row met more nodes than its room (the rest are left out)."""
    n_points = len(ptr) - 1
    mark = np.full(n_points, -1, dtype=np.int32)
    total = np.zeros(n_points, dtype=np.float64)  # the negated sums: -A's entries
    status = 0
    for i in range(start, stop):
        p = rows[i]
        mark[p] = p
        seen = 0
        first = out_ptr[i]
        count = first
        summing = not laplacian and out_ptr[i + 1] > first  # a row with no room is only counted
        own = 0.0
        for c in range(ptr[p], ptr[p + 1]):
            e = owner[c]
            k = corner[c]
            for s in range(table.shape[1]):
                q = elements[e, table[k, s]]
                if q == p:
                    own += weight[k, s]
                    continue
                if mark[q] != p:
                    mark[q] = p
                    seen += 1
                    if count == out_ptr[i + 1]:
                        status |= OVERFLOW
                        continue
                    columns[count] = q
                    count += 1
                    total[q] = 1.0 if laplacian else 0.0
                if summing:
                    total[q] -= weight[k, s]
        met[i] = seen
        diagonal[i] = seen if laplacian else own
        # no sort (the matrix's rows are sorted): 12-16 ms of this pass on 512k Gmsh hexes, and
        # the sweep over these rows ran as fast
        n_kept = first
        for a in range(first, count):
            q = columns[a]
            value = total[q]
            if value != 0.0:
                if not (abs(value) <= 127 and value == np.floor(value)):
                    status |= NOT_INT8
                columns[n_kept] = new_index[q]
                coef[n_kept] = value
                n_kept += 1
        kept[i] = n_kept - first
    return status


def star_sizes(per: int, laplacian: bool, degree: np.ndarray) -> np.ndarray:
    """The other nodes a node couples to, from its corner count ``degree``, where its elements
    make a ball (a disk for quads) around it: by Euler's formula on the ball's surface, a node
    of ``H`` hexes has ``2 + H/2`` edges and ``3H/2`` faces (each with a node across), one of
    ``Q`` quads ``Q`` edges and ``Q`` diagonals. The Laplacian couples the edges' nodes, the
    parallelogram energy the faces' too (it was every free node's count on the 512k Gmsh hexes
    and the 203k Gmsh quads). Elsewhere a guess: ``sweep_rows`` checks it."""
    if per == 8:
        return 2 + degree // 2 if laplacian else 2 + 2 * degree
    return degree if laplacian else 2 * degree


def sweep_rows(corners: Corners, pairs: np.ndarray, weights: np.ndarray, laplacian: bool,
               free: np.ndarray) -> tuple[np.ndarray, ...]:
    """The compiled sweep's rows straight from the corner table, without the matrix (its
    ``coupling_matrix``, then ``renumbered_rows``: the same rows, each in the order its entries
    are first met instead of sorted, with a pass over the nodes and a copy of every entry fewer):
    the rows of the ``free`` nodes whose diagonal is positive, in their order, then the other
    nodes. Returns (that order, indptr, int32 columns in it, coefficients as
    ``renumbered_rows``'s, the rows' diagonal). The rows' room comes from ``star_sizes`` (no
    pass); where a row outgrows it or a diagonal is not positive (a collapsed element, a pinched
    star, another stencil), from a pass that only counts them first (25-39 ms on 512k Gmsh
    hexes)."""
    table, weight = stencil(pairs, weights, corners.elements.shape[1])
    rows = _filled(corners, table, weight, laplacian, free,
                   star_sizes(corners.elements.shape[1], laplacian, np.diff(corners.ptr)[free]))
    if rows is not None and (rows[-1] > 0).all():
        return rows
    counted = _passes(corners, table, weight, laplacian, free, np.zeros(len(free), dtype=np.int64),
                      np.empty(0, dtype=np.int32), np.int8)
    positive = counted.diagonal > 0
    return _filled(corners, table, weight, laplacian, free[positive], counted.met[positive])


def _filled(corners: Corners, table: np.ndarray, weight: np.ndarray, laplacian: bool,
            rows: np.ndarray, room: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """``sweep_rows``'s arrays for the rows of the nodes ``rows`` with room for ``room`` entries
    each (None if one needs more)."""
    n = corners.n_points
    is_row = np.zeros(n, dtype=bool)
    is_row[rows] = True
    order = np.concatenate([rows, np.flatnonzero(~is_row)])
    new_index = np.empty(n, dtype=np.int32)
    new_index[order] = np.arange(n, dtype=np.int32)
    for dtype in (np.int8, np.float64):
        done = _passes(corners, table, weight, laplacian, rows, room, new_index, dtype)
        if done.status & OVERFLOW:
            return None
        if not done.status & NOT_INT8:
            break
    indptr, columns, coef = _packed(done.bound, done.kept, done.columns, done.coef)
    return order, indptr, columns, coef, done.diagonal


@dataclass(frozen=True)
class _Pass:
    """What one ``_fill_sweep_rows`` pass over some rows leaves."""

    bound: np.ndarray  # each row's room, as a pointer
    columns: np.ndarray
    coef: np.ndarray
    kept: np.ndarray
    met: np.ndarray
    diagonal: np.ndarray
    status: int


def _passes(corners: Corners, table: np.ndarray, weight: np.ndarray, laplacian: bool,
            rows: np.ndarray, room: np.ndarray, new_index: np.ndarray, dtype: type) -> _Pass:
    """``_fill_sweep_rows`` over the rows ``rows`` in node blocks, with ``room`` entries each
    (``dtype`` coefficients; with no room, only their counts and diagonals)."""
    bound = np.zeros(len(rows) + 1, dtype=np.int64)
    np.cumsum(room, out=bound[1:])
    columns = np.empty(bound[-1], dtype=np.int32)
    coef = np.empty(bound[-1], dtype=dtype)
    kept, met = (np.empty(len(rows), dtype=np.int64) for _ in range(2))
    diagonal = np.empty(len(rows), dtype=np.float64)
    el, ptr, owner, corner = corners.elements, corners.ptr, corners.owner, corners.corner
    status = np.bitwise_or.reduce(over_blocks(lambda a, b: _fill_sweep_rows(
        el, ptr, owner, corner, table, weight, laplacian, rows, new_index, a, b, bound, columns,
        coef, kept, met, diagonal), len(rows), threads()), initial=0)
    return _Pass(bound, columns, coef, kept, met, diagonal, int(status))


# --- the mesh's numbering --------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _by_row_length(ptr):  # pragma: no cover - compiled
    """The rows of a CSR pointer by ascending length, ties in row order (a counting sort: the
    lengths are small integers). Cuthill-McKee's and the breadth-first numbering's starts."""
    n = len(ptr) - 1
    top = 0
    for i in range(n):
        top = max(top, ptr[i + 1] - ptr[i])
    count = np.zeros(top + 2, dtype=np.int64)
    for i in range(n):
        count[ptr[i + 1] - ptr[i] + 1] += 1
    for d in range(top + 1):
        count[d + 1] += count[d]
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        d = ptr[i + 1] - ptr[i]
        order[count[d]] = i
        count[d] += 1
    return order


@numba.njit(cache=True, nogil=True)
def _breadth_first(elements, ptr, owner):  # pragma: no cover - compiled
    """Nodes and elements in breadth-first order over the elements: from each unvisited node of
    fewest corners (Cuthill-McKee's start), a node's elements not yet placed are placed, and
    their nodes not yet met are queued. Nodes of no element come last, in their order. Returns
    (order, each node's place in it, the element table renumbered with its rows in the order
    placed): a placed element's nodes all have their places, so its row is written as placed."""
    n = len(ptr) - 1
    n_elements, per = elements.shape
    by_corners = _by_row_length(ptr)
    place = np.full(n, -1, dtype=elements.dtype)
    placed = np.zeros(n_elements, dtype=np.bool_)
    order = np.empty(n, dtype=elements.dtype)
    table = np.empty((n_elements, per), dtype=np.int64)
    head = 0
    tail = 0
    filled = 0
    for start in by_corners:
        if place[start] >= 0 or ptr[start + 1] == ptr[start]:
            continue
        place[start] = tail
        order[tail] = start
        tail += 1
        while head < tail:
            v = order[head]
            head += 1
            for c in range(ptr[v], ptr[v + 1]):
                e = owner[c]
                if placed[e]:
                    continue
                placed[e] = True
                for k in range(per):
                    w = elements[e, k]
                    if place[w] < 0:
                        place[w] = tail
                        order[tail] = w
                        tail += 1
                    table[filled, k] = place[w]
                filled += 1
    for p in range(n):
        if place[p] < 0:
            place[p] = tail
            order[tail] = p
            tail += 1
    return order, place, table


@dataclass(frozen=True)
class BreadthFirst:
    """The breadth-first numbering of a mesh: ``nodes`` new -> old, ``place`` old -> new, and
    ``table``, the element table in it (rows in the order the search placed them)."""

    nodes: np.ndarray
    place: np.ndarray
    table: np.ndarray


def breadth_first(elements: np.ndarray, n_points: int) -> BreadthFirst:
    """``_breadth_first``'s numbering of the mesh: neighbouring nodes and elements get near
    numbers, as in reverse Cuthill-McKee's order but in one pass over the corners, with no
    matrix, and the renumbered (int64) table in the same pass (512k Gmsh hexes: 19 ms less than a
    pass of its own). The pass reads the file's scattered numbering at random, so it runs on
    32-bit copies of the table and its corner table: half the bytes to fetch (the search took
    25-27 ms instead of 34-37 on 203k Gmsh quads and 37-38 instead of 42-51 on 512k Gmsh hexes,
    the copy of the table 1-3 ms)."""
    corners = Corners.of(narrowed(elements, n_points), n_points)
    return BreadthFirst(*_breadth_first(corners.elements, corners.ptr, corners.owner))


# --- the sweep's node order ------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _cuthill_mckee(indptr, indices):  # pragma: no cover - compiled
    """Cuthill-McKee order of a symmetric pattern: from each unvisited node of least degree, a
    breadth-first search that queues every node's new neighbours by ascending degree (ties in
    row order). Degrees are small integers, so both sorts are counting or insertion sorts."""
    n = len(indptr) - 1
    degree = indptr[1:] - indptr[:-1]
    by_degree = _by_row_length(indptr)
    visited = np.zeros(n, dtype=np.bool_)
    order = np.empty(n, dtype=np.int64)
    head = 0
    tail = 0
    for start in by_degree:
        if visited[start]:
            continue
        visited[start] = True
        order[tail] = start
        tail += 1
        while head < tail:
            v = order[head]
            head += 1
            first = tail
            for m in range(indptr[v], indptr[v + 1]):
                w = indices[m]
                if not visited[w]:
                    visited[w] = True
                    j = tail
                    while j > first and degree[order[j - 1]] > degree[w]:
                        order[j] = order[j - 1]
                        j -= 1
                    order[j] = w
                    tail += 1
    return order


def reverse_cuthill_mckee(matrix: sp.csr_matrix) -> np.ndarray:
    """Reverse Cuthill-McKee order of a structurally symmetric ``matrix``, as scipy's
    ``reverse_cuthill_mckee`` makes it up to ties, compiled and without the GIL: 2.7-3.5x faster
    on 0.2-0.5M-node Gmsh meshes here (where both gave the same order)."""
    return _cuthill_mckee(matrix.indptr, matrix.indices)[::-1].copy()
