"""core.synth: synthetic clothed-human sequences with exact ground truth (`d3human synth`).

Pure numpy here; `sequence.prepare` loads the body model (torch) when called. Rendering is
done by scene/render_synth.py (bpy), which takes the `scene_spec.RenderSpec` built here.
"""

from .garments import GARMENTS, BodyRig, Garment, build_garment
from .motion import MOTIONS, NoiseSpec, add_noise, build_rotations
from .scene_spec import MaterialSpec, MeshTrack, RenderSpec
from .sequence import SynthConfig, SynthData, prepare, write_ground_truth, write_sequence

__all__ = ["GARMENTS", "MOTIONS", "BodyRig", "Garment", "MaterialSpec", "MeshTrack",
           "NoiseSpec", "RenderSpec", "SynthConfig", "SynthData", "add_noise", "build_garment",
           "build_rotations", "prepare", "write_ground_truth", "write_sequence"]
