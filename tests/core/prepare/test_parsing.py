"""Clothing/body parsing on a frame whose labels are known.

The frame is anny rendered with our rasterizer: torso, upper arms and thighs wear a
striped "garment", the rest is shaded skin on a grey background; the labels come from the
rendered faces. The parsing's body-part prior comes from the same body moved by 1.5 cm
and turned by 3 degrees, like a fit that is a little off.
"""

import math

import numpy as np
import pytest
import torch

from d3human_addon.core.body import load_body_model
from d3human_addon.core.io.cameras import default_world_to_camera, intrinsics_from_fov
from d3human_addon.core.prepare import parsing as P
from d3human_addon.core.prepare.body_render import PART, face_parts
from d3human_addon.core.prepare.landmarks import landmark_regressor
from d3human_addon.core.prepare.report import iou
from d3human_addon.core.render import Camera
from d3human_addon.core.render.shading import rasterize_mesh, vertex_normals

W, H = 192, 256
CLOTHED = (PART["torso"], PART["upper_arm"], PART["upper_leg"])


def _place(verts, dx=0.0, yaw_deg=0.0):
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    rz = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return verts @ rz.T + torch.tensor([dx, 2.6, 0.05])


@pytest.fixture(scope="module")
def scene():
    body = load_body_model("anny")
    verts, _ = body.canonical(body.default_shape())
    faces = body.shell_faces()
    part = face_parts(body)
    camera = Camera(torch.tensor(intrinsics_from_fov(W, H, 50.0)),
                    torch.tensor(default_world_to_camera()), W, H)
    world = _place(verts)
    frags = rasterize_mesh(camera, world, faces)
    ids = frags.rast[0, ..., 3].long() - 1
    covered = ids >= 0
    face_cloth = torch.isin(part, torch.tensor(CLOTHED))
    truth = np.where(covered, np.where(face_cloth[ids.clamp_min(0)], 2, 1), 0).astype(np.uint8)
    # Colours: stripes on the garment (by height), skin elsewhere, Lambert shading.
    normals = vertex_normals(world, faces)
    shade = (0.35 + 0.65 * (-normals[:, 1]).clamp(0, 1))[:, None]
    stripes = (torch.floor(world[:, 2] * 18) % 2)[:, None]
    cloth_rgb = (stripes * torch.tensor([40.0, 70, 170])
                 + (1 - stripes) * torch.tensor([230.0, 200, 60]))
    skin_rgb = torch.tensor([225.0, 175, 150]).expand_as(cloth_rgb)
    vertex_cloth = torch.zeros(len(world), dtype=torch.bool)
    vertex_cloth[faces[face_cloth].flatten()] = True
    colour = torch.where(vertex_cloth[:, None], cloth_rgb, skin_rgb) * shade
    image = frags.rasterizer.interpolate(colour, frags.rast, faces)[0]
    rgb = torch.where(covered[..., None], image, torch.tensor([128.0, 128, 128])).numpy()
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    # The "fitted" body, slightly off.
    fitted = rasterize_mesh(camera, _place(verts, dx=0.015, yaw_deg=3.0), faces)
    fitted_ids = fitted.rast[0, ..., 3].long() - 1
    parts = np.where(fitted_ids >= 0, part[fitted_ids.clamp_min(0)], 0)
    lm = camera.world_to_pixels((landmark_regressor(body) @ _place(verts, 0.015, 3.0))[None])[0]
    return {"rgb": rgb, "truth": truth, "parts": parts, "landmarks": lm.numpy(),
            "face_part": part.numpy()}


def _face_box(parts):
    ys, xs = np.nonzero(parts == PART["head"])
    return np.array([xs.min(), ys.min(), xs.max(), ys.max()], np.float32)


def test_parsing_recovers_the_known_labels(scene):
    truth, parts = scene["truth"], scene["parts"]
    person = truth > 0
    conf = np.ones(len(scene["landmarks"]), np.float32)
    skin, cloth, hair = P.seed_masks(person, parts, _face_box(parts), 0.9, scene["landmarks"],
                                     conf)
    assert skin.any() and cloth.any()
    assert (truth[skin] == 1).mean() > 0.95 and (truth[cloth] == 2).mean() > 0.95
    assert not (hair & skin).any() and (truth[hair] == 1).all()
    models = P.fit_colour_models([scene["rgb"]], [skin], [cloth], [hair])
    labels, prob = P.parse_frame(scene["rgb"], person, models, P.prior_map(person, parts),
                                 near_head=P.head_zone(parts, person.shape))
    assert np.array_equal(labels > 0, person)
    assert iou(labels == 2, truth == 2) > 0.9
    assert iou(labels == 1, truth == 1) > 0.85
    assert P.coverage(prob, person) > 0.8


def test_colour_alone_without_a_body_prior(scene):
    truth = scene["truth"]
    person = truth > 0
    conf = np.ones(len(scene["landmarks"]), np.float32)
    box = _face_box(scene["parts"])
    skin, cloth, _ = P.seed_masks(person, None, box, 0.9, scene["landmarks"], conf)
    models = P.fit_colour_models([scene["rgb"]], [skin], [cloth])
    labels, _ = P.parse_frame(scene["rgb"], person, models, np.zeros(person.shape, np.float32))
    assert iou(labels == 2, truth == 2) > 0.85


def test_votes_follow_the_labels(scene):
    ids = np.array([[0, 0, 1, -1], [2, 2, 1, -1]])
    labels = np.array([[2, 2, 1, 0], [1, 1, 1, 0]], np.uint8)
    votes = P.face_votes([ids], [labels], 4)
    assert votes[0] > 0 and votes[1] < 0 and votes[2] < 0 and votes[3] == 0
