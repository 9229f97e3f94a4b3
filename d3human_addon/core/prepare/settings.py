"""Settings of `prepare_sequence` (frozen dataclasses; defaults are the documented ones)."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..config import raise_first_failure
from ..io.cameras import DEFAULT_FOV_DEG

MAX_AUTO_RESOLUTION = 512   # without --resolution: the video's size, at most this


@dataclass(frozen=True)
class FitSettings:
    """Body fit: Adam steps per stage, loss weights, priors.

    Units: 2D residuals are divided by `sigma_2d` times the person's height in pixels and go
    through a Cauchy loss; directions use 1 - cos; angles are radians.
    """

    global_steps: int = 80            # root orientation + translation only
    pose_steps: int = 260             # every joint, shape, 2D + 3D + priors
    silhouette_steps: int = 80        # + silhouette, frames in batches
    silhouette_batch: int = 12
    silhouette_side: int = 128        # crop resolution of the silhouette term, pixels
    learning_rate: float = 0.03
    sigma_2d: float = 0.02
    w_2d: float = 1.0
    w_3d: float = 0.5
    w_silhouette: float = 6.0
    w_ground: float = 0.5
    w_pose_prior: float = 3.0
    w_hinge: float = 20.0
    w_tilt: float = 0.5
    w_shape: float = 0.5
    w_velocity: float = 100.0
    w_acceleration: float = 8.0
    w_root_acceleration: float = 3.0
    w_translation_smooth: float = 50.0

    def check(self) -> None:
        raise_first_failure([
            (min(self.global_steps, self.pose_steps, self.silhouette_steps) >= 0,
             "fit.global_steps, fit.pose_steps and fit.silhouette_steps must be >= 0"),
            (self.silhouette_batch >= 1 and self.silhouette_side >= 16,
             "fit.silhouette_batch must be >= 1 and fit.silhouette_side >= 16"),
        ], "prepare settings")


@dataclass(frozen=True)
class QualityThresholds:
    """A frame is flagged when any value is on the wrong side of its threshold."""

    min_landmark_confidence: float = 0.5   # mean visibility of the 12 limb landmarks
    max_reprojection_error: float = 0.05   # mean 2D error / person height
    min_silhouette_iou: float = 0.5        # fitted body vs person mask
    min_parsing_coverage: float = 0.6      # person pixels labelled with a clear margin
    max_border_fraction: float = 0.02      # person pixels on the image border (cut off)


@dataclass(frozen=True)
class PrepareSettings:
    """Everything `prepare_sequence` can be told.

    fov_deg: assumed field of view across the longer image side of the static camera (deg).
    resolution: longer image side of the sequence in pixels; None = the video's own, scaled
        down to MAX_AUTO_RESOLUTION when larger (never up).
    threads: torch threads while fitting (1 is fastest for the fit's small tensors: measured
        6-10x faster than 2 on a busy 2-core machine); restored afterwards.
    frames: (start, stop, step) of source frames, stop exclusive / None for the end.
    drop_flagged: remove frames the quality report flags (else only report them).
    previews: write previews/ overlays (every `preview_every`-th frame).
    """

    fov_deg: float = DEFAULT_FOV_DEG
    resolution: int | None = None
    frames: tuple[int, int | None, int] = (0, None, 1)
    fps: float | None = None
    drop_flagged: bool = False
    min_frames: int = 2
    previews: bool = True
    preview_every: int = 1
    seed: int = 0
    threads: int = 1
    fit: FitSettings = field(default_factory=FitSettings)
    quality: QualityThresholds = field(default_factory=QualityThresholds)

    def check(self) -> None:
        start, stop, step = self.frames
        raise_first_failure([
            (0.0 < self.fov_deg < 180.0, f"fov_deg {self.fov_deg} must be in (0, 180) degrees"),
            (self.resolution is None or self.resolution >= 32,
             f"resolution {self.resolution} must be at least 32 pixels"),
            (min(self.min_frames, self.preview_every, self.threads) >= 1,
             "min_frames, preview_every and threads must be at least 1"),
            (start >= 0 and step >= 1 and (stop is None or stop > start),
             f"frames {self.frames}: need 0 <= start < stop and step >= 1"),
        ], "prepare settings")
        self.fit.check()
