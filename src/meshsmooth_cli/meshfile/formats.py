"""Which format a file is in: the ``--format`` names, extensions (any case) and content sniffing."""

from __future__ import annotations

from pathlib import Path

import meshio

from .errors import MeshFileError

# what users may pass to --format, and what meshsmooth calls them
ALIASES = {"msh": "gmsh", "msh2": "gmsh22", "msh22": "gmsh22", "msh4": "gmsh", "msh41": "gmsh",
           "gmsh41": "gmsh", "inp": "abaqus"}
OWN = ("gmsh", "gmsh22", "vtk", "vtu", "abaqus")


def names() -> list[str]:
    """Every value ``--format`` accepts."""
    return sorted(set(ALIASES) | set(meshio._helpers.reader_map) | set(meshio._helpers._writer_map)
                  | set(OWN))


def normalise(name: str) -> str:
    key = name.strip().lower().lstrip(".")
    key = ALIASES.get(key, key)
    if key not in names():
        raise MeshFileError(f"unknown format '{name}' (known: {', '.join(names())})")
    return key


def from_extension(path: Path, writing: bool = False) -> str | None:
    """meshio's own extension table, case-insensitive (``.MSH``, ``.Vtu``), two-part ones first.

    ``.msh`` is meshio's ANSYS first; meshsmooth writes Gmsh there (and reads Gmsh when the
    content starts with ``$MeshFormat``, see ``sniff``)."""
    table = meshio._helpers.extension_to_filetypes
    for key in ("".join(path.suffixes[-2:]).lower(), path.suffix.lower()):
        if key in table:
            return "gmsh" if writing and key == ".msh" else table[key][0]
    return None


def sniff(head: bytes) -> str | None:
    """The format the first bytes of a file show, for the four formats that say so."""
    text = head.lstrip(b"\xef\xbb\xbf").lstrip()
    if text.startswith(b"$MeshFormat") or text.startswith(b"$Comments"):  # both Gmsh's
        return "gmsh"
    if text.startswith(b"# vtk DataFile"):
        return "vtk"
    if text.startswith(b"<?xml") or text.startswith(b"<VTKFile"):
        return "vtu" if b'type="UnstructuredGrid"' in head else None
    if text[:1] == b"*" and text.split(b",")[0].split(b"\n")[0].strip(b"* \r").upper() in (
            b"HEADING", b"NODE", b"PART", b"PREPRINT", b"INCLUDE"):
        return "abaqus"
    return None


def for_output(path: Path, file_format: str | None) -> str:
    if file_format:
        return normalise(file_format)
    found = from_extension(path, writing=True)
    if found is None:
        raise MeshFileError(f"{path}: unknown output format '{path.suffix or path.name}' "
                            "(use a known extension or --out-format)")
    return found
