"""`prepare_sequence`: a raw video -> a complete, validated sequence folder.

    from d3human_addon.core.prepare import prepare_sequence, PrepareSettings
    report = prepare_sequence("clip.mp4", "SEQ", PrepareSettings(fov_deg=60),
                              progress=print_progress, cancel=threading.Event())

Stages (docs/prepare.md): frames (the video importer: images/, camera.json with the
assumed field of view, sequence.json), MediaPipe detection, person masks, body fit
(landmarks, then silhouettes), clothing/body parsing, quality report, previews. Everything
is written into a hidden temporary folder beside SEQ and renamed into place only when the
folder validates, so a failure or a cancel leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from ..errors import InputError
from ..io import layout as L
from ..io.atomic import atomic_dir, write_json
from ..io.importers import FrameRange, import_video
from ..io.import_common import read_rgb
from . import landmarks as LM
from . import report as R
from .body_render import CropView, face_parts
from .detect import Detections, detect_frames
from .fit import BodyFitter, FitInputs, limb_confidence
from .outputs import write_outputs
from .progress import Progress
from .settings import MAX_AUTO_RESOLUTION, PrepareSettings
from .stages import (parse_sequence, person_boxes, person_heights, person_masks,
                     render_body_maps)

PROVENANCE_KEY = "prepare"
L_IMPORT = "import"      # sequence.json key of the importers' provenance


def prepare_sequence(video: str | os.PathLike, out: str | os.PathLike,
                     settings: PrepareSettings | None = None, *, overwrite: bool = False,
                     progress=None, cancel=None) -> dict:
    """Build a sequence folder from a video with nothing but the video.

    Args:
        video: a video file OpenCV reads (.mp4, .mov, ...).
        out: the sequence folder to create (refused if it exists, unless `overwrite`).
        settings: PrepareSettings (field of view, frames, resolution, thresholds, fit).
        overwrite: replace an existing `out` once the new folder is complete.
        progress: optional callback(stage, step, total, fraction, message) (see Progress).
        cancel: optional threading.Event (or callable) that stops the job when set.
    Returns:
        the prepare_report.json object (also written into the folder).
    Raises:
        InputError: unreadable video, no person, person leaving the view (unless
            `drop_flagged`), too few usable frames; ConfigError: MediaPipe missing;
        Cancelled (core.tasks) when `cancel` was set. Nothing is left at `out` then.
    """
    settings = settings or PrepareSettings()
    settings.check()
    prog = Progress(progress, cancel)
    out = Path(out)
    if out.exists() and not overwrite:
        raise InputError(f"{out}: already exists; pass --overwrite to replace it")
    torch.manual_seed(settings.seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(settings.threads)
    try:
        return _prepare(Path(video), out, settings, overwrite, prog)
    finally:
        torch.set_num_threads(threads)


def _auto_resolution(video: Path, settings: PrepareSettings) -> int | None:
    """settings.resolution, or the video's longer side capped at MAX_AUTO_RESOLUTION."""
    if settings.resolution is not None:
        return settings.resolution
    capture = cv2.VideoCapture(str(video))
    try:
        w = capture.get(cv2.CAP_PROP_FRAME_WIDTH)
        h = capture.get(cv2.CAP_PROP_FRAME_HEIGHT)
    finally:
        capture.release()
    long_side = max(w, h) if np.isfinite(w) and np.isfinite(h) else 0
    return int(min(long_side, MAX_AUTO_RESOLUTION)) if long_side > 0 else None


def _prepare(video: Path, out: Path, settings: PrepareSettings, overwrite: bool,
             prog: Progress) -> dict:
    timings: dict[str, float] = {}
    with atomic_dir(out, overwrite=overwrite) as tmp:
        tic = time.perf_counter()
        prog.step("frames", 0, 1)
        start, stop, step = settings.frames
        import_video(video, tmp, frames=FrameRange(start, stop, step),
                     resolution=_auto_resolution(video, settings), fps=settings.fps,
                     fov=settings.fov_deg, overwrite=True)
        meta = L.read_json(tmp / L.SEQUENCE_JSON)
        camera = L.read_json(tmp / L.CAMERA_JSON)
        frames = [read_rgb(tmp / L.IMAGES / L.frame_name(i)) for i in range(meta["frames"])]
        source = meta[L_IMPORT]["source_frames"]
        source_index = list(range(source["start"], source["stop"], source["step"]))[:len(frames)]
        timings["frames"] = time.perf_counter() - tic

        tic = time.perf_counter()
        det = detect_frames(frames, prog)
        _check_detections(det, video, source_index, settings)
        timings["detect"] = time.perf_counter() - tic

        tic = time.perf_counter()
        masks = person_masks(frames, det, prog)
        timings["masks"] = time.perf_counter() - tic

        tic = time.perf_counter()
        from ..body import load_body_model
        body = load_body_model("anny")
        K = np.asarray(camera["K"], np.float64)
        world_to_camera = np.asarray(camera["world_to_camera"], np.float64)
        inputs = FitInputs(det.landmarks[:, LM.MEDIAPIPE_INDEX],
                           det.visibility[:, LM.MEDIAPIPE_INDEX],
                           det.world[:, LM.MEDIAPIPE_INDEX], person_heights(masks),
                           det.detected.copy(), K, world_to_camera, float(meta["fps"]))
        fitter = BodyFitter(body, inputs, settings.fit, prog)
        fitter.fit_keypoints()
        timings["fit"] = time.perf_counter() - tic

        tic = time.perf_counter()
        size = masks.shape[1:]
        boxes = person_boxes(masks, det)
        maps = render_body_maps(fitter, boxes, size, prog, "parse")
        labels, _ = parse_sequence(frames, masks, det, maps, body, prog, "parse",
                                   settings.seed, temporal=False)
        timings["parse"] = time.perf_counter() - tic

        tic = time.perf_counter()
        _fit_silhouettes(fitter, masks, labels, boxes, settings)
        maps = render_body_maps(fitter, boxes, size, prog, "refine")
        labels, probs = parse_sequence(frames, masks, det, maps, body, prog, "refine",
                                       settings.seed)
        timings["refine"] = time.perf_counter() - tic

        tic = time.perf_counter()
        quality = _quality(frames, det, masks, probs, maps, fitter, inputs, source_index,
                           settings)
        keep = np.array([not (q.flags and (settings.drop_flagged or not q.detected))
                         for q in quality])
        _check_kept(quality, keep, video, settings)
        for new, k in enumerate(np.flatnonzero(keep)):
            quality[k].frame = new
        fit = fitter.result()
        info = {"video": Path(video).name, "settings": _settings_json(settings),
                "camera": {"kind": "assumed-fov", "fov_deg": settings.fov_deg},
                "phenotype": [round(float(v), 4) for v in fit.phenotype],
                "versions": _versions()}
        face_part = face_parts(body).numpy()
        write_outputs(tmp, frames, labels, keep, fit, body, fitter.rig, maps, face_part,
                      det, settings, prog)
        timings["report"] = time.perf_counter() - tic
        report = R.build_report(quality, settings.quality, timings_s={
            k: round(v, 2) for k, v in timings.items()}, **info)
        write_json(tmp / R.REPORT_NAME, report)
        _finish_meta(tmp, meta, keep, source_index)
        _validate(tmp)
        prog.step("report", 1, 1)
    return report


def _check_detections(det: Detections, video, source_index: list[int],
                      settings: PrepareSettings) -> None:
    """InputError for a video without a person, or one the person leaves (unless dropping)."""
    name = Path(video).name
    if not det.detected.any():
        selfie = float((det.selfie_prob > 127).mean())
        hint = (" (something person-like covers {:.0%} of the image but no body was "
                "recognised: is the whole body visible?)".format(selfie) if selfie > 0.02 else "")
        raise InputError(f"{name}: no person found in any of its {len(det)} selected frames"
                         f"{hint}; prepare needs one person, whole body in view")
    missing = [source_index[i] for i in np.flatnonzero(~det.detected)]
    if missing and not settings.drop_flagged:
        raise InputError(
            f"{name}: no person detected in source frames {R.frame_ranges(missing)} of "
            f"{len(det)} (the person leaves the view?); choose the frames where the person is "
            "visible with --frames START:STOP or pass --drop-flagged to leave those out")


def _check_kept(quality, keep: np.ndarray, video, settings: PrepareSettings) -> None:
    name = Path(video).name
    cut = [q.source_frame for q in quality
           if any("cut off" in f for f in q.flags)]
    if cut and not settings.drop_flagged:
        raise InputError(
            f"{name}: the person is cut off by the image border in source frames "
            f"{R.frame_ranges(cut)}; choose other frames with --frames or pass "
            "--drop-flagged to leave them out")
    if keep.sum() < settings.min_frames:
        flagged = [q.source_frame for q in quality if q.flags]
        raise InputError(f"{name}: only {int(keep.sum())} usable frames remain (at least "
                         f"{settings.min_frames} needed); flagged source frames: "
                         f"{R.frame_ranges(flagged)}")


def _fit_silhouettes(fitter: BodyFitter, masks, labels, boxes, settings) -> None:
    view = CropView.around(boxes, max_side=settings.fit.silhouette_side)
    valid = fitter.inputs.valid
    person = view.crop(masks.astype(np.float32)) * valid[:, None, None]
    skin = view.crop((labels == 1).astype(np.float32)) * valid[:, None, None]
    cloth = view.crop((labels == 2).astype(np.float32)) * valid[:, None, None]
    fitter.fit_silhouette(view, person, skin, cloth)


def _quality(frames, det, masks, probs, maps, fitter, inputs, source_index, settings):
    from . import parsing as P

    conf = limb_confidence(inputs.confidence * inputs.valid[:, None])
    crops = maps.view.crop(masks.astype(np.uint8), interpolation=cv2.INTER_NEAREST) > 0
    out = []
    for i in range(len(frames)):
        q = R.FrameQuality(source_frame=int(source_index[i]), detected=bool(det.detected[i]))
        if q.detected:
            w = inputs.confidence[i]
            e = np.linalg.norm(maps.landmarks[i] - inputs.landmarks[i], axis=1)
            q.landmark_confidence = float(conf[i])
            q.reprojection_error_px = float((w * e).sum() / max(w.sum(), 1e-6))
            height = max(float(inputs.person_height[i]), 1.0)
            q.reprojection_error = q.reprojection_error_px / height
            q.silhouette_iou = R.iou(maps.face_ids[i] >= 0, crops[i])
            q.parsing_coverage = P.coverage(probs[i].astype(np.float32), masks[i])
            q.border_fraction = R.border_fraction(masks[i], float(inputs.person_height[i]))
        q.flags = R.flag(q, settings.quality)
        out.append(q)
    return out


def _finish_meta(tmp: Path, meta: dict, keep: np.ndarray, source_index) -> None:
    meta = dict(meta)
    meta["frames"] = int(keep.sum())
    meta["body_model"] = "anny"
    record = dict(meta.get(L_IMPORT) or {})
    if not keep.all():
        # The range no longer describes images/ (importers would match parts to it).
        record.pop("source_frames", None)
    record["masks"] = {"kind": "prepare-parsing"}
    record["motion"] = {"kind": "prepare-fit"}
    record[PROVENANCE_KEY] = {"report": R.REPORT_NAME,
                              "source_frames_kept": [int(source_index[k])
                                                     for k in np.flatnonzero(keep)]}
    meta[L_IMPORT] = record
    write_json(tmp / L.SEQUENCE_JSON, meta)


def _validate(tmp: Path) -> None:
    from ..io.checks import validate

    result = validate(tmp)
    if not result.ok:
        raise InputError("prepare produced a sequence that does not validate (a bug): "
                         + "; ".join(str(p) for p in result.errors[:5]))


def _settings_json(settings: PrepareSettings) -> dict:
    from dataclasses import asdict
    return json.loads(json.dumps(asdict(settings), default=str))


def _versions() -> dict:
    from .mediapipe_runtime import load_solutions
    versions = {"mediapipe": load_solutions().version, "torch": torch.__version__,
                "opencv": cv2.__version__, "numpy": np.__version__}
    try:
        import anny
        versions["anny"] = getattr(anny, "__version__", "?")
    except ImportError:
        pass
    return versions


__all__ = ["prepare_sequence", "PrepareSettings"]
