"""core.eval: Chamfer distance, normal consistency and alignment (`d3human eval`).

Numpy + scipy only; the input-body baseline (baseline.py) loads the body model when asked.
"""

from .align import Similarity, icp_similarity, umeyama
from .chamfer import ChamferResult, Surface, chamfer
from .evaluate import evaluate
from .proximity import MeshProximity, sample_surface

__all__ = ["ChamferResult", "MeshProximity", "Similarity", "Surface", "chamfer", "evaluate",
           "icp_similarity", "sample_surface", "umeyama"]
