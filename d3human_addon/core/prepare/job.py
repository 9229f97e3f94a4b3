"""`prepare_sequence` as a background task with the reconstruction Job's events, so the
add-on drives both with the same poller (progress bar, cancel, errors).

    job = PrepareJob("clip.mp4", "SEQ", PrepareSettings(fov_deg=50)).start()
    job.drain()   # Event("progress", stage="fit", step=3, total=10, ...); last: "done"
"""

from __future__ import annotations

import os
from pathlib import Path

from ..tasks import BackgroundTask, Event
from .settings import PrepareSettings


class PrepareJob(BackgroundTask):
    """Build the sequence folder `out` from `video`. Progress events carry the whole job's
    fraction as step/total out of 1000 (the stage's own count is in the message), so a bar
    over them never goes backwards; "done" names the sequence folder and summarises the
    quality report. Cancel stops at the next frame or optimizer step; nothing is left at
    `out` then."""

    thread_name = "d3human-prepare"
    STEPS = 1000

    def __init__(self, video: str | os.PathLike, out: str | os.PathLike,
                 settings: PrepareSettings | None = None, overwrite: bool = False):
        super().__init__()
        self.video, self.out = Path(video), Path(out)
        self.settings = settings or PrepareSettings()
        self.overwrite = overwrite
        self.report: dict | None = None

    def _work(self) -> None:
        from .pipeline import prepare_sequence
        from .progress import Eta

        eta_of = Eta()
        self.emit(Event("started", message=str(self.out)))

        def progress(stage, step, total, fraction, message):
            eta = eta_of(fraction)
            what = f"{stage} {step}/{total}" + (f" ({message})" if message else "")
            self.emit(Event("progress", stage="prepare", step=round(fraction * self.STEPS),
                            total=self.STEPS, eta_s=eta, message=what))

        self.report = prepare_sequence(self.video, self.out, self.settings,
                                       overwrite=self.overwrite, progress=progress,
                                       cancel=self._cancel)
        summary = self.report.get("summary", {})
        flagged = len(summary.get("flagged_source_frames", []))
        iou = summary.get("mean_silhouette_iou")
        fit = f", body-fit IoU {iou:.2f}" if iou is not None else ""
        self.emit(Event("done", path=str(self.out),
                        message=f"{summary.get('frames_out', '?')} frames, {flagged} flagged"
                                f"{fit} (prepare_report.json)"))
