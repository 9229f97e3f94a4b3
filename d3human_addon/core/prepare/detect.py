"""Per-frame person detection with MediaPipe: 2D/3D pose landmarks, person masks, face boxes.

MediaPipe's pose graph (BlazePose, `model_complexity=1`, tracking between frames) gives 33
landmarks in the image and in metres around the hips, plus a soft person segmentation; the
selfie-segmentation graph gives a second, frame-wide person mask used where the pose graph
finds nobody (to tell "no person" from "person not recognised"), and the face detector
gives the face box that seeds the skin colour model of the parsing.

Frames whose shorter side is below `DETECT_MIN_SIDE` are upscaled for detection (the
models work on ~256 px crops and miss small people); outputs are mapped back to the
frame's own pixels.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError
from .mediapipe_runtime import load_solutions
from .progress import Progress

NUM_LANDMARKS = 33
DETECT_MIN_SIDE = 256


@dataclass
class Detections:
    """MediaPipe's output for N frames of size (H, W).

    Attributes:
        landmarks: (N, 33, 2) float32, pixels (OpenCV centres), MediaPipe's landmark order.
        visibility: (N, 33) float32 in [0, 1], min(visibility, presence); 0 when undetected.
        world: (N, 33, 3) float32, metres, origin between the hips, axes aligned with the
            camera (x right, y down, z away from the camera: OpenCV camera axes).
        detected: (N,) bool, a pose was found.
        person_prob: (N, H, W) uint8, pose-graph person probability * 255 (0 if undetected).
        selfie_prob: (N, H, W) uint8, selfie-segmentation person probability * 255.
        face_box: (N, 4) float32, pixels (x0, y0, x1, y1) of the best face; NaN if none.
        face_score: (N,) float32, its detection score (0 if none).
    """

    landmarks: np.ndarray
    visibility: np.ndarray
    world: np.ndarray
    detected: np.ndarray
    person_prob: np.ndarray
    selfie_prob: np.ndarray
    face_box: np.ndarray
    face_score: np.ndarray

    def __len__(self) -> int:
        return len(self.detected)


def _upscale(size: tuple[int, int]) -> float:
    h, w = size
    return max(1.0, DETECT_MIN_SIDE / min(h, w))


def _prob_to_uint8(prob, size: tuple[int, int]) -> np.ndarray:
    prob = np.asarray(prob, dtype=np.float32)
    if prob.shape != size:
        prob = cv2.resize(prob, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    return np.clip(prob * 255.0 + 0.5, 0, 255).astype(np.uint8)


class MediaPipeDetector:
    """The three MediaPipe graphs, run frame after frame of one video (tracking state kept).

    Use as a context manager; `close()` frees the graphs.
    """

    def __init__(self, min_detection_confidence: float = 0.5):
        mp = load_solutions()
        self._pose = mp.pose.Pose(static_image_mode=False, model_complexity=1,
                                  smooth_landmarks=True, enable_segmentation=True,
                                  smooth_segmentation=True,
                                  min_detection_confidence=min_detection_confidence,
                                  min_tracking_confidence=0.5)
        self._selfie = mp.selfie_segmentation.SelfieSegmentation(model_selection=0)
        # model 1 = full range (people up to ~5 m), the usual distance of a full-body video.
        self._face = mp.face_detection.FaceDetection(model_selection=1,
                                                     min_detection_confidence=0.3)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        for graph in (self._pose, self._selfie, self._face):
            graph.close()

    def process(self, rgb: np.ndarray) -> dict:
        """Detect in one (H, W, 3) uint8 RGB frame; returns the per-frame fields of Detections."""
        h, w = rgb.shape[:2]
        scale = _upscale((h, w))
        image = rgb if scale == 1.0 else cv2.resize(
            rgb, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_CUBIC)
        image = np.ascontiguousarray(image)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # protobuf deprecation notices
            pose = self._pose.process(image)
            selfie = self._selfie.process(image)
            face = self._face.process(image)
        out = {"landmarks": np.zeros((NUM_LANDMARKS, 2), np.float32),
               "visibility": np.zeros(NUM_LANDMARKS, np.float32),
               "world": np.zeros((NUM_LANDMARKS, 3), np.float32),
               "detected": False,
               "person_prob": np.zeros((h, w), np.uint8),
               "selfie_prob": _prob_to_uint8(selfie.segmentation_mask, (h, w)),
               "face_box": np.full(4, np.nan, np.float32), "face_score": np.float32(0.0)}
        if pose.pose_landmarks is not None:
            lms = pose.pose_landmarks.landmark
            # Normalized coordinates span the image edges: x * W - 0.5 is OpenCV's pixel.
            out["landmarks"] = np.array([[p.x * w - 0.5, p.y * h - 0.5] for p in lms], np.float32)
            out["visibility"] = np.array([min(p.visibility, p.presence) if p.HasField("presence")
                                          else p.visibility for p in lms], np.float32)
            out["world"] = np.array([[p.x, p.y, p.z] for p in pose.pose_world_landmarks.landmark],
                                    np.float32)
            out["detected"] = True
            if pose.segmentation_mask is not None:
                out["person_prob"] = _prob_to_uint8(pose.segmentation_mask, (h, w))
        if face.detections:
            best = max(face.detections, key=lambda d: d.score[0])
            box = best.location_data.relative_bounding_box
            out["face_box"] = np.array([box.xmin * w - 0.5, box.ymin * h - 0.5,
                                        (box.xmin + box.width) * w - 0.5,
                                        (box.ymin + box.height) * h - 0.5], np.float32)
            out["face_score"] = np.float32(best.score[0])
        return out


def detect_frames(frames: list[np.ndarray], progress: Progress | None = None) -> Detections:
    """Run MediaPipe on every frame of one video, in order (the pose graph tracks).

    Args:
        frames: N (H, W, 3) uint8 RGB images of the same size.
        progress: reports ("detect", i, N) and checks cancellation once per frame.
    Returns:
        Detections for the N frames.
    Raises:
        ConfigError when MediaPipe is unavailable; InputError for an empty frame list.
    """
    if not frames:
        raise InputError("no frames to detect a person in")
    progress = progress or Progress()
    rows = []
    with MediaPipeDetector() as detector:
        for i, rgb in enumerate(frames):
            progress.step("detect", i, len(frames))
            rows.append(detector.process(rgb))
    progress.step("detect", len(frames), len(frames))
    return Detections(**{k: np.stack([r[k] for r in rows]) for k in rows[0]})
