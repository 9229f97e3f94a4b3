"""Thin bpy operators over the core. Each module lists its classes in CLASSES."""

from . import environment, reconstruct, sequence_input

CLASSES = (*environment.CLASSES, *sequence_input.CLASSES, *reconstruct.CLASSES)
