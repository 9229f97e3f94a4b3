"""What a reconstruction of a synthetic sequence starts from (`d3human synth --inputs`).

- exact: the render's own label and normal passes, the synthetic camera, the noisy motion.
- masks: masks/ replaced by what `prepare` makes from the rendered video.mp4 (its person
  mask split by its clothing/body parsing), no normals/; camera.json and motion.npz stay
  the synthetic ones, so a result is scored without alignment.
- prepared: everything a user of `prepare` has: images/ decoded from video.mp4, masks/,
  camera.json (assumed field of view, prepare's camera-centred world), motion.npz (its anny
  fit), sequence.json and prepare_report.json; no normals/. A result then lives in
  prepare's world and is scored with `d3human eval --align`.

The exact labels move to ground_truth/masks/ (evaluation only: the reconstruction never
reads ground_truth/); the rendered normal maps are deleted. `prepare` runs on the video
alone, with its default settings except the resolution (the sequence's), so the figures
are those of a user who does not know the field of view.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from ..errors import InputError

# Importing this module stays cheap (the synth command reads INPUT_KINDS for --help):
# numpy, OpenCV (io.layout) and prepare load when the inputs are replaced.
INPUT_KINDS = ("exact", "masks", "prepared")
GT_MASKS = "ground_truth/masks"
VIDEO = "video.mp4"
SYNTH_JSON = "synth.json"
PREPARE_REPORT = "prepare_report.json"
SCRATCH = ".inputs-prepare"     # prepare's own folder, inside the sequence being written
# Below this, prepare still finds the person (detection upscales small frames) but its
# labels fall apart (docs/prepare.md, "Synthetic sequences with prepare's inputs").
MIN_RESOLUTION = 128
# Replaced wholesale by prepare's in `prepared` (masks/ in both kinds).
PREPARED_PARTS = ("images", "camera.json", "motion.npz", "sequence.json")


def replace_inputs(folder: str | os.PathLike, kind: str, settings=None, progress=None):
    """Run `prepare` on folder/video.mp4 and put its estimates in place of the exact inputs.

    Args:
        folder: a rendered synthetic sequence (normally synth's temporary folder).
        kind: one of INPUT_KINDS; "exact" leaves the folder as it is.
        settings: core.prepare.PrepareSettings; default: prepare's defaults at the
            sequence's resolution, without previews.
        progress: optional callback of prepare_sequence.
    Returns:
        the "inputs" record added to synth.json, or None for "exact".
    Raises:
        InputError: unknown kind, or prepare failing on the video (no person found in
            some frames, the person cut off), naming the frames; ConfigError: MediaPipe
            missing.
    """
    check_kind(kind)
    if kind == "exact":
        return None
    from ..io import layout as L
    from ..prepare import PrepareSettings, prepare_sequence

    folder = Path(folder)
    _check_exact(folder)
    meta = L.read_json(folder / L.SEQUENCE_JSON)
    settings = settings or PrepareSettings(resolution=max(meta["width"], meta["height"]),
                                           previews=False)
    scratch = folder / SCRATCH
    tic = time.perf_counter()
    try:
        try:
            prepare_sequence(folder / VIDEO, scratch / "sequence", settings, progress=progress)
        except InputError as exc:
            hint = (f" (prepare's labels need --resolution {MIN_RESOLUTION} or more)"
                    if max(meta["width"], meta["height"]) < MIN_RESOLUTION else "")
            raise InputError(f"synth --inputs {kind}: prepare on the rendered {VIDEO} "
                             f"failed: {exc}{hint}") from None
        record = adopt_prepared(folder, scratch / "sequence", kind)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    record["prepare"] = {"fov_deg": settings.fov_deg, "resolution": settings.resolution,
                         "seconds": round(time.perf_counter() - tic, 2)}
    _record(folder, record)
    return record


def check_kind(kind: str) -> None:
    """InputError unless `kind` is one of INPUT_KINDS."""
    if kind not in INPUT_KINDS:
        raise InputError(f"--inputs {kind!r}: choose one of {', '.join(INPUT_KINDS)}")


def check_ready(kind: str) -> None:
    """Fail before rendering when `kind` needs prepare and MediaPipe is missing (ConfigError)."""
    check_kind(kind)
    if kind != "exact":
        from ..prepare.mediapipe_runtime import load_solutions

        load_solutions()


def adopt_prepared(folder: str | os.PathLike, prepared: str | os.PathLike, kind: str) -> dict:
    """Move a prepared sequence's estimates into a rendered synthetic one (files only).

    Args:
        folder: the synthetic sequence (masks/ still the exact labels).
        prepared: `prepare`'s sequence folder of folder/video.mp4 (emptied of what is used).
        kind: "masks" or "prepared".
    Returns:
        {"kind", "exact_masks", "agreement": mask_agreement(...), "flagged_frames"}.
    """
    from ..io import layout as L

    folder, prepared = Path(folder), Path(prepared)
    if kind not in INPUT_KINDS[1:]:
        raise InputError(f"adopt_prepared: kind {kind!r} must be 'masks' or 'prepared'")
    _check_exact(folder)
    _check_same_frames(folder, prepared)
    gt_masks = folder / GT_MASKS
    os.replace(folder / L.MASKS, gt_masks)
    os.replace(prepared / L.MASKS, folder / L.MASKS)
    shutil.rmtree(folder / L.NORMALS, ignore_errors=True)
    report = L.read_json(prepared / PREPARE_REPORT)
    os.replace(prepared / PREPARE_REPORT, folder / PREPARE_REPORT)
    if kind == "prepared":
        for part in PREPARED_PARTS:
            if (folder / part).is_dir():
                shutil.rmtree(folder / part)
            os.replace(prepared / part, folder / part)
    else:
        from ..io.import_common import note_provenance

        note_provenance(folder, L.read_json(folder / L.SEQUENCE_JSON), L.MASKS,
                        {"kind": "prepare-parsing", "source": VIDEO, "report": PREPARE_REPORT})
    return {"kind": kind, "exact_masks": GT_MASKS,
            "agreement": mask_agreement(folder / L.MASKS, gt_masks),
            "flagged_frames": report["summary"]["flagged_source_frames"]}


def mask_agreement(estimated: Path, exact: Path) -> dict:
    """Estimated vs exact label maps, frame by frame (same numbering).

    Returns:
        person_iou, cloth_iou, body_iou (means over frames; IoU of labels > 0, == 2, == 1),
        min_person_iou, min_cloth_iou, label_agreement (share of the exact person's pixels
        given the exact label) and per_frame_person_iou (list).
    """
    import numpy as np

    from ..io import layout as L
    from ..prepare.scoring import label_scores

    frames, agree = [], []
    names = sorted(L.list_frames(Path(exact))[0].items())
    for _, path in names:
        ours = L.read_image(Path(estimated) / path.name)
        gt = L.read_image(path)
        frames.append(label_scores(ours, gt))
        person = gt > 0
        agree.append(float((ours[person] == gt[person]).mean()) if person.any() else 1.0)
    person = [f["person_iou"] for f in frames]
    cloth = [f["cloth_iou"] for f in frames]
    out = {key: float(np.mean([f[key] for f in frames]))
           for key in ("person_iou", "cloth_iou", "body_iou")}
    out.update(min_person_iou=float(np.min(person)), min_cloth_iou=float(np.min(cloth)),
               label_agreement=float(np.mean(agree)),
               per_frame_person_iou=[round(v, 4) for v in person])
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in out.items()}


def _check_exact(folder: Path) -> None:
    if (folder / GT_MASKS).exists():
        raise InputError(f"{folder / GT_MASKS}: already exists (this sequence's inputs were "
                         "replaced once; render it again)")


def _check_same_frames(folder: Path, prepared: Path) -> None:
    from ..io import layout as L

    ours = L.read_json(folder / L.SEQUENCE_JSON)
    theirs = L.read_json(prepared / L.SEQUENCE_JSON)
    size = (ours["frames"], ours["width"], ours["height"])
    got = (theirs["frames"], theirs["width"], theirs["height"])
    if size != got:
        raise InputError(f"{prepared}: prepare made {got[0]} frames of {got[1]}x{got[2]} px "
                         f"from {VIDEO}, the sequence has {size[0]} of {size[1]}x{size[2]}")


def _record(folder: Path, record: dict) -> None:
    from ..io import layout as L
    from ..io.atomic import write_json

    path = folder / SYNTH_JSON
    info = L.read_json(path) if path.exists() else {}
    info["inputs"] = record
    write_json(path, json.loads(json.dumps(info, default=float)))


__all__ = ["INPUT_KINDS", "MIN_RESOLUTION", "replace_inputs", "adopt_prepared",
           "mask_agreement", "check_kind", "check_ready"]
