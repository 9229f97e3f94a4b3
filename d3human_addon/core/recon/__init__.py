"""Reconstruction: the request, the Job runner, and its two stages (template/, detail/)."""
