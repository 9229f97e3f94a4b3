"""core.prepare: a raw video -> a sequence folder (masks, parsing, camera, body fit).

MediaPipe (legacy solutions, models inside its wheel) finds the person; our own colour
models, body fit and rasterizer do the rest. See docs/prepare.md. Importing this package is
cheap: MediaPipe, torch and anny load when `prepare_sequence` runs.
"""

from .settings import FitSettings, PrepareSettings, QualityThresholds


def prepare_sequence(*args, **kwargs):
    """See `core.prepare.pipeline.prepare_sequence`."""
    from .pipeline import prepare_sequence as run
    return run(*args, **kwargs)


__all__ = ["FitSettings", "PrepareSettings", "QualityThresholds", "prepare_sequence"]
