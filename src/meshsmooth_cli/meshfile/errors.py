"""The one exception of the file layer, and the record of where a mesh came from."""

from __future__ import annotations

from dataclasses import dataclass, field


class MeshFileError(Exception):
    """A mesh file cannot be read, has nothing to smooth, or cannot be written."""


@dataclass
class Source:
    """The file a mesh was read from, kept (in ``mesh.info``) so that writing it back in the
    same format can change the node coordinates and nothing else.

    ``data`` is the file's bytes after the byte-order mark and CR line endings were removed;
    ``nodes`` is what the format's node parser found (Abaqus: the line of each node; Gmsh: the
    coordinates meshio read, which ``gmsh_rewrite`` checks the file's ``$Nodes`` against).
    """

    file_format: str  # meshsmooth's name: "gmsh22", "gmsh", "vtk", "vtu", "abaqus", ...
    binary: bool
    data: bytes = b""
    nodes: object = None
    node_ids: object = None  # the file's own node numbers, where the reader keeps them (Abaqus)
    notes: list[str] = field(default_factory=list)  # facts to warn about when writing
    unread_types: list[str] = field(default_factory=list)  # element types kept only in the file
    extra_tags: bool = False  # msh 2.2 elements with tags beyond physical and geometrical (partitions)


SOURCE_KEY = "meshsmooth:source"
PINNED_KEY = "meshsmooth:pinned"  # nodes a reader wants held fixed (periodic, unknown elements)
ADDED_KEY = "meshsmooth:added"  # names of the cell arrays added since reading (``--fields``)


def source_of(mesh) -> Source | None:
    info = getattr(mesh, "info", None)
    return info.get(SOURCE_KEY) if isinstance(info, dict) else None
