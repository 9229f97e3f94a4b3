"""Stage 2: per-frame detail (stage, losses, settings, outputs, profiles)."""
