"""Changes to meshio's module attributes and tables for the length of one read or write
(``unittest.mock``'s patching, without importing it and asyncio into every run)."""

from __future__ import annotations

from collections.abc import Iterator, MutableMapping
from contextlib import contextmanager


@contextmanager
def attribute(owner: object, name: str, value: object) -> Iterator[None]:
    """``owner.name`` is ``value`` inside the block, and what it was after it."""
    before = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, before)


@contextmanager
def entries(table: MutableMapping, values: dict) -> Iterator[None]:
    """``table`` updated with ``values`` inside the block, and as it was after it."""
    before = dict(table)
    table.update(values)
    try:
        yield
    finally:
        table.clear()
        table.update(before)
