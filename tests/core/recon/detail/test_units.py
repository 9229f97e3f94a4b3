"""Stage-2 building blocks against independent truth: deformation MLPs, regularizers (and
their independence of the mesh resolution), collision distances, label masks, settings."""

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.errors import ConfigError
from d3human_addon.core.geometry.sdf import MeshSDF
from d3human_addon.core.recon.detail import losses as D
from d3human_addon.core.recon.detail.deform import DetailModel, positional_encoding
from d3human_addon.core.recon.shared.frames import frame_schedule
from d3human_addon.core.recon.detail.collision import _ray_out
from d3human_addon.core.recon.detail.settings import load_detail_settings
from d3human_addon.core.render.camera import Camera
from d3human_addon.core.render.shading import rasterize_mesh


def _sphere(subdivisions: int, radius: float = 0.1):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return (torch.tensor(mesh.vertices, dtype=torch.float32),
            torch.tensor(mesh.faces, dtype=torch.int64))


def test_positional_encoding_layout():
    x = torch.tensor([[0.5, -0.25, 0.0]])
    e = positional_encoding(x, 2)
    assert e.shape == (1, 15)
    torch.testing.assert_close(e[0, :3], x[0])
    torch.testing.assert_close(e[0, 3:6], torch.sin(torch.pi * x[0]))
    torch.testing.assert_close(e[0, 12:15], torch.cos(2 * torch.pi * x[0]))


def test_detail_model_starts_near_zero_and_is_bounded():
    cloth, _ = _sphere(2)
    body, _ = _sphere(1, 0.08)
    model = DetailModel(cloth, body, frames=5, frequencies=4, latent_dim=8, width=32,
                        layers=2, max_offset=0.01, seed=3)
    oc, ob = model.offsets(torch.tensor([0, 4]))
    assert oc.shape == (2, len(cloth), 3) and ob.shape == (2, len(body), 3)
    assert float(oc.detach().abs().max()) < 1e-4 and float(ob.detach().abs().max()) < 1e-4
    with torch.no_grad():
        model.cloth.out.bias.fill_(100.0)
    assert float(model.offsets(torch.tensor([1]))[0].detach().abs().max()) <= 0.01 + 1e-7
    # Separate parameters for clothing and body; the same seed gives the same network.
    assert model.cloth.out.weight.data_ptr() != model.body.out.weight.data_ptr()
    again = DetailModel(cloth, body, 5, 4, 8, 32, 2, 0.01, seed=3)
    torch.testing.assert_close(again.body_codes, model.body_codes)


def test_per_vertex_bounds_give_loose_clothing_room_and_keep_the_rest():
    cloth, _ = _sphere(2)
    body, _ = _sphere(1, 0.08)
    bound = torch.full((len(cloth),), 0.01)
    bound[:10] = 0.1
    model = DetailModel(cloth, body, 3, 4, 8, 32, 2, 0.01, seed=0, cloth_bound=bound)
    with torch.no_grad():
        model.cloth.out.bias.fill_(100.0)
        model.body.out.bias.fill_(100.0)
    for oc, ob in (model.offsets(torch.tensor([0])), model.all_offsets()):
        reach = oc.detach().abs().amax(dim=(0, 2))
        assert float(reach[:10].min()) > 0.09 and float(reach[10:].max()) <= 0.01 + 1e-7
        assert float(ob.detach().abs().max()) <= 0.01 + 1e-7


def test_stretch_is_zero_for_rigid_motion_and_counts_relative_length_change():
    verts, faces = _sphere(2)
    topo = D.MeshTopology.of(verts, faces)
    angle = torch.tensor(0.7)
    turn = torch.tensor([[torch.cos(angle), -torch.sin(angle), 0],
                         [torch.sin(angle), torch.cos(angle), 0], [0, 0, 1]])
    rigid = verts @ turn.T + torch.tensor([0.3, 0.0, -0.1])
    assert float(D.stretch_loss(rigid[None], verts, topo)) < 1e-10
    # Scaling every edge by 1.1 costs 0.1^2, whatever the mesh's size.
    assert abs(float(D.stretch_loss(1.1 * verts, verts, topo)) - 0.01) < 1e-5
    assert abs(float(D.stretch_loss(11.0 * verts, 10.0 * verts, topo)) - 0.01) < 1e-5


def test_frame_schedule_covers_every_frame_equally():
    s = frame_schedule(7, 21, 2, seed=1)
    assert s.shape == (21, 2)
    counts = torch.bincount(s.reshape(-1), minlength=7)
    assert int(counts.min()) == 6 and int(counts.max()) == 6
    torch.testing.assert_close(s, frame_schedule(7, 21, 2, seed=1))


def test_normal_consistency_is_resolution_independent():
    values = []
    for sub in (3, 4):
        v, f = _sphere(sub)
        topo = D.MeshTopology.of(v, f)
        assert topo.face_pairs.shape[0] == f.shape[0] * 3 // 2   # closed: every edge interior
        values.append(float(D.normal_consistency_loss(v, f, topo)))
    # Adjacent equilateral faces on a sphere turn by (h / sqrt 3) / r, so 1 - cos is about
    # h^2 / (6 r^2): times (ref / h)^2 that is ref^2 / (6 r^2) = 0.00167 at every resolution.
    assert values[0] == pytest.approx(values[1], rel=0.05)
    assert values[1] == pytest.approx(0.01 ** 2 / (6 * 0.1 ** 2), rel=0.1)
    flat_v = torch.tensor([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=torch.float32)
    flat_f = torch.tensor([[0, 1, 2], [0, 2, 3]])
    topo = D.MeshTopology.of(flat_v, flat_f)
    assert topo.face_pairs.shape[0] == 1
    assert float(D.normal_consistency_loss(flat_v, flat_f, topo)) == pytest.approx(0, abs=1e-7)


def test_laplacian_is_resolution_independent_and_zero_for_affine_offsets():
    values = []
    for sub in (3, 4):
        v, f = _sphere(sub)
        topo = D.MeshTopology.of(v, f)
        smooth = 0.002 * torch.sin(v[:, :1] * 30.0).expand(-1, 3)
        values.append(float(D.laplacian_loss(smooth, topo)))
        shift = torch.tensor([0.003, -0.001, 0.002]).expand_as(v)
        assert float(D.laplacian_loss(shift, topo)) == pytest.approx(0.0, abs=1e-9)
    assert values[0] == pytest.approx(values[1], rel=0.35)


def test_collision_distance_matches_exact_sdf():
    v, f = _sphere(4)
    normals = torch.nn.functional.normalize(v, dim=-1)
    gen = torch.Generator().manual_seed(0)
    dirs = torch.nn.functional.normalize(torch.randn(200, 3, generator=gen), dim=-1)
    radii = 0.1 + torch.rand(200, 1, generator=gen) * 0.02 - 0.01
    points = dirs * radii
    d = D.collision_distance(points[None], v[None], normals[None])[0]
    exact = torch.from_numpy(MeshSDF(v.numpy(), f.numpy())(points.numpy())).float()
    assert float((d - exact).abs().max()) < 5e-4          # metres: the flat-patch error
    assert bool(((d < 0) == (exact < 0))[exact.abs() > 5e-4].all())
    loss = D.collision_loss(torch.tensor([[0.01, 0.005, 0.0, -0.005]]), 0.005)
    assert float(loss) == pytest.approx((0 + 0 + 1 + 8) / 4)


def test_label_silhouettes_are_occlusion_aware():
    # A clothing square in front of (closer than) a larger body square, seen head-on.
    body = torch.tensor([[-1, -1, 3.0], [1, -1, 3.0], [1, 1, 3.0], [-1, 1, 3.0]])
    cloth = torch.tensor([[-0.4, -0.4, 2.0], [0.43, -0.4, 2.0], [0.43, 0.4, 2.0],
                          [-0.4, 0.4, 2.0]], requires_grad=True)
    quad = torch.tensor([[0, 1, 2], [0, 2, 3]])
    faces = torch.cat([quad, quad + 4])
    K = torch.tensor([[20.0, 0, 15.5], [0, 20.0, 15.5], [0, 0, 1]])
    camera = Camera(K[None], torch.eye(4)[None], 32, 32)
    verts = torch.cat([body, cloth])[None]
    frags = rasterize_mesh(camera, verts, faces)
    flag = torch.cat([torch.zeros(4, 1), torch.ones(4, 1)])
    img = frags.rasterizer.interpolate(flag[None], frags.rast, frags.faces)[..., 0]
    person, cloth_img = D.label_silhouettes(frags, img)
    person, cloth_img, cloth_graph = person.detach(), cloth_img.detach(), cloth_img
    # Clothing's right edge at u = 20 * 0.43 / 2 + 15.5 = 19.8, the body's at 22.2: column 21
    # is body only; column 20 is 30% covered by the clothing's edge (antialiased).
    assert float(cloth_img[0, 16, 16]) == 1.0 and float(cloth_img[0, 16, 21]) == 0.0
    assert float(person[0, 16, 21]) == 1.0 and float(person[0, 16, 25]) == 0.0
    assert float(cloth_img[0, 16, 20]) == pytest.approx(0.3, abs=0.02)
    cloth_graph.sum().backward()
    assert cloth.grad is not None and float(cloth.grad.abs().sum()) > 0


def test_detail_settings():
    quick = load_detail_settings("quick")
    assert quick.resolution == 0 and quick.collision.epsilon == 0.005
    s = load_detail_settings("standard", {"steps": 7, "weights": {"collision": 2}})
    assert s.steps == 7 and s.weights.collision == 2.0 and s.network.width == 128
    with pytest.raises(ConfigError, match="unknown setting"):
        load_detail_settings("quick", {"weights": {"colision": 1}})
    with pytest.raises(ConfigError, match="unknown profile"):
        load_detail_settings("fast")
    with pytest.raises(ConfigError, match="resolve"):
        load_detail_settings("quick", {"collision": {"resolve": 0.01}})


def test_last_resolve_pass_searches_past_a_touching_part():
    """Where another part of the body lies just outside the nearest one (an arm against the
    torso), the point 1 mm out of the nearest is inside the other: the search along the
    normal goes on to the first point clear of both."""
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    slab = trimesh.creation.box(extents=(0.05, 0.05, 0.004))
    slab.apply_translation((0.0, 0.0, 0.1025))       # 0.5 mm above the ball, 4 mm thick
    both = trimesh.util.concatenate([ball, slab])
    sdf = MeshSDF(both.vertices, both.faces)
    top = ball.vertices[ball.vertices[:, 2].argmax()]
    foot, up = top[None], (top / np.linalg.norm(top))[None]
    vertex = foot + 0.0012 * up                        # inside the slab
    assert sdf(vertex)[0] < 0
    moved = vertex + _ray_out(sdf, vertex, foot, up, 0.001)
    assert sdf(moved)[0] >= 0.001
    assert 0.1055 <= float(moved[0, 2]) <= 0.1066    # just past the slab's top, not beyond
    # Into the ball there is no clear point within reach: the vertex stays.
    stay = _ray_out(sdf, vertex, foot, -up, 0.001)
    assert np.all(stay == 0.0)


@pytest.mark.parametrize("spacing", [0.0, 3.0])
def test_code_spline_carries_a_smooth_deformation_to_frames_never_drawn(spacing):
    """A breathing of the clothing that changes slowly over 19 frames, fitted on every
    other frame: with codes on a spline the frames between follow (7% of the error left);
    free codes give them only what the network learned for all frames (about the mean
    deformation, half the error left)."""
    cloth, _ = _sphere(1)
    body, _ = _sphere(0, 0.08)
    frames = 19
    phase = torch.sin(torch.linspace(0.0, torch.pi, frames))               # slow over time
    target = 0.008 * phase[:, None, None] * (cloth / cloth.norm(dim=1, keepdim=True))[None]
    model = DetailModel(cloth, body, frames, 2, 8, 32, 2, 0.03, seed=0, knot_spacing=spacing)
    params = [*model.cloth.parameters(), *model.code_parameters()]
    optimizer = torch.optim.Adam(params, lr=1e-2)
    drawn, unseen = torch.arange(0, frames, 2), torch.arange(1, frames, 2)

    def error(idx):
        with torch.no_grad():
            return float((model.offsets(idx)[0] - target[idx]).norm(dim=-1).mean())

    before = error(unseen)
    for _ in range(300):
        optimizer.zero_grad()
        loss = ((model.offsets(drawn)[0] - target[drawn]) ** 2).sum(-1).mean() * 1e4
        loss.backward()
        optimizer.step()
    assert error(drawn) < 0.05 * before                    # both fit the frames they see
    if spacing:
        assert error(unseen) < 0.15 * before
    else:
        assert error(unseen) > 0.35 * before


def _checker(size=96, square=8, shift=(0, 0)):
    y, x = np.mgrid[:size, :size]
    board = (((x - shift[0]) // square + (y - shift[1]) // square) % 2).astype(np.float32)
    return np.repeat(board[..., None], 3, axis=2) * 0.8 + 0.1


def test_farneback_measures_a_pattern_moved_by_known_pixels():
    from d3human_addon.core.recon.shared.flow import farneback

    flow = farneback(_checker(), _checker(shift=(2, -1)))
    interior = flow[24:72, 24:72].reshape(-1, 2)
    assert np.allclose(np.median(interior, axis=0), [2.0, -1.0], atol=0.25)


def test_flow_targets_cache_the_next_frame_and_leave_the_last_at_zero():
    from d3human_addon.core.recon.shared.flow import FlowTargets

    images = torch.from_numpy(np.stack([_checker(shift=(k, 0)) for k in range(3)]))
    calls = []

    def read(frames):
        calls.append(frames.tolist())
        return images[frames]

    flows = FlowTargets(read, 3, torch.device("cpu"))
    out = flows(torch.tensor([0, 2]))
    assert out.shape == (2, 96, 96, 2)
    assert abs(float(out[0, 24:72, 24:72, 0].median()) - 1.0) < 0.25
    assert float(out[1].abs().max()) == 0.0
    flows(torch.tensor([0]))
    assert calls.count([0, 1]) == 1  # cached


def test_flow_loss_is_charbonnier_over_the_mask_only():
    predicted = torch.zeros(1, 2, 2, 2, requires_grad=True)
    observed = torch.tensor([[[[3.0, 4.0], [0.0, 0.0]], [[100.0, 0.0], [0.0, 0.0]]]])
    mask = torch.tensor([[[True, True], [False, True]]])
    from d3human_addon.core.recon.shared.flow import flow_loss

    loss = flow_loss(predicted, observed, mask)
    assert loss.item() == pytest.approx(((26 ** 0.5 - 1) + 0 + 0) / 3)
    loss.backward()
    assert float(predicted.grad[0, 1, 0].abs().sum()) == 0.0    # masked out, however far off
    assert (predicted.grad[0, 0, 0] < 0).all()                  # pulled towards (3, 4)
    assert flow_loss(predicted, observed, torch.zeros(1, 2, 2, dtype=bool)).item() == 0.0
