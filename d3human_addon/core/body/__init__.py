"""core.body: body models (anny, SMPL, SMPL-X), LBS, skin-weight transfer, garment swap.

Heavy pieces (anny, scipy) load on first use; importing this package is cheap.
"""

from .model import BodyModel, BodyOutput
from .motion import load_motion, save_motion, validate_motion
from .registry import load_body_model

__all__ = ["BodyModel", "BodyOutput", "load_body_model", "load_motion", "save_motion",
           "validate_motion"]
