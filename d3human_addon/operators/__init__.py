"""Thin bpy operators over the core. Each module lists its classes in CLASSES."""

from . import environment, reconstruct, result, sequence_input

CLASSES = (*environment.CLASSES, *sequence_input.CLASSES, *reconstruct.CLASSES,
           *result.CLASSES)
