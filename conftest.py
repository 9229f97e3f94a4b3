"""Repository-wide pytest set-up."""

# Before any test imports torch: sets the OpenMP wait policy (see d3human_addon/core).
import d3human_addon.core  # noqa: E402,F401
