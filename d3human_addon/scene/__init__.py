"""Blender-side builders (bpy allowed, torch only inside functions)."""
