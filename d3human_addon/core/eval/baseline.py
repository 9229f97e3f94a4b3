"""The input-body baseline: the body model posed with the sequence's own motion.npz.

This is what a user has before any reconstruction (a fitted body model, no clothing); a
reconstruction has to beat its Chamfer numbers clearly to be worth anything.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def posed_body_meshes(seq: str | Path, frames: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Body-model meshes for `frames`, posed by SEQ/motion.npz, world space, metres.

    Returns:
        list of (verts (V, 3) float64, faces (F, 3) int64), one per requested frame.
    Raises:
        InputError: motion.npz is missing or does not fit its body model.
    """
    import torch

    from ..body import load_body_model, load_motion

    path = Path(seq) / "motion.npz"
    motion = load_motion(path)
    body = load_body_model(str(motion["body_model"]))
    params = body.params_from_motion(motion, str(path))
    index = torch.as_tensor(frames, dtype=torch.long)
    shape = params["shape"]
    with torch.no_grad():
        out = body.forward(shape, params["pose"][index], params["translation"][index])
    faces = body.faces.cpu().numpy().astype(np.int64)
    return [(v.double().cpu().numpy(), faces) for v in out.verts]
