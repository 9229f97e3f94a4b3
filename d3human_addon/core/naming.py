"""Blender's way of keeping names unique: a taken name gets .001, .002, ... Plain Python
(no bpy): the Blender side passes its collections, which answer `in` by name."""

from __future__ import annotations

from collections.abc import Container


def unique_name(name: str, taken: Container[str]) -> str:
    """`name` when `taken` does not hold it, else the first of name.001, name.002, ...
    that it does not."""
    if name not in taken:
        return name
    number = 1
    while f"{name}.{number:03d}" in taken:
        number += 1
    return f"{name}.{number:03d}"
