"""Texture baking from views of a coloured sphere rendered by our rasterizer."""

import json
import math
import shutil
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.errors import InputError
from d3human_addon.core.io import layout as L
from d3human_addon.core.io.cameras import camera_json
from d3human_addon.core.render.camera import Camera
from d3human_addon.core.render.shading import rasterize_mesh, render_albedo
from d3human_addon.core.render.texture import (bake_result_textures, bake_steps, bake_texture,
                                               frame_picks, label_pixels, unwrap)


def look_at(eye):
    eye = np.asarray(eye, float)
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    w2c = np.eye(4)
    w2c[:3, :3] = np.stack([right, down, forward])
    w2c[:3, 3] = -w2c[:3, :3] @ eye
    return w2c


def test_unwrap_gives_uvs_in_the_unit_square_per_corner():
    mesh = trimesh.creation.icosphere(2)
    uvs = unwrap(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    assert uvs.shape == (len(mesh.faces) * 3, 2)
    assert uvs.min() >= 0 and uvs.max() <= 1


def test_baked_texture_reproduces_the_colours_seen_in_the_frames():
    mesh = trimesh.creation.icosphere(3, radius=0.3)
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    colors = np.clip((verts / 0.3 + 1) / 2, 0, 1)  # a smooth colour field on the sphere
    size = 96
    K = torch.tensor([[110.0, 0, 47.5], [0, 110.0, 47.5], [0, 0, 1]])
    views = [look_at([1.5 * math.cos(a), 1.5 * math.sin(a), 0.4 * (-1) ** k])
             for k, a in enumerate(np.linspace(0, 2 * math.pi, 6, endpoint=False))]
    camera = Camera(K.expand(len(views), 3, 3), torch.from_numpy(np.stack(views)).float(),
                    size, size)
    v, f = torch.from_numpy(verts).float(), torch.from_numpy(faces)
    with torch.no_grad():
        frags = rasterize_mesh(camera, v, f)
        images = render_albedo(frags, torch.from_numpy(colors).float(), antialias=False)
    images = (images.numpy() * 255).round().astype(np.uint8)
    posed = np.repeat(verts[None], len(views), axis=0)
    baked = bake_texture(verts, faces, posed, [(verts, faces)] * len(views), images, camera,
                         size=128)
    assert baked.coverage > 0.9
    # Sample the texture at each face centre's UV and compare with the true colour there.
    uv = baked.loop_uvs.reshape(-1, 3, 2).mean(axis=1)
    col = np.clip((uv[:, 0] * 128 - 0.5).round().astype(int), 0, 127)
    row = np.clip(((1 - uv[:, 1]) * 128 - 0.5).round().astype(int), 0, 127)
    got = baked.image[row, col] / 255.0
    truth = colors[faces].mean(axis=1)
    assert np.median(np.abs(got - truth)) < 0.03
    assert np.mean(np.abs(got - truth).max(axis=1) < 0.1) > 0.95


SHIRT = np.array([30.0, 60.0, 220.0])
RADIUS = 0.3


def skin(z):
    """Skin colour (..., 3) at height z: a gradient, so a fill must be local to be right."""
    z = np.asarray(z, float)[..., None]
    return np.concatenate([200 + 150 * z, 150 + 100 * z, np.full_like(z, 120)], axis=-1)


def ring_cameras(size=96):
    K = torch.tensor([[110.0, 0, 47.5], [0, 110.0, 47.5], [0, 0, 1]])
    views = [look_at([1.5 * math.cos(a), 1.5 * math.sin(a), 0.4 * (-1) ** k])
             for k, a in enumerate(np.linspace(0, 2 * math.pi, 6, endpoint=False))]
    return Camera(K.expand(len(views), 3, 3), torch.from_numpy(np.stack(views)).float(),
                  size, size)


def shirt_scene(mesh_band, shirt_band):
    """A sphere body with a band-shaped shirt mesh (|z| < mesh_band) just outside it,
    seen by six cameras; the frames show the shirt colour (label clothing) on every face
    with |z| < shirt_band, body or shirt mesh alike, skin (label body) elsewhere."""
    sphere = trimesh.creation.icosphere(3, radius=RADIUS)
    body_verts, body_faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    band = np.abs(body_verts[body_faces].mean(axis=1)[:, 2]) < mesh_band
    used, cloth_faces = np.unique(body_faces[band], return_inverse=True)
    cloth_verts, cloth_faces = body_verts[used] * 1.04, cloth_faces.reshape(-1, 3)
    verts = np.concatenate([body_verts, cloth_verts])
    faces = np.concatenate([body_faces, cloth_faces + len(body_verts)])
    height = verts[faces].mean(axis=1)[:, 2]
    in_shirt = np.abs(height) < shirt_band
    face_color = np.where(in_shirt[:, None], SHIRT, skin(height))
    face_label = np.where(in_shirt, L.LABEL_CLOTH, L.LABEL_BODY)
    camera = ring_cameras()
    with torch.no_grad():
        frags = rasterize_mesh(camera, torch.from_numpy(verts).float(),
                               torch.from_numpy(faces))
    face_id = frags.rast[..., 3].numpy().astype(np.int64)  # 0: empty, else face + 1
    images = np.concatenate([[[0, 0, 0]], face_color])[face_id].round().astype(np.uint8)
    masks = np.concatenate([[L.LABEL_BACKGROUND], face_label])[face_id].astype(np.uint8)
    return SimpleNamespace(body_verts=body_verts, body_faces=body_faces,
                           cloth_verts=cloth_verts, cloth_faces=cloth_faces,
                           scene=[(verts, faces)] * len(images), images=images, masks=masks,
                           camera=camera)


def face_centre_colors(baked, faces, verts):
    """Baked colour (F, 3) at each face centre's texel, and each centre's height."""
    size = baked.image.shape[0]
    uv = baked.loop_uvs.reshape(-1, 3, 2).mean(axis=1)
    col = np.clip((uv[:, 0] * size - 0.5).round().astype(int), 0, size - 1)
    row = np.clip(((1 - uv[:, 1]) * size - 0.5).round().astype(int), 0, size - 1)
    return baked.image[row, col].astype(float), verts[faces].mean(axis=1)[:, 2]


def bake_part(s, part, pixel_allowed):
    verts, faces = (s.body_verts, s.body_faces) if part == "body" else \
        (s.cloth_verts, s.cloth_faces)
    posed = np.repeat(verts[None], len(s.images), axis=0)
    return bake_texture(verts, faces, posed, s.scene, s.images, s.camera, size=128,
                        pixel_allowed=pixel_allowed)


def test_body_under_the_shirt_is_filled_from_the_skin_around_it():
    # The shirt in the frames is wider than the reconstructed shirt mesh: the depth test
    # alone lets the body take the shirt's colour where the frames show the shirt.
    s = shirt_scene(mesh_band=0.06, shirt_band=0.15)
    baked = bake_part(s, "body", label_pixels(s.masks, L.LABEL_BODY))
    got, height = face_centre_colors(baked, s.body_faces, s.body_verts)
    under = np.abs(height) < 0.15
    assert under.sum() > 100
    to_skin = np.linalg.norm(got - skin(height), axis=1)
    to_shirt = np.linalg.norm(got - SHIRT, axis=1)
    assert np.median(to_skin[under]) < 12
    assert np.quantile(to_skin[under], 0.95) < 25
    assert to_shirt[under].min() > 100
    assert np.median(to_skin[~under]) < 12  # the visible skin is baked as before


def test_body_takes_the_shirt_colour_without_labels():
    # What the labels change: with every pixel allowed the shirt is printed on the body.
    s = shirt_scene(mesh_band=0.06, shirt_band=0.15)
    got, height = face_centre_colors(bake_part(s, "body", None), s.body_faces, s.body_verts)
    printed = (np.abs(height) > 0.08) & (np.abs(height) < 0.13)
    assert np.median(np.linalg.norm(got[printed] - SHIRT, axis=1)) < 40


def test_cloth_does_not_take_the_body_colour():
    # The shirt mesh is wider than the shirt in the frames: its edges show skin.
    s = shirt_scene(mesh_band=0.15, shirt_band=0.06)
    baked = bake_part(s, "cloth", label_pixels(s.masks, L.LABEL_CLOTH))
    got, height = face_centre_colors(baked, s.cloth_faces, s.cloth_verts)
    to_shirt = np.linalg.norm(got - SHIRT, axis=1)
    assert np.quantile(to_shirt, 0.95) < 25
    assert np.linalg.norm(got - skin(height), axis=1).min() > 100
    unlabelled = bake_part(s, "cloth", None)
    got, _ = face_centre_colors(unlabelled, s.cloth_faces, s.cloth_verts)
    assert np.quantile(np.linalg.norm(got - SHIRT, axis=1), 0.95) > 100


def test_label_pixels_keep_away_from_label_edges():
    masks = np.zeros((1, 9, 9), np.uint8)
    masks[0, :, 4:] = L.LABEL_BODY
    allowed = label_pixels(masks, L.LABEL_BODY, margin=2)
    assert allowed.shape == masks.shape and allowed.dtype == bool
    assert not allowed[0, :, :6].any() and allowed[0, :, 6:].all()
    assert np.array_equal(label_pixels(masks, L.LABEL_BODY, margin=0), masks == 1)


def test_frame_picks_spread_over_the_clip_with_both_ends():
    assert frame_picks(100, 4).tolist() == [0, 33, 66, 99]
    assert frame_picks(5).tolist() == [0, 1, 2, 3, 4] and frame_picks(0).tolist() == []


def write_sequence(folder, s, with_masks=True):
    """A sequence folder holding the scene's frames (and labels), for a result stand-in."""
    camera = s.camera
    (folder / L.IMAGES).mkdir(parents=True)
    for n, image in enumerate(s.images):
        cv2.imwrite(str(folder / L.IMAGES / L.frame_name(n)), image[..., ::-1])
    if with_masks:
        (folder / L.MASKS).mkdir()
        for n, mask in enumerate(s.masks):
            cv2.imwrite(str(folder / L.MASKS / L.frame_name(n)), mask)
    frames, (height, width) = len(s.images), s.images.shape[1:3]
    (folder / L.SEQUENCE_JSON).write_text(json.dumps({
        "format": L.FORMAT, "version": L.VERSION, "frames": frames, "width": width,
        "height": height, "fps": 25.0, "body_model": "anny"}))
    (folder / L.CAMERA_JSON).write_text(json.dumps(camera_json(
        camera.K.double().numpy(), camera.world_to_camera.double().numpy())))
    ones = lambda verts: np.ones((len(verts), 1))  # noqa: E731 - one bone, at rest
    return SimpleNamespace(
        sequence=folder, frames=frames, width=width, height=height,
        K=camera.K.double().numpy(), world_to_camera=camera.world_to_camera.double().numpy(),
        bone_transforms=np.repeat(np.eye(4)[None, None], frames, axis=0),
        body_verts=s.body_verts, body_faces=s.body_faces, body_weights=ones(s.body_verts),
        body_detail=None, cloth_verts=s.cloth_verts, cloth_faces=s.cloth_faces,
        cloth_weights=ones(s.cloth_verts), cloth_detail=None)


def test_result_textures_read_the_sequence_labels_and_bake_only_the_parts_asked(tmp_path):
    s = shirt_scene(mesh_band=0.15, shirt_band=0.06)
    result = write_sequence(tmp_path / "seq", s)
    steps, unwrapped = [], []

    def unwrap_meshes(meshes):
        unwrapped.extend(len(v) for v, _ in meshes)
        return [unwrap(*m) for m in meshes]

    baked = bake_result_textures(result, 128, step=steps.append, parts=("cloth",),
                                 unwrap_meshes=unwrap_meshes)
    assert list(baked) == ["cloth"] and unwrapped == [len(s.cloth_verts)]
    assert len(steps) == bake_steps(result.frames, parts=("cloth",))
    got, _ = face_centre_colors(baked["cloth"], s.cloth_faces, s.cloth_verts)
    assert np.quantile(np.linalg.norm(got - SHIRT, axis=1), 0.95) < 25
    # Without masks/ every pixel where the cloth is in front counts, skin included.
    shutil.rmtree(tmp_path / "seq" / L.MASKS)
    got, _ = face_centre_colors(bake_result_textures(result, 128, parts=("cloth",))["cloth"],
                                s.cloth_faces, s.cloth_verts)
    assert np.quantile(np.linalg.norm(got - SHIRT, axis=1), 0.95) > 100


def test_result_textures_refuse_a_mask_of_the_wrong_size(tmp_path):
    s = shirt_scene(mesh_band=0.15, shirt_band=0.06)
    result = write_sequence(tmp_path / "seq", s)
    bad = tmp_path / "seq" / L.MASKS / L.frame_name(0)
    cv2.imwrite(str(bad), np.ones((10, 12), np.uint8))
    with pytest.raises(InputError, match=r"000000\.png.*12x10.*96x96"):
        bake_result_textures(result, 64, parts=("cloth",))
    with pytest.raises(ValueError, match="shoes"):
        bake_result_textures(result, 64, parts=("shoes",))
