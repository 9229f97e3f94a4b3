"""Thin bpy operators over the core. Each module lists its classes in CLASSES."""

from . import environment

CLASSES = (*environment.CLASSES,)
