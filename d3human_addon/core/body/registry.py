"""`load_body_model`: one instance per (name, file, device, options) per process;
`posed_motion`: the bone transforms of a motion.npz, posed by the body model it names."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError
from .model import BodyModel
from .motion import load_motion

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
            family = "SMPL-X" if name == "smplx" else "SMPL"
            raise InputError(f"body model {name!r} needs a model file: {family} models cannot "
                             f"ship with d3human; download one from its authors and set "
                             f"Preferences > Add-ons > d3human > {family} Model (command line: "
                             f"--body-model-path)")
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


def body_options(motion: dict) -> dict:
    """Options of the body model a motion (as `load_motion` returns it) is for: an
    SMPL-family motion's `gender` picks the model file inside a folder of them
    (SMPL_FEMALE.npz, ...); anny takes none."""
    if str(motion["body_model"]) == "anny" or "gender" not in motion:
        return {}
    return {"gender": str(motion["gender"])}


def load_motion_body(motion: dict, model_path: str | os.PathLike | None = None,
                     device: str | torch.device = "cpu") -> BodyModel:
    """The body model of a loaded motion (its name and `body_options`)."""
    return load_body_model(str(motion["body_model"]), model_path, device=device,
                           **body_options(motion))


def posed_motion(motion_path: str | os.PathLike, shape: np.ndarray | None = None,
                 body_model_path: str | os.PathLike | None = None
                 ) -> tuple[np.ndarray, str, np.ndarray]:
    """Bone transforms (N, J, 4, 4) float64, body-model name and shape of a motion.npz; with
    `shape`, the same poses applied to another person of that body model. An SMPL-family
    motion needs its model file (`body_model_path`)."""
    motion = load_motion(motion_path)
    body = load_motion_body(motion, body_model_path)
    params = body.params_from_motion(motion, str(motion_path))
    if shape is not None:
        params["shape"] = torch.as_tensor(shape, dtype=params["shape"].dtype)
    with torch.no_grad():
        out = body.forward(**params)
    return (out.bone_transforms.double().cpu().numpy(), body.name,
            params["shape"].detach().cpu().numpy())
