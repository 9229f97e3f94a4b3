"""What the Cycles renderer (scene/render_synth.py) needs, as plain numpy data.

core/ never imports bpy, so core/synth describes the scene here and the Blender side turns
it into objects, materials and renders. Nothing here imports torch either, so the Blender
side may import this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LABEL_BODY, LABEL_CLOTH = 1, 2


@dataclass(frozen=True)
class MaterialSpec:
    """A surface look. kind: "skin" (plain colour) | "checker" | "stripes" | "noise" (a
    mottled print) | "dots" (two colours each).

    color_a, color_b: linear RGB in [0, 1]; scale: pattern cells per metre of canonical
    space (per image height for a backdrop); roughness: Principled BSDF roughness.
    """

    kind: str
    color_a: tuple[float, float, float]
    color_b: tuple[float, float, float] = (1.0, 1.0, 1.0)
    scale: float = 10.0
    roughness: float = 0.6


@dataclass(frozen=True)
class MeshTrack:
    """One object moving through the frames with fixed topology.

    name: object name.  label: pass index and mask label (LABEL_BODY or LABEL_CLOTH).
    faces: (F, 3) int32.  frames: (N, V, 3) float32 metres, world space, posed.
    pattern_coords: (V, 3) float32, canonical positions that drive the procedural texture,
        so the pattern sticks to the cloth as it moves.
    materials: one MaterialSpec per material slot; face_material: (F,) int32 slot per face.
    """

    name: str
    label: int
    faces: np.ndarray
    frames: np.ndarray
    pattern_coords: np.ndarray
    materials: tuple[MaterialSpec, ...]
    face_material: np.ndarray


@dataclass(frozen=True)
class RenderSpec:
    """A static-camera sequence to render.

    width, height: pixels.  K: (3, 3) float64 OpenCV intrinsics.  world_to_camera: (4, 4).
    blender_camera: the dict of `core.render.camera.to_blender` for that camera.
    tracks: the objects.  background: linear RGB of the world (it lights the scene too).
    backdrop: a pattern that camera rays see behind the person instead of the plain
    background (screen-space, so it stays put under the static camera), or None.
    light_direction: the direction the sunlight travels, camera axes (x right, y down,
    z forward; normalised by the renderer).  light_energy: sun strength (W/m^2).  light_color: its
    linear RGB.  samples: Cycles samples of the RGB render.  threads: CPU threads Cycles
    may use.  seed: Cycles noise seed.
    """

    width: int
    height: int
    K: np.ndarray
    world_to_camera: np.ndarray
    blender_camera: dict
    tracks: tuple[MeshTrack, ...]
    background: tuple[float, float, float] = (0.45, 0.45, 0.45)
    backdrop: MaterialSpec | None = None
    light_direction: tuple[float, float, float] = (0.4, 0.6, 1.0)
    light_energy: float = 3.0
    light_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    samples: int = 16
    threads: int = 2
    seed: int = 0
    frame_count: int = field(default=0)

    def __post_init__(self):
        counts = {t.frames.shape[0] for t in self.tracks}
        if len(counts) != 1:
            raise ValueError(f"tracks disagree on the frame count: {sorted(counts)}")
        object.__setattr__(self, "frame_count", counts.pop())
