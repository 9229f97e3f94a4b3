"""Bake an albedo texture for a mesh from the input frames where it is visible.

UVs come from xatlas. Every texel of the UV layout is located on the mesh (rasterized in
UV space with the same rasterizer), followed into each posed frame, tested for visibility
against a depth render of the whole posed scene (the garment hides the body) and, where the
sequence has label masks, against the frame's labels (the body takes colour only from body
pixels, the garment only from clothing pixels, both away from label edges), and coloured from
the frame, weighted by how squarely the camera sees it. Texels never seen (the body under the
garment) take the colours of the seen ones interpolated over the mesh (harmonic on its edge
graph), so they are filled from the nearest visible skin rather than from whatever lies next
to them in the UV layout; only the gutter between UV islands is dilated in image space.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..body.lbs import linear_blend_skinning
from ..geometry.mesh_graph import harmonic_fill
from ..spacing import evenly_spaced
from .camera import Camera
from .rasterizer import get_rasterizer
from .shading import rasterize_mesh, vertex_normals

DEPTH_TOLERANCE_M = 0.01
# Pixels this close to another label are not trusted to show the labelled surface.
LABEL_MARGIN_PX = 2
PARTS = ("body", "cloth")
_log = logging.getLogger("d3human")


@dataclass(frozen=True)
class BakedTexture:
    """loop_uvs: (F*3, 2) float32 UV per face corner, Blender's convention (v up);
    image: (S, S, 3) uint8 RGB, row 0 at the top (as stored in a PNG);
    coverage: fraction of the used texels seen in at least one frame."""

    loop_uvs: np.ndarray
    image: np.ndarray
    coverage: float


def unwrap(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F*3, 2) float32 per-corner UVs in [0, 1] of the mesh's faces, face and corner order
    kept (`core.geometry.uv_atlas.layout`: xatlas charts, small ones merged, packed)."""
    from ..geometry.uv_atlas import layout

    return layout(verts, faces)


# What a child process runs for `unwrap_in_subprocesses`: the parent's import path first,
# then uv_atlas.py (argv[2], loaded by path: the package may not import in a bare Python)
# on mesh.npz into uvs.npz, both in the folder named by argv[1].
_UNWRAP_CHILD = """
import sys
sys.path[:0] = sys.argv[3:]
import importlib.util
import numpy as np
spec = importlib.util.spec_from_file_location("d3human_uv_atlas", sys.argv[2])
uv_atlas = importlib.util.module_from_spec(spec)
spec.loader.exec_module(uv_atlas)
with np.load(sys.argv[1] + "/mesh.npz") as mesh:
    loop_uvs = uv_atlas.layout(mesh["verts"], mesh["faces"])
np.savez(sys.argv[1] + "/uvs.npz", loop_uvs=loop_uvs)
"""


def unwrap_in_subprocesses(meshes: list[tuple[np.ndarray, np.ndarray]],
                           cancelled: Callable[[], bool] | None = None,
                           poll_s: float = 0.05) -> list[np.ndarray]:
    """`unwrap` of each (verts, faces), each in a child Python process, all at once.

    xatlas holds the GIL for seconds per mesh: in a thread of Blender's Python that stalls
    the interface, and it cannot be interrupted. Children run side by side and are killed
    as soon as `cancelled()` is true (then `core.tasks.Cancelled` is raised). Where a child
    cannot run (no interpreter to start, or it fails), that mesh is unwrapped here.
    """
    import subprocess
    import sys
    import tempfile

    from ..geometry import uv_atlas
    from ..tasks import Cancelled

    with tempfile.TemporaryDirectory(prefix="d3human-unwrap-") as tmp:
        children = []
        for k, (verts, faces) in enumerate(meshes):
            folder = os.path.join(tmp, str(k))
            os.mkdir(folder)
            np.savez(os.path.join(folder, "mesh.npz"), verts=np.asarray(verts, np.float64),
                     faces=np.asarray(faces, np.int64))
            try:
                with open(os.path.join(folder, "stderr.txt"), "wb") as err:
                    children.append(subprocess.Popen(
                        [sys.executable, "-c", _UNWRAP_CHILD, folder, uv_atlas.__file__,
                         *sys.path],
                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err))
            except OSError as exc:
                _log.warning("cannot start a process to unwrap in (%s): unwrapping here", exc)
                children.append(None)
        try:
            while any(c is not None and c.poll() is None for c in children):
                if cancelled is not None and cancelled():
                    raise Cancelled("cancelled while unwrapping UVs")
                time.sleep(poll_s)
        finally:
            for child in children:
                if child is not None and child.poll() is None:
                    child.kill()
                    child.wait()
        out = []
        for k, (child, (verts, faces)) in enumerate(zip(children, meshes)):
            folder = os.path.join(tmp, str(k))
            if child is not None and child.returncode == 0:
                with np.load(os.path.join(folder, "uvs.npz")) as got:
                    out.append(got["loop_uvs"])
                continue
            if child is not None:
                with open(os.path.join(folder, "stderr.txt"), "rb") as err:
                    tail = err.read().decode("utf-8", "replace").strip().splitlines()
                _log.warning("unwrapping in a child process failed (%s): unwrapping here",
                             tail[-1] if tail else f"exit code {child.returncode}")
            out.append(unwrap(verts, faces))
        return out


def _texel_locations(loop_uvs: np.ndarray, faces: np.ndarray, size: int):
    """Face id (T,) and barycentrics (T, 3) of every covered texel, and its flat index."""
    uv = torch.from_numpy(loop_uvs).reshape(-1, 2)
    # One vertex per face corner, so each triangle sits at its own UVs.
    clip = torch.stack([uv[:, 0] * 2 - 1, 1 - uv[:, 1] * 2, torch.zeros(len(uv)),
                        torch.ones(len(uv))], dim=1)[None]
    corners = torch.arange(len(uv), dtype=torch.int64).reshape(-1, 3)
    rast = get_rasterizer("torch").rasterize(clip, corners, (size, size))[0]
    covered = torch.nonzero(rast[..., 3] > 0).numpy()
    texel = covered[:, 0] * size + covered[:, 1]
    hit = rast[covered[:, 0], covered[:, 1]].numpy()
    face = hit[:, 3].astype(np.int64) - 1
    bary = np.stack([hit[:, 0], hit[:, 1], 1 - hit[:, 0] - hit[:, 1]], axis=1)
    return face, bary, texel


def _dilate(image: np.ndarray, known: np.ndarray, rounds: int = 64) -> np.ndarray:
    """Fill unknown texels with the mean of known neighbours, growing outwards."""
    import cv2

    image, known = image.astype(np.float32), known.astype(np.float32)
    kernel = np.ones((3, 3), np.float32)
    for _ in range(rounds):
        if known.all():
            break
        total = cv2.filter2D(image * known[..., None], -1, kernel,
                             borderType=cv2.BORDER_CONSTANT)
        count = cv2.filter2D(known, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        grow = (known == 0) & (count > 0)
        image[grow] = total[grow] / count[grow, None]
        known = np.maximum(known, grow.astype(np.float32))
    return image


def _corner_blend(corners: np.ndarray, bary: np.ndarray, count: int):
    """(T, V) sparse matrix taking (V, C) per-vertex values to (T, C) at the texels: row t
    holds texel t's barycentrics at its face's corners `corners[t]` (T, 3)."""
    from scipy.sparse import csr_matrix

    rows = np.repeat(np.arange(len(corners)), 3)
    return csr_matrix((bary.ravel(), (rows, corners.ravel())), shape=(len(corners), count))


def _fill_unseen_texels(color: np.ndarray, seen: np.ndarray, blend,
                        faces: np.ndarray) -> np.ndarray:
    """(T, 3) texel colours with the unseen texels given the blend of their face's corner
    colours, the corners' colours being the seen texels' averaged onto the vertices and
    `harmonic_fill`ed where too few seen texels touch a vertex."""
    support = np.asarray(blend.sum(axis=0)).ravel()
    seen_blend = blend[seen]
    seen_support = np.asarray(seen_blend.sum(axis=0)).ravel()
    vertex = (seen_blend.T @ color[seen]) / seen_support.clip(1e-12)[:, None]
    known = (support > 0) & (seen_support >= 0.5 * support)
    if not known.any():  # only slivers of seen texels: take whatever touches a vertex
        known = seen_support > 0
    vertex = harmonic_fill(vertex, known, faces)
    out = color.copy()
    out[~seen] = blend[~seen] @ vertex
    return out


def label_pixels(masks: np.ndarray, label: int, margin: int = LABEL_MARGIN_PX) -> np.ndarray:
    """(N, H, W) bool: the pixels of (N, H, W) uint8 label maps that hold `label` and have
    no other label within `margin` pixels (in x, y or both)."""
    import cv2

    masks = np.asarray(masks)
    allowed = masks == label
    if margin <= 0:
        return allowed
    kernel = np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)
    return np.stack([cv2.erode(a.astype(np.uint8), kernel, borderType=cv2.BORDER_REPLICATE)
                     > 0 for a in allowed]) if len(allowed) else allowed


def bake_texture(verts: np.ndarray, faces: np.ndarray, posed: np.ndarray,
                 scene_posed: list[tuple[np.ndarray, np.ndarray]], images: np.ndarray,
                 camera: Camera, size: int = 512, loop_uvs: np.ndarray | None = None,
                 step: Callable[[str], None] | None = None,
                 depth_maps: list[np.ndarray] | None = None,
                 pixel_allowed: np.ndarray | None = None) -> BakedTexture:
    """Albedo texture of one mesh from the input frames.

    Args:
        verts (V, 3), faces (F, 3): the mesh in canonical space (only its UVs depend on it).
        posed: (N, V, 3) the mesh posed in each frame, world space, metres.
        scene_posed: per frame, (verts, faces) of everything that can hide it (the mesh
            itself included), world space.
        images: (N, H, W, 3) uint8 RGB input frames; camera: a stack of N cameras.
        loop_uvs: (F*3, 2) UVs to bake into (default: `unwrap(verts, faces)`).
        step: called before each frame with what comes next; it may raise to stop.
        depth_maps: `scene_depth_maps(camera, scene_posed)` when already rendered (meshes
            baked from the same frames share them).
        pixel_allowed: (N, H, W) bool, the pixels this mesh may take colour from (e.g.
            `label_pixels` of its label); None: every pixel where it is the visible surface.
    Texels seen in no frame get the colours of the seen ones interpolated over the mesh
    (`harmonic_fill` per vertex, then each texel the blend of its face's corners); the
    gutter outside the UV islands is dilated from the islands.
    """
    loop_uvs = unwrap(verts, faces) if loop_uvs is None else loop_uvs
    face, bary, texel = _texel_locations(loop_uvs, faces, size)
    # A texel is the same blend of its face's corners in every frame.
    blend = _corner_blend(faces[face], bary, len(verts))
    color = np.zeros((len(texel), 3))
    weight = np.zeros(len(texel))
    height, width = images.shape[1:3]
    for n in range(len(posed)):
        if step is not None:
            step(f"frame {n + 1}/{len(posed)}")
        cam = camera[n].to(dtype=torch.float32)
        points = blend @ posed[n]
        normals = vertex_normals(torch.from_numpy(posed[n]).float(),
                                 torch.from_numpy(faces)).numpy()
        normal = blend @ normals
        pts = torch.from_numpy(points).float()
        pixels = cam.world_to_pixels(pts)[0].numpy()
        depth = cam.world_to_camera_points(pts)[0, :, 2].numpy()
        eye = torch.linalg.inv(cam.world_to_camera[0].double())[:3, 3].float().numpy()
        view = eye - points
        facing = (normal * view).sum(axis=1) / np.linalg.norm(view, axis=1).clip(1e-9) \
            / np.linalg.norm(normal, axis=1).clip(1e-9)
        depth_map = _depth_image(cam, *scene_posed[n]) if depth_maps is None else \
            depth_maps[n]
        col = np.clip(np.round(pixels[:, 0]).astype(np.int64), 0, width - 1)
        row = np.clip(np.round(pixels[:, 1]).astype(np.int64), 0, height - 1)
        inside = (pixels[:, 0] > -0.5) & (pixels[:, 0] < width - 0.5) & \
            (pixels[:, 1] > -0.5) & (pixels[:, 1] < height - 0.5)
        visible = inside & (facing > 0.2) & \
            (np.abs(depth - depth_map[row, col]) < DEPTH_TOLERANCE_M)
        if pixel_allowed is not None:
            visible &= np.asarray(pixel_allowed[n], bool)[row, col]
        w = np.where(visible, facing, 0.0)
        color += w[:, None] * images[n][row, col]
        weight += w
    seen = weight > 0
    color[seen] /= weight[seen, None]
    flat = np.zeros((size * size, 3), np.float32)
    known = np.zeros(size * size, np.float32)
    if seen.any():
        color = _fill_unseen_texels(color, seen, blend, faces)
        flat[texel] = color
        known[texel] = 1
    image = _dilate(flat.reshape(size, size, 3), known.reshape(size, size))
    return BakedTexture(loop_uvs, np.clip(image, 0, 255).astype(np.uint8),
                        float(seen.mean()) if len(seen) else 0.0)


def scene_depth_maps(camera: Camera, scene_posed: list[tuple[np.ndarray, np.ndarray]],
                     step: Callable[[str], None] | None = None) -> list[np.ndarray]:
    """(H, W) float32 depth maps (metres, +inf where empty) of each frame's (verts, faces)
    seen by camera[n]; `step` is called before each frame."""
    out = []
    for n, (verts, faces) in enumerate(scene_posed):
        if step is not None:
            step(f"frame {n + 1}/{len(scene_posed)}")
        out.append(_depth_image(camera[n].to(dtype=torch.float32), verts, faces)
                   .astype(np.float32))
    return out


def _depth_image(camera: Camera, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(H, W) float64 camera depth (metres) of the nearest surface, +inf where empty."""
    v = torch.from_numpy(np.asarray(verts, np.float32))
    f = torch.from_numpy(np.asarray(faces, np.int64))
    with torch.no_grad():
        frags = rasterize_mesh(camera, v, f)
        z = camera.world_to_camera_points(v)[..., 2:3]
        depth = frags.rasterizer.interpolate(z, frags.rast, f)[0, ..., 0]
    return torch.where(frags.mask[0], depth, torch.full_like(depth, np.inf)).double().numpy()


def frame_picks(frames: int, max_frames: int = 12) -> np.ndarray:
    """The frames `bake_result_textures` reads: evenly spaced, at most `max_frames`."""
    return evenly_spaced(frames, max_frames)


def bake_steps(frames: int, max_frames: int = 12, parts: tuple[str, ...] = PARTS) -> int:
    """How many times `bake_result_textures` calls its `step`."""
    return 1 + (1 + len(parts)) * len(frame_picks(frames, max_frames))


def _sequence_labels(sequence, picks: np.ndarray, shape: tuple[int, int]) -> np.ndarray | None:
    """(N, H, W) uint8 label maps of the picked frames, None when the sequence has none."""
    from ..errors import InputError
    from ..io import layout as L

    if not (sequence.path / L.MASKS).is_dir():
        return None
    masks = []
    for index in picks:
        mask = sequence.mask(int(index))
        if mask.shape != shape:
            raise InputError(f"{sequence.path / L.MASKS / L.frame_name(int(index))}: label "
                             f"mask is {mask.shape[1]}x{mask.shape[0]}, its image "
                             f"{shape[1]}x{shape[0]}")
        masks.append(mask)
    return np.stack(masks)


def bake_result_textures(result, size: int = 1024, max_frames: int = 12,
                         step: Callable[[str], None] | None = None,
                         unwrap_meshes: Callable[[list], list] | None = None,
                         parts: tuple[str, ...] = PARTS) -> dict[str, BakedTexture]:
    """Textures of a `core.io.result.ResultFolder`'s body and cloth from its sequence's
    frames (`frame_picks`). Empty when the sequence is unavailable.

    Where the sequence has label masks, the body takes colour only from pixels labelled
    body and the cloth only from pixels labelled clothing (`label_pixels`).
    step: called `bake_steps(..., parts=parts)` times with what comes next; it may raise
        to stop.
    unwrap_meshes: [(verts, faces), ...] -> their loop UVs (default: `unwrap` each here;
        `unwrap_in_subprocesses` runs them side by side).
    parts: which of "body", "cloth" to bake (both are posed for the depth test either way).
    """
    unknown = [part for part in parts if part not in PARTS]
    if unknown:
        raise ValueError(f"unknown texture part(s) {unknown}; expected some of {PARTS}")
    if result.sequence is None or result.K is None:
        return {}
    from ..io import layout as L
    from ..io.sequence import load_sequence

    step = step or (lambda message: None)
    picks = frame_picks(result.frames, max_frames)
    step("unwrapping UVs")
    meshes = {"body": (result.body_verts, result.body_faces),
              "cloth": (result.cloth_verts, result.cloth_faces)}
    uvs = dict(zip(parts, (unwrap_meshes or (lambda pairs: [unwrap(*m) for m in pairs]))(
        [meshes[part] for part in parts])))
    sequence = load_sequence(result.sequence, check=False)
    images = np.stack([sequence.image(int(i)) for i in picks])
    labels = _sequence_labels(sequence, picks, images.shape[1:3])
    camera = Camera(torch.from_numpy(result.K[picks]), torch.from_numpy(
        result.world_to_camera[picks]), result.width, result.height)
    transforms = torch.as_tensor(result.bone_transforms[picks], dtype=torch.float64)

    def posed(verts, weights, offsets):
        """(N, V, 3) float64 world: canonical verts plus the picked frames' offsets, skinned."""
        rest = torch.as_tensor(verts, dtype=torch.float64)
        if offsets is not None:
            rest = rest + torch.as_tensor(offsets[picks], dtype=torch.float64)
        weights = torch.as_tensor(weights, dtype=torch.float64)
        return linear_blend_skinning(rest, weights, transforms).numpy()

    body = posed(result.body_verts, result.body_weights, result.body_detail)
    cloth = posed(result.cloth_verts, result.cloth_weights, result.cloth_detail)
    both_faces = np.concatenate([result.body_faces, result.cloth_faces + len(body[0])])
    scene = [(np.concatenate([b, c]), both_faces) for b, c in zip(body, cloth)]
    # Both meshes are seen against the same posed scene: render its depth once.
    depth = scene_depth_maps(camera, scene, lambda message: step(f"depth, {message}"))
    posed_parts = {"body": body, "cloth": cloth}
    label_of = {"body": L.LABEL_BODY, "cloth": L.LABEL_CLOTH}
    what = {"body": "body texture", "cloth": "garment texture"}
    return {part: bake_texture(
        *meshes[part], posed_parts[part], scene, images, camera, size, uvs[part],
        lambda message, part=part: step(f"{what[part]}, {message}"), depth,
        None if labels is None else label_pixels(labels, label_of[part])) for part in parts}
