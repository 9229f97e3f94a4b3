"""Loading MediaPipe's legacy solutions without their heavy declared dependencies.

`mediapipe` 0.10.x (0.10.14 is the tested one) ships the pose, selfie-segmentation and
face-detection graphs and `.tflite` models inside its wheel, so nothing downloads at run
time as long as `Pose(model_complexity=1)` is used (complexities 0 and 2 fetch their model
from the internet and are never requested here). Its declared dependencies pull jax, a
second OpenCV and matplotlib; we install it with `pip install --no-deps` plus protobuf,
absl-py, attrs and flatbuffers (requirements-nodeps.txt, docs/prepare.md).

`import mediapipe` imports `solutions.drawing_utils`, which imports matplotlib at module
level only to offer a plotting helper we never call. When matplotlib is not installed a
placeholder module stands in for the duration of that one import and is removed from
`sys.modules` right after, so other code still sees matplotlib as absent.
"""

from __future__ import annotations

import importlib
import os
import sys
import threading
import types

from ..errors import ConfigError

TESTED_VERSIONS = ("0.10.",)
# Model files the three solutions need; all ship in the 0.10.x wheels.
MODEL_FILES = (
    "modules/pose_detection/pose_detection.tflite",
    "modules/pose_landmark/pose_landmark_full.tflite",
    "modules/pose_landmark/pose_landmark_cpu.binarypb",
    "modules/selfie_segmentation/selfie_segmentation.tflite",
    "modules/face_detection/face_detection_full_range_sparse.tflite",
)
INSTALL_HINT = ("install it with: pip install --no-deps -r requirements-nodeps.txt "
                "(mediapipe 0.10.14 and its light runtime modules: protobuf 4.25, absl-py, "
                "attrs, flatbuffers); see docs/prepare.md")

_LOCK = threading.Lock()
_SOLUTIONS: types.SimpleNamespace | None = None


class _PlotPlaceholder(types.ModuleType):
    """Stands in for matplotlib while mediapipe imports; any use says why it is missing."""

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        raise ImportError("matplotlib is not installed (mediapipe's plotting helpers are "
                          "unavailable; d3human does not use them)")


def _import_mediapipe():
    try:
        importlib.import_module("matplotlib.pyplot")
        have_matplotlib = True
    except ImportError:
        have_matplotlib = False
    placeholders = {}
    if not have_matplotlib:
        top = _PlotPlaceholder("matplotlib")
        top.__path__ = []  # a package, so "import matplotlib.pyplot" resolves to the child
        child = _PlotPlaceholder("matplotlib.pyplot")
        top.__dict__["pyplot"] = child
        placeholders = {"matplotlib": top, "matplotlib.pyplot": child}
        for name, module in placeholders.items():
            sys.modules.setdefault(name, module)
    try:
        import mediapipe
    finally:
        for name, module in placeholders.items():
            if sys.modules.get(name) is module:
                del sys.modules[name]
    return mediapipe


def load_solutions() -> types.SimpleNamespace:
    """MediaPipe's pose, selfie_segmentation and face_detection solution modules.

    Returns:
        namespace with `pose`, `selfie_segmentation`, `face_detection` (modules),
        `version` (str) and `root` (the package folder).
    Raises:
        ConfigError when mediapipe (or one of its runtime modules) is missing, is not a
        0.10.x release, or lacks a bundled model file.
    """
    global _SOLUTIONS
    with _LOCK:
        if _SOLUTIONS is not None:
            return _SOLUTIONS
        # MediaPipe's C++ logging goes to stderr; keep it to warnings and errors.
        os.environ.setdefault("GLOG_minloglevel", "2")
        os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
        try:
            mediapipe = _import_mediapipe()
            from mediapipe.python.solutions import face_detection, pose, selfie_segmentation
        except ImportError as exc:
            raise ConfigError(f"d3human prepare needs MediaPipe's legacy solutions, which do "
                              f"not import here ({exc}); {INSTALL_HINT}") from None
        version = str(getattr(mediapipe, "__version__", "?"))
        if not version.startswith(TESTED_VERSIONS):
            raise ConfigError(f"mediapipe {version} is installed; d3human prepare needs a "
                              f"0.10.x release with the legacy solutions API; {INSTALL_HINT}")
        root = os.path.dirname(mediapipe.__file__)
        missing = [f for f in MODEL_FILES if not os.path.isfile(os.path.join(root, f))]
        if missing:
            raise ConfigError(f"mediapipe {version} at {root} lacks bundled model files "
                              f"{missing}; reinstall the wheel ({INSTALL_HINT})")
        _SOLUTIONS = types.SimpleNamespace(pose=pose, selfie_segmentation=selfie_segmentation,
                                           face_detection=face_detection, version=version,
                                           root=root)
        return _SOLUTIONS
