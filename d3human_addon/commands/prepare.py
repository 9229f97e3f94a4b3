"""`d3human prepare VIDEO --out SEQ`: a raw video -> a complete sequence folder.

    d3human prepare clip.mp4 --out SEQ --fov 60 --frames 0:300:2 --resolution 512
    d3human validate SEQ

Frames, person masks, clothing/body labels, the assumed static camera and an anny body fit
(motion.npz), plus prepare_report.json (per-frame quality) and previews/ (overlays).
Needs MediaPipe 0.10.x installed with --no-deps (docs/prepare.md).
"""

from __future__ import annotations

import json
import sys

HELP = "build a sequence folder from a raw video (MediaPipe + our parsing and body fit)"


def add_arguments(parser) -> None:
    parser.add_argument("video", metavar="VIDEO", help="video file (.mp4, .mov, .avi, ...)")
    parser.add_argument("--out", required=True, metavar="SEQ", help="sequence folder to create")
    parser.add_argument("--fov", type=float, default=None, metavar="DEG",
                        help="field of view of the camera across the longer image side "
                             "(default 60, a phone's main camera in video mode)")
    parser.add_argument("--frames", metavar="START:STOP:STEP",
                        help="source frames to use, Python-slice style (stop exclusive)")
    parser.add_argument("--resolution", type=int, metavar="PX",
                        help="longer image side in pixels (default: the video's, at most 512)")
    parser.add_argument("--fps", type=float, help="frame rate to record (default: the video's)")
    parser.add_argument("--drop-flagged", action="store_true",
                        help="leave out the frames the quality report flags (no person, person "
                             "cut off, low confidence, poor fit or parsing) instead of failing "
                             "or keeping them")
    parser.add_argument("--no-previews", action="store_true", help="do not write previews/")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing SEQ")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


# Seconds between two progress lines within a stage (a 300-frame clip spends minutes in one).
LINE_EVERY_S = 5.0


def _progress(quiet: bool):
    """A stderr line per stage, its end, and every LINE_EVERY_S between: the whole job's
    share done, the stage's count, the time taken and an estimate of the time left."""
    if quiet:
        return None
    from ..core.prepare.progress import Eta, duration

    eta_of = Eta()
    last = {"key": None, "at": -LINE_EVERY_S}

    def report(stage, step, total, fraction, message):
        now = eta_of.elapsed()
        if (stage, message) == last["key"] and step < total and \
                now - last["at"] < LINE_EVERY_S:
            return
        last.update(key=(stage, message), at=now)
        what = f" {message}" if message else ""
        eta = eta_of(fraction)
        left = f", about {duration(eta)} left" if eta is not None and fraction < 1 else ""
        print(f"[{fraction:4.0%}] {stage}{what} {step}/{total} ({duration(now)}{left})",
              file=sys.stderr, flush=True)

    return report


def run(args) -> int:
    from ..core.io.import_common import FrameRange
    from ..core.prepare import PrepareSettings, prepare_sequence
    from ..core.io.cameras import DEFAULT_FOV_DEG

    frames = FrameRange.parse(args.frames) or FrameRange()
    settings = PrepareSettings(fov_deg=args.fov if args.fov is not None else DEFAULT_FOV_DEG,
                               resolution=args.resolution,
                               frames=(frames.start, frames.stop, frames.step), fps=args.fps,
                               drop_flagged=args.drop_flagged, previews=not args.no_previews,
                               seed=args.seed)
    report = prepare_sequence(args.video, args.out, settings, overwrite=args.overwrite,
                              progress=_progress(args.quiet))
    summary = dict(report["summary"])
    flagged = summary.pop("flagged_source_frames")
    dropped = summary.pop("dropped_source_frames")
    summary["flagged"] = len(flagged)
    summary["dropped"] = len(dropped)
    print(json.dumps({"sequence": str(args.out), **summary,
                      "report": f"{args.out}/prepare_report.json"}))
    return 0
