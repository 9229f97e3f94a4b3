"""Render a synthetic sequence (core.synth.scene_spec.RenderSpec) with Cycles on the CPU.

Per frame, two Cycles renders of the same scene:
1. the RGB image: `samples` paths per pixel, Blender's default pixel filter (antialiased),
   written straight to images/NNNNNN.png;
2. a data render: one path per pixel through the pixel centre (filter width 0.01 px), with
   the object-index and normal passes, saved as an uncompressed multilayer EXR and decoded
   here. One centred sample makes the label mask hard (no mixed edge pixels) and puts each
   label where a rasterizer sampling pixel centres (OpenCV convention) puts it.
The label mask is the object index (body 1, cloth 2, background 0); Blender's normal pass is
world space and is turned into OpenCV camera space (n_cam = R_w2c n_world), written as
RGB = (n + 1) / 2 inside the person and black outside.

bpy only; numpy and OpenCV at module level, no torch.
"""

from __future__ import annotations

import os
import struct
import time
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from . import camera as scene_camera
from . import objects as scene_objects

DATA_FILTER_WIDTH = 0.01     # pixels; Cycles' minimum, i.e. "sample the pixel centre"
_EXR_MAGIC = 20000630
_EXR_TYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}


def read_multilayer_exr(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Channels of an uncompressed scanline EXR (single- or multi-part), as Blender writes it.

    Only what our data render produces is supported: compression NONE, scanline storage.
    Returns:
        channel name (e.g. "ViewLayer.Normal.X") -> (H, W) float32, row 0 at the top.
    """
    buf = Path(path).read_bytes()
    magic, version = struct.unpack_from("<ii", buf, 0)
    if magic != _EXR_MAGIC or version & 0x200 or version & 0x800:
        raise ValueError(f"{path}: not a scanline OpenEXR file")
    multipart = bool(version & 0x1000)
    pos, headers = 8, []
    while True:
        header = {}
        while buf[pos] != 0:
            end = buf.index(b"\0", pos)
            name = buf[pos:end].decode()
            end2 = buf.index(b"\0", end + 1)
            size, = struct.unpack_from("<i", buf, end2 + 1)
            header[name] = buf[end2 + 5:end2 + 5 + size]
            pos = end2 + 5 + size
        pos += 1
        headers.append(header)
        if not multipart or buf[pos] == 0:
            pos += 1 if multipart else 0
            break
    parts = []
    for header in headers:
        if header["compression"][0] != 0:
            raise ValueError(f"{path}: compressed EXR (write it with exr_codec NONE)")
        channels, raw, p = [], header["channels"], 0
        while raw[p] != 0:
            end = raw.index(b"\0", p)
            channels.append((raw[p:end].decode(), struct.unpack_from("<i", raw, end + 1)[0]))
            p = end + 17  # pixel type, pLinear + 3 reserved, x and y sampling
        x0, y0, x1, y1 = struct.unpack("<4i", header["dataWindow"])
        width, height = x1 - x0 + 1, y1 - y0 + 1
        chunks = struct.unpack("<i", header["chunkCount"])[0] if "chunkCount" in header else height
        offsets = np.frombuffer(buf, "<u8", chunks, pos)
        pos += 8 * chunks
        parts.append((channels, width, height, y0, offsets))
    out = {}
    for channels, width, height, y0, offsets in parts:
        planes = {name: np.empty((height, width), np.float32) for name, _ in channels}
        for offset in offsets:
            at = int(offset) + (4 if multipart else 0)
            y, _ = struct.unpack_from("<ii", buf, at)
            at += 8
            for name, kind in channels:  # channels are stored in the header's order
                dtype = _EXR_TYPES[kind]
                planes[name][y - y0] = np.frombuffer(buf, dtype, width, at)
                at += dtype.itemsize * width
        out.update(planes)
    return out


def _channel(channels: dict, *suffixes: str) -> np.ndarray:
    for suffix in suffixes:
        for name, plane in channels.items():
            if name.endswith(suffix):
                return plane
    raise KeyError(f"render lacks a channel ending in {suffixes}; has {sorted(channels)}")


def _pattern(nodes, links, spec, vector):
    """The colour socket of spec's two-colour pattern ("checker" | "stripes" | "noise" |
    "dots") sampled at the `vector` socket."""
    if spec.kind == "checker":
        tex = nodes.new("ShaderNodeTexChecker")
        links.new(vector, tex.inputs["Vector"])
        tex.inputs["Color1"].default_value = (*spec.color_a, 1.0)
        tex.inputs["Color2"].default_value = (*spec.color_b, 1.0)
        tex.inputs["Scale"].default_value = spec.scale
        return tex.outputs["Color"]
    if spec.kind == "stripes":
        # Crisp bands across the body: fract(z * scale) > 0.5 picks one of two colours.
        sep = nodes.new("ShaderNodeSeparateXYZ")
        links.new(vector, sep.inputs["Vector"])
        mul = nodes.new("ShaderNodeMath")
        mul.operation = "MULTIPLY"
        mul.inputs[1].default_value = spec.scale
        links.new(sep.outputs["Z"], mul.inputs[0])
        frac = nodes.new("ShaderNodeMath")
        frac.operation = "FRACT"
        links.new(mul.outputs[0], frac.inputs[0])
        factor = nodes.new("ShaderNodeMath")
        factor.operation = "GREATER_THAN"
        factor.inputs[1].default_value = 0.5
        links.new(frac.outputs[0], factor.inputs[0])
    elif spec.kind == "noise":
        # A mottled print: fractal noise pushed towards the two colours.
        tex = nodes.new("ShaderNodeTexNoise")
        links.new(vector, tex.inputs["Vector"])
        tex.inputs["Scale"].default_value = spec.scale
        tex.inputs["Detail"].default_value = 4.0
        factor = nodes.new("ShaderNodeMapRange")
        factor.inputs["From Min"].default_value = 0.35
        factor.inputs["From Max"].default_value = 0.65
        links.new(tex.outputs["Fac"], factor.inputs["Value"])
    elif spec.kind == "dots":
        tex = nodes.new("ShaderNodeTexVoronoi")
        links.new(vector, tex.inputs["Vector"])
        tex.inputs["Scale"].default_value = spec.scale
        tex.inputs["Randomness"].default_value = 0.6
        factor = nodes.new("ShaderNodeMath")
        factor.operation = "LESS_THAN"
        factor.inputs[1].default_value = 0.3
        links.new(tex.outputs["Distance"], factor.inputs[0])
    else:
        raise ValueError(f"unknown pattern {spec.kind!r}")
    mix = nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    links.new(factor.outputs[0], mix.inputs["Factor"])
    mix.inputs["A"].default_value = (*spec.color_a, 1.0)
    mix.inputs["B"].default_value = (*spec.color_b, 1.0)
    return mix.outputs["Result"]


def _material(spec, name: str):
    """A Principled BSDF, plain or with a procedural pattern on the 'pattern' attribute."""
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender < 5 creates the node tree only on request
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = spec.roughness
    if spec.kind == "skin":
        bsdf.inputs["Base Color"].default_value = (*spec.color_a, 1.0)
        return mat
    attr = nodes.new("ShaderNodeAttribute")
    attr.attribute_type = "GEOMETRY"
    attr.attribute_name = "pattern"
    links.new(_pattern(nodes, links, spec, attr.outputs["Vector"]), bsdf.inputs["Base Color"])
    return mat


def _world(spec):
    """The plain background, which lights the scene; camera rays see spec.backdrop's
    pattern (in window coordinates) instead where there is one."""
    world = bpy.data.worlds.new("World")
    if world.node_tree is None:
        world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    ambient = nodes["Background"]
    ambient.inputs["Color"].default_value = (*spec.background, 1.0)
    if spec.backdrop is None:
        return world
    coords = nodes.new("ShaderNodeTexCoord")
    # Window coordinates are (x, y, 0); turned so that stripes (across z) run diagonally.
    turn = nodes.new("ShaderNodeMapping")
    turn.inputs["Rotation"].default_value = (np.radians(90.0), np.radians(30.0), 0.0)
    links.new(coords.outputs["Window"], turn.inputs["Vector"])
    seen = nodes.new("ShaderNodeBackground")
    links.new(_pattern(nodes, links, spec.backdrop, turn.outputs["Vector"]),
              seen.inputs["Color"])
    path = nodes.new("ShaderNodeLightPath")
    mix = nodes.new("ShaderNodeMixShader")
    links.new(path.outputs["Is Camera Ray"], mix.inputs["Fac"])
    links.new(ambient.outputs["Background"], mix.inputs[1])
    links.new(seen.outputs["Background"], mix.inputs[2])
    output = next(n for n in nodes if n.type == "OUTPUT_WORLD")
    links.new(mix.outputs["Shader"], output.inputs["Surface"])
    return world


def _build_scene(spec):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    collection = scene_objects.ensure_collection("D3HumanSynth")
    meshes = []
    for track in spec.tracks:
        obj = scene_objects.mesh_object(track.name, track.frames[0], track.faces, collection)
        obj.pass_index = int(track.label)
        attr = obj.data.attributes.new("pattern", "FLOAT_VECTOR", "POINT")
        attr.data.foreach_set("vector", np.ascontiguousarray(track.pattern_coords, np.float32).ravel())
        for k, mat_spec in enumerate(track.materials):
            obj.data.materials.append(_material(mat_spec, f"{track.name}_{k}"))
        obj.data.polygons.foreach_set("material_index",
                                      np.ascontiguousarray(track.face_material, np.int32))
        meshes.append((obj, track))
    scene_camera.camera_object("SynthCamera", [spec.blender_camera], collection)

    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = float(spec.light_energy)
    sun.data.color = tuple(spec.light_color)
    sun.data.angle = np.radians(5.0)
    # The sun's -Z travels along light_direction, given in camera axes: R_c2w maps them.
    c2w = np.linalg.inv(spec.world_to_camera)[:3, :3]
    direction = c2w @ np.asarray(spec.light_direction, np.float64)
    sun.rotation_euler = Vector(direction.tolist()).to_track_quat("-Z", "Y").to_euler()
    collection.objects.link(sun)
    scene.world = _world(spec)

    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.use_denoising = False
    cycles.seed = int(spec.seed)
    cycles.use_adaptive_sampling = False
    scene.render.threads_mode = "FIXED"
    scene.render.threads = max(1, int(spec.threads))
    scene.render.use_persistent_data = True
    scene.view_settings.view_transform = "Standard"
    view_layer = scene.view_layers[0]
    view_layer.use_pass_object_index = True
    view_layer.use_pass_normal = True
    return scene, meshes


def _set_mode(scene, data: bool, samples: int, path: str):
    cycles = scene.cycles
    cycles.samples = 1 if data else int(samples)
    cycles.filter_width = DATA_FILTER_WIDTH if data else 1.5
    cycles.max_bounces = 0 if data else 4
    settings = scene.render.image_settings
    if data:
        settings.media_type = "MULTI_LAYER_IMAGE"
        settings.file_format = "OPEN_EXR_MULTILAYER"
        settings.color_depth = "32"
        settings.exr_codec = "NONE"
    else:
        settings.media_type = "IMAGE"
        settings.file_format = "PNG"
        settings.color_mode = "RGB"
        settings.color_depth = "8"
    scene.render.filepath = path


def render_sequence(spec, out_dir: str | os.PathLike, progress=None) -> dict:
    """Render every frame of `spec` into out_dir/{images,masks,normals}/NNNNNN.png.

    Args:
        spec: a core.synth.scene_spec.RenderSpec.
        out_dir: the sequence folder being written (normally a temporary one).
        progress: optional callable(frame_index, frame_count).
    Returns:
        {"seconds_per_frame": float, "rgb_seconds": float, "data_seconds": float} (totals).
    """
    from ..core.io.layout import write_png
    from ..core.io.pixels import encode_normals

    out = Path(out_dir)
    for folder in ("images", "masks", "normals"):
        (out / folder).mkdir(parents=True, exist_ok=True)
    scratch = out / ".render"
    scratch.mkdir(exist_ok=True)
    scene, meshes = _build_scene(spec)
    rotation = np.asarray(spec.world_to_camera, np.float64)[:3, :3]
    timings = {"rgb_seconds": 0.0, "data_seconds": 0.0}
    start = time.perf_counter()
    for index in range(spec.frame_count):
        for obj, track in meshes:
            obj.data.vertices.foreach_set("co", np.ascontiguousarray(track.frames[index],
                                                                     np.float32).ravel())
            obj.data.update()
        tic = time.perf_counter()
        _set_mode(scene, False, spec.samples, str(out / "images" / f"{index:06d}.png"))
        bpy.ops.render.render(write_still=True)
        timings["rgb_seconds"] += time.perf_counter() - tic
        tic = time.perf_counter()
        exr = scratch / "data.exr"
        _set_mode(scene, True, spec.samples, str(exr))
        bpy.ops.render.render(write_still=True)
        channels = read_multilayer_exr(exr)
        labels = np.rint(_channel(channels, "IndexOB.X", "Object Index.X", "IndexOB.V"))
        labels = np.clip(labels, 0, 255).astype(np.uint8)
        world_n = np.stack([_channel(channels, f"Normal.{a}") for a in "XYZ"], -1)
        cam_n = world_n.astype(np.float64) @ rotation.T
        length = np.linalg.norm(cam_n, axis=-1, keepdims=True)
        valid = (labels > 0) & (length[..., 0] > 0.5)
        unit = np.where(valid[..., None], cam_n / np.maximum(length, 1e-12), 0.0)
        write_png(out / "masks" / f"{index:06d}.png", labels)
        write_png(out / "normals" / f"{index:06d}.png", encode_normals(unit, valid))
        timings["data_seconds"] += time.perf_counter() - tic
        if progress is not None:
            progress(index, spec.frame_count)
    for leftover in scratch.iterdir():
        leftover.unlink()
    scratch.rmdir()
    timings["seconds_per_frame"] = (time.perf_counter() - start) / max(spec.frame_count, 1)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return timings
