"""The slow half of Build Scene, safe off Blender's main thread: loading the result
folder, baking the albedo textures, cutting the garment into pieces (its connected parts,
cut where the cloth texture changes colour, each named by its `core.garment_kinds` kind),
moving the rest shapes onto the floor (`core.body.skeleton_layout.floor_shift`; the
armature's rest pose moves with them), writing the textures and the per-frame detail
caches.

`prepare_build` returns a `PreparedBuild` of plain arrays and file paths and
`scene.build.create_objects` makes the Blender objects from it on the main thread;
`BuildJob` runs `prepare_build` as a `core.tasks.BackgroundTask` (progress, cancel).
Nothing here touches bpy (it runs in a worker thread) or imports torch at module level.

The per-frame detail of a mesh takes one of two forms, never both (they would add it
twice): shape keys, a Basis and one key per frame (the default up to
SHAPE_KEY_MAX_FRAMES frames; glTF and FBX keep them), or a Mesh Cache modifier reading a
PC2 file in the cache folder (any length and a small .blend, but only Alembic keeps it).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..core.tasks import BackgroundTask, Cancelled, Event

SHAPE_KEY_MAX_FRAMES = 300
STAGE = "build"  # the Event stage, and what the panel shows the job under


def use_shape_keys(frames: int) -> bool:
    """The default form of the per-frame detail (see the module docstring)."""
    return frames <= SHAPE_KEY_MAX_FRAMES


@dataclass
class PreparedMesh:
    """One mesh object to make. verts (V, 3) float rest shape, metres, canonical space
    moved by the build's rest_shift (on the floor);
    faces (F, 3) int; weights (V, J) skinning weights; part: "body" or "cloth" (its
    material); loop_uvs (F*3, 2) or None; detail (N, V, 3) per-frame offsets from verts
    (shape keys), or pc2_path naming the Mesh Cache file written; None for both without
    detail. kind: a garment's `core.garment_kinds` name (its cloth preset)."""

    name: str
    role: str
    verts: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    part: str
    loop_uvs: np.ndarray | None = None
    detail: np.ndarray | None = None
    pc2_path: str | None = None
    kind: str | None = None


@dataclass
class PreparedBuild:
    """Everything `scene.build.create_objects` needs. textures: part -> PNG path.
    rest_shift: (3,) metres, what moved the meshes' rest shapes (and their PC2 caches) from
    canonical space onto the floor (`core.body.skeleton_layout.floor_shift` of the body);
    the armature's rest pose moves with them."""

    result: object
    name: str
    cache_dir: str
    shape_keys: bool
    meshes: list[PreparedMesh] = field(default_factory=list)
    textures: dict[str, str] = field(default_factory=dict)
    rest_shift: np.ndarray = field(default_factory=lambda: np.zeros(3))


def garment_pieces(result, cloth_texture=None):
    """The garment's pieces (`core.body.garment_pieces.OutfitPieces`): its connected parts,
    each cut at a seam where its texture (a `core.render.texture.BakedTexture`, when
    baked) changes colour, e.g. a shirt joined to shorts; with each piece's kind."""
    from ..core.body.garment_pieces import face_colours, split_outfit

    colours = None if cloth_texture is None else \
        face_colours(cloth_texture.loop_uvs, cloth_texture.image)
    return split_outfit(result.cloth_verts, result.cloth_faces, result.cloth_weights,
                        result.bone_names, result.parents, result.rest_joints, colours)


def bakes_textures(result, texture_size: int) -> bool:
    return bool(texture_size) and result.sequence is not None and result.K is not None


def prepare_steps(result, texture_size: int) -> int:
    """How many times `prepare_build` calls its `step`."""
    from ..core.render.texture import bake_steps

    return (bake_steps(result.frames) if bakes_textures(result, texture_size) else 0) + 1


def _meshes(result, name: str, body_texture, cloth_texture) -> list[PreparedMesh]:
    """The body and one mesh per garment piece, named by its kind, with the detail as
    offsets."""
    body = PreparedMesh(f"{name}_body", "body", result.body_verts, result.body_faces,
                        result.body_weights, "body",
                        None if body_texture is None else body_texture.loop_uvs,
                        result.body_detail)
    meshes = [body]
    pieces = garment_pieces(result, cloth_texture)
    for k, kind in enumerate(pieces.kinds):
        piece = np.flatnonzero(pieces.labels == k)
        used, local = np.unique(result.cloth_faces[piece], return_inverse=True)
        same = [j for j, other in enumerate(pieces.kinds) if other == kind]
        label = f"garment_{k}" if kind is None else \
            kind if len(same) == 1 else f"{kind}_{same.index(k)}"
        meshes.append(PreparedMesh(
            f"{name}_{label}", "garment", result.cloth_verts[used], local.reshape(-1, 3),
            result.cloth_weights[used], "cloth",
            None if cloth_texture is None else
            cloth_texture.loop_uvs.reshape(-1, 3, 2)[piece].reshape(-1, 2),
            None if result.cloth_detail is None else result.cloth_detail[:, used], kind=kind))
    return meshes


def prepare_build(result, name: str, cache_dir: str, texture_size: int = 1024,
                  shape_keys: bool | None = None, step=None, unwrap_meshes=None,
                  triangles: int = 0) -> PreparedBuild:
    """Bake the textures of `result` (a `core.io.result.ResultFolder`) and write them, and
    the PC2 detail caches when the detail is not kept as shape keys, into `cache_dir`
    (made if missing); nothing is written anywhere else.

    Args:
        name: the collection's name; objects and files are named after it.
        texture_size: albedo texture size, 0 for flat colours.
        shape_keys: the detail as shape keys (True) or a Mesh Cache (False); None:
            `use_shape_keys(result.frames)`.
        step: called `prepare_steps` times with what comes next; it may raise (cancel).
        unwrap_meshes: see `core.render.texture.bake_result_textures`.
        triangles: > 0 decimates the body and each garment part to about that many
            triangles first (`core.geometry.decimate.decimate_result`), so the textures
            are baked onto the decimated meshes; 0 keeps them.
    A build that stops (error, cancel) removes the files it wrote and the folders it made
    for them.
    """
    from ..core.io.layout import write_rgb_png
    from ..core.render.texture import bake_result_textures

    step = step or (lambda message: None)
    shape_keys = use_shape_keys(result.frames) if shape_keys is None else shape_keys
    made = []  # the folders this makes, deepest first
    folder = os.path.abspath(cache_dir)
    while not os.path.isdir(folder):
        made.append(folder)
        folder = os.path.dirname(folder)
    os.makedirs(cache_dir, exist_ok=True)
    written = []
    try:
        if triangles:
            from ..core.geometry.decimate import decimate_result

            result = decimate_result(result, triangles)
        baked = bake_result_textures(result, texture_size, step=step,
                                     unwrap_meshes=unwrap_meshes) \
            if bakes_textures(result, texture_size) else {}
        step("writing textures and detail caches")
        prepared = PreparedBuild(result, name, cache_dir, shape_keys)
        for part, texture in baked.items():
            path = os.path.join(cache_dir, f"{name}_{part}_albedo.png")
            write_rgb_png(path, texture.image)
            written.append(path)
            prepared.textures[part] = path
        prepared.meshes = _meshes(result, name, baked.get("body"), baked.get("cloth"))
        from ..core.body.skeleton_layout import floor_shift

        prepared.rest_shift = floor_shift(result.body_verts)
        for mesh in prepared.meshes:
            mesh.verts = np.asarray(mesh.verts, np.float64) + prepared.rest_shift
        for mesh in prepared.meshes:
            if mesh.detail is not None and not shape_keys:
                from ..core.io.pc2 import write_pc2

                mesh.pc2_path = os.path.join(cache_dir, f"{mesh.name}.pc2")
                write_pc2(mesh.pc2_path, mesh.verts[None] + mesh.detail)
                written.append(mesh.pc2_path)
                mesh.detail = None
        return prepared
    except BaseException:
        for path in written:
            if os.path.exists(path):
                os.unlink(path)
        for folder in made:
            if os.listdir(folder):
                break
            os.rmdir(folder)
        raise


class BuildJob(BackgroundTask):
    """`prepare_build` of a result folder in a background thread: progress events under
    STAGE, cancel between steps (and while unwrapping UVs), then "done" with `prepared`
    set for `scene.build.create_objects`."""

    thread_name = "d3human-build"

    def __init__(self, result_dir: str, name: str, cache_dir: str, texture_size: int = 1024,
                 shape_keys: bool | None = None, unwrap_in_subprocesses: bool = True,
                 triangles: int = 0):
        super().__init__()
        self.result_dir, self.name, self.cache_dir = result_dir, name, cache_dir
        self.texture_size, self.shape_keys = texture_size, shape_keys
        self.triangles = triangles
        self.unwrap_in_subprocesses = unwrap_in_subprocesses
        self.prepared: PreparedBuild | None = None
        self._done, self._total = 0, 0

    def _step(self, message: str) -> None:
        if self._cancel.is_set():
            raise Cancelled(f"Build Scene cancelled before {message}; nothing was built")
        self.emit(Event("progress", stage=STAGE, step=self._done, total=self._total,
                        message=message))
        self._done += 1

    def _unwrap(self, meshes):
        from ..core.render.texture import unwrap, unwrap_in_subprocesses

        if not self.unwrap_in_subprocesses:
            return [unwrap(*mesh) for mesh in meshes]
        return unwrap_in_subprocesses(meshes, cancelled=self._cancel.is_set)

    def _work(self) -> None:
        from ..core.io.result import load_result

        self.emit(Event("started", stage=STAGE))
        self._step("loading the result folder")
        result = load_result(self.result_dir)
        self._total = 1 + prepare_steps(result, self.texture_size)
        self.prepared = prepare_build(result, self.name, self.cache_dir, self.texture_size,
                                      self.shape_keys, step=self._step,
                                      unwrap_meshes=self._unwrap, triangles=self.triangles)
        self.emit(Event("progress", stage=STAGE, step=self._total, total=self._total,
                        message="making the objects"))
        self.emit(Event("done", stage=STAGE, path=self.result_dir))
