"""MediaPipe pose landmarks and the anny surface points that correspond to them.

MediaPipe's BlazePose topology has 33 landmarks; 21 of them have a counterpart on anny:
the 17 COCO keypoints and the heels and toes (anny ships a COCO-WholeBody regressor,
`anny/data/keypoints/coco.pth`, whose points were placed the way human annotators place
them, which is also how BlazePose was trained), plus the index and little-finger knuckles,
taken as the skin around the finger bones' heads. The rest (eye corners, mouth, thumb) add
little at video resolution and are not used.
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import ConfigError

# (our name, MediaPipe index, anny source): "coco:<label>" = anny's regressor,
# "knuckle:<bone>" = the skin around that bone's head. Left = the person's left.
LANDMARKS = (
    ("nose", 0, "coco:nose"),
    ("left_eye", 2, "coco:left_eye"), ("right_eye", 5, "coco:right_eye"),
    ("left_ear", 7, "coco:left_ear"), ("right_ear", 8, "coco:right_ear"),
    ("left_shoulder", 11, "coco:left_shoulder"), ("right_shoulder", 12, "coco:right_shoulder"),
    ("left_elbow", 13, "coco:left_elbow"), ("right_elbow", 14, "coco:right_elbow"),
    ("left_wrist", 15, "coco:left_wrist"), ("right_wrist", 16, "coco:right_wrist"),
    ("left_pinky", 17, "knuckle:finger5-1.L"), ("right_pinky", 18, "knuckle:finger5-1.R"),
    ("left_index", 19, "knuckle:finger2-1.L"), ("right_index", 20, "knuckle:finger2-1.R"),
    ("left_hip", 23, "coco:left_hip"), ("right_hip", 24, "coco:right_hip"),
    ("left_knee", 25, "coco:left_knee"), ("right_knee", 26, "coco:right_knee"),
    ("left_ankle", 27, "coco:left_ankle"), ("right_ankle", 28, "coco:right_ankle"),
    ("left_heel", 29, "coco:left_heel"), ("right_heel", 30, "coco:right_heel"),
    ("left_foot_index", 31, "coco:left_big_toe"), ("right_foot_index", 32, "coco:right_big_toe"),
)
NAMES = tuple(n for n, _, _ in LANDMARKS)
MEDIAPIPE_INDEX = np.array([i for _, i, _ in LANDMARKS], dtype=np.int64)
# Weight of each landmark in the 2D term: hand knuckles are small and often blurred.
WEIGHTS_2D = np.array([0.3 if "pinky" in n or "index" in n else 1.0 for n in NAMES], np.float32)
KNUCKLE_VERTICES = 12


def index(name: str) -> int:
    return NAMES.index(name)


def mirror_index() -> np.ndarray:
    """(L,) int64: the landmark with left and right swapped."""
    swap = {"left": "right", "right": "left"}
    out = []
    for name in NAMES:
        side, _, rest = name.partition("_")
        out.append(NAMES.index(f"{swap[side]}_{rest}") if side in swap else NAMES.index(name))
    return np.array(out, dtype=np.int64)


def _mid(*names):
    return {index(n): 1.0 / len(names) for n in names}


def _vec(a: dict, b: dict) -> np.ndarray:
    row = np.zeros(len(NAMES), np.float32)
    for k, w in b.items():
        row[k] += w
    for k, w in a.items():
        row[k] -= w
    return row


def _pt(name: str) -> dict:
    return {index(name): 1.0}


# Bone directions compared with MediaPipe's world landmarks: each row is a difference of
# landmark combinations (L,), so direction = row @ points (it is the same on both sides).
_PAIRS = [(_pt(f"{s}_{a}"), _pt(f"{s}_{b}")) for s in ("left", "right")
          for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"),
                       ("knee", "ankle"), ("heel", "foot_index"), ("ankle", "foot_index"))]
_PAIRS += [(_pt("right_shoulder"), _pt("left_shoulder")), (_pt("right_hip"), _pt("left_hip")),
           (_pt("right_ear"), _pt("left_ear")),
           (_mid("left_hip", "right_hip"), _mid("left_shoulder", "right_shoulder")),
           (_mid("left_shoulder", "right_shoulder"), _mid("left_ear", "right_ear")),
           (_mid("left_ear", "right_ear"), _pt("nose"))]
DIRECTIONS = np.stack([_vec(a, b) for a, b in _PAIRS])          # (P, L)


def landmark_regressor(body) -> torch.Tensor:
    """Dense regressor (L, V) float32 from anny's vertices to our landmarks (rows sum to 1).

    Args:
        body: the AnnyBody; anny's own model object is needed for its COCO regressor.
    """
    try:
        from anny.keypoints import KeypointsRegressor
        model = body._anny  # the anny.Anny behind our backend (mesh topology of coco.pth)
        coco = KeypointsRegressor.coco(model)
    except (ImportError, AttributeError, FileNotFoundError) as exc:
        raise ConfigError(f"anny's keypoint regressor is unavailable ({exc}); prepare needs "
                          "anny 0.6.x with its data/keypoints/coco.pth") from None
    coco_w = coco.regression_weights.detach().cpu().float()
    coco_labels = list(coco.labels)
    verts, heads = body.canonical(body.default_shape())
    verts, heads = verts.detach().cpu(), heads.detach().cpu()
    shell = torch.unique(body.shell_faces().cpu())
    rows = []
    for name, _, source in LANDMARKS:
        kind, _, key = source.partition(":")
        if kind == "coco":
            rows.append(coco_w[coco_labels.index(key)])
        else:
            head = heads[body.bone_names.index(key)]
            d = (verts[shell] - head).norm(dim=1)
            near = shell[torch.topk(d, KNUCKLE_VERTICES, largest=False).indices]
            row = torch.zeros(len(verts))
            row[near] = 1.0 / KNUCKLE_VERTICES
            rows.append(row)
    return _prune(torch.stack(rows))


def _prune(dense: torch.Tensor, mass: float = 0.995, most: int = 64) -> torch.Tensor:
    """Keep each row's largest weights holding `mass` of it (at most `most`), renormalized.

    anny's regressor spreads tiny weights over thousands of vertices (the ears' rows touch
    4105); the pruned rows move each point by well under a millimetre.
    """
    out = torch.zeros_like(dense)
    for i, row in enumerate(dense):
        order = torch.argsort(row, descending=True)
        cum = torch.cumsum(row[order], 0) / row.sum()
        count = min(most, int((cum < mass).sum()) + 1)
        keep = order[:count]
        out[i, keep] = row[keep] / row[keep].sum()
    return out
