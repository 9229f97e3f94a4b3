"""`load_body_model`: one instance per (name, file, device, options) per process."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import torch

from ..errors import InputError
from .model import BodyModel

_CACHE: dict[tuple, BodyModel] = {}
_LOCK = threading.Lock()


def load_body_model(name: str = "anny", model_path: str | os.PathLike | None = None,
                    device: str | torch.device = "cpu", **options) -> BodyModel:
    """The body model `name`, built once per process and shared afterwards.

    Args:
        name: "anny" (ships with the anny package) | "smpl" | "smplx" (need `model_path`).
        model_path: SMPL/SMPL-X model file (.pkl or .npz), or a folder holding
            `SMPL[X]_{GENDER}.{npz,pkl}` (also under `smpl/`/`smplx/`); ignored for anny.
        device: torch device of the model's tensors.
        options: backend options (SMPL family: gender, num_betas, num_expression,
            leg_spread_deg, z_up, flat_hand_mean).
    Returns:
        The shared `BodyModel`; treat it as read-only.
    Raises:
        InputError for an unknown name, a missing or malformed model file.
    """
    name = str(name).lower()
    device = torch.device(device)
    if name == "anny":
        if options:
            raise InputError(f"the anny body model takes no options, got {sorted(options)}")
        key = (name, None, str(device), ())
    elif name in ("smpl", "smplx"):
        if model_path is None:
            raise InputError(f"body model {name!r} needs a model file (model_path): SMPL "
                             "models cannot ship with d3human; download them from their "
                             "authors and point the preferences at the file")
        from .smpl_backend import resolve_model_file
        path = resolve_model_file(name, Path(model_path), options.get("gender", "neutral"))
        key = (name, str(path), str(device), tuple(sorted(options.items())))
    else:
        raise InputError(f"unknown body model {name!r}; expected 'anny', 'smpl' or 'smplx'")
    with _LOCK:
        model = _CACHE.get(key)
        if model is None:
            if name == "anny":
                from .anny_backend import AnnyBody
                model = AnnyBody(device=device)
            else:
                from .smpl_backend import SMPLBody
                model = SMPLBody(path, kind=name, device=device, **options)
            _CACHE[key] = model
        return model
