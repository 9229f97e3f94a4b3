"""Pure-Python/torch core of d3human. Never imports bpy (tested)."""
