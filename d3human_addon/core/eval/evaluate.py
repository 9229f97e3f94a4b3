"""Score a result folder's posed meshes against a synthetic sequence's ground truth.

Reads only `RESULT/frames/{cloth,body}_NNNNNN.ply` (so a folder holding just posed meshes
can be scored) and `SEQ/ground_truth/frames/`. Optionally also scores the input-body
baseline: the body model posed with the sequence's own (noisy) `SEQ/motion.npz`.

Metric groups, each {"cloth", "body", "all"} (see chamfer.py for the definitions):
    result cloth vs GT cloth, result body vs GT body (hidden parts included),
    result cloth + body vs GT cloth + body;
    baseline: the posed body model vs GT body and vs GT cloth + body; for the cloth, the
    part of the posed body model that the garment covers (faces within COVER_RADIUS_M of
    the GT cloth) vs GT cloth: the body as a stand-in for a tight garment, what a user has
    before reconstruction. (The whole body against the cloth would be dominated by head
    and limbs that no garment covers, and would make the clothing baseline meaningless.)
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry.mesh import concat_meshes
from ..geometry.proximity import sample_surface
from ..io import layout as L
from ..io.cameras import parse_camera_json
from ..io.ply import read_mesh
from ..io.result import FRAMES_DIR, available_frames, frame_mesh_path
from .align import Similarity, camera_ray_scale, icp_similarity, scaled_about
from .chamfer import DEFAULT_SAMPLES, ChamferResult, Surface, chamfer

PARTS = ("cloth", "body", "all")
GT_FRAMES_DIR = os.path.join("ground_truth", "frames")
COVER_RADIUS_M = 0.05
# Far more samples than any score needs (the default is 100k); more only exhausts memory.
MAX_SAMPLES = 10_000_000
ALIGNMENTS = ("similarity", "depth")
# The depth alignment's one scale is fitted on this many frames (evenly spaced) with this
# many points each: other sampling seeds, or all 24 frames at 20k points, move it by under
# 2e-4 (0.6 mm at 3 m; a 24-frame clip).
DEPTH_ALIGN_FRAMES = 12
DEPTH_ALIGN_SAMPLES = 5000


# At most 18 digits: int() refuses very long digit strings, and no sequence is that long.
_SINGLE = re.compile(r"[0-9]{1,18}")
_RANGE = re.compile(r"([0-9]{1,18})\s*-\s*([0-9]{1,18})")
_SLICE = re.compile(r"(-?[0-9]{1,18})?\s*:\s*(-?[0-9]{1,18})?(?:\s*:\s*(-?[0-9]{1,18})?)?")
FRAMES_HELP = "expected e.g. '0,3,5', '2-7' (inclusive) or '0:24:4' (slice)"


def parse_frames(text: str | None, available: list[int]) -> list[int]:
    """Frame selection: None = all; "0,3,5", "2-7" (inclusive), "0:24:4" (python slice).

    A range or slice selects the available frames it covers (a range reaching past the
    ground truth is cut to it); a single frame must be available.
    Args:
        available: the frame indices that have ground truth, ascending.
    Raises:
        InputError: malformed text, step 0, a missing single frame or an empty selection.
    """
    if text is None or text.strip() == "":
        return list(available)
    have = set(available)
    chosen: set[int] = set()
    missing: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if _SINGLE.fullmatch(part):
            index = int(part)
            (chosen.add if index in have else missing.append)(index)
        elif match := _RANGE.fullmatch(part):
            lo, hi = int(match.group(1)), int(match.group(2))
            if lo > hi:
                raise InputError(f"--frames {text!r}: range {part!r} runs backwards")
            chosen.update(i for i in available if lo <= i <= hi)
        elif match := _SLICE.fullmatch(part):
            start, stop, step = (None if g is None else int(g) for g in match.groups())
            if step == 0:
                raise InputError(f"--frames {text!r}: slice step must not be 0")
            chosen.update(available[slice(start, stop, step)])
        else:
            raise InputError(f"--frames {text!r}: {FRAMES_HELP}")
    if missing:
        raise InputError(f"--frames {text!r}: no ground truth for frame(s) {missing[:10]}"
                         f"{' ...' if len(missing) > 10 else ''}")
    if not chosen:
        raise InputError(f"--frames {text!r}: selects none of the frames with ground truth "
                         f"({_span(available)})")
    return sorted(chosen)


def _span(frames: list[int]) -> str:
    return f"{frames[0]}..{frames[-1]}" if len(frames) > 1 else str(frames[0])


def _group(results: dict[str, ChamferResult]) -> dict[str, dict[str, float]]:
    return {"cd_mm": {p: results[p].cd_mm for p in PARTS},
            "p90_mm": {p: results[p].p90_mm for p in PARTS},
            "accuracy_mm": {p: results[p].accuracy_mm for p in PARTS},
            "completeness_mm": {p: results[p].completeness_mm for p in PARTS},
            "normal_consistency": {p: results[p].normal_consistency for p in PARTS}}


def _mean_group(per_frame: list[dict]) -> dict[str, dict[str, float]]:
    keys = per_frame[0].keys()
    return {k: {p: float(np.mean([f[k][p] for f in per_frame])) for p in PARTS} for k in keys}


def _camera_centres(seq: Path, frames: list[int]) -> np.ndarray:
    """(len(frames), 3) world positions of the sequence's camera in those frames."""
    _, world_to_camera, static = parse_camera_json(
        L.read_json(seq / L.CAMERA_JSON, "camera file"))
    if not static and len(world_to_camera) <= max(frames):
        raise InputError(f"{seq / L.CAMERA_JSON}: {len(world_to_camera)} cameras, but frame "
                         f"{max(frames)} is scored")
    chosen = world_to_camera[[0 if static else i for i in frames]]
    rotation, translation = chosen[:, :3, :3], chosen[:, :3, 3]
    return -np.einsum("nji,nj->ni", rotation, translation)


def _result_meshes(result: Path, index: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{"cloth", "body"}: (verts, faces) of one result frame."""
    return {part: read_mesh(frame_mesh_path(result / FRAMES_DIR, part, index))
            for part in ("cloth", "body")}


def _depth_alignment(result: Path, seq: Path, selected: list[int],
                     seed: int) -> dict[int, Similarity]:
    """Per scored frame, the scale about its camera centre fitted for the whole clip."""
    picks = np.unique(np.linspace(0, len(selected) - 1, DEPTH_ALIGN_FRAMES).round()
                      .astype(int))
    fitted = [selected[i] for i in picks]
    centres = _camera_centres(seq, selected)
    rng = np.random.default_rng(seed)
    sources = []
    for index in fitted:
        verts, faces = concat_meshes(list(_result_meshes(result, index).values()))
        sources.append(sample_surface(verts, faces, DEPTH_ALIGN_SAMPLES, rng)[0])
    targets = [_load_gt(seq, index)["all"].proximity for index in fitted]
    scale = camera_ray_scale(sources, targets, centres[picks])
    return {index: scaled_about(centre, scale) for index, centre in zip(selected, centres)}


def _load_gt(seq: Path, index: int) -> dict[str, Surface]:
    folder = seq / GT_FRAMES_DIR
    cloth = Surface.of(*read_mesh(frame_mesh_path(folder, "cloth", index)))
    body = Surface.of(*read_mesh(frame_mesh_path(folder, "body", index)))
    return {"cloth": cloth, "body": body, "all": Surface.union(cloth, body)}


def evaluate(result: str | os.PathLike, seq: str | os.PathLike, align: bool | str = False,
             frames: str | None = None, samples: int = DEFAULT_SAMPLES, seed: int = 0,
             baseline: bool = True) -> dict:
    """Chamfer metrics of a result against a synthetic sequence, per frame and averaged.

    Args:
        result: folder whose `frames/` holds cloth_NNNNNN.ply and body_NNNNNN.ply (world, m).
        seq: a synthetic sequence folder (with ground_truth/).
        align: False (none); "similarity" (or True): one similarity transform fitted by ICP
            on the first selected frame (result cloth + body onto GT cloth + body) and
            applied to every result frame; "depth": one scale for the whole clip about each
            frame's camera centre (SEQ/camera.json), fitted by ICP on up to
            DEPTH_ALIGN_FRAMES frames (align.py): for a result in the sequence's world.
        frames: frame selection text (see parse_frames); default every GT frame.
        samples: surface samples per mesh and direction.  seed: sampling seed.
        baseline: also score the body model posed with SEQ/motion.npz.
    Returns:
        a JSON-ready dict: cd_mm, p90_mm, accuracy_mm, completeness_mm, normal_consistency
        (each {"cloth", "body", "all"}, averaged over frames), the same under "baseline_"
        prefixes, "per_frame" (list), "frames", "samples", "aligned" (the alignment's
        name, or False), "alignment" (the first frame's transform, with "kind").
    """
    mode = "similarity" if align is True else align or None
    if mode is not None and mode not in ALIGNMENTS:
        raise InputError(f"unknown alignment {align!r}: expected one of {', '.join(ALIGNMENTS)}")
    result, seq = Path(result), Path(seq)
    gt_frames = available_frames(seq / GT_FRAMES_DIR)
    if not gt_frames:
        raise InputError(f"{seq}: no ground_truth/frames/{{cloth,body}}_NNNNNN.ply "
                         "(only synthetic sequences can be scored)")
    selected = parse_frames(frames, gt_frames)
    have = set(available_frames(result / FRAMES_DIR))
    missing = [i for i in selected if i not in have]
    if missing:
        raise InputError(f"{result / FRAMES_DIR}: missing cloth/body meshes for frame(s) "
                         f"{missing[:10]}{' ...' if len(missing) > 10 else ''}")
    if not 1 <= samples <= MAX_SAMPLES:
        raise InputError(f"--samples must be between 1 and {MAX_SAMPLES}, got {samples}")

    posed_baseline = _baseline_bodies(seq, selected) if baseline else None
    transforms = (_depth_alignment(result, seq, selected, seed) if mode == "depth"
                  else dict.fromkeys(selected, Similarity.identity()))
    per_frame = []
    for n, index in enumerate(selected):
        gt = _load_gt(seq, index)
        meshes = _result_meshes(result, index)
        if mode == "similarity" and n == 0:
            both = Surface.union(*(Surface.of(*mesh) for mesh in meshes.values()))
            transforms = dict.fromkeys(selected, icp_similarity(
                both.verts, both.faces, gt["all"].proximity, seed=seed))
        mine = {part: Surface.of(transforms[index].apply(verts), faces)
                for part, (verts, faces) in meshes.items()}
        mine["all"] = Surface.union(mine["cloth"], mine["body"])
        frame_seed = seed + 1000 * index
        entry = {"frame": index}
        entry.update(_group({p: chamfer(mine[p], gt[p], samples, frame_seed) for p in PARTS}))
        if posed_baseline is not None:
            base = Surface.of(*posed_baseline[n])
            bases = {"cloth": covered_part(base, gt["cloth"]), "body": base, "all": base}
            scores = {p: chamfer(bases[p], gt[p], samples, frame_seed) for p in PARTS}
            entry.update({f"baseline_{k}": v for k, v in _group(scores).items()})
        per_frame.append(entry)

    summary = _mean_group([{k: v for k, v in f.items() if k != "frame"} for f in per_frame])
    out = {"cd_mm": summary["cd_mm"]}
    if baseline:
        out["baseline_cd_mm"] = summary["baseline_cd_mm"]
    out.update({k: v for k, v in summary.items() if k not in out})
    first = transforms[selected[0]].to_json() | {"kind": mode or "none"}
    out.update({"frames": selected, "samples": samples, "seed": seed,
                "aligned": mode or False, "alignment": first, "per_frame": per_frame})
    return out


def covered_part(body: Surface, cloth: Surface, radius: float = COVER_RADIUS_M) -> Surface:
    """The faces of `body` whose centroid lies within `radius` of `cloth`."""
    centroids = body.verts[body.faces].mean(axis=1)
    keep = body.faces[cloth.proximity.query(centroids).distance < radius]
    if len(keep) == 0:
        return body
    used, compact = np.unique(keep, return_inverse=True)
    return Surface.of(body.verts[used], compact.reshape(-1, 3))


def _baseline_bodies(seq: Path, frames: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The body model posed with SEQ/motion.npz for `frames`: list of (verts, faces)."""
    from .baseline import posed_body_meshes  # torch + the body model, only when asked

    return posed_body_meshes(seq, frames)
