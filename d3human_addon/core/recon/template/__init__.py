"""Stage 1: the template (stage, losses, settings, outputs, profiles)."""
