"""What the garment builders (garments.py, skirt.py) need from the canonical body.

All coordinates are canonical (anny's rest A-pose): Z up, metres, facing -Y, left on +X.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.proximity import MeshProximity

ARM_BONES = ("shoulder01", "upperarm", "lowerarm", "wrist", "finger", "metacarpal")
LEG_BONES = ("upperleg", "lowerleg", "foot", "toe")


@dataclass(frozen=True)
class BodyRig:
    """What the garment builder needs from the canonical body.

    verts: (V, 3) float64 metres; faces: (F, 3) int64; weights: (V, J) float64 rows sum to 1;
    bone_labels: J names (anny's); joints: (J, 3) float64 rest bone heads, metres.
    shell_faces: (F', 3) int64, the outer skin only (no eyeballs or teeth), or None when
    faces has nothing else.
    """

    verts: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    bone_labels: list[str]
    joints: np.ndarray
    shell_faces: np.ndarray | None = None

    @property
    def outer_faces(self) -> np.ndarray:
        return self.faces if self.shell_faces is None else self.shell_faces

    def joint(self, name: str) -> np.ndarray:
        return self.joints[self.bone_labels.index(name)]

    def group_weight(self, prefixes: tuple[str, ...], side: str | None) -> np.ndarray:
        """Summed weight of the bones whose name starts with a prefix (and ends .L/.R)."""
        cols = [i for i, b in enumerate(self.bone_labels)
                if b.startswith(prefixes) and (side is None or b.endswith("." + side))]
        return self.weights[:, cols].sum(axis=1)


def push_outside(points: np.ndarray, body: MeshProximity,
                 minimum: np.ndarray | float) -> np.ndarray:
    """Move points that are inside the body, or nearer than `minimum` (metres), out to it."""
    signed, _, direction = body.signed_distance(points)
    deficit = np.asarray(minimum) - signed
    deficit = np.where(deficit > 0, deficit, 0.0)
    return points + deficit[:, None] * direction
