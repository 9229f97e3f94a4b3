"""core.eval: Chamfer distance, normal consistency and alignment (`d3human eval`).

Numpy + scipy only (mesh queries from `core.geometry.proximity`); the input-body baseline
(baseline.py) loads the body model when asked.
"""

from .align import Similarity, icp_similarity, umeyama
from .chamfer import ChamferResult, Surface, chamfer
from .evaluate import evaluate

__all__ = ["ChamferResult", "Similarity", "Surface", "chamfer", "evaluate", "icp_similarity",
           "umeyama"]
